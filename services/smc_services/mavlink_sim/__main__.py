"""Entry point: `python -m smc_services.mavlink_sim --id N --scenario S --mavlink URL
[--speed F]` (also `smc service mavlink-sim ...`): one simulated PX4 vehicle on a MAVLink
link, until SIGINT or SIGTERM.
Bad input (a flag, the scenario, no [region] origin, a URL) is one line and exit code 2."""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys

from smc import scenario as scenarios

PROG = "mavlink-sim"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m smc_services.mavlink_sim",
                                description="A simulated PX4 vehicle behind MAVLink 2.")
    add_arguments(p)
    return run(p.parse_args(argv))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--id", type=int, default=0, help="vehicle id in the scenario (system id "
                   "is id + 1)")
    p.add_argument("--scenario", required=True, help="scenario file or shipped name")
    p.add_argument("--mavlink", required=True, help="udpout:HOST:PORT (as PX4 SITL sends to "
                   "a ground station), udpin:HOST:PORT, tcpin:, tcp:; or udpin://HOST:PORT")
    p.add_argument("--speed", type=float, default=1.0, help="x real time (default 1)")
    p.add_argument("--log-level", default="INFO")


def run(args) -> int:
    """Fly until SIGINT or SIGTERM; 0, or 2 for bad input (one line)."""
    logging.basicConfig(level=args.log_level.upper(), stream=sys.stderr,
                        format=f"%(asctime)s {PROG}-{args.id} %(levelname)s %(message)s")
    try:
        sim = _build(args)
    except ValueError as e:  # ScenarioError is one
        print(f"{PROG}: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{PROG}: --mavlink {args.mavlink}: {e.strerror or e}", file=sys.stderr)
        return 2
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    try:
        sim.run(lambda: not stop)
    finally:
        sim.link.close()
    return 0


def _build(args):
    """The simulator, or ValueError naming the input at fault."""
    from smc import frames
    from smc.mission import Mission
    from smc_services.mavlink_sim import MavlinkSim
    from smc_services.mavlink_sim.link import Link

    if not (math.isfinite(args.speed) and args.speed > 0):
        raise ValueError(f"--speed {args.speed}: expected a positive factor")
    sc = scenarios.load(args.scenario)
    try:
        frames.of_region(sc.region)
    except ValueError as e:
        raise ValueError(f"{sc.source}: {e}") from None
    if not 0 <= args.id < sc.vehicles.count:
        raise ValueError(f"--id {args.id}: expected a vehicle of the scenario, 0.."
                         f"{sc.vehicles.count - 1}")
    mission = Mission.from_scenario(sc)
    return MavlinkSim(mission, args.id, Link(args.mavlink, sysid=args.id + 1),
                      speed=args.speed)


if __name__ == "__main__":
    sys.exit(main())

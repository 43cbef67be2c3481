"""`make bench`: fleet hosts (`smc run --per-host K`, smc.launch.fleet) against a process
per vehicle per role, side by side in one run: how many of the states and replans a mission
over Zenoh kept (issue 17: 32 vehicles at x1 and 4 at x50 with >= 99 % of both).

    python -m smc.app.fleet_bench [--quick]

Each line says the CPU time the run took and how many cores other work on the machine
kept busy meanwhile (the machines are shared), the share of the cores the hypervisor took
(smc.app.machine), and the load average before it; the 4-vehicle runs go A B B A so that
a change of load weighs on both alike. Nothing asserts: the figures are for people.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from pathlib import Path
from tempfile import TemporaryDirectory

from smc.app import machine

GOAL = 0.99  # of the states and the replans due


def kept(vehicles: int, speed: float, duration: float, per_host: int = 1,
         scenario: str = "bimodal") -> dict:
    """`smc run` of `scenario` with `vehicles` at `speed` for `duration` mission s, each
    vehicle-sim and atr-sensor process hosting `per_host` vehicles: replans, the fewest
    states of any vehicle, each against what was due, tracking p99, wall s."""
    from smc import scenario as scenarios
    from smc.app.benchmarks import flown
    from smc.launch import launcher

    load, busy0, mine0, stolen0 = (os.getloadavg()[0], machine.busy(), machine.mine(),
                                  machine.stolen())
    with TemporaryDirectory() as d:
        t0 = time.perf_counter()
        launch = launcher.run(scenarios.load(scenario), Path(d), vehicles=vehicles,
                              speed=speed, duration=duration, mission="fleet-bench",
                              per_host=per_host)
        wall = time.perf_counter() - t0
        cpu, busy = machine.mine() - mine0, machine.busy() - busy0
        took = machine.stolen() - stolen0
        processes = len(launch.procs)
        kept = flown(launch.mcap, vehicles, duration)
    return dict(kept, vehicles=vehicles, speed=speed, per_host=per_host, wall=wall,
                processes=processes, load=load, cpu=cpu,
                others=max(0.0, busy - cpu) / wall if busy == busy else math.nan,
                stolen=took / wall / os.cpu_count())


def line(r: dict) -> str:
    """One run, said as `make bench` says it."""
    how = "a process per vehicle per role" if r["per_host"] == 1 else \
        f"--per-host {r['per_host']}"
    rp, st = r["replans"] / r["replans_due"], r["states"] / r["states_due"]
    met = "met" if min(rp, st) >= GOAL else "not met"
    return (f"  {r['vehicles']:2d} vehicles x{r['speed']:g}, {how} ({r['processes']} "
            f"processes): replans {r['replans']}/{r['replans_due']} ({100 * rp:.1f} %), "
            f"states {r['states']}/{r['states_due']} ({100 * st:.1f} %, fewest of any "
            f"vehicle), tracking p99 {r['tracking_p99']:.2f} ft, {r['wall']:.0f} s wall, "
            f"{r['cpu']:.0f} CPU s; other work on the machine meanwhile "
            f"{r['others']:.2f} cores, the host took {100 * r['stolen']:.0f} % of them "
            f"(load {r['load']:.1f} before); goal {100 * GOAL:g} %: "
            f"{met}")


def report(quick: bool = False) -> list[dict]:
    """The fleet lines of `make bench`: 4 vehicles at x50 for 600 s, a process per vehicle
    against --per-host 4 (A B B A); 32 vehicles at x1 for 120 s, a process per vehicle (68
    processes) against --per-host 16 and 32. quick: each once, 4 at x50 for 300 s and 32
    at x1 for 60 s, without the 68 processes."""
    print(f"== fleet hosts over Zenoh (bimodal; load average on {os.cpu_count()} cores "
          "said before each run) ==")
    results = []
    order = (1, 4) if quick else (1, 4, 4, 1)
    for per_host in order:
        results.append(kept(4, 50.0, 300.0 if quick else 600.0, per_host))
        print(line(results[-1]), flush=True)
    for per_host in (16,) if quick else (1, 16, 32):
        results.append(kept(32, 1.0, 60.0 if quick else 120.0, per_host))
        print(line(results[-1]), flush=True)
    return results


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="smc.app.fleet_bench",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="each run once, and shorter")
    p.add_argument("--only", metavar="VEHICLES:SPEED:SECONDS:PER_HOST",
                   help="one run of that shape, e.g. 32:1:120:1")
    args = p.parse_args(argv)
    if args.only:
        n, speed, duration, per_host = args.only.split(":")
        print(line(kept(int(n), float(speed), float(duration), int(per_host))))
        return 0
    report(args.quick)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The `smc` command: `smc sim` flies a scenario in closed loop and writes its records.

    smc sim SCENARIO [--vehicles N] [--duration S] [--seed N]
                     [--model point|dubins1|dubins2] --out DIR
    smc scenarios            list the shipped scenarios
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from smc import scenario as scenarios


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except scenarios.ScenarioError as e:
        print(f"smc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smc: interrupted", file=sys.stderr)
        return 130


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="smc", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="closed-loop SMC mission on the planner's vehicle model")
    s.add_argument("scenario", help="scenario file, or the name of a shipped one")
    s.add_argument("--vehicles", type=_positive_int, help="number of vehicles")
    s.add_argument("--duration", type=_positive_float, help="mission time [s] (default T_f)")
    s.add_argument("--seed", type=int, help="seed (default: the scenario's)")
    s.add_argument("--model", choices=["point", "dubins1", "dubins2"],
                   help="vehicle model of the planner (default: the scenario's)")
    s.add_argument("--out", required=True, type=Path, help="output folder")
    s.add_argument("--quiet", action="store_true", help="no progress bar")
    s.set_defaults(func=_cmd_sim)

    ls = sub.add_parser("scenarios", help="list the shipped scenarios")
    ls.set_defaults(func=_cmd_scenarios)
    return p


def _positive_int(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return v


def _positive_float(text: str) -> float:
    v = float(text)
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return v


def _cmd_scenarios(args) -> int:
    for name in scenarios.shipped():
        sc = scenarios.load(name)
        print(f"{name:12s} {sc.description}")
    return 0


def _cmd_sim(args) -> int:
    from tqdm import tqdm

    from smc import plots, records
    from smc.mission import Mission
    from smc.sim import simulate

    sc = scenarios.load(args.scenario)
    mission = Mission.from_scenario(sc, vehicles=args.vehicles, duration=args.duration,
                                    seed=args.seed, model=args.model)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    if mission.shared_layers:
        print(f"smc: warning: {mission.n_vehicles} vehicles do not fit the altitude band at "
              f"the minimum separation; some share a layer", file=sys.stderr)

    bar = tqdm(total=round(mission.duration), unit="s", desc=f"{sc.name} sim",
               disable=args.quiet or None, leave=False, dynamic_ncols=True)

    def progress(t: float, phi: float) -> None:
        bar.update(round(t) - bar.n)
        bar.set_postfix_str(f"phi={phi:.4f}", refresh=False)

    wall = time.perf_counter()
    res = simulate(mission, progress)
    wall = time.perf_counter() - wall
    bar.close()

    records.write_trajectory(out / "trajectory.csv", res.t, res.x, res.y, res.z, res.heading,
                             res.speed, res.turn_rate)
    records.write_metric(out / "metric.csv", res.metric_t, res.phi)
    records.write_prior(out / "prior.npz", mission.grid, mission.density)
    title = f"{sc.name}: {mission.n_vehicles} x {mission.model.label}, {mission.duration:g} s"
    plots.trajectory_figure(out / "trajectory.png", mission.grid, mission.density, res.x,
                            res.y, mission.zones, title=title, units=sc.region.units)
    plots.metric_figure(out / "metric.png", res.metric_t, res.phi, title=title)
    print(f"{sc.name}: {mission.n_vehicles} vehicle(s), {mission.model.label}, "
          f"{mission.duration:g} s of mission in {wall:.1f} s "
          f"({mission.duration / wall:.0f}x real time); phi {res.phi[0]:.3g} -> "
          f"{res.phi[-1]:.3g}; wrote {out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The `smc` command.

    smc sim SCENARIO [--vehicles N] [--duration S] [--seed N] [--model M] --out DIR [--ideal]
    smc run SCENARIO [--vehicles N] [--speed X] [--duration S] [--seed N] --out DIR [--secure]
    smc export LOG.mcap|DIR --out DIR
    smc start --scenario FILE --zenoh CONFIG --mission NAME [--speed X] [--duration S]
    smc service NAME --scenario FILE --zenoh CONFIG [--id N] [--mission NAME] [--log PATH]
                     [--state DIR]
    smc evaluate search|coverage [...] --out DIR   (seeded Monte-Carlo, docs/results.md)
    smc scenarios
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from pathlib import Path

from smc import scenario as scenarios
from smc.runtime import roles


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.func(args)
    except scenarios.ScenarioError as e:
        print(f"smc: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("smc: interrupted", file=sys.stderr)
        return 130


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="smc", description="SMC coverage and search for UAV teams",
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog=__doc__.split("\n\n", 1)[1])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("sim", help="the services in one process on a simulated network")
    _mission_args(s)
    s.add_argument("--model", choices=["point", "dubins1", "dubins2"],
                   help="vehicle model of the planner (default: the scenario's)")
    s.add_argument("--ideal", action="store_true",
                   help="fly the planner's own model instead of the vehicle simulator")
    s.set_defaults(func=_cmd_sim)

    r = sub.add_parser("run", help="every service as its own process over Zenoh")
    _mission_args(r)
    r.add_argument("--speed", type=_positive_float, default=1.0,
                   help="mission seconds per wall second (default 1)")
    r.add_argument("--mission", default=None, help="mission name (key namespace)")
    r.add_argument("--secure", action="store_true",
                   help="TLS links, a user per service and access control on the router, "
                   "with certificates made for this run (in OUT/secure)")
    r.set_defaults(func=_cmd_run)

    e = sub.add_parser("export", help="the CSV files and figures of an MCAP mission log")
    e.add_argument("log", type=Path, help="the log (LOG.mcap: with its segments LOG.1.mcap, "
                   "... if the recorder was restarted), or a folder holding mission.mcap")
    e.add_argument("--out", required=True, type=Path)
    e.set_defaults(func=_cmd_export)

    st = sub.add_parser("start", help="deployed: wait for the services, announce the start")
    st.add_argument("--scenario", required=True, help="scenario file or shipped name")
    st.add_argument("--zenoh", required=True, help="Zenoh client config (JSON5)")
    st.add_argument("--mission", required=True, help="mission name (key namespace)")
    st.add_argument("--speed", type=_positive_float, default=1.0)
    st.add_argument("--duration", type=_positive_float, help="mission time [s] (default T_f)")
    st.add_argument("--timeout", type=_positive_float, default=300.0,
                    help="wall seconds to wait for every service (default 300)")
    st.set_defaults(func=_cmd_start)

    b = sub.add_parser("evaluate", help="seeded Monte-Carlo evaluation of search strategies")
    bsub = b.add_subparsers(dest="evaluation", required=True)
    bs = bsub.add_parser("search", help="time to find every target, per setting and strategy")
    bs.add_argument("--seeds", type=_positive_int, default=20)
    bs.add_argument("--strategies", default="smc,lawnmower,random")
    bs.add_argument("--settings", default="perfect,nominal,radius,foliage")
    bs.add_argument("--vehicles", type=_positive_int, default=1)
    bs.add_argument("--workers", type=_positive_int, help="processes (default: all cores)")
    bs.add_argument("--out", required=True, type=Path)
    bs.add_argument("--quiet", action="store_true")
    bs.set_defaults(func=_cmd_evaluate_search)
    bc = bsub.add_parser("coverage", help="phi(t) and its decay for each strategy")
    bc.add_argument("--vehicles", default="1,4,8")
    bc.add_argument("--strategies", default="smc,lawnmower,random")
    bc.add_argument("--duration", type=_positive_float, default=600.0)
    bc.add_argument("--workers", type=_positive_int)
    bc.add_argument("--out", required=True, type=Path)
    bc.add_argument("--quiet", action="store_true")
    bc.set_defaults(func=_cmd_evaluate_coverage)

    sv = sub.add_parser("service", help="run one service over Zenoh")
    sv.add_argument("name", choices=roles.SERVICES)
    from smc.launch.node import add_arguments

    add_arguments(sv)
    sv.set_defaults(func=_cmd_service)

    ls = sub.add_parser("scenarios", help="list the shipped scenarios")
    ls.set_defaults(func=_cmd_scenarios)
    return p


def _mission_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="scenario file, or the name of a shipped one")
    p.add_argument("--vehicles", type=_positive_int, help="number of vehicles")
    p.add_argument("--duration", type=_positive_float, help="mission time [s] (default T_f)")
    p.add_argument("--seed", type=int, help="seed (default: the scenario's)")
    p.add_argument("--out", required=True, type=Path, help="output folder")
    p.add_argument("--strategy", choices=scenarios.STRATEGIES,
                   help="how the coordinator steers (default: the scenario's)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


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
        print(f"{name:12s} {scenarios.load(name).description}")
    return 0


def _cmd_service(args) -> int:
    from smc.launch import node
    from smc_services import registry

    return node.run(registry()[args.name], args)


def _bar(total: float, desc: str, quiet: bool):
    from tqdm import tqdm

    return tqdm(total=round(total), unit="s", desc=desc, disable=quiet or None, leave=False,
                dynamic_ncols=True, bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} s "
                "[{elapsed}<{remaining}{postfix}]")


def _cmd_sim(args) -> int:
    from smc.mission import Mission
    sc = scenarios.effective(scenarios.load(args.scenario), strategy=args.strategy)
    mission = Mission.from_scenario(sc, vehicles=args.vehicles, duration=args.duration,
                                    seed=args.seed, model=args.model)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    if mission.shared_layers:
        print(f"smc: warning: {mission.n_vehicles} vehicles do not fit the altitude band at "
              "the minimum separation; some share a layer", file=sys.stderr)
    bar = _bar(mission.duration, f"{sc.name} sim", args.quiet)
    wall = time.perf_counter()
    if args.ideal:
        summary = _sim_ideal(mission, out, bar)
    else:
        summary = _sim_services(mission, out, bar)
    wall = time.perf_counter() - wall
    bar.close()
    phi = summary["phi"]
    kind = "ideal model" if args.ideal else "services, in-process"
    if sc.coordinator.strategy != "smc":
        kind += f", {sc.coordinator.strategy}"
    print(f"{sc.name}: {mission.n_vehicles} vehicle(s), {mission.model.label}, {kind}; "
          f"{mission.duration:g} s of mission in {wall:.1f} s "
          f"({mission.duration / wall:.0f}x real time); phi {phi[0]:.3g} -> {phi[-1]:.3g}"
          f"{_tracking_text(summary)}; wrote {out}/")
    return 0


def _sim_services(mission, out: Path, bar) -> dict:
    from smc.app.export import write_outputs
    from smc.app.simulated import build

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(name)s %(levelname)s %(message)s")
    sm = build(mission)
    sm.run_until(mission.duration, progress=lambda t: bar.update(round(t) - bar.n), step=10.0)
    sm.stop()
    title = f"{mission.scenario.name}: {mission.n_vehicles} x {mission.model.label}, " \
            f"{mission.duration:g} s (sim)"
    return write_outputs(sm.sink.messages, mission, out, title=title)


def _sim_ideal(mission, out: Path, bar) -> dict:
    import numpy as np

    from smc.app import plots, records
    from smc.app.ideal import simulate

    def progress(t: float, phi: float) -> None:
        bar.update(round(t) - bar.n)
        bar.set_postfix_str(f"phi={phi:.4f}", refresh=False)

    res = simulate(mission, progress)
    records.write_tracks(out / "trajectory.csv", {
        j: np.column_stack([res.t] + [a[:, j] for a in (res.x, res.y, res.z, res.heading,
                                                         res.speed, res.turn_rate)])
        for j in range(res.x.shape[1])})
    records.write_metric(out / "metric.csv", res.metric_t, res.phi)
    records.write_prior(out / "prior.npz", mission.grid, mission.density)
    title = f"{mission.scenario.name}: {mission.n_vehicles} x {mission.model.label}, " \
            f"{mission.duration:g} s (ideal)"
    paths = [(res.x[:, j], res.y[:, j]) for j in range(res.x.shape[1])]
    plots.trajectory_figure(out / "trajectory.png", mission.grid, mission.density, paths,
                            mission.zones, title=title, units=mission.scenario.region.units,
                            fence=mission.fence)
    plots.metric_figure(out / "metric.png", res.metric_t, res.phi, title=title)
    return {"phi": res.phi}


def _tracking_text(summary: dict) -> str:
    err = summary.get("tracking_error")
    if not err:
        return ""
    import numpy as np

    e = np.concatenate([v[:, 1] for v in err.values()]) if err else np.array([])
    return f"; tracking error median {np.median(e):.2f}, max {e.max():.2f}" if len(e) else ""


def _cmd_run(args) -> int:
    import signal

    from smc.app.export import export_mcap
    from smc.launch import launcher
    from smc_services.recorder.mcap_log import log_segments

    sc = scenarios.load(args.scenario)
    out: Path = args.out
    for old in log_segments(out / "mission.mcap"):  # an earlier mission's log here goes
        old.unlink()
    n = args.vehicles or sc.vehicles.count
    duration = args.duration or sc.mission.duration
    mission_name = args.mission or f"{sc.name}-{int(time.time())}"
    stop = threading.Event()
    interrupted = []

    def on_sigint(*_):
        interrupted.append(True)
        stop.set()

    signal.signal(signal.SIGINT, on_sigint)
    signal.signal(signal.SIGTERM, on_sigint)
    bar = _bar(duration, f"{sc.name} run", args.quiet)

    def progress(t: float, status) -> None:
        bar.update(min(round(t), round(duration)) - bar.n)
        if status is not None:
            phi = "-" if status.phi is None else f"{status.phi:.4f}"
            bar.set_postfix_str(f"phi={phi} live={len(status.live)}/{n}", refresh=False)

    wall = time.perf_counter()
    try:
        launch = launcher.run(sc, out, vehicles=args.vehicles, speed=args.speed,
                              duration=duration, seed=args.seed, mission=mission_name,
                              progress=progress, stop_event=stop, strategy=args.strategy,
                              secure=args.secure)
    except launcher.LaunchError as e:
        bar.close()
        print(f"smc: error: {e}", file=sys.stderr)
        if (out / "mission.mcap").exists():
            _export_quietly(out)
        return 1
    wall = time.perf_counter() - wall
    bar.close()
    summary = export_mcap(launch.mcap, out)
    phi = summary["phi"]
    phi_text = f"phi {phi[0]:.3g} -> {phi[-1]:.3g}" if len(phi) else "no metric"
    print(f"{sc.name}: {n} vehicle(s) over Zenoh, {duration:g} s of mission at x{args.speed:g} "
          f"in {wall:.1f} s wall; {phi_text}{_tracking_text(summary)}; "
          f"log {launch.mcap}; wrote {out}/")
    return 130 if interrupted else 0


def _export_quietly(out: Path) -> None:
    from smc.app.export import export_mcap

    try:
        export_mcap(out / "mission.mcap", out)
        print(f"smc: exported what was recorded into {out}/", file=sys.stderr)
    except Exception as e:  # the log may be empty if the recorder died first
        print(f"smc: could not export the partial log: {e}", file=sys.stderr)


def _cmd_start(args) -> int:
    import signal

    from smc.launch.station import ZenohStation
    from smc.runtime import zenoh_bus as zb

    sc = scenarios.load(args.scenario)
    n, duration = sc.vehicles.count, args.duration or sc.mission.duration
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    station = ZenohStation(zb.load_config(args.zenoh), args.mission)
    try:
        keys = station.keys
        want = {keys.alive(r, i) for r, i in roles.services(n)}
        deadline = time.monotonic() + args.timeout
        while station.missing(want):
            if stop.is_set() or time.monotonic() > deadline:
                print(f"smc: error: not alive: {sorted(station.missing(want))}",
                      file=sys.stderr)
                return 1
            stop.wait(0.2)
        station.start_mission(args.speed, duration)
        print(f"mission {args.mission} started (x{args.speed:g}, {duration:g} s)")
        while not stop.is_set() and station.mission_time() < duration:
            stop.wait(1.0)
            st = station.status[-1] if station.status else None
            if st is not None:
                print(f"t={station.mission_time():7.1f} s  phi={st.phi}  live={st.live}",
                      flush=True)
    finally:
        station.close()
    return 0


def _choices(text: str, allowed, what: str) -> list[str]:
    items = [x.strip() for x in text.split(",") if x.strip()]
    bad = [x for x in items if x not in allowed]
    if bad or not items:
        raise SystemExit(f"smc: error: {what}: {', '.join(bad) or 'none given'}; expected "
                         f"some of {', '.join(allowed)}")
    return items


def _cmd_evaluate_search(args) -> int:
    from smc.app import experiments as ex

    strategies = _choices(args.strategies, ex.STRATEGIES, "--strategies")
    settings = _choices(args.settings, ex.SETTINGS + tuple(ex.FAULTS), "--settings")
    jobs = [ex.Job(se, st, args.vehicles, seed) for se in settings for st in strategies
            for seed in range(args.seeds)]
    args.out.mkdir(parents=True, exist_ok=True)
    wall = time.perf_counter()
    rows = ex.run_all(jobs, workers=args.workers, progress=not args.quiet)
    ex.write_csv(args.out / "search.csv", rows)
    table = ex.summary_markdown(ex.summary(rows))
    (args.out / "summary.md").write_text(table)
    ex.cdf_figure(args.out / "search_cdf.png", rows)
    print(table)
    print(f"{len(jobs)} missions in {time.perf_counter() - wall:.0f} s; wrote "
          f"{args.out}/search.csv, summary.md, search_cdf.png")
    return 0


def _cmd_evaluate_coverage(args) -> int:
    from smc.app import experiments as ex

    strategies = _choices(args.strategies, ex.STRATEGIES, "--strategies")
    vehicles = [int(v) for v in _choices(args.vehicles, [str(i) for i in range(1, 65)],
                                         "--vehicles")]
    args.out.mkdir(parents=True, exist_ok=True)
    results = ex.run_coverage(vehicles, strategies, args.duration, workers=args.workers,
                              progress=not args.quiet)
    table = ex.coverage_markdown(results)
    (args.out / "coverage.md").write_text(table)
    ex.coverage_figure(args.out / "coverage.png", results)
    print(table)
    print(f"wrote {args.out}/coverage.md, coverage.png")
    return 0


def _cmd_export(args) -> int:
    from smc.app.export import export_mcap
    from smc_services.recorder.mcap_log import log_segments

    log = args.log / "mission.mcap" if args.log.is_dir() else args.log
    if not log.is_file():
        print(f"smc: error: {log}: no such file", file=sys.stderr)
        return 2
    summary = export_mcap(log, args.out)
    n = len(log_segments(log))
    print(f"exported {log}{f' and its {n - 1} later segment(s)' if n > 1 else ''} "
          f"({len(summary['vehicles'])} vehicle(s)) into {args.out}/")
    return 0


if __name__ == "__main__":
    sys.exit(main())

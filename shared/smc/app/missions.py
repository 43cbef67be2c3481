"""What `smc sim`, `smc run` and `smc start` do: fly a mission (in one process, or as
processes over Zenoh, or announce one to deployed services) and say how it went."""

from __future__ import annotations

import gc
import logging
import os
import sys
import threading
import time
from pathlib import Path

from smc import scenario as scenarios
from smc.app import errors, outdir
from smc.app.errors import UsageError
from smc.runtime import roles


def _bar(total: float, desc: str, quiet: bool):
    from tqdm import tqdm

    return tqdm(total=round(total), unit="s", desc=desc, disable=quiet or None, leave=False,
                dynamic_ncols=True, bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} s "
                "[{elapsed}<{remaining}{postfix}]")


def sim(args) -> int:
    """`smc sim`. What its start-up builds (the imports, the mission, the services) lives
    as long as the run: the cyclic GC is off until the loop, where it is frozen out of the
    GC's passes (simulated.freeze_gc); its passes were 0.1-0.2 s of the start-up."""
    gc.disable()
    try:
        return _sim(args)
    finally:
        gc.enable()


def _sim(args) -> int:
    from smc.mission import Mission

    sc = scenarios.effective(scenarios.load(args.scenario), strategy=args.strategy)
    mission = Mission.from_scenario(sc, vehicles=args.vehicles,
                                    duration=duration_of(sc, args.duration),
                                    seed=args.seed, model=args.model)
    live = getattr(args, "live", None)
    if live is not None and not args.ideal:  # the port before anything is written
        from smc_services.viewer.server import live_server

        try:
            live = live_server("127.0.0.1", live).port
        except ValueError as e:
            raise UsageError(str(e)) from None
    out = outdir.prepare(args.out, args.force)
    if mission.shared_layers:
        print(f"smc: warning: {mission.n_vehicles} vehicles do not fit the altitude band at "
              "the minimum separation; some share a layer", file=sys.stderr)
    bar = _bar(mission.duration, f"{sc.name} sim", args.quiet)
    figures, timings = getattr(args, "figures", True), {}
    wall = time.perf_counter()
    if args.ideal:
        summary = _sim_ideal(mission, out, bar, figures, timings)
    else:
        summary = _sim_services(mission, out, bar, live, getattr(args, "speed", None),
                                figures, timings)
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
    _say_rejections(summary)
    if getattr(args, "timings", False):
        _say_timings(timings, figures)
    return 0


def _say_timings(timings: dict, figures: bool) -> None:
    """`smc sim --timings`: where the wall time went, one line on stderr (make bench)."""
    start = timings["start-up"]
    print(f"smc: timings: start-up {'?' if start is None else f'{start:.2f}'} s (the "
          f"process's start to the loop's), loop {timings['loop']:.2f} s, "
          f"{'files and figures' if figures else 'files'} {timings['outputs']:.2f} s",
          file=sys.stderr)


def _process_age() -> float | None:
    """Seconds since this process started (Linux: its start time in /proc, to 10 ms), or
    None where that is not known."""
    try:
        stat = Path("/proc/self/stat").read_text()
        started = int(stat.rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
        return time.clock_gettime(time.CLOCK_BOOTTIME) - started
    except (OSError, ValueError, IndexError, AttributeError):
        return None


def _sim_services(mission, out: Path, bar, live: int | None, speed: float | None,
                  figures: bool, timings: dict) -> dict:
    """The services in one process; `live`: with a viewer on that port, paced to `speed`
    (default real time) for it to be watched. `timings` gets the seconds of each phase."""
    from smc.app.simulated import build, freeze_gc

    logging.basicConfig(level=logging.WARNING, stream=sys.stderr,
                        format="%(name)s %(levelname)s %(message)s")
    sm = build(mission, viewer=None if live is None else {"port": live})
    freeze_gc()
    if live is not None:
        _say_live(live)
        sm.sim.pace(speed or 1.0)
    elif speed is not None:
        sm.sim.pace(speed)
    timings["start-up"], t0 = _process_age(), time.perf_counter()
    sm.run_until(mission.duration, progress=lambda t: bar.update(round(t) - bar.n),
                 step=1.0 if live is None and speed is None else 0.5, freeze=True)
    sm.stop()
    timings["loop"], t0 = time.perf_counter() - t0, time.perf_counter()
    from smc.app.export import write_outputs  # after the loop: its imports are not start-up

    title = f"{mission.scenario.name}: {mission.n_vehicles} x {mission.model.label}, " \
            f"{mission.duration:g} s (sim)"
    summary = write_outputs(sm.sink.messages, mission, out, title=title, figures=figures)
    timings["outputs"] = time.perf_counter() - t0
    return summary


def _say_live(port: int) -> None:
    print(f"smc: live view on ws://127.0.0.1:{port}: in Foxglove, Open connection > "
          "Foxglove WebSocket (layout: deploy/foxglove/layout.json)", file=sys.stderr)


def _sim_ideal(mission, out: Path, bar, figures: bool, timings: dict) -> dict:
    import numpy as np

    from smc.app import records
    from smc.app.ideal import simulate

    def progress(t: float, phi: float) -> None:
        bar.update(round(t) - bar.n)
        bar.set_postfix_str(f"phi={phi:.4f}", refresh=False)

    gc.enable()
    timings["start-up"], t0 = _process_age(), time.perf_counter()
    res = simulate(mission, progress)
    timings["loop"], t0 = time.perf_counter() - t0, time.perf_counter()
    records.write_tracks(out / "trajectory.csv", {
        j: np.column_stack([res.t] + [a[:, j] for a in (res.x, res.y, res.z, res.heading,
                                                         res.speed, res.turn_rate)])
        for j in range(res.x.shape[1])})
    records.write_metric(out / "metric.csv", res.metric_t, res.phi)
    records.write_prior(out / "prior.npz", mission.grid, mission.density)
    if figures:
        from smc.app import plots

        title = f"{mission.scenario.name}: {mission.n_vehicles} x {mission.model.label}, " \
                f"{mission.duration:g} s (ideal)"
        paths = [(res.x[:, j], res.y[:, j]) for j in range(res.x.shape[1])]
        plots.trajectory_figure(out / "trajectory.png", mission.grid, mission.density, paths,
                                mission.zones, title=title,
                                units=mission.scenario.region.units, fence=mission.fence)
        plots.metric_figure(out / "metric.png", res.metric_t, res.phi, title=title)
    timings["outputs"] = time.perf_counter() - t0
    return {"phi": res.phi}


def duration_of(sc: scenarios.Scenario, asked: float | None) -> float:
    """The mission time to fly: --duration, within what the scenario allows (its T_f, the
    flight time every service plans for; at least one record sample)."""
    t_f = sc.mission.duration
    if asked is None:
        return t_f
    if asked > t_f:
        raise UsageError(f"--duration {asked:g}: beyond the scenario's flight time T_f = "
                         f"{t_f:g} s ([mission] duration in {sc.source or sc.name}); raise "
                         "it there to fly longer")
    if asked < 1.0 / sc.mission.record_rate:
        raise UsageError(f"--duration {asked:g}: shorter than one record sample "
                         f"({1.0 / sc.mission.record_rate:g} s)")
    return asked


WARN, FAIL = 0.95, 0.8  # fractions of the expected replans and states


def _say_health(summary: dict, sc: scenarios.Scenario, n: int, flown: float) -> bool:
    """Named warnings for replans or states that fell short of what `flown` s of mission
    should have given; True (the mission failed) below FAIL of either, or a vehicle with
    no state at all."""
    failed = False
    want = flown / sc.mission.replan_period
    got = summary.get("replans", 0)
    checks = [("replans", got, want)]
    checks += [(f"states of vehicle {v}", summary.get("states", {}).get(v, 0),
                flown * sc.vehicle_sim.state_rate) for v in range(n)]
    for what, got, want in checks:
        if want >= 1 and got < WARN * want:
            bad = got < FAIL * want
            failed |= bad
            print(f"smc: {'error' if bad else 'warning'}: {what}: {got} of the {want:.0f} "
                  f"expected in {flown:g} s of mission ({100 * got / want:.0f} %)",
                  file=sys.stderr)
    return failed


def _say_rejections(summary: dict) -> None:
    """What the services' gates turned away (their Health reports), one line each."""
    for name, counts in summary.get("rejected", {}).items():
        what = "; ".join(f"{n} {reason}" for reason, n in counts.items())
        print(f"smc: warning: {name} rejected {sum(counts.values())} message(s): {what}",
              file=sys.stderr)


def _say_denials(router_log: Path) -> None:
    """What the secure profile's router refused (its log, smc.launch.denials), one line."""
    from smc.launch.denials import denials

    found = denials(router_log)
    if found:
        top = sorted(found.items(), key=lambda kv: -kv[1])
        what = "; ".join(f"{n} {k}" for k, n in top[:3]) + ("; ..." if len(top) > 3 else "")
        print(f"smc: warning: the router denied {sum(found.values())} attempt(s): {what} "
              f"(all in {router_log})", file=sys.stderr)


def _tracking_text(summary: dict) -> str:
    from smc.app.export import tracking_summary

    text = tracking_summary(summary.get("tracking_error"), summary.get("units", ""))
    return f"; {text}" if text else ""


def run(args) -> int:
    import signal

    from smc.app.export import export_mcap
    from smc.launch import launcher
    from smc.launch.watch import summary_line

    sc = scenarios.load(args.scenario)
    if getattr(args, "cut", None) and not args.hosts:
        raise UsageError("--cut: needs --hosts (a datalink to cut)")
    per_host = getattr(args, "per_host", 1)
    if per_host > 1 and (args.secure or getattr(args, "hosts", False)):
        raise UsageError(f"--per-host: not with {'--secure' if args.secure else '--hosts'} "
                         "(a user, or a host, per vehicle there)")
    if getattr(args, "hosts", False):
        from smc.launch.netns import NetnsError, check_can

        try:
            check_can()
        except NetnsError as e:
            raise UsageError(str(e)) from None
    out = outdir.prepare(args.out, args.force)  # never an earlier run's log exported as this
    n = args.vehicles or sc.vehicles.count
    duration = duration_of(sc, args.duration)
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
            turned = f" rejected={status.rejected}" if status.rejected else ""
            bar.set_postfix_str(f"phi={phi} live={len(status.live)}/{n}{turned}",
                                refresh=False)

    def warn(w) -> None:  # said as it begins, above the progress bar
        bar.write(f"smc: warning: {w}", file=sys.stderr)

    live = getattr(args, "live", None)
    if live:
        _say_live(live)
    elif live == 0:
        print(f"smc: live view on a free port: see {out}/logs/viewer.log", file=sys.stderr)
    wall = time.perf_counter()
    try:
        launch = launcher.run(sc, out, vehicles=args.vehicles, speed=args.speed,
                              duration=duration, seed=args.seed, mission=mission_name,
                              progress=progress, stop_event=stop, strategy=args.strategy,
                              secure=args.secure, warn=warn, autopilot=args.autopilot,
                              live=live, hosts=getattr(args, "hosts", False),
                              cuts=getattr(args, "cut", ()), per_host=per_host)
    except launcher.LaunchError as e:
        bar.close()
        print(f"smc: error: {e}", file=sys.stderr)
        if (out / "mission.mcap").exists():
            _export_quietly(out, getattr(args, "figures", True))
        return errors.MISSION_FAILED
    wall = time.perf_counter() - wall
    bar.close()
    # with --hosts, the vehicle hosts' own logs merged in (what they did while cut off)
    summary = export_mcap(out if getattr(args, "hosts", False) else launch.mcap, out,
                          figures=getattr(args, "figures", True))
    phi = summary["phi"]
    phi_text = f"phi {phi[0]:.3g} -> {phi[-1]:.3g}" if len(phi) else "no metric"
    flown = min(duration, summary["flown"]) if interrupted else duration
    how = " through MAVLink autopilots" if args.autopilot == "mavlink" else ""
    if per_host > 1:
        how += f", {min(per_host, n)} per host process"
    print(f"{sc.name}: {n} vehicle(s) over Zenoh{how}, {flown:g} s of mission"
          f"{f' of {duration:g}, interrupted' if interrupted else ''} at x{args.speed:g} "
          f"in {wall:.1f} s wall; {phi_text}{_tracking_text(summary)}; "
          f"log {launch.mcap}; wrote {out}/")
    _say_rejections(summary)
    if args.secure:
        _say_denials(out / "logs" / "router.log")
    failed = _say_health(summary, sc, n, flown)
    if launch.warnings:
        print(f"smc: warning: during the run: {summary_line(launch.warnings)}",
              file=sys.stderr)
    refused = [w for w in launch.warnings if w.name == "start refused"]
    if refused:
        print(f"smc: error: the start was refused: {refused[0].detail}", file=sys.stderr)
        failed = True
    if interrupted:
        return errors.INTERRUPTED
    return errors.MISSION_FAILED if failed else errors.OK


def _export_quietly(out: Path, figures: bool = True) -> None:
    from smc.app.export import export_mcap

    try:
        export_mcap(out / "mission.mcap", out, figures=figures)
        print(f"smc: exported what was recorded into {out}/", file=sys.stderr)
    except Exception as e:  # the log may be empty if the recorder died first
        print(f"smc: could not export the partial log: {e}", file=sys.stderr)


def start(args) -> int:
    from smc.app import lifecycle

    sc = scenarios.load(args.scenario)
    n, duration = sc.vehicles.count, duration_of(sc, args.duration)
    stop = lifecycle.interrupt_event()
    station = lifecycle.open_station(args.zenoh, args.mission)
    if station is None:
        return errors.NO_ZENOH
    try:
        keys = station.keys
        station.ask_started()
        want = {keys.alive(r, i) for r, i in roles.services(n, args.autopilot)}
        deadline = time.monotonic() + args.timeout
        while station.missing(want):
            if stop.is_set() or time.monotonic() > deadline:
                print(f"smc: error: not alive: {sorted(station.missing(want))}",
                      file=sys.stderr)
                return errors.MISSION_FAILED
            stop.wait(0.2)
        stop.wait(0.5)  # the other station's answer, if there is one
        if station.running is not None:
            r = station.running
            print(f"smc: error: mission {args.mission} is already running (started at "
                  f"{time.strftime('%H:%M:%S', time.localtime(r.wall_start))}, x{r.speed:g}, "
                  f"{r.duration:g} s); give another --mission, or stop that one",
                  file=sys.stderr)
            return errors.MISSION_FAILED
        station.start_mission(args.speed, duration)
        print(f"mission {args.mission} started (x{args.speed:g}, {duration:g} s)")
        while not stop.is_set() and station.stopped is None \
                and station.mission_time() < duration:
            stop.wait(1.0)
            st = station.status[-1] if station.status else None
            if st is not None:
                print(f"t={station.mission_time():7.1f} s  phi={st.phi}  live={st.live}",
                      flush=True)
        if station.stopped is not None:
            print(f"mission {args.mission} stopped at t={station.stopped.t:.1f} s (smc stop)")
    finally:
        station.close()
    return 0

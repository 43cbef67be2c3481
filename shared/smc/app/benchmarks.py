"""`make bench`: speed of the numerical core, printed as figures and ratios to targets.

Timings are the best of several repeats (the machines are shared and noisy); nothing here
asserts, the figures are for people and for the closing notes of issues.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from smc.app import machine
from smc.basis import Basis
from smc.coverage import CoverageState
from smc.domain import Region
from smc.planner import Planner
from smc.reference import rollout_numpy
from smc.rollout import rollout
from smc.vehicles import Limits, Model, TeamState

TARGET_US, AIM_US, FLOOR_US = 10.0, 3.0, 1.0  # per vehicle-step at N = 8 (issue 2)


def best_of(fn, repeats: int = 7) -> float:
    """Best wall time of fn() in seconds."""
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _setup(N: int, K: int = 50, seed: int = 0):
    b = Basis(K)
    rng = np.random.default_rng(seed)
    mu = b.decompose(rng.uniform(0.5, 1.5, (50, 50)))
    ih = 1 / np.sqrt(np.where(b.k == 0, 1.0, 0.5))
    state = np.zeros((N, 7))
    state[:, :2] = rng.uniform(0.1, 0.9, (N, 2))
    state[:, 2] = rng.uniform(-np.pi, np.pi, N)
    state[:, 3] = 0.0375
    S = rng.normal(size=mu.shape)
    return b, mu, ih, state, S


def vehicle_step_us(N: int, kernel=rollout, n_steps: int = 200, model: int = 2) -> float:
    """Microseconds per vehicle-step of coverage update + gradient + control law (K = 50)."""
    b, mu, ih, state, S = _setup(N)
    lim = Limits().scaled(200.0)
    rec = np.empty((n_steps + 1, N, 5))

    def go():
        kernel(model, n_steps, 0.05, S.copy(), mu, b.Lambda, ih, 1.0, 1.0, lim, state.copy(),
               rec)

    go()  # compile / warm up
    return best_of(go, 5) / (n_steps * N) * 1e6


def mu_ms(n: int) -> float:
    b = Basis(50)
    d = np.random.default_rng(1).uniform(0, 1, (n, n))
    b.decompose(d)
    return best_of(lambda: b.decompose(d)) * 1e3


def replan_ms(N: int = 8) -> float:
    """One replan: N vehicles, horizon 5 s at dt 0.05 s (100 steps), second-order Dubins."""
    region = Region(0.0, 200.0, 0.0, 200.0)
    b = Basis(50)
    mu = b.decompose(np.ones((50, 50)))
    planner = Planner(b, region, Model.DUBINS2, Limits(), horizon=5.0, dt=0.05)
    rng = np.random.default_rng(2)
    state = TeamState(rng.uniform(20, 180, N), rng.uniform(20, 180, N),
                         rng.uniform(-3, 3, N), np.full(N, 7.5), np.zeros(N))
    cov = CoverageState(b, region, mu)
    cov.add_samples(rng.uniform(0, 200, (200, N)), rng.uniform(0, 200, (200, N)), 0.05)
    z = np.linspace(50, 100, N)
    planner.plan(state, cov, z)
    return best_of(lambda: planner.plan(state, cov, z)) * 1e3


def sim_rtf(vehicles: int = 4, duration: float = 600.0) -> tuple[float, float]:
    """Real-time factor of the services on the in-process bus (what `smc sim` runs),
    without and with exporting the files; best of three."""
    from pathlib import Path
    from tempfile import TemporaryDirectory

    from smc import scenario
    from smc.app.export import write_outputs
    from smc.app.simulated import build
    from smc.mission import Mission

    m = Mission.from_scenario(scenario.load("bimodal"), vehicles=vehicles, duration=duration)
    build(m).run_until(5.0)  # warm up
    best = (float("inf"), float("inf"))
    for _ in range(3):
        t0 = time.perf_counter()
        sm = build(m)
        sm.run_until(duration)
        t1 = time.perf_counter()
        with TemporaryDirectory() as d:
            write_outputs(sm.sink.messages, m, Path(d))
        t2 = time.perf_counter()
        best = (min(best[0], t1 - t0), min(best[1], t2 - t0))
    return duration / best[0], duration / best[1]


def run_rtf(vehicles: int = 4, duration: float = 600.0, speed: float = 50.0,
            live: int | None = None) -> dict:
    """`smc run` at a speed-up: wall time, CPU s of its processes, and whether the services
    kept up with it (live: with the viewer on that port): `flown`'s figures."""
    from pathlib import Path
    from tempfile import TemporaryDirectory

    from smc import scenario
    from smc.launch import launcher

    with TemporaryDirectory() as d:
        t0, stolen0, cpu0 = time.perf_counter(), machine.stolen(), machine.mine()
        launch = launcher.run(scenario.load("bimodal"), Path(d), vehicles=vehicles,
                              speed=speed, duration=duration, mission="bench", live=live)
        wall, cpu = time.perf_counter() - t0, machine.mine() - cpu0
        stolen = (machine.stolen() - stolen0) / wall / os.cpu_count()
        kept = flown(launch.mcap, vehicles, duration)
    return dict(kept, wall=wall, rtf_total=duration / wall, mission_wall=duration / speed,
                stolen=stolen, cpu=cpu)


def flown(mcap, vehicles: int, duration: float) -> dict:
    """What a mission's log kept of it: replans, the fewest states of any vehicle up to
    `duration` (not those of the landing), each against what was due, and the worst
    vehicle's tracking error p99 (ft) after its first 5 s."""
    from smc.app.export import collect, commanded, tracking_error
    from smc_services.recorder.mcap_log import read_mcap

    sc, messages = read_mcap(mcap)
    tracks, commands, status = collect(messages)
    per_vehicle = [int(np.sum(tracks.by_vehicle[i][:, 0] <= duration + 1e-9))
                   if i in tracks.by_vehicle else 0 for i in range(vehicles)]
    err = tracking_error(tracks, commanded(tracks, commands, sc.vehicle_sim.latency))
    p99 = max(np.percentile(e[e[:, 0] > 5, 1], 99) for e in err.values()) if err else np.nan
    return {"replans": status[-1].replans if status else 0,
            "replans_due": int(duration / sc.mission.replan_period),
            "states": min(per_vehicle),
            "states_due": int(duration * sc.vehicle_sim.state_rate) + 1,
            "tracking_p99": p99}


def restarts(speed: float = 20.0) -> dict:
    """Over Zenoh (`search`, 2 vehicles, x20): each service SIGKILLed in turn and respawned
    a second of wall time later. Wall s from the respawn to its liveliness token, per
    service; and how much older than the recorder's kill (ms of wall time) the last record
    of the killed log segment was."""
    from pathlib import Path
    from tempfile import TemporaryDirectory

    from smc import scenario
    from smc.launch import launcher
    from smc_services.recorder.mcap_log import read_mcap

    rejoin: dict[str, float] = {}
    with TemporaryDirectory() as d:
        with launcher.ProcessMission(scenario.load("search"), Path(d), vehicles=2,
                                     speed=speed, mission="bench") as m:
            m.bring_up()
            m.start_mission()
            t = 30.0
            for name in ("vehicle-sim-1", "atr-sensor-0", "fusion", "coordinator", "recorder"):
                m.fly_until(t)
                t_kill = m.kill(name)
                time.sleep(1.0)
                w = time.perf_counter()
                m.restart(name, timeout=60)
                rejoin[name] = time.perf_counter() - w
                t = m.mission_time() + 20.0
        _, first = read_mcap(m.launch.mcap)  # the killed recorder's segment
    lost = t_kill - max(t for t, _, _ in first)
    return {"rejoin": rejoin, "recorder_lost_ms": 1e3 * lost / speed}


def command_latency(n: int = 300, rate: float = 50.0) -> tuple[float, float]:
    """Coordinator publish to vehicle receipt over Zenoh through a router, on loopback:
    a real-size trajectory command, decoded on the receiver's event loop. (median, p99) ms."""
    import json
    import subprocess
    import sys
    import threading
    from pathlib import Path
    from tempfile import TemporaryDirectory

    from smc.launch import launcher
    from smc.messages import TrajectoryCommand
    from smc.runtime import zenoh_bus as zb
    from smc.runtime.event_loop import EventLoop

    base = time.time()
    with TemporaryDirectory() as d:
        d = Path(d)
        port = launcher.free_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        router_cfg = zb.write_config(d / "r.json5", zb.router_config(endpoint))
        router = subprocess.Popen([sys.executable, "-m", "smc.launch.router", "--config",
                                   str(router_cfg)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        out = d / "lat.json"
        try:
            launcher.wait_port(port, launcher.Proc("router", "router", 0, router, d / "x"))
            rx = subprocess.Popen([sys.executable, "-m", "smc.app.benchmarks", "--latency-receiver",
                                   endpoint, str(base), str(n), str(out)],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            with zb.open_session(zb.client_config(endpoint)) as session:
                loop, stop = EventLoop(), threading.Event()
                bus = zb.ZenohBus(session, loop)
                ready = threading.Event()
                bus.watch_alive("smc/bench/alive/**", lambda key, alive: ready.set())
                threading.Thread(target=loop.run, args=(stop,), daemon=True).start()
                if not ready.wait(30):
                    raise RuntimeError("latency receiver did not come up")
                t = [0.1 * k for k in range(51)]
                for k in range(n + 50):  # the first 50 while routes are being set up
                    cmd = TrajectoryCommand(vehicle=0, seq=k, issued=time.time() - base, t=t,
                                            x=t, y=t, heading=[0.0] * 51, speed=[7.5] * 51,
                                            turn_rate=[0.0] * 51, z=50.0)
                    bus.publish("smc/bench/vehicle/0/command", cmd)
                    time.sleep(1.0 / rate)
                stop.set()
                rx.wait(timeout=30)
                bus.close()
        finally:
            router.terminate()
            router.wait()
        lat = np.array(json.loads(out.read_text()))
    return float(np.median(lat)), float(np.percentile(lat, 99))


def _latency_receiver(endpoint: str, base: float, n: int, out: str) -> int:
    import json
    import threading

    from smc.messages import TrajectoryCommand
    from smc.runtime import zenoh_bus as zb
    from smc.runtime.event_loop import EventLoop

    lat: list[float] = []
    stop = threading.Event()

    def on_cmd(key, cmd) -> None:
        if cmd.seq >= 50:
            lat.append((time.time() - base - cmd.issued) * 1e3)
        if len(lat) >= n:
            stop.set()

    with zb.open_session(zb.client_config(endpoint)) as session:
        loop = EventLoop()
        bus = zb.ZenohBus(session, loop)
        bus.subscribe("smc/bench/vehicle/0/command", TrajectoryCommand, on_cmd)
        bus.declare_alive("smc/bench/alive/rx/0")
        timer = threading.Timer(60.0, stop.set)
        timer.daemon = True
        timer.start()
        loop.run(stop)
        bus.close()
    with open(out, "w") as f:
        json.dump(lat, f)
    return 0


def _evaluation_short(seeds: int = 6) -> None:
    """A short version of `smc bench search` and `smc bench coverage` (docs/results.md
    has the full ones): a minute or two on two cores."""
    from smc.app import experiments as ex

    print(f"== evaluation, short ({seeds} seeds per cell; docs/results.md for 200) ==")
    t0 = time.perf_counter()
    jobs = [ex.Job(se, st, 1, seed) for se in ex.SETTINGS for st in ex.STRATEGIES
            for seed in range(seeds)]
    print(ex.summary_markdown(ex.summary(ex.run_all(jobs, progress=False))), end="")
    res = ex.run_coverage(vehicles=(1, 4), duration=300.0, progress=False)
    print(ex.coverage_markdown(res), end="")
    print(f"({time.perf_counter() - t0:.0f} s)")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="smc.app.benchmarks", description=__doc__.split("\n\n")[0])
    p.add_argument("--latency-receiver", nargs=4, help=argparse.SUPPRESS)
    p.add_argument("--skip-runtime", action="store_true", help="only the numerical core")
    args = p.parse_args(argv)
    if args.latency_receiver:
        e, b, n, o = args.latency_receiver
        return _latency_receiver(e, float(b), int(n), o)
    print("== SMC numerical core (K = 50: 2601 modes; best of repeats, one core) ==")
    print("coverage update + control law, second-order Dubins, per vehicle-step:")
    for N in (1, 8, 32):
        us = vehicle_step_us(N)
        ref = vehicle_step_us(N, kernel=rollout_numpy, n_steps=40)
        line = (f"  N = {N:2d}: {us:6.2f} us   (numpy oracle {ref:6.2f} us: "
                f"compiled is {ref / us:4.1f}x faster)")
        if N == 8:
            line += (f"   target {TARGET_US:g} us: {TARGET_US / us:.1f}x under; aim {AIM_US:g}: "
                     f"{AIM_US / us:.1f}x; floor ~{FLOOR_US:g}: {us / FLOOR_US:.1f}x above")
        print(line)
    print("prior coefficients mu_k (DCT-II):")
    for n in (50, 500):
        print(f"  {n}x{n} grid: {mu_ms(n):8.3f} ms")
    print(f"one replan (N = 8, horizon 5 s at dt 0.05 s): {replan_ms(8):.2f} ms")
    from smc.app.safety_bench import report as safety_report

    safety_report()
    if args.skip_runtime:
        return 0
    from smc.app.startup_bench import report

    report()
    _evaluation_short()
    print("== distributed runtime (4 vehicles, 600 s of mission, bimodal) ==")
    rtf, rtf_files = sim_rtf()
    print(f"smc sim (services, in-process bus): {rtf:5.0f}x real time "
          f"({rtf_files:.0f}x with exporting the files); goal 500x: {rtf / 500:.2f} of it")
    med, p99 = command_latency()
    print(f"command latency, publish -> vehicle receipt over Zenoh (router, loopback): "
          f"median {med:.3f} ms, p99 {p99:.3f} ms; goal median <= 1 ms: "
          f"{'met' if med <= 1 else 'missed'}")
    for speed in (50.0, 100.0):
        r = run_rtf(speed=speed)
        kept = (r["replans"] >= 0.95 * r["replans_due"]
                and r["states"] >= 0.95 * r["states_due"])
        print(f"smc run at x{speed:g}: mission phase {r['mission_wall']:.0f} s wall, "
              f"{r['wall']:.1f} s with start-up and shutdown ({r['rtf_total']:.0f}x end to "
              f"end); replans {r['replans']}/{r['replans_due']}, "
              f"states per vehicle {r['states']}/{r['states_due']}, tracking p99 "
              f"{r['tracking_p99']:.2f}: {'kept up' if kept else 'fell behind'}; "
              f"goal 50x: {'met' if kept and speed >= 50 else 'not met'}")
    from smc.app.scale_bench import report as one_process_fleets

    one_process_fleets()  # 100 and 1,000 vehicles in one process (smc.app.scale_bench)
    from smc.app.fleet_bench import report as fleet_hosts

    fleet_hosts()  # --per-host against a process per vehicle (smc.app.fleet_bench)
    from smc.app.live_bench import cost_line, live_cost

    # x50: the mission alone takes most of the 2 cores
    for rows in (live_cost(10.0), live_cost(20.0, pairs=2), live_cost(50.0, pairs=2)):
        for r in rows:
            print(f"smc run at x{r['speed']:g}, {r['how']}: replans {r['replans']}/"
                  f"{r['replans_due']}, states per vehicle {r['states']}/"
                  f"{r['states_due']}, tracking p99 {r['tracking_p99']:.2f} ft, "
                  f"{r['wall']:.1f} s wall, {r['cpu']:.1f} CPU s, the host took "
                  f"{100 * r['stolen']:.0f} % of the "
                  "cores" + (f"; the client got {r['frames']} messages "
                             f"({r['mb']:.1f} MB)" if "frames" in r else ""))
        print(cost_line(rows))
    r = restarts()
    print("restart over Zenoh (search, 2 vehicles, x20; SIGKILL, respawn 1 s later): "
          "respawn to alive " + ", ".join(f"{n} {s:.2f} s" for n, s in r["rejoin"].items())
          + f"; at the recorder's kill its last record was {r['recorder_lost_ms']:.1f} ms "
          "of wall time older")
    from smc.app.bridge_bench import bridge_latency

    b = bridge_latency()
    print(f"autopilot-bridge, command published on the bus -> its first setpoint on the "
          f"MAVLink wire (router, loopback, UDP): median {b['median_ms']:.1f} ms, p99 "
          f"{b['p99_ms']:.1f} ms ({b['n']} of {b['sent']} commands at 10 Hz); goal median "
          f"5 ms: {'met' if b['median_ms'] <= 5.0 else 'not met'}; {b['stream_hz']:.1f} "
          f"setpoints/s on the wire (the 20 Hz stream, and one at once per command)")
    from smc.app.flood import flood

    f = flood()
    met = min(f["replans_kept"], f["states_kept"]) >= 0.95 and f["rate"] >= 500e3
    print(f"flood (random bytes, batched, on vehicle 1's state key at {f['rate'] / 1e3:.0f}k "
          f"msg/s from one process at nice 19 on this machine; the router's rate limits on; "
          f"bimodal, 2 vehicles, x10, 60 s): replans kept {100 * f['replans_kept']:.0f} %, "
          f"states kept {100 * f['states_kept']:.0f} % of the fault-free run; goal >= 95 % "
          f"of both at 500k msg/s: {'met' if met else 'not met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

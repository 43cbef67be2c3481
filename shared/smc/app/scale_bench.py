"""`make bench` lines of fleets in one process: `smc sim` (the services on the in-process
bus) with 100 and 1,000 vehicles, vehicles per wall second and the process's peak memory,
each in a process of its own."""

from __future__ import annotations

import json
import subprocess
import sys

# smc sim bimodal --vehicles 100 --duration 120, before issue 17 (this 2-core machine)
BEFORE = {"vehicles": 100, "rtf": 12.0, "mb": 570}

_PROBE = """
import json, resource, sys, time
from smc import scenario
from smc.app.simulated import build, freeze_gc
from smc.mission import Mission
n, duration = int(sys.argv[1]), float(sys.argv[2])
m = Mission.from_scenario(scenario.load("bimodal"), vehicles=n, duration=duration)
t0 = time.perf_counter()
sm = build(m)
freeze_gc()  # as smc sim does
t1 = time.perf_counter()
sm.run_until(duration, step=1.0, freeze=True)  # as smc sim does
t2 = time.perf_counter()
states = sum(1 for _, key, _ in sm.sink.messages if key.endswith("/state"))
print(json.dumps(dict(vehicles=n, duration=duration, build=t1 - t0, wall=t2 - t1,
                      states=states, mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e3)))
"""


def in_process(vehicles: int, duration: float) -> dict:
    """One `smc sim`-like run of `vehicles` on bimodal in a fresh process: wall time of the
    loop, real-time factor, vehicle-seconds per wall second, peak memory (MB)."""
    out = subprocess.run([sys.executable, "-c", _PROBE, str(vehicles), str(duration)],
                         capture_output=True, text=True, check=True,
                         stdin=subprocess.DEVNULL, timeout=3600)
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r.update(rtf=duration / r["wall"], per_wall_s=vehicles * duration / r["wall"])
    return r


def report() -> None:
    for n, duration in ((100, 120.0), (1000, 60.0)):
        r = in_process(n, duration)
        before = (f" (before: {BEFORE['rtf']:g}x, {BEFORE['mb']} MB)"
                  if n == BEFORE["vehicles"] else "; goal >= 1x: "
                  + ("met" if r["rtf"] >= 1 else "not met"))
        print(f"smc sim bimodal, {n} vehicles in one process, {duration:.0f} s: "
              f"{r['wall']:.1f} s ({r['rtf']:.1f}x real time, "
              f"{r['per_wall_s']:.0f} vehicle-seconds per wall second), start-up "
              f"{r['build']:.1f} s, peak memory {r['mb']:.0f} MB{before}")

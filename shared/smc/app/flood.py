"""`make bench`'s flood: random bytes as fast as one process can put them on a vehicle's
state key while a mission flies over Zenoh, against the same mission without them. What
the services kept: replans, and each vehicle's states in the log (% of the fault-free run).

The flooder is its own process (`python -m smc.app.flood ENDPOINT KEY SECONDS OUT`), a
client of the mission's router like any peer on the network.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path


def flood(speed: float = 10.0, duration: float = 60.0) -> dict:
    """bimodal, 2 vehicles at x`speed` for `duration` s, clean then flooded on vehicle 1's
    state key. Returns the flood's rate and what was kept."""
    from tempfile import TemporaryDirectory

    from smc import scenario
    from smc.launch import launcher
    from smc.messages import MissionStatus, VehicleState
    from smc_services.recorder.mcap_log import read_mcap

    kept = {}
    rate = 0.0
    for flooded in (False, True):
        with TemporaryDirectory() as d, launcher.ProcessMission(
                scenario.load("bimodal"), Path(d), vehicles=2, speed=speed,
                duration=duration, mission="flood") as m:
            m.bring_up()
            m.start_mission()
            out = Path(d) / "flood.json"
            flooder = None
            if flooded:
                flooder = subprocess.Popen(
                    [sys.executable, "-m", "smc.app.flood", m.endpoint, m.keys.state(1),
                     str(duration / speed), str(out)], stdin=subprocess.DEVNULL,
                    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                    preexec_fn=lambda: os.nice(19))
            m.fly_until(duration)
            if flooder is not None:
                flooder.wait(timeout=60)
                rate = json.loads(out.read_text())["rate"]
            m.close()
            _, messages = read_mcap(m.launch.mcap)
        status = [x for _, _, x in messages if isinstance(x, MissionStatus)]
        states = [x for _, _, x in messages if isinstance(x, VehicleState) and x.t <= duration]
        kept[flooded] = {"replans": status[-1].replans if status else 0,
                         "states": {v: sum(1 for s in states if s.vehicle == v) for v in (0, 1)}}
    clean, flooded = kept[False], kept[True]
    return {"rate": rate, "clean": clean, "flooded": flooded,
            "replans_kept": flooded["replans"] / max(1, clean["replans"]),
            "states_kept": min(flooded["states"][v] / max(1, clean["states"][v])
                               for v in (0, 1))}


def _flooder(endpoint: str, key: str, seconds: float, out: str) -> int:
    """Random bytes on `key` for `seconds` wall seconds, as fast as it can."""
    from smc.runtime import zenoh_bus as zb
    from smc.runtime.event_loop import EventLoop

    junk = [os.urandom(64) for _ in range(256)]
    n = 0
    with zb.open_session(zb.client_config(endpoint)) as session:
        bus = zb.ZenohBus(session, EventLoop(), express=False)  # batched: the most per s
        t0 = time.perf_counter()
        end = t0 + seconds
        while time.perf_counter() < end:
            for data in junk:
                bus.publish_raw(key, data)
            n += len(junk)
        wall = time.perf_counter() - t0
        bus.close()
    Path(out).write_text(json.dumps({"sent": n, "rate": n / wall}))
    return 0


if __name__ == "__main__":
    sys.exit(_flooder(sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]))

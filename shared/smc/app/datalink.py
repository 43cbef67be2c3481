"""docs/results.md's "datalink" tables, over hosts in network namespaces (`smc run
--hosts`, root). `datalink`: the `search` mission with vehicle 1's link cut at mission time
CUT_AT for 1, 10 and 60 s, and what came of it: how soon the vehicle was heard again at
the ground after its link returned, how much of what it did while cut off the merged logs
hold (states, looks), whether fusion fused those looks, and the targets found. `scale`:
how many vehicle hosts this machine holds at a speed (replans and states kept).

    python -m smc.app.datalink [--speed X] [--cuts 1,10,60] [--duration S]
    python -m smc.app.datalink --scale 2,4,8 --speeds 1,10 [--duration S]
"""

from __future__ import annotations

import argparse
import re
import sys
import time
from pathlib import Path
from tempfile import TemporaryDirectory

from smc import scenario as scenarios
from smc.evaluation import score
from smc.launch import launcher
from smc.launch.hosts_mission import Cut
from smc.messages import Look, MissionStatus, TargetBeliefs, VehicleState
from smc.targets import ground_truth

CUT_AT = 60.0  # mission s
VEHICLES = 3


def datalink(cut: float, speed: float = 2.0, duration: float = 300.0) -> dict:
    """One mission with vehicle 1's link cut for `cut` s at CUT_AT."""
    from smc.mission import Mission
    from smc_services.recorder.log_merge import merge_logs, run_logs
    from smc_services.recorder.mcap_log import read_log

    sc = scenarios.load("search")
    back = CUT_AT + cut
    with TemporaryDirectory() as d:
        out = Path(d)
        wall = time.perf_counter()
        launcher.run(sc, out, vehicles=VEHICLES, speed=speed, duration=duration,
                     mission="datalink", hosts=True, cuts=(Cut(1, CUT_AT, cut),))
        wall = time.perf_counter() - wall
        _, ground = read_log(out / "mission.mcap")
        merged = merge_logs(run_logs(out)).messages
        fused = re.search(r"fused (\d+) looks", (out / "logs" / "fusion.log").read_text())
    heard = [m.t for _, _, m in ground if isinstance(m, VehicleState) and m.vehicle == 1]
    after = [t for t in heard if t > back]
    period = 1.0 / sc.vehicle_sim.state_rate

    def during(messages, kind):
        return {(m.t if kind is VehicleState else m.seq) for _, _, m in messages
                if isinstance(m, kind) and m.vehicle == 1 and CUT_AT < m.t < back}

    made_looks = {(m.vehicle, m.seq) for _, _, m in merged if isinstance(m, Look)
                  and m.t <= duration - 2.0}
    mission = Mission.from_scenario(sc, vehicles=VEHICLES)
    beliefs = [m for _, _, m in ground if isinstance(m, TargetBeliefs)]
    s = score(beliefs, ground_truth(sc, mission.region, mission.seed), sc.sensor.radius)
    return {"cut": cut, "rejoin": (min(after) - back) if after else None,
            "states_ground": len(during(ground, VehicleState)),
            "states_merged": len(during(merged, VehicleState)),
            "states_made": round(cut / period), "looks_ground": len(during(ground, Look)),
            "looks_merged": len(during(merged, Look)),
            "fused_all": bool(fused) and int(fused.group(1)) >= len(made_looks),
            "found": s.found, "targets": s.targets, "wall": wall}


def scale(n: int, speed: float, duration: float) -> dict:
    """`bimodal` with n vehicle hosts at a speed: the replans and each vehicle's states
    that reached the ground, of those due in the mission time flown."""
    from smc_services.recorder.mcap_log import read_log

    sc = scenarios.load("bimodal")
    with TemporaryDirectory() as d:
        wall = time.perf_counter()
        launch = launcher.run(sc, Path(d), vehicles=n, speed=speed, duration=duration,
                              mission="scale", hosts=True)
        wall = time.perf_counter() - wall
        _, messages = read_log(launch.mcap)
    status = [m for _, _, m in messages if isinstance(m, MissionStatus) and m.t <= duration]
    states = [sum(1 for _, _, m in messages if isinstance(m, VehicleState) and m.vehicle == v
                  and m.t <= duration) for v in range(n)]
    due = duration * sc.vehicle_sim.state_rate
    return {"vehicles": n, "speed": speed, "replans": status[-1].replans if status else 0,
            "replans_due": int(duration / sc.mission.replan_period),
            "states_min": min(states) / due, "wall": wall}


def scale_markdown(rows: list[dict], duration: float) -> str:
    lines = [f"`bimodal`, a host per vehicle plus the ground station, in network namespaces "
             f"on this 2-core machine, {duration:g} s of mission (`python -m "
             "smc.app.datalink --scale`): what reached the ground station.", "",
             "| vehicle hosts | speed | replans kept | states kept (worst vehicle) |",
             "|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['vehicles']} | x{r['speed']:g} | {r['replans']} of "
                     f"{r['replans_due']} | {100 * r['states_min']:.0f} % |")
    return "\n".join(lines) + "\n"


def markdown(rows: list[dict], speed: float) -> str:
    lines = [f"`search`, {VEHICLES} vehicle hosts in network namespaces (`smc run --hosts`), "
             f"x{speed:g}; vehicle 1's datalink cut at t = {CUT_AT:g} s (`python -m "
             "smc.app.datalink`). Rejoin: its first state at the ground after the link "
             "returned. States and looks of the cut: at the ground / in the merged logs / "
             "made.", "",
             "| cut | rejoin | states of the cut (ground / merged / made) | looks of the cut "
             "(ground / merged) | fusion fused every look | targets found |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        rejoin = "never" if r["rejoin"] is None else f"{r['rejoin']:.1f} s"
        lines.append(f"| {r['cut']:g} s | {rejoin} | {r['states_ground']} / "
                     f"{r['states_merged']} / {r['states_made']} | {r['looks_ground']} / "
                     f"{r['looks_merged']} | {'yes' if r['fused_all'] else 'no'} | "
                     f"{r['found']} of {r['targets']} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m smc.app.datalink", description=__doc__)
    p.add_argument("--speed", type=float, default=2.0)
    p.add_argument("--cuts", default="1,10,60")
    p.add_argument("--duration", type=float, default=300.0)
    p.add_argument("--scale", help="vehicle host counts to measure instead, e.g. 2,4,8")
    p.add_argument("--speeds", default="1,10")
    args = p.parse_args(argv)
    if args.scale:
        rows = [scale(int(n), float(x), args.duration) for x in args.speeds.split(",")
                for n in args.scale.split(",")]
        print(scale_markdown(rows, args.duration))
        return 0
    rows = []
    for c in (float(x) for x in args.cuts.split(",")):
        rows.append(datalink(c, args.speed, args.duration))
        print(rows[-1], file=sys.stderr)
    print(markdown(rows, args.speed))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

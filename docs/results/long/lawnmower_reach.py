"""Which missions of the radius setting a lawnmower can ever finish (docs/results.md, "A
longer flight"): those where every target lies within the true footprint radius of its
planned path (one vehicle). A path flown again and again never sees a target farther off.

    .venv/bin/python docs/results/long/lawnmower_reach.py docs/results/long/search.csv
"""

import csv
import sys

import numpy as np

from smc import scenario as scenarios
from smc.app.experiments import setting_scenario
from smc.baselines import LawnmowerPlanner
from smc.mission import Mission
from smc.targets import ground_truth


def reachable(seed: int) -> bool:
    sc = setting_scenario(scenarios.load("search"), "radius", seed, "lawnmower")
    m = Mission.from_scenario(sc, vehicles=1, seed=seed)
    (path,) = LawnmowerPlanner(m.region, m.limits, sc.sensor.radius, 1,
                               sc.mission.horizon, sc.mission.dt).paths
    r = sc.sensor.radius * sc.sensor.actual_radius_fraction
    return all(np.hypot(path[:, 0] - t.x, path[:, 1] - t.y).min() <= r
               for t in ground_truth(sc, m.region, seed))


def main(csv_path: str) -> None:
    rows = [r for r in csv.DictReader(open(csv_path)) if r["strategy"] == "lawnmower"
            and r["vehicles"] == "1" and r["setting"] == "radius"]
    reach = {int(r["seed"]): reachable(int(r["seed"])) for r in rows}
    done = [int(r["seed"]) for r in rows if r["found_all"] == "1"]
    n = len(rows)
    print(f"{n} missions: every target within the true footprint of the lawnmower's path in "
          f"{sum(reach.values())} ({100 * sum(reach.values()) / n:.0f} %); it found all in "
          f"{len(done)}, of which {sum(reach[s] for s in done)} are among those")


if __name__ == "__main__":
    main(sys.argv[1])

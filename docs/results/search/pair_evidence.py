"""What the positions say about two confirmed tracks close together (docs/results.md, "Tried
for the fusion"): one target or two, by the Bayes factor of all their detections under
fusion's own sensor model (smc.footprints: the ATR's noise inside each footprint, and false
alarms), against the Gaussian approximation, and what the looks that covered both said.

For every pair of confirmed tracks within 60 ft at T_f (nominal, SMC, one vehicle), with
each track's nearest target:

    ln BF = ln |W| + ln int l_a l_b dx - ln int l_a dx - ln int l_b dx

(one target against two, each uniform over the region W a priori; l the likelihood of a
track's detections), on a 1 ft grid.

    .venv/bin/python docs/results/search/pair_evidence.py 0 80
"""

import math
import sys
from multiprocessing import Pool

import numpy as np

from smc import association
from smc import scenario as scenarios
from smc.app.experiments import setting_scenario
from smc.app.simulated import build
from smc.footprints import log_likelihood
from smc.mission import Mission
from smc.targets import ground_truth
from smc.track import CONFIRMED

NEAR = 60.0  # ft: pairs of tracks at most this far apart
STEP = 1.0  # ft: the grid of the integrals


def _log_integral(logl: np.ndarray) -> float:
    top = logl.max()
    return float(top + math.log(np.exp(logl - top).sum() * STEP * STEP))


def ln_bayes_factor(a, b, Q: np.ndarray, q: float, area: float) -> float:
    """ln BF of one target against two for tracks a and b (module docstring)."""
    s = np.array(a.seen + b.seen)
    lo = np.minimum(s[:, 0:2].min(0), s[:, 2:4].min(0)) - s[:, 4].max()
    hi = np.maximum(s[:, 0:2].max(0), s[:, 2:4].max(0)) + s[:, 4].max()
    X, Y = np.meshgrid(np.arange(lo[0], hi[0], STEP), np.arange(lo[1], hi[1], STEP),
                       indexing="ij")
    la, _ = log_likelihood(X, Y, np.array(a.seen), Q, q)
    lb, _ = log_likelihood(X, Y, np.array(b.seen), Q, q)
    return math.log(area) + _log_integral(la + lb) - _log_integral(la) - _log_integral(lb)


def pairs(seed: int) -> list[dict]:
    sc = setting_scenario(scenarios.load("search"), "nominal", seed, "smc")
    m = Mission.from_scenario(sc, vehicles=1, seed=seed)
    sm = build(m)
    sm.run_until(m.duration)
    tr = sm.nodes[("fusion", 0)].service.tracker
    truth = np.array([(g.x, g.y) for g in ground_truth(sc, m.region, seed)])
    area = m.region.width * m.region.height
    live = [t for t in tr.tracks if t.status == CONFIRMED and t.seen]
    out = []
    for i, a in enumerate(live):
        for b in live[i + 1:]:
            if math.dist(a.x, b.x) > NEAR:
                continue
            near = [int(np.argmin(np.hypot(*(truth - t.x).T))) for t in (a, b)]
            S = a.P + b.P
            m2 = float(association.mahalanobis2(a.x - b.x, S))
            looks = tr._two_targets(a, b)
            out.append({
                "seed": seed, "tracks": (a.ident, b.ident), "targets": tuple(near),
                "gap": float(np.hypot(*(truth[near[0]] - truth[near[1]]))),
                "apart": math.dist(a.x, b.x), "m2": m2,
                "gauss": math.log(area) - math.log(2 * math.pi * math.sqrt(np.linalg.det(S)))
                - m2 / 2,
                "exact": ln_bayes_factor(a, b, tr.cfg.R, tr._q(a), area),
                "looks": looks})
    return out


def main(first: int, count: int) -> None:
    with Pool(2) as pool:
        rows = [r for rs in pool.map(pairs, range(first, first + count)) for r in rs]
    print("| seed | tracks | nearest targets | targets apart (ft) | tracks apart (ft) | "
          "Mahalanobis^2 | ln BF Gaussian | ln BF footprints | shared looks' LLR (two) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if r["exact"] > -3:
            looks = "not tested" if r["looks"] is None else f"{r['looks']:.1f}"
            print(f"| {r['seed']} | {r['tracks']} | {r['targets']} | {r['gap']:.0f} | "
                  f"{r['apart']:.1f} | {r['m2']:.1f} | {r['gauss']:.1f} | {r['exact']:.1f} | "
                  f"{looks} |")
    two = [r for r in rows if r["targets"][0] != r["targets"][1]]
    print(f"\n{len(rows)} pairs within {NEAR:.0f} ft; {len(two)} nearest two targets, "
          f"{sum(r['exact'] > 0 for r in two)} of them with ln BF > 0 by the footprints "
          f"({sum(r['gauss'] > 0 for r in two)} by the Gaussian)")


if __name__ == "__main__":
    main(int(sys.argv[1]), int(sys.argv[2]))

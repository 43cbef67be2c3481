"""`make bench` lines of the safety filter (smc.safety) on `crowded` (8 vehicles, 4
layers, a fence and a no-fly tower): its cost in the bare model loop, and the mission flown
by the services with the vehicle simulator, with the true poses' margins."""

from __future__ import annotations

import time

import numpy as np

# Measured before the filter was compiled and solved with DAQP (cvxpy + Clarabel, numpy
# rows, a Python loop per step), on this 2-core machine (docs/results.md).
BEFORE = {"ratio": 138.0, "crowded_rtf": 3.5, "solve_ms": 2.0}
TOWER = [[130.0, 130.0], [170.0, 130.0], [170.0, 170.0], [130.0, 170.0]]


def safety_cost(duration: float = 60.0) -> dict:
    """The filter's cost on `crowded`: the bare model loop (`smc sim --ideal`) with and
    without it."""
    import msgspec

    from smc import mission, scenario
    from smc.app import ideal

    sc = scenario.load("crowded")
    made = []

    def planner_of(m):
        made.append(mission.make_planner(m))
        return made[-1]

    out = {}
    for label, s in (("with", sc), ("without", msgspec.structs.replace(
            sc, safety=scenario.SafetySpec()))):
        m = mission.Mission.from_scenario(s, duration=duration)
        ideal.simulate(mission.Mission.from_scenario(s, duration=2.0))  # kernels loaded
        orig, ideal.make_planner = ideal.make_planner, planner_of
        try:
            t0 = time.perf_counter()
            res = ideal.simulate(m)
            out[label] = time.perf_counter() - t0
            out[f"phi_{label}"] = float(res.phi[-1])
        finally:
            ideal.make_planner = orig
    st = made[0].safety.stats
    out.update(replans=st.plans, steps=st.steps, solves=st.solves,
               solve_ms=1e3 * float(np.median(st.solve_times)) if st.solve_times else 0.0,
               slack=st.slack_steps, filtered=st.filtered_plans)
    return out


def crowded_flown(duration: float = 600.0, seed: int | None = None) -> dict:
    """`crowded` flown by the services with the vehicle simulator in the loop (what
    `smc sim crowded` runs, in-process): wall time of the loop, phi at the end, and the
    true poses' smallest pair distance, tower distance and fence clearance."""
    from smc import scenario
    from smc.app.simulated import build
    from smc.messages import TruePose
    from smc.mission import Mission
    from smc.safety import min_distance_to_polygon, min_pair_distance

    m = Mission.from_scenario(scenario.load("crowded"), duration=duration, seed=seed)
    build(m).run_until(2.0)  # kernels loaded
    sm = build(m)
    truth: list[TruePose] = []
    sm.nodes[("recorder", 0)].bus.subscribe(sm.keys.truth(), TruePose,
                                            lambda k, p: truth.append(p))
    t0 = time.perf_counter()
    sm.run_until(duration)
    wall = time.perf_counter() - t0
    coordinator = sm.nodes[("coordinator", 0)].service
    phi, st = float(coordinator.coverage.phi), coordinator.planner.safety.stats
    sm.stop()
    t = np.round([p.t for p in truth], 3)
    ts = np.unique(t)
    X = np.full((len(ts), m.n_vehicles, 3), np.nan)
    X[np.searchsorted(ts, t), [p.vehicle for p in truth]] = [(p.x, p.y, p.z) for p in truth]
    X = X[~np.isnan(X).any(axis=(1, 2))]
    x, y, z = X[..., 0], X[..., 1], X[..., 2]
    return dict(duration=duration, wall=wall, rtf=duration / wall, phi=phi,
                pair=float(min_pair_distance(x, y, z).min()),
                tower=float(min_distance_to_polygon(x, y, TOWER).min()),
                fence=float(-min_distance_to_polygon(x, y, m.fence).max()),
                solves=st.solves, steps=st.steps, slack=st.slack_steps,
                min_separation=m.scenario.safety.min_separation)


def report() -> None:
    """Print the filter's lines, beside the figures measured before (BEFORE)."""
    sf = safety_cost()
    ratio = sf["with"] / sf["without"]
    print(f"safety filter (crowded, 8 vehicles, 60 s, bare model loop): {sf['with']:.2f} s "
          f"with vs {sf['without']:.2f} s without ({ratio:.1f}x; before: "
          f"{BEFORE['ratio']:.0f}x); {sf['filtered']}/{sf['replans']} replans filtered, QPs "
          f"on {100 * sf['solves'] / sf['steps']:.0f} % of planner steps, median QP "
          f"{sf['solve_ms']:.3f} ms (before: {BEFORE['solve_ms']:.1f} ms), {sf['slack']} with "
          f"slack; phi at 60 s {sf['phi_with']:.4f} with vs {sf['phi_without']:.4f} without")
    c = crowded_flown()
    print(f"smc sim crowded (services, vehicle simulator, {c['duration']:.0f} s): "
          f"{c['wall']:.1f} s, {c['rtf']:.0f}x real time (before: {BEFORE['crowded_rtf']:g}x; "
          f"goal 20x: {'met' if c['rtf'] >= 20 else 'not met'}); true poses: closest pair "
          f"{c['pair']:.1f} ft (minimum {c['min_separation']:g}), tower {c['tower']:.1f} ft, "
          f"fence {c['fence']:.1f} ft inside; phi {c['phi']:.4f}; {c['slack']} of "
          f"{c['solves']} QPs with slack")

"""Seeded Monte-Carlo comparison of search strategies (`smc evaluate search`).

Every mission is the real services on the in-process bus, as `smc sim` runs them; only the
coordinator's strategy and the sensor setting change. Settings (all from `search`):

- perfect: p_d = 1, classes always right, no false alarms, 1 ft position noise;
- nominal: the paper's sensor (p_d = 0.7, Q_s = 25^2 I) with 0.01 false alarms per look;
- radius: nominal, and the camera's true footprint drawn per mission between 40 % and
  100 % of the 25 ft the planners and fusion assume;
- foliage: nominal, with foliage over about 30 % of the region where p_d = 0.3;
- loss10, loss30, jitter1s: nominal over a faulty network (10 % or 30 % of messages lost,
  or each delayed by up to 1 s), on every link but the simulated world's own.

Each mission is scored by smc.evaluation (confirmed tracks assigned one-to-one to the
targets within R; false, duplicate and wrong-class tracks; GOSPA with c = R); `summary`
gives the table per cell, `ratio_markdown` SMC's median time over lawnmower's.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np

from smc import scenario as scenarios

SETTINGS = ("perfect", "nominal", "radius", "foliage")
# Network faults on the nominal setting (in-process transport; not in the default table).
FAULTS = {"loss10": {"loss": 0.1}, "loss30": {"loss": 0.3}, "jitter1s": {"jitter": 1.0}}
STRATEGIES = scenarios.STRATEGIES
HEADER = ["setting", "strategy", "vehicles", "seed", "time_all_confirmed", "found_all",
          "found", "targets", "confirmed", "false_confirmations", "duplicates",
          "duplicates_ever", "wrong_class", "mislocated", "gospa_end", "gospa_mean",
          "phi_end"]
FOLIAGE = [  # about 30 % of the 200 ft x 200 ft region
    [(10.0, 120.0), (80.0, 120.0), (80.0, 190.0), (10.0, 190.0)],
    [(120.0, 20.0), (190.0, 20.0), (190.0, 90.0), (120.0, 90.0)],
    [(70.0, 60.0), (110.0, 60.0), (110.0, 110.0), (70.0, 110.0)],
]


def setting_scenario(base: scenarios.Scenario, setting: str, seed: int,
                     strategy: str) -> scenarios.Scenario:
    """The search scenario for one cell of the table and one seed."""
    rep = msgspec.structs.replace
    s = base.sensor
    if setting == "perfect":
        s = rep(s, p_detect=1.0, p_class_correct=1.0, false_alarm_rate=0.0,
                position_noise=1.0)
    elif setting == "radius":
        frac = float(np.random.default_rng([seed, 0x7AD]).uniform(0.4, 1.0))
        s = rep(s, actual_radius_fraction=frac)
    elif setting == "foliage":
        s = rep(s, p_detect_zones=[scenarios.DetectZoneSpec(polygon=p, p_detect=0.3,
                                                            name="foliage") for p in FOLIAGE])
    elif setting in FAULTS:
        base = rep(base, network=rep(base.network, **FAULTS[setting]))
    elif setting != "nominal":
        raise ValueError(f"unknown setting {setting!r}; expected one of "
                         f"{SETTINGS + tuple(FAULTS)}")
    return rep(base, sensor=s, coordinator=rep(base.coordinator, strategy=strategy),
               mission=rep(base.mission, seed=seed))


@dataclass(frozen=True)
class Job:
    setting: str
    strategy: str
    vehicles: int
    seed: int
    scenario: str = "search"
    duration: float | None = None  # flight time T_f [s]; None: the scenario's


def run_job(job: Job) -> dict:
    """One mission, scored (smc.evaluation)."""
    from smc.app.simulated import build
    from smc.evaluation import score
    from smc.messages import TargetBeliefs
    from smc.mission import Mission
    from smc.targets import ground_truth

    sc = setting_scenario(scenarios.load(job.scenario), job.setting, job.seed, job.strategy)
    m = Mission.from_scenario(sc, vehicles=job.vehicles, duration=job.duration,
                              seed=job.seed)
    sm = build(m)
    sm.run_until(m.duration)
    beliefs = [msg for _, _, msg in sm.sink.messages if isinstance(msg, TargetBeliefs)]
    s = score(beliefs, ground_truth(sc, m.region, job.seed), sc.sensor.radius,
              t_end=m.duration)
    return {"setting": job.setting, "strategy": job.strategy, "vehicles": job.vehicles,
            "seed": job.seed,
            "time_all_confirmed": "" if s.time_all_confirmed is None
            else f"{s.time_all_confirmed:.1f}",
            "found_all": int(s.found_all), "found": s.found, "targets": s.targets,
            "confirmed": s.confirmed, "false_confirmations": s.false_confirmations,
            "duplicates": s.duplicates, "duplicates_ever": s.duplicates_ever,
            "wrong_class": s.wrong_class, "mislocated": s.mislocated,
            "gospa_end": f"{s.gospa_end:.4g}", "gospa_mean": f"{s.gospa_mean:.4g}",
            "phi_end": f"{final_phi(sm.sink.messages, m):.6g}"}


def final_phi(messages, m) -> float:
    """phi (eq. 2) at the end, of the true poses flown, against the initial prior: the
    coverage actually achieved, comparable across settings (the coordinator's own phi is
    of what it heard, against a prior adapted to its beliefs)."""
    from smc.app.export import collect, coverage_samples
    from smc.coverage import CoverageState

    cov = CoverageState(m.basis, m.region, m.mu)
    s = coverage_samples(collect(messages)[0])
    cov.add_samples(s[:, 1], s[:, 2], s[:, 3])
    return cov.phi


def run_all(jobs: list[Job], workers: int | None = None, progress: bool = True,
            scheduler: str = "local") -> list[dict]:
    """Every job on a Dask cluster or the process pool (smc.app.cluster), with a progress
    bar; rows in the jobs' order."""
    from smc.app import cluster

    return cluster.run(run_job, jobs, scheduler, workers, progress)


def write_csv(path: Path, rows: Iterable[dict]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=HEADER, extrasaction="raise")
        w.writeheader()
        w.writerows(rows)


def summary(rows: list[dict], t_f: float = 600.0) -> list[dict]:
    """Per (setting, strategy, vehicles): median and quartiles of the time until every
    target is confirmed and classified (missions that never get there count as later than
    T_f, so the quartiles are of all missions), the fraction that get there by T_f; at T_f,
    summed over the missions, false confirmations (and their % of the confirmed tracks),
    duplicates (and those ever shown), wrong classes (% of the assigned tracks), and the
    median GOSPA. Rows may be fresh or read back from a CSV (strings); a column an older
    CSV lacks gives None (NaN for a median or a percentage)."""
    cells: dict[tuple, list[dict]] = {}
    for r in rows:
        cells.setdefault((r["setting"], r["strategy"], int(r["vehicles"])), []).append(r)
    out = []
    for (setting, strategy, n), rs in cells.items():
        t = np.array([float(r["time_all_confirmed"]) if r["time_all_confirmed"] != ""
                      else np.inf for r in rs])
        q1, med, q3 = np.percentile(t, [25, 50, 75], method="lower")
        false, conf = _total(rs, "false_confirmations"), _total(rs, "confirmed")
        wrong = _total(rs, "wrong_class")
        out.append({"setting": setting, "strategy": strategy, "vehicles": n,
                    "missions": len(rs), "q1": q1, "median": med, "q3": q3,
                    "found_all": float(np.mean(np.isfinite(t))),
                    "phi_end": _median(rs, "phi_end"), "false_confirmations": false,
                    "confirmed": conf, "false_pct": _percent(false, conf),
                    "duplicates": _total(rs, "duplicates"),
                    "duplicates_ever": _total(rs, "duplicates_ever"), "wrong_class": wrong,
                    "wrong_class_pct": _percent(wrong, None if None in (conf, false)
                                                else conf - false),
                    "gospa_end": _median(rs, "gospa_end")})
    order = {s: i for i, s in enumerate(SETTINGS + tuple(FAULTS))}
    sorder = {s: i for i, s in enumerate(STRATEGIES)}
    out.sort(key=lambda c: (order.get(c["setting"], 99), c["vehicles"],
                            sorder.get(c["strategy"], 99)))
    return out


def summary_markdown(cells: list[dict]) -> str:
    lines = ["| setting | vehicles | strategy | missions | time to all (s): median [q1, q3] "
             "| all found by T_f | false confirmations at T_f (% of confirmed) "
             "| duplicates at T_f / ever | wrong class (% of assigned) "
             "| GOSPA at T_f (median) | phi at T_f (median) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in cells:
        g, phi = c.get("gospa_end", np.nan), c.get("phi_end", np.nan)
        lines.append(f"| {c['setting']} | {c['vehicles']} | {c['strategy']} | {c['missions']} "
                     f"| {_time(c['median'])} [{_time(c['q1'])}, {_time(c['q3'])}] "
                     f"| {100 * c['found_all']:.0f} % "
                     f"| {_count(c.get('false_confirmations'), c.get('false_pct'))} "
                     f"| {_count(c.get('duplicates'))} / {_count(c.get('duplicates_ever'))} "
                     f"| {_count(c.get('wrong_class'), c.get('wrong_class_pct'))} "
                     f"| {'-' if not np.isfinite(g) else f'{g:.1f}'} "
                     f"| {'-' if not np.isfinite(phi) else f'{phi:.4f}'} |")
    return "\n".join(lines) + "\n"


def ratio_markdown(cells: list[dict], t_f: float = 600.0, of: str = "smc",
                   over: str = "lawnmower") -> str:
    """Per (setting, vehicles): the median time to all of `of` over that of `over` (the
    paper's claim: about 1/2). A median beyond T_f is no number: the ratio is then only a
    bound, or none. Empty where no cell has both strategies."""
    med = {(c["setting"], c["vehicles"], c["strategy"]): c["median"] for c in cells}
    keys = dict.fromkeys((c["setting"], c["vehicles"]) for c in cells)
    lines = [f"| setting | vehicles | {of} median (s) | {over} median (s) | {of} / {over} |",
             "|---|---|---|---|---|"]
    for se, n in keys:
        a, b = med.get((se, n, of)), med.get((se, n, over))
        if a is None or b is None:
            continue
        if np.isfinite(a) and np.isfinite(b):
            ratio = f"{a / b:.2f}"
        elif np.isfinite(b):
            ratio = f"> {t_f / b:.2f} ({of} > T_f)"
        elif np.isfinite(a):
            ratio = f"< {a / t_f:.2f} ({over} > T_f)"
        else:
            ratio = "- (both > T_f)"
        lines.append(f"| {se} | {n} | {_time(a)} | {_time(b)} | {ratio} |")
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def _total(rs: list[dict], key: str) -> int | None:
    v = [r.get(key, "") for r in rs]
    return None if "" in v or None in v else sum(int(x) for x in v)


def _median(rs: list[dict], key: str) -> float:
    v = [r.get(key, "") for r in rs]
    return float("nan") if "" in v or None in v else float(np.median([float(x) for x in v]))


def _percent(part: int | None, whole: int | None) -> float:
    return float("nan") if part is None or not whole else 100 * part / whole


def _time(x: float) -> str:
    return "> T_f" if not np.isfinite(x) else f"{x:.0f}"


def _count(n: int | None, pct: float | None = None) -> str:
    if n is None:
        return "-"
    return f"{n}" if pct is None or not np.isfinite(pct) else f"{n} ({pct:.1f} %)"


def cdf_figure(path: Path, rows: list[dict], t_f: float = 600.0) -> None:
    """Fraction of missions with every target found by time t: a panel per setting, a row
    of panels per team size, a curve per strategy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = [s for s in SETTINGS + tuple(FAULTS) if any(r["setting"] == s for r in rows)]
    ns = sorted({int(r["vehicles"]) for r in rows})
    fig, axes = plt.subplots(len(ns), len(settings),
                             figsize=(4.2 * len(settings), 3.8 * len(ns)),
                             squeeze=False, sharey=True)
    colours = {"smc": "tab:green", "lawnmower": "tab:blue", "random": "tab:orange"}
    for row, n in zip(axes, ns, strict=True):
        for ax, setting in zip(row, settings, strict=True):
            for strategy in STRATEGIES:
                rs = [r for r in rows if r["setting"] == setting
                      and r["strategy"] == strategy and int(r["vehicles"]) == n]
                if not rs:
                    continue
                t = np.sort([float(r["time_all_confirmed"]) for r in rs
                             if r["time_all_confirmed"] != ""])
                frac = np.arange(1, len(t) + 1) / len(rs)
                ax.step(np.concatenate([[0], t, [t_f]]),
                        np.concatenate([[0], frac, [frac[-1] if len(frac) else 0]]),
                        where="post", color=colours[strategy], label=strategy)
            ax.set_title(setting if len(ns) == 1 else
                         f"{setting}, {n} vehicle{'s' if n > 1 else ''}")
            ax.set_xlabel("mission time t [s]")
            ax.set_xlim(0, t_f)
            ax.grid(True, alpha=0.3)
        row[0].set_ylabel("missions with every target found")
    axes[0][0].legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# -- coverage ------------------------------------------------------------------------------
COVERAGE_SCENARIOS = ("uniform", "bimodal", "nonconvex")


def coverage_job(args: tuple) -> dict:
    """phi(t) of one coverage mission (services on the in-process bus), from the actual
    trajectories, and its log-log decay slope over [T_f/10, T_f]."""
    from smc.app.export import collect, metric
    from smc.app.simulated import build
    from smc.mission import Mission

    name, strategy, vehicles, duration, seed = args
    sc = scenarios.load(name)
    sc = msgspec.structs.replace(sc, coordinator=msgspec.structs.replace(
        sc.coordinator, strategy=strategy))
    m = Mission.from_scenario(sc, vehicles=vehicles, duration=duration, seed=seed)
    sm = build(m)
    sm.run_until(duration)
    tracks, _, _ = collect(sm.sink.messages)
    t, phi = metric(tracks, m)
    return {"scenario": name, "strategy": strategy, "vehicles": vehicles, "t": t,
            "phi": phi, "slope": decay_slope(t, phi, duration)}


def decay_slope(t: np.ndarray, phi: np.ndarray, t_f: float) -> float:
    """Least-squares slope of log phi against log t over [t_f / 10, t_f]."""
    ok = (t >= t_f / 10) & (t <= t_f) & (phi > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(t[ok]), np.log(phi[ok]), 1)[0])


def run_coverage(vehicles=(1, 4, 8), strategies=STRATEGIES, duration: float = 600.0,
                 seed: int = 0, workers: int | None = None, progress: bool = True,
                 scheduler: str = "local"):
    from smc.app import cluster

    jobs = [(s, st, n, duration, seed) for s in COVERAGE_SCENARIOS for n in vehicles
            for st in strategies]
    return cluster.run(coverage_job, jobs, scheduler, workers, progress)


def coverage_markdown(results: list[dict]) -> str:
    lines = ["| scenario | vehicles | strategy | phi at T_f/10 | phi at T_f | decay slope |",
             "|---|---|---|---|---|---|"]
    for r in results:
        t, phi = r["t"], r["phi"]
        p10 = phi[np.searchsorted(t, t[-1] / 10)] if len(t) else float("nan")
        lines.append(f"| {r['scenario']} | {r['vehicles']} | {r['strategy']} | {p10:.4f} | "
                     f"{phi[-1]:.4f} | {r['slope']:.2f} |")
    return "\n".join(lines) + "\n"


def coverage_figure(path: Path, results: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [s for s in COVERAGE_SCENARIOS if any(r["scenario"] == s for r in results)]
    ns = sorted({r["vehicles"] for r in results})
    fig, axes = plt.subplots(len(names), len(ns), figsize=(4 * len(ns), 3.2 * len(names)),
                             squeeze=False, sharex=True, sharey=True)
    colours = {"smc": "tab:green", "lawnmower": "tab:blue", "random": "tab:orange"}
    for r in results:
        ax = axes[names.index(r["scenario"])][ns.index(r["vehicles"])]
        ok = r["phi"] > 0
        ax.loglog(r["t"][ok], r["phi"][ok], color=colours.get(r["strategy"]),
                  label=f"{r['strategy']} ({r['slope']:.2f})")
    for i, name in enumerate(names):
        for j, n in enumerate(ns):
            ax = axes[i][j]
            ax.set_title(f"{name}, {n} vehicle{'s' if n > 1 else ''}", fontsize=10)
            ax.grid(True, which="both", alpha=0.25)
            ax.legend(fontsize=7, loc="lower left")
            if i == len(names) - 1:
                ax.set_xlabel("t [s]")
            if j == 0:
                ax.set_ylabel("phi")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)

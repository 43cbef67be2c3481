"""From a mission's messages to the files people read: trajectory.csv (actual states),
commands.csv (commanded trajectory), metric.csv, prior.npz and the figures.

The same code serves `smc sim` (messages in memory), `smc run` and `smc export LOG.mcap`
(messages read back from the MCAP log, which carries its scenario as an attachment; every
segment of it, LOG.mcap, LOG.1.mcap, ..., when the recorder was restarted). Several hosts'
logs of one mission run (`smc export A.mcap B.mcap`, or a run folder of `smc run --hosts`
holding hosts/*/mission.mcap) are merged into one timeline first (log_merge.merge_logs).
With `animate`, the mission as an animation too (mission.gif: smc.app.animate); without
`figures`, the data files only (no PNG: matplotlib is not even imported).
"""

from __future__ import annotations

import logging
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from smc.app import records
from smc.app.errors import UsageError
from smc.coverage import MAX_SAMPLE_GAP, CoverageState
from smc.dynamics import wrap
from smc.gates import Gates
from smc.messages import (
    Health,
    Look,
    MissionStatus,
    TargetBeliefs,
    TrajectoryCommand,
    TruePose,
    VehicleState,
)
from smc.mission import Mission
from smc.runtime import roles
from smc.targets import ground_truth
from smc_services.recorder.log_merge import OtherRun, merge_logs, run_logs
from smc_services.recorder.mcap_log import run_segments

log = logging.getLogger(__name__)


@dataclass
class Tracks:
    """Per-vehicle sample arrays of one kind of state (t, x, y, z, heading, speed, turn)."""

    by_vehicle: dict[int, np.ndarray]  # vehicle -> (n, 7)

    @property
    def vehicles(self) -> list[int]:
        return sorted(self.by_vehicle)


TARGETS_HEADER = "t,track,x,y,cov_trace,p_detect,p_adversarial,status"
TRUTH_HEADER = "target,x,y,adversarial"


def belief_rows(messages) -> list[tuple]:
    """A row per track whenever its belief changes, from the fusion's TargetBeliefs."""
    last: dict[int, tuple] = {}
    rows = []
    for _, _, msg in messages:
        if not isinstance(msg, TargetBeliefs):
            continue
        for b in msg.tracks:
            state = (round(b.x, 6), round(b.y, 6), round(b.cov[0] + b.cov[2], 6),
                     round(b.p_detect, 9), round(b.p_adversarial, 9), b.status)
            if last.get(b.track) != state:
                last[b.track] = state
                rows.append((msg.t, b.track, b.x, b.y, b.cov[0] + b.cov[2], b.p_detect,
                             b.p_adversarial, b.status))
    return rows


def final_beliefs(messages):
    """The last TargetBeliefs of the mission, or None."""
    out = None
    for _, _, msg in messages:
        if isinstance(msg, TargetBeliefs):
            out = msg
    return out


def looks(messages) -> dict[int, np.ndarray]:
    """Each vehicle's camera looks: vehicle -> (n, 4) t, x, y, radius, in time order."""
    rows: dict[int, list] = defaultdict(list)
    for _, _, msg in messages:
        if isinstance(msg, Look):
            rows[msg.vehicle].append((msg.t, msg.x, msg.y, msg.radius))
    return {v: _sorted(np.array(r)) for v, r in sorted(rows.items())}


def collect(messages: Iterable[tuple[float, str, object]], gates: Gates | None = None):
    """Split a message stream into actual states, commands and statuses. With the mission's
    gates, a state the services would have turned away when it was recorded (a forgery or
    a bad clock: the log keeps it as evidence) is no sample of any vehicle's track."""
    truth: dict[int, list] = defaultdict(list)
    estimate: dict[int, list] = defaultdict(list)
    commands: dict[int, list[TrajectoryCommand]] = defaultdict(list)
    status: list[MissionStatus] = []
    for t, _, msg in messages:
        if isinstance(msg, (TruePose, VehicleState)) and gates is not None \
                and gates.state(msg, t) is not None:
            continue
        if isinstance(msg, TruePose):
            truth[msg.vehicle].append(_row(msg))
        elif isinstance(msg, VehicleState):
            estimate[msg.vehicle].append(_row(msg))
        elif isinstance(msg, TrajectoryCommand):
            commands[msg.vehicle].append(msg)
        elif isinstance(msg, MissionStatus):
            status.append(msg)
    # actual states: the simulator's truth where there is one, else the estimates
    actual = truth if truth else estimate
    tracks = Tracks({v: _sorted(np.array(rows)) for v, rows in actual.items() if rows})
    return tracks, commands, status


def _row(m) -> tuple:
    return (m.t, m.x, m.y, m.z, m.heading, m.speed, m.turn_rate)


def _sorted(a: np.ndarray) -> np.ndarray:
    a = a[np.argsort(a[:, 0], kind="stable")]
    keep = np.concatenate([[True], np.diff(a[:, 0]) > 0])  # drop duplicate times
    return a[keep]


def commanded(tracks: Tracks, commands: dict[int, list[TrajectoryCommand]],
              latency: float = 0.0) -> Tracks:
    """The commanded state at each actual sample time: the newest command in effect by
    then (issued, plus the vehicle's command latency), interpolated at t; samples where no
    command is in effect are left out."""
    out = {}
    for v, act in tracks.by_vehicle.items():
        cmds = sorted(commands.get(v, []), key=lambda c: (c.issued, c.seq))
        if not cmds:
            continue
        t_act = act[:, 0]
        which = np.searchsorted([c.issued + latency for c in cmds], t_act, side="right") - 1
        parts = []
        for k in np.unique(which[which >= 0]):
            c = cmds[k]
            t = t_act[which == k]
            t = t[(t >= c.t[0]) & (t <= c.t[-1])]
            if len(t) == 0:
                continue
            ct = np.asarray(c.t)
            heading = np.interp(t, ct, np.unwrap(c.heading))
            parts.append(np.column_stack([
                t, np.interp(t, ct, c.x), np.interp(t, ct, c.y), np.full(len(t), c.z),
                wrap(heading),
                np.interp(t, ct, c.speed), np.interp(t, ct, c.turn_rate)]))
        if parts:
            out[v] = np.concatenate(parts)
    return Tracks(out)


def coverage_samples(tracks: Tracks) -> np.ndarray:
    """Rows (t, x, y, dt) of every vehicle's actual samples, vehicle after vehicle: each
    stands for the time to the vehicle's next one (at most MAX_SAMPLE_GAP), the last for
    none."""
    rows = [np.column_stack([a[:, 0], a[:, 1], a[:, 2],
                             np.minimum(np.diff(a[:, 0], append=a[-1, 0]), MAX_SAMPLE_GAP)])
            for a in tracks.by_vehicle.values()]
    return np.concatenate(rows) if rows else np.empty((0, 4))


def metric(tracks: Tracks, mission: Mission) -> tuple[np.ndarray, np.ndarray]:
    """phi(t) (eq. 2) of all vehicles together, from their actual samples: each sample
    stands for the time to the vehicle's next one (at most MAX_SAMPLE_GAP), the last for
    none."""
    cov = CoverageState(mission.basis, mission.region, mission.mu)
    s = coverage_samples(tracks)
    if not len(s):
        return np.array([]), np.array([])
    s = s[np.argsort(s[:, 0], kind="stable")]
    ts, starts = np.unique(s[:, 0], return_index=True)
    ends = np.append(starts[1:], len(s))
    t_out, phi = [], []
    for t, a, b in zip(ts, starts, ends, strict=True):
        chunk = s[a:b]
        span = chunk[:, 3].max()
        if span == 0:
            continue
        cov.add_samples(chunk[:, 1], chunk[:, 2], chunk[:, 3])
        if cov.vehicle_time > 0:  # phi is undefined before any time inside U
            t_out.append(t + span)
            phi.append(cov.phi)
    return np.array(t_out), np.array(phi)


def write_outputs(messages, mission: Mission, out: Path, title: str = "",
                  animate: bool = False, figures: bool = True) -> dict:
    """Write every file of a mission into `out` (with `animate`, mission.gif too; without
    `figures`, no PNG); returns a small summary, its lengths in `units`."""
    out.mkdir(parents=True, exist_ok=True)
    tracks, commands, status = collect(messages, Gates.of(mission))
    cmd = commanded(tracks, commands, mission.scenario.vehicle_sim.latency)
    records.write_tracks(out / "trajectory.csv", tracks.by_vehicle)
    records.write_tracks(out / "commands.csv", cmd.by_vehicle)
    t, phi = metric(tracks, mission)
    records.write_metric(out / "metric.csv", t, phi)
    records.write_prior(out / "prior.npz", mission.grid, mission.density)
    units = mission.scenario.region.units
    err = tracking_error(tracks, cmd)
    if figures:
        from smc.app import plots  # matplotlib: ~1 s to import, only when drawing

        paths = [(a[:, 1], a[:, 2]) for a in (tracks.by_vehicle[v] for v in tracks.vehicles)]
        plots.trajectory_figure(out / "trajectory.png", mission.grid, mission.density, paths,
                                mission.zones, title=title, units=units,
                                labels=tracks.vehicles, fence=mission.fence)
        plots.metric_figure(out / "metric.png", t, phi, title=title)
        plots.tracking_figure(out / "tracking.png", tracks.by_vehicle, cmd.by_vehicle,
                              title=title, units=units, error=err,
                              summary=tracking_summary(err, units))
    targets = ground_truth(mission.scenario, mission.region, mission.seed)
    seen = looks(messages)
    if targets or final_beliefs(messages) and final_beliefs(messages).tracks:
        _write_search(out, messages, targets, mission, tracks, seen, title, figures)
    animation = []
    if animate:
        from smc.app.animate import mission_animation

        beliefs = [m for _, _, m in messages if isinstance(m, TargetBeliefs)]
        animation = mission_animation(out, mission, tracks.by_vehicle, commands, seen,
                                      sorted(beliefs, key=lambda b: b.t), targets, title)
    return {"vehicles": tracks.vehicles, "phi": phi, "t": t, "tracking_error": err,
            "units": units, "animation": animation,
            "replans": status[-1].replans if status else 0, "rejected": rejections(messages),
            "states": {v: len(a) for v, a in tracks.by_vehicle.items()},
            "flown": max((a[-1, 0] for a in tracks.by_vehicle.values()), default=0.0)}


def rejections(messages) -> dict[str, dict[str, int]]:
    """What each service turned away (its last Health report): process -> {reason: n}."""
    out = {}
    for _, _, msg in messages:
        if isinstance(msg, Health):
            try:
                name = roles.process_name(msg.role, msg.ident)
            except ValueError:  # a role no service has: whoever sent it, say so
                name = f"{msg.role}?"
            out[name] = dict(msg.rejected)
    return dict(sorted(out.items()))


def _write_search(out: Path, messages, targets, mission: Mission, tracks: Tracks,
                  seen: dict[int, np.ndarray], title: str, figures: bool = True) -> None:
    rows = belief_rows(messages)
    with open(out / "targets.csv", "w") as f:
        f.write(TARGETS_HEADER + "\n")
        for t, k, x, y, tr, pd, pa, st in rows:
            f.write(f"{t:.3f},{k},{x:.6g},{y:.6g},{tr:.6g},{pd:.6g},{pa:.6g},{st}\n")
    with open(out / "truth.csv", "w") as f:
        f.write(TRUTH_HEADER + "\n")
        for i, t in enumerate(targets):
            f.write(f"{i},{t.x:.6g},{t.y:.6g},{int(t.adversarial)}\n")
    if not figures:
        return
    from smc.app import plots

    final = final_beliefs(messages)
    paths = [(a[:, 1], a[:, 2]) for a in (tracks.by_vehicle[v] for v in tracks.vehicles)]
    plots.search_figure(out / "search.png", mission.grid, paths, targets,
                        final.tracks if final else [], mission.scenario.sensor.radius,
                        title=title, units=mission.scenario.region.units,
                        fence=mission.fence, labels=tracks.vehicles,
                        looks=[seen.get(v) for v in tracks.vehicles])


def tracking_error(actual: Tracks, cmd: Tracks) -> dict[int, np.ndarray]:
    """Horizontal distance between commanded and actual position at common sample times."""
    err = {}
    for v, c in cmd.by_vehicle.items():
        a = actual.by_vehicle[v]
        idx = np.searchsorted(a[:, 0], c[:, 0])
        ok = (idx < len(a)) & (a[np.minimum(idx, len(a) - 1), 0] == c[:, 0])
        aa = a[idx[ok]]
        err[v] = np.column_stack([c[ok, 0], np.hypot(aa[:, 1] - c[ok, 1], aa[:, 2] - c[ok, 2])])
    return err


def tracking_summary(err: dict[int, np.ndarray] | None, units: str = "") -> str:
    """The tracking error of all vehicles in a line, in the scenario's length unit:
    "tracking error median 0.63 ft, p99 1.20 ft, max 1.52 ft" ("" without samples)."""
    e = np.concatenate([a[:, 1] for a in (err or {}).values()] or [np.empty(0)])
    if not len(e):
        return ""
    u = f" {units}" if units else ""
    return (f"tracking error median {np.median(e):.2f}{u}, p99 {np.percentile(e, 99):.2f}{u}, "
            f"max {e.max():.2f}{u}")


def export_mcap(path, out: Path, animate: bool = False, figures: bool = True) -> dict:
    """Every file of a mission from its log (all segments; see read_log), or from several
    logs of one mission run merged (a list of them, or a run folder holding
    hosts/*/mission.mcap; the first log is the primary: log_merge); with `animate`, the
    animation too; without `figures`, no PNG. The summary's `logs`: each log merged -> the
    messages it brought."""
    paths = [path] if isinstance(path, str | Path) else list(path)
    merged = merge_logs([log for p in paths for log in run_logs(p)])
    more = f" and {len(merged.logs) - 1} more log(s)" if len(merged.logs) > 1 else ""
    summary = write_outputs(merged.messages, Mission.from_scenario(merged.scenario), out,
                            title=f"{merged.scenario.name} (from {Path(paths[0]).name}{more})",
                            animate=animate, figures=figures)
    summary["logs"] = dict(zip(merged.logs, merged.added, strict=True))
    return summary


def export_logs(paths, out: Path, animate: bool = False, figures: bool = True) -> str:
    """`smc export`: export_mcap of these logs (or run folders); the line it says. A log
    that is not there, or of another mission run than the first, is a UsageError."""
    logs = [log for p in paths for log in run_logs(p)]
    for log in logs:
        if not log.is_file():
            raise UsageError(f"{log}: no such file")
    try:
        summary = export_mcap(logs, out, animate=animate, figures=figures)
    except OtherRun as e:
        raise UsageError(f"{e}: not merged") from None
    n = len(run_segments(logs[0]))
    segments = f" and {n - 1} more segment(s) of its mission run" if n > 1 else ""
    rest = [f"{log} ({k} message(s) only there)" for log, k in summary["logs"].items()][1:]
    merged = f", merged with {', '.join(rest)}" if rest else ""
    return (f"exported {logs[0]}{segments}{merged} ({len(summary['vehicles'])} vehicle(s)) "
            f"into {out}/")

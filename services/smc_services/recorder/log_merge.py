"""Several hosts' logs of one mission run as one timeline (`merge_logs`), so that nothing a
vehicle's host recorded on board while its datalink was down is lost. The first log is the
primary (the ground station's: its scenario, its mission run); a run folder gives its
mission.mcap, then each vehicle host's hosts/<host>/mission.mcap (`run_logs`).

Every message of every log once: the same message heard by two recorders (the same key, an
equal message) is kept once, at the time the first log holding it heard it; one that only a
later log has (a vehicle's states during a cut) is added at the time that log heard it; the
whole in mission-time order (every log's clock is the announced start's). A message said
twice on a key is kept as often as the log holding it most often has it. A log of another
mission run than the primary's (its mission, run or scenario) is refused (`OtherRun`).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import msgspec

from smc import scenario as scenarios
from smc_services.recorder.log_reader import read_log, run_of


class OtherRun(ValueError):
    """A log of another mission run than the primary's (the message names both)."""


@dataclass
class Merged:
    scenario: scenarios.Scenario  # the primary's
    messages: list[tuple[float, str, object]]  # (mission time, key, message), in time order
    logs: list[Path]  # those merged, the primary first
    added: list[int]  # per log, the messages it brought (the primary: every one of its own)


def run_logs(path) -> list[Path]:
    """The logs `path` names: a folder's mission.mcap (its ground log), then its hosts'
    hosts/*/mission.mcap by host name; a log file, itself."""
    p = Path(path)
    if not p.is_dir():
        return [p]
    return [p / "mission.mcap", *sorted(p.glob("hosts/*/mission.mcap"))]


def merge_logs(paths) -> Merged:
    """The messages of every log (each with all its run's segments: read_log) merged into
    one timeline (module docstring). FileNotFoundError for a log that is not there;
    OtherRun for one of another mission run than the first."""
    logs = list(dict.fromkeys(Path(p) for p in paths))  # one given twice is read once
    if not logs:
        raise ValueError("no log to merge")
    primary = logs[0]
    sc, messages = read_log(primary)
    if len(logs) == 1:
        return Merged(sc, messages, logs, [len(messages)])
    run = run_of(primary)
    enc = msgspec.json.Encoder()
    have = Counter((k, enc.encode(m)) for _, k, m in messages)
    added = [len(messages)]
    for log in logs[1:]:
        _refuse_other_run(log, run_of(log), primary, run)
        seen: Counter = Counter()
        new = []
        for t, k, m in read_log(log)[1]:
            same = (k, enc.encode(m))
            seen[same] += 1
            if seen[same] > have[same]:
                new.append((t, k, m))
        have |= seen
        messages.extend(new)
        added.append(len(new))
    messages.sort(key=lambda r: r[0])  # stable: at equal times, the earlier log's first
    return Merged(sc, messages, logs, added)


def _refuse_other_run(log: Path, its: tuple, primary: Path, run: tuple) -> None:
    (mission, start, text), (mission0, start0, text0) = its, run
    if (mission, start) != (mission0, start0):
        raise OtherRun(f"{log}: a log of mission {mission!r} run {start or 'never started'}, "
                       f"not of {primary}'s ({mission0!r} run {start0 or 'never started'})")
    if text != text0:
        raise OtherRun(f"{log}: a log of another scenario than {primary}'s")

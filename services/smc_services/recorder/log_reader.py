"""The mission log read back (`read_log`, `read_mcap`, `run_segments`, `run_of`): every
message of the smc channels, at its mission time, whatever the segment is: a journal
(unchunked, as a recorder writes it while it records, perhaps cut short by a kill), a
chunked and indexed file (as it leaves it at a clean close), or a log of before (log times
in mission seconds, no `clock` metadata)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import msgspec

from smc import scenario as scenarios
from smc.messages import ALL_TYPES
from smc.messages import Message as MessageUnion
from smc_services.recorder.log_format import (
    CLOCK_METADATA,
    OLD_CLOCK,
    SCHEMA_PREFIX,
    LogClock,
    log_segments,
    series,
)

log = logging.getLogger(__name__)

# the channels read: the messages' own (not the alive events, nor others' smc.* schemas)
MESSAGE_SCHEMAS = frozenset(SCHEMA_PREFIX + cls.__name__ for cls in ALL_TYPES)


def read_log(path) -> tuple[scenarios.Scenario, list[tuple[float, str, object]]]:
    """The scenario and every message of one mission run in a log: that run's segments in
    order (`run_segments`), each possibly cut short by a kill. `path` is a segment of the
    run (LOG.mcap, or the LOG.N.mcap a later mission began with) or a folder holding
    mission.mcap (its first run)."""
    p = _named(path)
    named = _read_segment(p)
    messages: list[tuple[float, str, object]] = []
    for seg in run_segments(p):
        messages.extend(named.messages if seg == p else _read_segment(seg).messages)
    return named.scenario(), messages


def run_segments(path) -> list[Path]:
    """The segments of the mission run that segment `path` (or a folder's mission.mcap)
    is of, in order: a recorder restarted during the run, or a segment grown past its
    size, began the next. Segments of other runs of the mission are left out (said in the
    log); of another mission (name or scenario), with a warning."""
    p = _named(path)
    named = _read_segment(p, head_only=True)
    keep, other_runs = [], []
    for seg in log_segments(series(p)):
        try:
            head = named if seg == p else _read_segment(seg, head_only=True)
        except scenarios.ScenarioError as e:
            log.warning("%s left out: %s", seg, e)
            continue
        if (head.scenario_text, head.mission) != (named.scenario_text, named.mission):
            log.warning("%s left out: a segment of another mission than %s", seg, p)
        elif head.run != named.run:
            other_runs.append(seg.name)
        else:
            keep.append(seg)
    if other_runs:
        log.info("%s: left out %d segment(s) of other runs of the mission: %s", p,
                 len(other_runs), ", ".join(other_runs))
    return keep


def run_of(path) -> tuple[str | None, str, bytes]:
    """Which mission run a log (a segment, or a folder's mission.mcap) is of: its mission's
    name, its run (the announced start's wall time; "" if never started) and scenario."""
    head = _read_segment(_named(path), head_only=True)
    return head.mission, head.run, head.scenario_text


def _named(path) -> Path:
    p = Path(path)
    if p.is_dir():
        p = p / "mission.mcap"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such mission log")
    return p


def read_mcap(path) -> tuple[scenarios.Scenario, list[tuple[float, str, object]]]:
    """The scenario and every message of one MCAP file (one segment), also of one cut
    short by a kill.

    One streaming pass over the records (chunks are opened as they come), so everything
    before a truncation is kept.
    """
    seg = _read_segment(path)
    return seg.scenario(), seg.messages


@dataclass
class _Segment:
    path: Path
    scenario_text: bytes
    mission: str | None
    run: str  # the announced start of its mission run ("" if not known)
    messages: list[tuple[float, str, object]]

    def scenario(self) -> scenarios.Scenario:
        return scenarios.loads(self.scenario_text, source=f"{self.path}:scenario.toml")


def _read_segment(path, head_only: bool = False) -> _Segment:
    """A segment's scenario, mission, run and messages (head_only: no messages, read no
    further than its `mission` metadata, at its start)."""
    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    decoder = msgspec.json.Decoder(MessageUnion)
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}  # id -> (topic, schema name)
    messages: list[tuple[float, str, object]] = []
    scenario_text = None
    mission, run = None, ""
    clock = OLD_CLOCK  # until its `clock` metadata says (before its first message)
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Message):
                    topic, schema = channels.get(rec.channel_id, ("", ""))
                    if schema not in MESSAGE_SCHEMAS:
                        continue
                    try:
                        messages.append((clock.mission_time(rec.log_time), topic,
                                         decoder.decode(rec.data)))
                    except (msgspec.ValidationError, msgspec.DecodeError):
                        continue
                elif isinstance(rec, Channel):
                    channels[rec.id] = (rec.topic, schemas.get(rec.schema_id, ""))
                elif isinstance(rec, Schema):
                    schemas[rec.id] = rec.name
                elif isinstance(rec, Attachment) and rec.name == "scenario.toml":
                    scenario_text = rec.data
                elif isinstance(rec, Metadata) and rec.name == CLOCK_METADATA:
                    try:
                        clock = LogClock.from_metadata(rec.metadata)
                    except ValueError as e:
                        log.warning("%s: mission times as log times: %s", path, e)
                elif isinstance(rec, Metadata) and rec.name == "mission":
                    mission, run = rec.metadata.get("mission"), rec.metadata.get("run", "")
                    if head_only:
                        break
        except (McapError, EOFError, ValueError, OSError):
            pass  # a log cut short by a kill: keep every complete record before it
    if scenario_text is None:
        raise scenarios.ScenarioError(f"{path}: no scenario.toml attachment in this log")
    return _Segment(Path(path), bytes(scenario_text), mission, run, messages)

"""The values `smc`'s flags take (argparse's `type=`), each checked where it enters: a bad
one is argparse's one-line error saying what was expected. What a check needs is imported
when it runs, so that building the parser imports nothing (`smc --help` stays fast)."""

from __future__ import annotations

import argparse
from pathlib import Path

MAX_SPEED = 1000.0  # mission seconds per wall second: past this no service keeps up


def folder(text: str) -> Path:
    """A folder's path; an empty one is refused (Path("") is the current folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("expected a folder, got an empty path")
    return Path(text)


def mission(text: str) -> str:
    """A mission name: one plain word of a key (smc.runtime.bus.Keys)."""
    from smc.runtime.bus import Keys

    try:
        return Keys(text).mission
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def positive_int(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text}")
    return v


def positive_float(text: str) -> float:
    v = float(text)
    if not v > 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text}")
    return v


def team_sizes(text: str) -> list[int]:
    """Team sizes, comma-separated ("1,2,4"): positive integers, each once, smallest first."""
    try:
        sizes = [int(x) for x in text.split(",")]
    except ValueError:
        sizes = []
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError("expected team sizes, positive integers separated "
                                         f"by commas (1,2,4), got {text!r}")
    return sorted(set(sizes))


def seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"expected a whole number >= 0, got {text}")
    return v


def speed(text: str) -> float:
    v = positive_float(text)
    if v > MAX_SPEED:
        raise argparse.ArgumentTypeError(f"expected at most x{MAX_SPEED:g}, got {text}")
    return v


def tcp_port(text: str) -> int:
    """A TCP port, 0..65535 (smc.launch.node's check, imported only when a port is given:
    that module brings Zenoh, which `smc sim` has no use for)."""
    from smc.launch.node import tcp_port

    return tcp_port(text)


def cut(text: str):
    """A datalink cut of `smc run --hosts`, VEHICLE:T:S (smc.launch.hosts_mission.Cut)."""
    from smc.launch.hosts_mission import Cut

    try:
        return Cut.parse(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix(f"--cut {text}: ")) from None

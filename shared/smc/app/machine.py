"""What the machine did while a benchmark ran (Linux /proc/stat; NaN elsewhere): CPU seconds
this process and its children took, the whole machine was busy, and the hypervisor took
from this virtual machine (steal: time its cores were runnable but not run). Shared
machines are noisy; the benches say these beside each figure, so that a run the host
starved reads as such rather than as a cost of what was measured."""

from __future__ import annotations

import math
import os
import resource
from pathlib import Path


def mine() -> float:
    """CPU seconds of this process and its children that have exited (the run's)."""
    me, kids = (resource.getrusage(w) for w in (resource.RUSAGE_SELF,
                                                 resource.RUSAGE_CHILDREN))
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _ticks() -> list[int] | None:
    """/proc/stat's first line: user nice system idle iowait irq softirq steal ..."""
    try:
        return [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None


def busy() -> float:
    """CPU seconds the machine's own cores have run something (not idle, not stolen)."""
    t = _ticks()
    if t is None or len(t) < 8:
        return math.nan
    return (sum(t[:7]) - t[3] - t[4]) / os.sysconf("SC_CLK_TCK")


def stolen() -> float:
    """CPU seconds the hypervisor has taken from this machine's cores (steal)."""
    t = _ticks()
    if t is None or len(t) < 8:
        return math.nan
    return t[7] / os.sysconf("SC_CLK_TCK")

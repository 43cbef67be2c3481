"""What a test started and must not leave running: the processes with its folder on their
command line (the launcher's children live in sessions of their own, so a killed launcher
leaves them)."""

from __future__ import annotations

import os
import signal
import subprocess


def children_of(out) -> list[int]:
    """PIDs of processes still running with this output folder on their command line."""
    found = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    return [int(p) for p in found.stdout.split()]


def kill_left(out, started=()) -> None:
    """SIGKILL the Popens in `started` that still run, then every process with `out` on
    its command line."""
    for p in started:
        if p.poll() is None:
            p.kill()
            p.wait()
    for pid in children_of(out):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass

"""The output folder of a mission (`--out DIR`): it must be a folder we can write, and it
never mixes two runs. A folder holding an earlier run (any file smc writes) is refused
unless `--force`, which removes those files first; files smc does not write are left."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from smc.app.errors import UsageError

FILES = ("trajectory.csv", "commands.csv", "metric.csv", "prior.npz", "trajectory.png",
         "metric.png", "tracking.png", "targets.csv", "truth.csv", "search.png",
         "scenario.toml", "zenoh-router.json5", "zenoh-client.json5", "mission.gif",
         "mission.mp4")
FOLDERS = ("logs", "state", "secure")
LOG_GLOB = "mission*.mcap"


class OutputError(UsageError):
    """An output folder that cannot be used; the message names it and says why."""


def earlier_run(out: Path) -> list[str]:
    """The names in `out` that an earlier run wrote."""
    if not out.is_dir():
        return []
    names = [n for n in (*FILES, *FOLDERS) if (out / n).exists()]
    return names + sorted(p.name for p in out.glob(LOG_GLOB))


def prepare(out: Path, force: bool = False) -> Path:
    """Make `out` ready for a new run (created if missing), or raise OutputError."""
    if out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: is a file, expected a folder")
    found = earlier_run(out)
    if found and not force:
        shown = ", ".join(found[:4]) + (", ..." if len(found) > 4 else "")
        raise OutputError(f"--out {out}: holds an earlier run ({shown}); give another "
                          "folder, or --force to replace it")
    try:
        out.mkdir(parents=True, exist_ok=True)
        for name in found:
            p = out / name
            shutil.rmtree(p) if p.is_dir() and not p.is_symlink() else p.unlink()
    except OSError as e:
        raise OutputError(f"--out {out}: {e.strerror or e}") from None
    if not os.access(out, os.W_OK | os.X_OK):
        raise OutputError(f"--out {out}: not writable")
    return out

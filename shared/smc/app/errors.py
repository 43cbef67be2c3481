"""The command line's errors and exit codes, in one place (README "Exit codes").

Every error a user can reach is one line naming the file, field or flag and what was
expected; `smc` prints it and exits with the code of its kind, never a traceback."""

from __future__ import annotations

OK = 0
MISSION_FAILED = 1  # a service died or the mission could not run; the message names it
USAGE = 2  # a bad flag, scenario file, output folder or Zenoh config
NO_ZENOH = 3  # no Zenoh session or router could be had
INTERRUPTED = 130  # Ctrl-C or SIGTERM: what was flown is still exported


class UsageError(ValueError):
    """Bad input from the user (flags, files, folders): exit code USAGE."""

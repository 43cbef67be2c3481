"""`smc deploy units`: the systemd units of a deployment (being written)."""

from __future__ import annotations


def add_arguments(sub) -> None:
    """Add the `units` sub-command to `smc deploy`'s sub-parsers."""

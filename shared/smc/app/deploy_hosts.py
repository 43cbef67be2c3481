"""`smc deploy config --hosts FILE`: the Zenoh configs of each host (being written)."""

from __future__ import annotations


def add_arguments(sub) -> None:
    """Add the `config` sub-command to `smc deploy`'s sub-parsers."""

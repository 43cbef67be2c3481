"""What every service is given (`Context`) and the shape of a service (`Service`).

A service declares its subscriptions in __init__, and its timers in start(), which the
transport calls at mission time 0 (DESIGN.md: subscribers first, then the liveliness token,
then the go from the launcher).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from smc.mission import Mission
from smc.runtime.bus import Bus, Clock, Keys


@dataclass
class Context:
    bus: Bus
    clock: Clock
    keys: Keys
    mission: Mission
    ident: int = 0
    options: dict = field(default_factory=dict)  # service-specific (e.g. the recorder's path)
    log: logging.Logger = field(default_factory=lambda: logging.getLogger("smc"))

    def rng(self, role: str) -> np.random.Generator:
        """A generator seeded by (mission seed, role, id): reproducible and independent."""
        return np.random.default_rng([self.mission.seed, _role_code(role), self.ident])


class Service:
    """Base of the services; `role` names it in keys, logs and the command line."""

    role: ClassVar[str] = ""

    def __init__(self, ctx: Context):
        self.ctx = ctx

    def start(self) -> None:
        """Mission time 0: declare timers here."""

    def stop(self) -> None:
        """Clean shutdown (timers are cancelled by the transport)."""


def _role_code(role: str) -> int:
    return sum((i + 1) * ord(c) for i, c in enumerate(role))

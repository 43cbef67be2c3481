"""The house rules that import-linter does not see (it checks imports; `make test` runs it
first): small modules, nothing reaching zenoh through the adapter, and one table of roles
that the services, their entry points and the in-process simulation agree with."""

from __future__ import annotations

import importlib
import re
from pathlib import Path

import pytest

from smc.runtime import roles
from smc_services import service_class

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted((ROOT / "shared").rglob("*.py")) + sorted((ROOT / "services").rglob("*.py"))
MAX_LINES = 400


def test_no_source_module_is_over_400_lines():
    long = {str(p.relative_to(ROOT)): n for p in SOURCES
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"split these modules (one job each): {long}"


def test_nothing_reaches_zenoh_through_the_adapter():
    """`zb.zenoh.Encoding` passes import-linter (it imports only the adapter): forbid it."""
    reach = re.compile(r"\b(zb|zenoh_bus)\.zenoh\b")
    found = [str(p.relative_to(ROOT)) for p in SOURCES if reach.search(p.read_text())]
    assert not found


def test_every_service_role_has_its_class_and_entry_point():
    for name in roles.SERVICES:
        role = roles.role(name)
        assert service_class(name).role == name
        entry = importlib.import_module(f"{role.module}.__main__")
        assert callable(entry.main)
    with pytest.raises(ValueError, match="no service"):
        service_class("station")


def test_process_names_and_build_order():
    assert roles.process_name("coordinator") == "coordinator"
    assert roles.process_name("vehicle-sim", 3) == "vehicle-sim-3"
    assert roles.services(2) == [("recorder", 0), ("fusion", 0), ("coordinator", 0),
                                 ("vehicle-sim", 0), ("atr-sensor", 0),
                                 ("vehicle-sim", 1), ("atr-sensor", 1)]
    assert roles.processes(1)[0] == ("station", 0)
    with pytest.raises(ValueError, match="expected one of"):
        roles.role("autopilot")
    # flown through MAVLink: a bridge to each autopilot in the simulator's place
    assert roles.services(1, "mavlink") == [("recorder", 0), ("fusion", 0), ("coordinator", 0),
                                            ("autopilot-bridge", 0), ("atr-sensor", 0)]
    assert roles.flier("mavlink") == "autopilot-bridge" and roles.flies("vehicle-sim")
    with pytest.raises(ValueError, match="autopilot"):
        roles.services(1, "carrier-pigeon")


def test_each_key_has_one_writer():
    from smc.runtime.bus import Keys

    keys, owners = Keys("m"), {}
    for autopilot in roles.AUTOPILOTS:
        owners = {}
        for name, ident in roles.processes(3, autopilot):
            for key in roles.role(name).publishes(keys, ident):
                assert key not in owners, f"{key}: {owners.get(key)} and {name}-{ident}"
                owners[key] = f"{name}-{ident}"
        assert owners[keys.command()] == "coordinator-0"
        assert owners[keys.state(2)] == f"{roles.flier(autopilot)}-2"

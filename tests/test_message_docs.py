"""The message reference: every field of every message carries its meaning and unit (in
the JSON schema the log's channels advertise), docs/messages.md is what the metadata
makes, and it names every key of a mission."""

from __future__ import annotations

import inspect
from pathlib import Path

import msgspec
import pytest

from smc import messages as m
from smc.app import message_docs
from smc.runtime.bus import Keys
from smc.scenario import Scenario

DOCS = Path(__file__).resolve().parents[1] / "docs" / "messages.md"


def test_the_committed_reference_is_what_the_metadata_makes():
    assert DOCS.read_text() == message_docs.render(), \
        "docs/messages.md is stale: python -m smc.app.message_docs > docs/messages.md"


@pytest.mark.parametrize("kind", m.ALL_TYPES, ids=lambda k: k.__name__)
def test_every_field_has_a_description_and_a_unit_in_the_json_schema(kind):
    schema = m.json_schema(kind)
    for name, struct in schema["$defs"].items():  # the kind and the structs it holds
        assert struct.get("description"), name
        for field, prop in struct["properties"].items():
            if field == "type":  # the tag: the wire encoding's, described there
                continue
            assert isinstance(prop.get("description"), str) and prop["description"], \
                f"{name}.{field}"
            assert isinstance(prop.get("unit"), str) and prop["unit"], f"{name}.{field}"


def test_every_key_of_a_mission_and_every_kind_is_in_the_table():
    table = message_docs.topics(Scenario(name="x"))
    keys = Keys("m")
    documented = {t.key(keys, 0, "coordinator") for t in table}
    makers = [name for name, fn in inspect.getmembers(Keys, inspect.isfunction)
              if not name.startswith("_") and name not in ("alive_all", "everything")]
    for name in makers:
        params = list(inspect.signature(getattr(Keys, name)).parameters)[1:]
        example = getattr(keys, name)(*({"role": "coordinator"}.get(p, 0) for p in params))
        assert example in documented, f"Keys.{name} is not in docs/messages.md"
    assert set(m.ALL_TYPES) <= {t.kind for t in table}


def test_the_wire_is_the_documented_map():
    """A message is the msgpack map of its fields by name, its "type" first, nested
    structs tagged too (what docs/messages.md says an outside reader gets)."""
    look = m.Look(vehicle=1, seq=2, t=3.0, x=4.0, y=5.0, radius=25.0,
                  detections=[m.Detection(x=4.5, y=5.5, adversarial=True)])
    assert msgspec.msgpack.encode(look) == msgspec.msgpack.encode(
        {"type": "look/1", "vehicle": 1, "seq": 2, "t": 3.0, "x": 4.0, "y": 5.0,
         "radius": 25.0,
         "detections": [{"type": "detection/1", "x": 4.5, "y": 5.5, "adversarial": True}]})
    status = m.MissionStatus(t=1.0, phi=None, live=[0], altitudes=[50.0], replans=1,
                             autopilots={0: "offboard, armed"})
    assert msgspec.msgpack.decode(msgspec.msgpack.encode(status))["autopilots"] == \
        {0: "offboard, armed"}  # integer keys

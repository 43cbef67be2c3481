"""Scenario files (TOML): the schema, its validation, and loading by path or by name.

Every field has the paper's nominal value as its default (sec. IV, TEST INPUT DATA), so a
scenario file only says what differs. A wrong file fails with a `ScenarioError` naming the
file, the field and what was expected; unknown fields are errors, not silently ignored.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import msgspec

from smc.frames import METRES_PER, metres_per
from smc.scenario.autopilot import AutopilotSpec  # noqa: F401
from smc.scenario.search import (  # noqa: F401
    DetectZoneSpec,
    FusionSpec,
    SearchSpec,
    SensorSpec,
    TargetSpec,
    TargetsSpec,
)
from smc.scenario.sections import (  # noqa: F401 (the sections are part of this API)
    STRATEGIES,
    CoordinatorSpec,
    CoverageSpec,
    GaussianSpec,
    MissionSpec,
    NetworkSpec,
    OriginSpec,
    Pair,
    PriorSpec,
    RegionSpec,
    SafetySpec,
    StartSpec,
    Strategy,
    TrustSpec,
    VehicleSimSpec,
    VehiclesSpec,
    ZoneSpec,
    _Spec,
)


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message names file, field and expectation."""


class Scenario(_Spec):
    """A whole mission: what `smc sim` and `smc run` fly."""

    name: str
    description: str = ""
    region: RegionSpec = msgspec.field(default_factory=RegionSpec)
    prior: PriorSpec = msgspec.field(default_factory=PriorSpec)
    coverage: CoverageSpec = msgspec.field(default_factory=CoverageSpec)
    vehicles: VehiclesSpec = msgspec.field(default_factory=VehiclesSpec)
    mission: MissionSpec = msgspec.field(default_factory=MissionSpec)
    vehicle_sim: VehicleSimSpec = msgspec.field(default_factory=VehicleSimSpec)
    autopilot: AutopilotSpec = msgspec.field(default_factory=AutopilotSpec)
    sensor: SensorSpec = msgspec.field(default_factory=SensorSpec)
    coordinator: CoordinatorSpec = msgspec.field(default_factory=CoordinatorSpec)
    network: NetworkSpec = msgspec.field(default_factory=NetworkSpec)
    trust: TrustSpec = msgspec.field(default_factory=TrustSpec)
    safety: SafetySpec = msgspec.field(default_factory=SafetySpec)
    targets: TargetsSpec = msgspec.field(default_factory=TargetsSpec)
    fusion: FusionSpec = msgspec.field(default_factory=FusionSpec)
    search: SearchSpec = msgspec.field(default_factory=SearchSpec)
    source: str = ""  # the file it came from (set by the loader, not by the file)


def effective(sc: Scenario, *, vehicles: int | None = None,
              seed: int | None = None, strategy: str | None = None) -> Scenario:
    """The scenario with command-line overrides applied: what every process reads."""
    rep = msgspec.structs.replace
    v, m, c = sc.vehicles, sc.mission, sc.coordinator
    if vehicles is not None:
        v = rep(v, count=vehicles, start=v.start[:vehicles])
    if seed is not None:
        m = rep(m, seed=seed)
    if strategy is not None:
        c = rep(c, strategy=strategy)
    return rep(sc, vehicles=v, mission=m, coordinator=c)


def shipped() -> list[str]:
    """Names of the scenarios that ship with the package."""
    root = resources.files("smc") / "scenarios"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def resolve(name_or_path: str) -> Path:
    """A path to an existing file, or the name of a shipped scenario."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    shipped_path = Path(str(resources.files("smc") / "scenarios" / f"{name_or_path}.toml"))
    if shipped_path.is_file():
        return shipped_path
    raise ScenarioError(
        f"{name_or_path}: no such scenario file, nor a shipped scenario "
        f"(shipped: {', '.join(shipped())})"
    )


def load(name_or_path: str) -> Scenario:
    """Read and validate a scenario file; raise ScenarioError naming file and field."""
    path = resolve(name_or_path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ScenarioError(f"{path}: cannot read: {e.strerror}") from None
    return loads(data, source=str(path))


def loads(data: bytes | str, source: str = "<string>") -> Scenario:
    if isinstance(data, str):
        data = data.encode()
    try:
        raw = msgspec.toml.decode(data)
    except (msgspec.DecodeError, UnicodeDecodeError) as e:
        raise ScenarioError(f"{source}: not valid TOML: {e}") from None
    try:
        sc = msgspec.convert(_length_defaults(raw), type=Scenario)
    except msgspec.ValidationError as e:
        raise ScenarioError(f"{source}: {_readable(str(e))}") from None
    if sc.source:
        raise ScenarioError(f"{source}: at `source`: a field set by the loader, not the file")
    return msgspec.structs.replace(sc, source=source)


def _length_defaults(raw):
    """The file's tables with every length it leaves to its default given in its own
    units (the defaults are the paper's feet): a metres scenario gets 0.61 m/s of wind,
    not 2."""
    region = raw.get("region", {}) if isinstance(raw, dict) else None
    units = region.get("units", "ft") if isinstance(region, dict) else "ft"
    if units == "ft" or units not in METRES_PER:
        return raw  # feet, or a schema error for the loader to name
    k = metres_per("ft") / metres_per(units)
    out = dict(raw)
    for f in msgspec.structs.fields(Scenario):
        lengths = getattr(f.type, "lengths", None)
        table = out.get(f.name, {})
        if not lengths or not isinstance(table, dict):
            continue
        defaults, table = f.type(), dict(table)
        for name, power in lengths.items():
            value = getattr(defaults, name)
            if name not in table and value is not None:
                table[name] = ([v * k**power for v in value] if isinstance(value, tuple)
                               else value * k**power)
        out[f.name] = table
    return out


def dumps(sc: Scenario) -> bytes:
    """The scenario as TOML (every field explicit), e.g. the effective scenario of a run."""
    import tomli_w

    return tomli_w.dumps(_drop_none(msgspec.to_builtins(msgspec.structs.replace(sc, source=""))),
                         ).encode()


def _drop_none(obj):
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None and k != "source"}
    if isinstance(obj, list):
        return [_drop_none(v) for v in obj]
    return obj


def _readable(msg: str) -> str:
    """'Expected `float`, got `str` - at `$.region.x[1]`' -> 'at `region.x[1]`: expected ...'."""
    text, sep, where = msg.rpartition(" - at ")
    if not sep:
        text, where = msg, ""
    where = where.strip("`").removeprefix("$").lstrip(".")
    field, colon, rest = text.partition(": ")
    if colon and field.isidentifier():  # our own checks say "field: what was expected"
        where, text = f"{where}.{field}" if where else field, rest
    return f"at `{where or 'top level'}`: {text[0].lower() + text[1:]}"

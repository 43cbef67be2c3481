"""The sections of a scenario file, one msgspec Struct each, with the paper's nominal values
as defaults (sec. IV, TEST INPUT DATA) and the checks that need only the section itself."""

from __future__ import annotations

import math
from typing import ClassVar, Literal, get_args

import msgspec

MAX_VEHICLES = 1024  # a mission's vehicles (1,000 fly in one process: README, `make bench`)
# the safety filter's QP is over the whole team, its pair rows N (N - 1) / 2, every step: a
# team it would take longer than the mission to filter is refused, not flown unfiltered
MAX_FILTERED_VEHICLES = 32

Strategy = Literal["smc", "lawnmower", "random"]  # how the coordinator steers the vehicles
STRATEGIES: tuple[str, ...] = get_args(Strategy)
Pair = tuple[float, float]


def _range(name: str, pair: Pair, *, allow_equal: bool = False) -> None:
    lo, hi = pair
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name}: expected finite [min, max], got {list(pair)}")
    if lo > hi or (lo == hi and not allow_equal):
        raise ValueError(f"{name}: expected [min, max] with min < max, got {list(pair)}")


class _Spec(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    # fields that are lengths (power 1) or areas (2): their defaults are in feet, and a
    # scenario in other units gets them converted (smc.scenario.loads)
    lengths: ClassVar[dict[str, int]] = {}


def _polygon(name: str, poly: list[Pair]) -> None:
    """At least 3 vertices, every coordinate finite."""
    if len(poly) < 3:
        raise ValueError(f"{name}: expected at least 3 vertices, got {len(poly)}")
    for i, (x, y) in enumerate(poly):
        if not (math.isfinite(x) and math.isfinite(y)):
            raise ValueError(f"{name}: vertex {i} ({x}, {y}): expected finite coordinates")


def _finite(spec, *names: str) -> None:
    for name in names:
        v = getattr(spec, name)
        if v is not None and not math.isfinite(v):
            raise ValueError(f"{name}: expected a finite number, got {v}")


class OriginSpec(_Spec):
    """Where the mission frame's (0, 0, 0) is on the earth: WGS-84 degrees, metres."""

    lat: float
    lon: float
    alt: float = 0.0

    def __post_init__(self) -> None:
        _finite(self, "lat", "lon", "alt")
        if not (-90 <= self.lat <= 90 and -180 <= self.lon <= 180):
            raise ValueError(f"lat, lon: expected [-90, 90] and [-180, 180] degrees, got "
                             f"{self.lat}, {self.lon}")


class RegionSpec(_Spec):
    """The rectangular search region and its grid (eq. 34). Need not be square or at 0.
    On the earth (smc.frames): the mission frame's origin, and its +x axis `rotation`
    degrees counter-clockwise from east; needed only to fly a real autopilot."""

    x: Pair = (0.0, 200.0)
    y: Pair = (0.0, 200.0)
    grid: tuple[int, int] = (50, 50)
    units: Literal["ft", "m"] = "ft"
    origin: OriginSpec | None = None
    rotation: float = 0.0
    lengths: ClassVar[dict[str, int]] = {"x": 1, "y": 1}

    def __post_init__(self) -> None:
        _range("x", self.x)
        _range("y", self.y)
        if not (math.isfinite(self.rotation) and -360 <= self.rotation <= 360):
            raise ValueError(f"rotation: expected degrees in [-360, 360], got {self.rotation}")
        if min(self.grid) < 2 or max(self.grid) > 4096:
            raise ValueError(f"grid: expected [nx, ny] between 2 and 4096, got {list(self.grid)}")


class GaussianSpec(_Spec):
    """One component of a Gaussian-mixture prior: mean and either sigma or cov."""

    mean: Pair
    sigma: Pair | None = None
    cov: tuple[Pair, Pair] | None = None
    weight: float = 1.0

    def __post_init__(self) -> None:
        if (self.sigma is None) == (self.cov is None):
            raise ValueError("expected exactly one of `sigma` = [sx, sy] or `cov` = [[..], [..]]")
        if self.sigma is not None and not all(s > 0 and math.isfinite(s) for s in self.sigma):
            raise ValueError(f"sigma: expected positive values, got {list(self.sigma)}")
        if self.cov is not None:
            (a, b), (c, d) = self.cov
            if b != c or a <= 0 or a * d - b * c <= 0:
                raise ValueError("cov: expected a symmetric positive-definite 2x2 matrix")
        if not (self.weight > 0 and math.isfinite(self.weight)):
            raise ValueError(f"weight: expected a positive number, got {self.weight}")

    @property
    def covariance(self) -> tuple[Pair, Pair]:
        if self.cov is not None:
            return self.cov
        sx, sy = self.sigma
        return ((sx * sx, 0.0), (0.0, sy * sy))


class ZoneSpec(_Spec):
    """A polygon (mission frame) where the prior is zero: a building, foliage (Fig. 4b)."""

    polygon: list[Pair]
    name: str = ""

    def __post_init__(self) -> None:
        _polygon("polygon", self.polygon)


class PriorSpec(_Spec):
    """The search prior mu (sec. II.A): uniform, a Gaussian mixture, or a .npy grid."""

    kind: Literal["uniform", "gaussian_mixture", "grid"] = "uniform"
    gaussians: list[GaussianSpec] = []
    file: str | None = None
    zero_zones: list[ZoneSpec] = []

    def __post_init__(self) -> None:
        if self.kind == "gaussian_mixture" and not self.gaussians:
            raise ValueError(
                "gaussians: kind 'gaussian_mixture' needs at least one [[prior.gaussians]]")
        if self.kind != "gaussian_mixture" and self.gaussians:
            raise ValueError(
                f"gaussians: only used with kind 'gaussian_mixture', not {self.kind!r}")
        if self.kind == "grid" and not self.file:
            raise ValueError("file: kind 'grid' needs file = 'path/to/prior.npy'")


class StartSpec(_Spec):
    """A start pose: position in the mission frame, heading in rad (counter-clockwise from +x)."""

    x: float
    y: float
    heading: float = 0.0
    z: float | None = None  # start altitude; default: the vehicle's layer (it climbs to it)

    def __post_init__(self) -> None:
        _finite(self, "x", "y", "heading", "z")


class VehiclesSpec(_Spec):
    """The team and the planner's vehicle model (eq. 11, 15, 21, 23)."""

    count: int = 1
    model: Literal["point", "dubins1", "dubins2"] = "dubins2"
    speed: Pair = (5.0, 10.0)  # v_min, v_max [length/s]
    turn_rate: Pair = (-0.3, 0.3)  # omega_min, omega_max [rad/s]
    accel: Pair = (-7.0, 7.0)  # F_min, F_max [length/s^2]
    angular_accel: Pair = (-0.5, 0.5)  # T_min, T_max [rad/s^2]
    c_v: float = 0.01
    c_omega: float = 0.25
    altitude: Pair = (50.0, 100.0)  # band for the layers Z_d [length]
    min_vertical_separation: float = 10.0
    start: list[StartSpec] = []
    lengths: ClassVar[dict[str, int]] = {"speed": 1, "accel": 1, "altitude": 1,
                                         "min_vertical_separation": 1}

    def __post_init__(self) -> None:
        if not 1 <= self.count <= MAX_VEHICLES:
            raise ValueError(f"count: expected 1..{MAX_VEHICLES} vehicles, got {self.count}")
        _range("speed", self.speed)
        if self.speed[0] < 0:
            raise ValueError(f"speed: expected v_min >= 0, got {self.speed[0]}")
        for name in ("turn_rate", "accel", "angular_accel"):
            lo, hi = getattr(self, name)
            _range(name, (lo, hi))
            if not lo < 0 < hi:
                raise ValueError(f"{name}: expected [min, max] with min < 0 < max, got {[lo, hi]}")
        _range("altitude", self.altitude, allow_equal=True)
        if self.c_v < 0 or self.c_omega < 0:
            raise ValueError("c_v, c_omega: expected non-negative damping coefficients")
        if not self.min_vertical_separation > 0:
            raise ValueError("min_vertical_separation: expected a positive length")


class CoverageSpec(_Spec):
    modes: int = 50  # K: modes 0..K per axis (sec. IV)

    def __post_init__(self) -> None:
        if not 1 <= self.modes <= 512:
            raise ValueError(f"modes: expected 1..512, got {self.modes}")


class MissionSpec(_Spec):
    """Timing in mission seconds (sec. III.B, IV)."""

    duration: float = 600.0  # T_f, maximum flyable time
    dt: float = 0.05  # planner integration step
    replan_period: float = 1.0
    horizon: float = 5.0  # T of eq. 33
    record_rate: float = 10.0  # Hz of the recorded trajectory and metric
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("duration", "dt", "replan_period", "horizon", "record_rate"):
            val = getattr(self, name)
            if not (val > 0 and math.isfinite(val)):
                raise ValueError(f"{name}: expected a positive number, got {val}")
        if self.horizon < self.replan_period:
            raise ValueError("horizon: expected horizon >= replan_period")
        if self.dt > self.replan_period:
            raise ValueError("dt: expected dt <= replan_period")
        if 1.0 / self.record_rate < self.dt - 1e-12:
            raise ValueError("record_rate: expected at most 1/dt")
        if not 0 <= self.seed < 2**63:
            raise ValueError(f"seed: expected a whole number >= 0, got {self.seed}")


class VehicleSimSpec(_Spec):
    """The vehicle simulator's autopilot and disturbances (of higher fidelity than the
    planner's model). Lengths in the scenario's units (defaults given in feet, converted).
    The airframe bounds what is flown (smc.autopilot): a helicopter (the paper's) hovers; a
    fixed wing keeps its airspeed >= stall_speed and banks at most bank_max."""

    airframe: Literal["helicopter", "fixed-wing"] = "helicopter"
    stall_speed: float = 5.0  # fixed wing: least airspeed [length/s]
    bank_max: float = 30.0  # fixed wing: bank limit [degrees]
    gravity: float = 9.80665 / 0.3048  # g [length/s^2] (in feet), for the bank limit
    hover_speed: float = 0.5  # ground speed [length/s] below which the track has no direction
    state_rate: float = 10.0  # Hz of published state estimates
    physics_dt: float = 0.02  # integration step [s]
    kp: float = 1.0  # position feedback [1/s^2]
    kd: float = 1.8  # velocity feedback [1/s]
    lag: float = 0.25  # first-order response lag of the acceleration [s]
    accel_max: float = 10.0  # horizontal acceleration limit [length/s^2]
    turn_rate_max: float = 0.6  # ground-track turn-rate limit [rad/s]
    speed_max: float = 15.0  # airspeed limit [length/s]
    climb_rate_max: float = 3.0  # [length/s]
    kz: float = 1.0  # altitude-hold gain [1/s]
    wind_speed: float = 2.0  # mean wind [length/s], direction drawn from the seed
    gust_sigma: float = 1.0  # gust standard deviation [length/s] (Ornstein-Uhlenbeck)
    gust_tau: float = 5.0  # gust correlation time [s]
    noise_position: float = 0.5  # state-estimate noise, standard deviations
    noise_velocity: float = 0.2
    noise_heading: float = 0.01
    latency: float = 0.1  # command latency [s]
    command_timeout: float = 2.0  # loiter when no fresh command for this long [s]
    lengths: ClassVar[dict[str, int]] = {
        "accel_max": 1, "speed_max": 1, "climb_rate_max": 1, "wind_speed": 1,
        "gust_sigma": 1, "noise_position": 1, "noise_velocity": 1, "stall_speed": 1,
        "gravity": 1, "hover_speed": 1}

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            val = getattr(self, name)
            if name != "airframe" and not (math.isfinite(val) and val >= 0):
                raise ValueError(f"{name}: expected a finite, non-negative number, got {val}")
        for name in ("state_rate", "physics_dt", "lag", "accel_max", "turn_rate_max",
                     "speed_max", "climb_rate_max", "gust_tau", "command_timeout", "gravity"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name}: expected a positive number")
        if not 0 < self.bank_max < 90:
            raise ValueError(f"bank_max: expected degrees in (0, 90), got {self.bank_max}")
        if self.airframe == "fixed-wing" and not self.stall_speed < self.speed_max:
            raise ValueError(f"stall_speed: expected below speed_max ({self.speed_max}) for "
                             f"a fixed wing, got {self.stall_speed}")


class CoordinatorSpec(_Spec):
    strategy: Strategy = "smc"  # how the vehicles are steered
    stale_timeout: float = 2.0  # drop a vehicle from planning after this long silent [s]
    reorder_window: float = 1.5  # state reports wait this long to be counted in order [s]

    def __post_init__(self) -> None:
        if not (self.stale_timeout > 0 and math.isfinite(self.stale_timeout)):
            raise ValueError(f"stale_timeout: expected a positive time, got {self.stale_timeout}")
        if not (self.reorder_window >= 0 and math.isfinite(self.reorder_window)):
            raise ValueError(f"reorder_window: expected a non-negative time, "
                             f"got {self.reorder_window}")


class SafetySpec(_Spec):
    """The planner's safety filter (smc.safety): a control-barrier-function QP that keeps
    every pair `min_separation` apart in 3D, vehicles inside the geofence and out of no-fly
    polygons, changing the SMC command as little as possible. Off unless one is asked for."""

    min_separation: float = 0.0  # 3D [length]; 0: pairs are not filtered (layers only)
    geofence: list[Pair] = []  # convex polygon the vehicles must stay in (mission frame)
    geofence_margin: float | None = None  # or: the region grown by this much
    no_fly: list[ZoneSpec] = []  # polygons never to enter (also zero prior)
    margin: float = 6.0  # added to every distance for tracking error [length]
    gamma: float = 0.3  # barrier decay rate [1/s]: smaller reacts earlier and more gently
    period: float = 0.25  # a QP's input is kept this long while it stays safe [s]
    lengths: ClassVar[dict[str, int]] = {"min_separation": 1, "geofence_margin": 1,
                                         "margin": 1}

    def __post_init__(self) -> None:
        for name in ("min_separation", "margin"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a non-negative length, got {v}")
        if not (math.isfinite(self.gamma) and self.gamma > 0):
            raise ValueError(f"gamma: expected a positive rate, got {self.gamma}")
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"period: expected a positive time, got {self.period}")
        if self.geofence and self.geofence_margin is not None:
            raise ValueError("geofence: give either a polygon or geofence_margin, not both")
        if self.geofence:
            _polygon("geofence", self.geofence)
            if not _convex(self.geofence):
                raise ValueError("geofence: expected a convex polygon of at least 3 vertices")
        if self.geofence_margin is not None and not (
                math.isfinite(self.geofence_margin) and self.geofence_margin >= 0):
            raise ValueError(f"geofence_margin: expected a non-negative length, "
                             f"got {self.geofence_margin}")

    @property
    def enabled(self) -> bool:
        return (self.min_separation > 0 or bool(self.geofence) or bool(self.no_fly)
                or self.geofence_margin is not None)


def _convex(poly: list[Pair]) -> bool:
    """Is the polygon convex with nonzero area (either orientation)?"""
    n = len(poly)
    cross = [(poly[(i + 1) % n][0] - poly[i][0]) * (poly[(i + 2) % n][1] - poly[i][1])
             - (poly[(i + 1) % n][1] - poly[i][1]) * (poly[(i + 2) % n][0] - poly[i][0])
             for i in range(n)]
    return all(c > 0 for c in cross) or all(c < 0 for c in cross)


class NetworkSpec(_Spec):
    """The simulated network of the in-process transport (ignored over Zenoh)."""

    delay: float = 0.0  # [s]
    jitter: float = 0.0  # extra uniform delay in [0, jitter] [s]
    loss: float = 0.0  # probability a message is lost

    def __post_init__(self) -> None:
        if not (0 <= self.delay < 60 and 0 <= self.jitter < 60):
            raise ValueError("delay, jitter: expected seconds in [0, 60)")
        if not 0 <= self.loss < 1:
            raise ValueError(f"loss: expected a probability in [0, 1), got {self.loss}")


class TrustSpec(_Spec):
    """What a service believes of what it receives (smc.gates) and the fence a vehicle keeps
    whatever it is told. Times in mission seconds, lengths in the scenario's units."""

    # the vehicle's own fence when [safety] has none: the region grown by this much
    # (default: three turning radii, 3 v_max / max|omega|: a half-turn begun at the edge,
    # and one more radius)
    fence_margin: float | None = None
    plausible_margin: float | None = None  # a state may lie this far beyond the fence
    lengths: ClassVar[dict[str, int]] = {"fence_margin": 1, "plausible_margin": 1}
    # (default: one turning radius: tracking error, a vehicle flying in from its launch point)
    future_tolerance: float = 0.5  # a message stamped later than now + this is not believed
    speed_factor: float = 2.0  # a speed above this x (airspeed limit + wind) is not believed
    rate_factor: float = 3.0  # a yaw rate above this x the ground-track limit is not believed

    def __post_init__(self) -> None:
        for name in ("fence_margin", "plausible_margin"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a non-negative length, got {v}")
        if not (math.isfinite(self.future_tolerance) and self.future_tolerance >= 0):
            raise ValueError(f"future_tolerance: expected a non-negative time, got "
                             f"{self.future_tolerance}")
        for name in ("speed_factor", "rate_factor"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 1):
                raise ValueError(f"{name}: expected a factor of at least 1, got {v}")

"""Frames and units, in one place: the mission frame <-> local NED metres <-> geodetic.

- *mission* frame: the scenario's units (feet in the paper, or metres), x/y in the region,
  z up, heading counter-clockwise from +x (smc.domain);
- *ENU* / *NED*: metres about a geodetic origin (east-north-up, north-east-down), as an
  autopilot's local frame is (PX4's LOCAL_POSITION_NED: about its EKF origin);
- *geodetic*: WGS-84 latitude and longitude in degrees, altitude in metres.

The mission frame's origin (x = y = z = 0) sits at `[region] origin` = {lat, lon, alt};
its +x axis points `rotation` degrees counter-clockwise from east (0: +x east, +y north).
Geodetic conversions are pymap3d's (ellipsoidal, so two autopilots' local frames about
different origins are related exactly, not by a flat-earth shift), imported when first
used: it takes ~0.1 s, and every scenario load reads the units from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

METRES_PER = {"ft": 0.3048, "m": 1.0}  # one unit of the mission frame, in metres


def metres_per(units: str) -> float:
    """Metres in one unit of the scenario ("ft" or "m")."""
    try:
        return METRES_PER[units]
    except KeyError:
        raise ValueError(f"units: expected one of {', '.join(METRES_PER)}, got {units!r}") \
            from None


@dataclass(frozen=True)
class Geodetic:
    lat: float  # degrees
    lon: float  # degrees
    alt: float  # metres (WGS-84 ellipsoid)


def of_region(region) -> MissionFrame:
    """The mission frame of a scenario's [region] (ValueError if it has no origin)."""
    o = region.origin
    if o is None:
        raise ValueError("[region] origin: needed to place the mission on the earth "
                         "(origin = {lat = ..., lon = ..., alt = ...})")
    return MissionFrame(Geodetic(o.lat, o.lon, o.alt), region.units, region.rotation)


@dataclass(frozen=True)
class MissionFrame:
    """The mission frame of one scenario, placed on the earth."""

    origin: Geodetic
    units: str = "ft"
    rotation: float = 0.0  # degrees from east to the mission's +x, counter-clockwise

    def __post_init__(self) -> None:
        metres_per(self.units)  # a clear error for unknown units
        if not (-90 <= self.origin.lat <= 90 and -180 <= self.origin.lon <= 180):
            raise ValueError(f"origin: expected lat in [-90, 90] and lon in [-180, 180], "
                             f"got {self.origin.lat}, {self.origin.lon}")

    @property
    def scale(self) -> float:
        return metres_per(self.units)

    @property
    def _cs(self) -> tuple[float, float]:
        r = np.radians(self.rotation)
        return float(np.cos(r)), float(np.sin(r))

    # -- mission <-> ENU about the mission's origin ----------------------------------------
    def to_enu(self, x, y, z):
        """Mission (units) -> east, north, up (metres) about the origin."""
        c, s = self._cs
        k = self.scale
        x, y, z = np.asarray(x, float), np.asarray(y, float), np.asarray(z, float)
        return k * (c * x - s * y), k * (s * x + c * y), k * z

    def from_enu(self, e, n, u):
        c, s = self._cs
        k = self.scale
        e, n, u = np.asarray(e, float), np.asarray(n, float), np.asarray(u, float)
        return (c * e + s * n) / k, (-s * e + c * n) / k, u / k

    def velocity_to_enu(self, vx, vy, vz=0.0):
        """A velocity (units/s) rotated and scaled, not shifted."""
        return self.to_enu(vx, vy, vz)

    def velocity_from_enu(self, ve, vn, vu=0.0):
        return self.from_enu(ve, vn, vu)

    # -- headings ----------------------------------------------------------------------
    def yaw_of(self, heading):
        """Mission heading (rad, CCW from +x) -> NED yaw (rad, clockwise from north), in
        (-pi, pi]."""
        return wrap(np.pi / 2 - (np.asarray(heading, float) + np.radians(self.rotation)))

    def heading_of(self, yaw):
        return wrap(np.pi / 2 - np.asarray(yaw, float) - np.radians(self.rotation))

    # -- mission <-> geodetic, and any local NED ---------------------------------------
    def to_geodetic(self, x, y, z):
        import pymap3d

        e, n, u = self.to_enu(x, y, z)
        o = self.origin
        return pymap3d.enu2geodetic(e, n, u, o.lat, o.lon, o.alt)

    def from_geodetic(self, lat, lon, alt):
        import pymap3d

        o = self.origin
        return self.from_enu(*pymap3d.geodetic2enu(lat, lon, alt, o.lat, o.lon, o.alt))

    def to_ned(self, x, y, z, about: Geodetic):
        """Mission -> north, east, down (metres) about another origin (an autopilot's)."""
        return ned_of(*self.to_geodetic(x, y, z), about)

    def from_ned(self, n, e, d, about: Geodetic):
        import pymap3d

        return self.from_geodetic(*pymap3d.ned2geodetic(n, e, d, about.lat, about.lon,
                                                         about.alt))


def ned_of(lat, lon, alt, about: Geodetic):
    """Geodetic -> north, east, down (metres) about `about`."""
    import pymap3d

    return pymap3d.geodetic2ned(lat, lon, alt, about.lat, about.lon, about.alt)


def wrap(angle):
    """An angle in (-pi, pi]."""
    a = np.asarray(angle, float)
    return np.pi - np.mod(np.pi - a, 2 * np.pi)

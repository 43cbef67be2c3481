"""Frames and units (smc.frames): round trips to 1 mm through geodetic and another origin's
NED, axes and headings against hand-worked cases, and a flat-earth oracle nearby."""

import numpy as np
import pytest

from smc.frames import Geodetic, MissionFrame, metres_per, wrap

ORIGINS = [Geodetic(37.4, -122.1, 30.0), Geodetic(-33.9, 151.2, 0.0),
           Geodetic(78.2, 15.6, 400.0), Geodetic(0.0, 179.99, -20.0)]
RNG = np.random.default_rng(7)
X, Y, Z = RNG.uniform(-3000, 3000, 200), RNG.uniform(-3000, 3000, 200), RNG.uniform(0, 500, 200)


@pytest.mark.parametrize("origin", ORIGINS)
@pytest.mark.parametrize("units", ["ft", "m"])
@pytest.mark.parametrize("rotation", [0.0, 37.0, -120.0])
def test_round_trips_through_geodetic_and_another_ned_to_a_millimetre(origin, units, rotation):
    f = MissionFrame(origin, units, rotation)
    mm = 1e-3 / metres_per(units)
    back = f.from_geodetic(*f.to_geodetic(X, Y, Z))
    for a, b in zip(back, (X, Y, Z), strict=True):
        assert np.max(np.abs(a - b)) < mm
    home = Geodetic(origin.lat + 0.004, min(180.0, origin.lon + 0.003), origin.alt + 12.0)
    back = f.from_ned(*f.to_ned(X, Y, Z, home), home)
    for a, b in zip(back, (X, Y, Z), strict=True):
        assert np.max(np.abs(a - b)) < mm


def test_axes_scale_and_rotation_by_hand():
    f = MissionFrame(ORIGINS[0], "ft", 0.0)
    assert np.allclose(f.to_enu(1.0, 0.0, 0.0), (0.3048, 0.0, 0.0))  # +x east
    assert np.allclose(f.to_enu(0.0, 1.0, 2.0), (0.0, 0.3048, 0.6096))  # +y north, z up
    g = MissionFrame(ORIGINS[0], "m", 90.0)  # +x north, +y west
    assert np.allclose(g.to_enu(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), atol=1e-12)
    assert np.allclose(g.to_enu(0.0, 1.0, 0.0), (-1.0, 0.0, 0.0), atol=1e-12)


def test_headings_to_yaw_clockwise_from_north():
    f = MissionFrame(ORIGINS[0])
    assert f.yaw_of(0.0) == pytest.approx(np.pi / 2)  # flying east
    assert f.yaw_of(np.pi / 2) == pytest.approx(0.0)  # north
    assert f.yaw_of(np.pi) == pytest.approx(-np.pi / 2)  # west
    assert MissionFrame(ORIGINS[0], rotation=90.0).yaw_of(0.0) == pytest.approx(0.0)
    h = RNG.uniform(-10, 10, 100)
    for rot in (0.0, 33.0):
        g = MissionFrame(ORIGINS[1], rotation=rot)
        assert np.allclose(wrap(g.heading_of(g.yaw_of(h)) - h), 0.0, atol=1e-12)
    assert np.all((wrap(h) > -np.pi) & (wrap(h) <= np.pi))


def test_nearby_the_ned_about_the_origin_is_the_flat_earth_one():
    f = MissionFrame(ORIGINS[0], "m", 25.0)
    x, y, z = RNG.uniform(-200, 200, 50), RNG.uniform(-200, 200, 50), RNG.uniform(0, 100, 50)
    n, e, d = f.to_ned(x, y, z, ORIGINS[0])
    e0, n0, u0 = f.to_enu(x, y, z)
    assert np.max(np.abs(n - n0)) < 1e-3 and np.max(np.abs(e - e0)) < 1e-3
    assert np.max(np.abs(d + u0)) < 1e-2  # the earth drops ~3 mm over 200 m


def test_east_along_the_tangent_plane_at_the_equator():
    """ENU is the plane touching the ellipsoid at the origin: at the equator, a point e
    metres east lies atan(e / a) of longitude away, sqrt(a^2 + e^2) - a above it."""
    a = 6378137.0  # WGS-84 equatorial radius
    f = MissionFrame(Geodetic(0.0, 10.0, 0.0), "m")
    for e in (100.0, 5000.0, 100e3):
        lat, lon, alt = f.to_geodetic(e, 0.0, 0.0)
        assert lat == pytest.approx(0.0, abs=1e-9)
        assert lon == pytest.approx(10.0 + np.degrees(np.arctan(e / a)), abs=1e-9)
        assert alt == pytest.approx(np.hypot(a, e) - a, abs=1e-3)


def test_bad_units_and_origins_are_named():
    with pytest.raises(ValueError, match="units"):
        MissionFrame(ORIGINS[0], "furlong")
    with pytest.raises(ValueError, match="origin"):
        MissionFrame(Geodetic(91.0, 0.0, 0.0))


def test_a_scenarios_region_places_the_mission_and_says_when_it_cannot():
    from smc import scenario as scenarios
    from smc.frames import of_region

    sc = scenarios.loads(b'name = "a"\n[region]\nunits = "m"\nrotation = 30.0\n'
                         b'origin = { lat = 47.4, lon = 8.5, alt = 400.0 }\n')
    f = of_region(sc.region)
    assert (f.origin, f.units, f.rotation) == (Geodetic(47.4, 8.5, 400.0), "m", 30.0)
    with pytest.raises(ValueError, match=r"\[region\] origin"):
        of_region(scenarios.loads(b'name = "a"\n').region)

"""Shared fixtures: shipped scenarios, the same scenario rescaled and shifted, a Zenoh peer
session, and the reaping of what a test started."""

from __future__ import annotations

import msgspec
import pytest
from processes import kill_left

from smc import scenario


@pytest.fixture
def reap(tmp_path):
    """A list for the test's Popens; after the test, also when it failed, each killed, and
    every process with its folder on the command line (tests/processes.py)."""
    started: list = []
    yield started
    kill_left(tmp_path, started)


@pytest.fixture
def peer_session():
    """A Zenoh peer session of this process on a free loopback port, no scouting: the
    adapter's tests without a router."""
    from smc.runtime import zenoh_bus as zb

    cfg = zb.base_config("peer")
    cfg["listen"] = {"endpoints": ["tcp/127.0.0.1:0"]}
    with zb.open_session(cfg) as s:
        yield s


@pytest.fixture(scope="session")
def bimodal():
    return scenario.load("bimodal")


def rescaled(sc: scenario.Scenario, s: float, dx: float = 0.0, dy: float = 0.0):
    """The same scenario with every length multiplied by s and the origin moved by (dx, dy)."""
    r, v, p = sc.region, sc.vehicles, sc.prior
    rep = msgspec.structs.replace
    region = rep(r, x=(r.x[0] * s + dx, r.x[1] * s + dx), y=(r.y[0] * s + dy, r.y[1] * s + dy),
                 units=f"{r.units}*{s}")
    gaussians = [rep(g, mean=(g.mean[0] * s + dx, g.mean[1] * s + dy),
                     sigma=(g.sigma[0] * s, g.sigma[1] * s)) for g in p.gaussians]
    zones = [rep(z, polygon=[(a * s + dx, b * s + dy) for a, b in z.polygon])
             for z in p.zero_zones]
    start = [rep(q, x=q.x * s + dx, y=q.y * s + dy) for q in v.start]
    vehicles = rep(v, speed=(v.speed[0] * s, v.speed[1] * s),
                   accel=(v.accel[0] * s, v.accel[1] * s),
                   altitude=(v.altitude[0] * s, v.altitude[1] * s),
                   min_vertical_separation=v.min_vertical_separation * s, start=start)
    return rep(sc, region=region, prior=rep(p, gaussians=gaussians, zero_zones=zones),
               vehicles=vehicles)

"""Geodetic origins, rotations and units give the same flown trajectory through the
MAVLink path: the autopilot-bridge and the simulated PX4 (mavlink-sim) coupled in process
by a wire of pymavlink-packed bytes, on one simulated clock; the same commands (mission
frame) flown with the mission placed at two places on the earth, its axes turned, and in
metres instead of feet."""

from __future__ import annotations

from collections import deque

import msgspec
import numpy as np
import pytest
from test_units import BIMODAL_M

from smc import scenario
from smc.messages import TrajectoryCommand
from smc.mission import Mission
from smc.runtime.bus import Keys
from smc.runtime.inproc import Simulation
from smc.runtime.service import Context
from smc_services.autopilot_bridge import AutopilotBridge
from smc_services.mavlink_sim import MavlinkSim
from smc_services.mavlink_sim.link import mavlink

FT = 0.3048
END = 40.0
# MAVLink carries the autopilot's home in degE7 (HOME_POSITION, GPS_GLOBAL_ORIGIN): the
# bridge's idea of the autopilot's origin is off by up to half of 1e-7 degree, 5.6 mm of
# latitude (less of longitude), so the same flight placed elsewhere differs by that much
WIRE = 0.0056 / FT * 2 ** 0.5  # ft, both axes at their worst


class Wire:
    """One direction of a link: what one side's MAVLink writes, the other side reads."""

    def __init__(self):
        self.q: deque[bytes] = deque()

    def write(self, buf) -> None:
        self.q.append(bytes(buf))


class MemoryLink:
    """A MAVLink link over two wires, as the bridge and the simulator use theirs."""

    def __init__(self, tx: Wire, rx: Wire, sysid: int, compid: int):
        self.mav = mavlink.MAVLink(tx, srcSystem=sysid, srcComponent=compid)
        self.sysid, self.target = sysid, (1, 1)
        self._rx, self._dec = rx, mavlink.MAVLink(None)

    def poll(self, limit: int = 200) -> list:
        out: list = []
        while self._rx.q and len(out) < limit:
            out += self._dec.parse_buffer(self._rx.q.popleft()) or []
        return out

    def wait(self, seconds: float) -> None:
        pass

    def close(self) -> None:
        pass


def placed(lat: float, lon: float, rotation: float, metres: bool = False):
    """bimodal (or the same in metres, every default length following the units: the
    file of tests/test_units.py) with its mission frame at (lat, lon), turned."""
    sc = scenario.loads(BIMODAL_M) if metres else scenario.load("bimodal")
    o = scenario.OriginSpec(lat=lat, lon=lon, alt=300.0)
    return msgspec.structs.replace(sc, region=msgspec.structs.replace(
        sc.region, origin=o, rotation=rotation))


def flown(sc, scale: float = 1.0) -> np.ndarray:
    """(t, x, y, z) of the simulated vehicle, in feet, flying the same commands."""
    m = Mission.from_scenario(sc, vehicles=1, duration=END)
    sim = Simulation()
    bus, clock = sim.node()
    up, down = Wire(), Wire()
    px4 = MavlinkSim(m, 0, MemoryLink(down, up, 1, 1), clock=lambda: sim.t)
    bridge = AutopilotBridge(Context(bus, clock, Keys("f"), m, ident=0),
                             link=MemoryLink(up, down, 245, 191))
    bridge.wall = lambda: sim.t  # real time, simulated
    track = []

    def step():
        px4.step()
        s = px4.vehicle.state
        track.append((sim.t, s[0] / scale, s[1] / scale, s[2] / scale))
        sim.schedule(sim.t + 0.01, step)

    station, _ = sim.node()
    for k in range(int(END)):  # a circle of 60 ft about the centre, 8 ft/s, a replan a second
        t = k + 0.25 * np.arange(21)
        h = 0.5 + (8.0 / 60.0) * t
        station_cmd = TrajectoryCommand(
            vehicle=0, seq=k, issued=float(k), t=t.tolist(),
            x=((100 + 60 * np.sin(h)) * scale).tolist(),
            y=((100 - 60 * np.cos(h)) * scale).tolist(), heading=h.tolist(),
            speed=[8.0 * scale] * 21, turn_rate=[8.0 / 60.0] * 21, z=75.0 * scale)
        sim.schedule(float(k), station.publish, bridge.ctx.keys.command(0), station_cmd)
    sim.schedule(0.0, bridge.start)
    sim.schedule(0.0, step)
    sim.run_until(END)
    return np.array(track)


@pytest.fixture(scope="module")
def zurich():
    return flown(placed(47.397742, 8.545594, 0.0))


def test_the_commands_are_flown(zurich):
    late = zurich[zurich[:, 0] > 25.0]  # up, engaged and on the circle
    r = np.hypot(late[:, 1] - 100.0, late[:, 2] - 100.0)
    assert late[:, 3].min() > 60.0 and np.abs(r - 60.0).max() < 5.0


@pytest.mark.parametrize("where", [(-33.86, 151.21, 35.0), (69.65, 18.96, -120.0)])
def test_another_place_on_the_earth_and_turned_axes_fly_the_same(zurich, where):
    other = flown(placed(*where))
    assert other.shape == zurich.shape
    assert np.abs(other[:, 1:] - zurich[:, 1:]).max() < WIRE


def test_metres_fly_the_feet_trajectory_up_to_scale(zurich):
    m = flown(placed(47.397742, 8.545594, 0.0, metres=True), scale=FT)
    assert m.shape == zurich.shape
    assert np.abs(m[:, 1:] - zurich[:, 1:]).max() < 1e-3  # ft: the same place, no wire error

"""`make bench`'s MAVLink line: a TrajectoryCommand published on the bus -> the bridge's
first setpoint for it on the MAVLink wire (median and p99 ms), and the setpoint stream's
rate as the autopilot's socket sees it. A real router and autopilot-bridge process; the
autopilot is this process (pymavlink on UDP: heartbeat, home, a GPS fix, the battery, a
position), so both ends of the measurement read one clock."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from smc import scenario as scenarios  # noqa: E402
from smc.launch import launcher  # noqa: E402
from smc.launch.processes import free_udp_port  # noqa: E402
from smc.launch.station import ZenohStation  # noqa: E402
from smc.messages import TrajectoryCommand  # noqa: E402
from smc.runtime import zenoh_bus as zb  # noqa: E402

mavlink = mavutil.mavlink
LINES = (50.0, 150.0)  # y of the two lines commands alternate between (ft, north of 0)


def bridge_latency(n: int = 200, rate: float = 10.0) -> dict:
    """Commands at `rate` Hz, alternating between two lines 30 m apart: the first setpoint
    on the wire on the new line, after the publish. {median_ms, p99_ms, n, sent,
    stream_hz}: setpoints a second on the wire (the stream, and one at once per command)."""
    sc = launcher.on_the_earth(scenarios.effective(scenarios.load("bimodal"), vehicles=1))
    with TemporaryDirectory() as d:
        d = Path(d)
        (d / "scenario.toml").write_bytes(scenarios.dumps(sc))
        port, udp = launcher.free_port(), free_udp_port()
        endpoint = f"tcp/127.0.0.1:{port}"
        zb.write_config(d / "r.json5", zb.router_config(endpoint))
        zb.write_config(d / "c.json5", zb.client_config(endpoint))
        procs = [subprocess.Popen([sys.executable, "-m", "smc.launch.router", "--config",
                                   str(d / "r.json5")], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)]
        autopilot = _Autopilot(f"udpout:127.0.0.1:{udp}", sc.region.origin)
        station = None
        try:
            launcher.wait_port(port, launcher.Proc("router", "router", 0, procs[0], d / "x"))
            with open(d / "bridge.log", "wb") as log:
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "smc_services.autopilot_bridge", "--scenario",
                     str(d / "scenario.toml"), "--zenoh", str(d / "c.json5"), "--id", "0",
                     "--mission", "bench", "--mavlink", f"udpin://127.0.0.1:{udp}"],
                    stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
            station = ZenohStation(zb.load_config(d / "c.json5"), "bench")
            token = {station.keys.alive("autopilot-bridge", 0)}
            deadline = time.monotonic() + 60
            while station.missing(token):
                if time.monotonic() > deadline or procs[1].poll() is not None:
                    raise RuntimeError(f"the bridge did not come up; see {d / 'bridge.log'}")
                time.sleep(0.05)
            station.start_mission(1.0, 120.0)
            time.sleep(3.0 + 0.5)  # the lead, then setpoints streamed for offboard
            lat, t0, k0 = [], time.time(), len(autopilot.setpoints)
            for k in range(n):
                line = LINES[k % 2]
                now = station.mission_time()
                t = [now + 0.5 * i for i in range(11)]
                cmd = TrajectoryCommand(vehicle=0, seq=k, issued=now, t=t,
                                        x=[40.0 + 8.0 * 0.5 * i for i in range(11)],
                                        y=[line] * 11, heading=[0.0] * 11, speed=[8.0] * 11,
                                        turn_rate=[0.0] * 11, z=75.0)
                since, sent = len(autopilot.setpoints), time.time()
                station.bus.publish(station.keys.command(0), cmd)
                got = autopilot.first_on(line, since, timeout=1.0 / rate)
                if got is not None:
                    lat.append((got - sent) * 1e3)
                time.sleep(max(0.0, 1.0 / rate - (time.time() - sent)))
            wall = time.time() - t0
            stream = (len(autopilot.setpoints) - k0) / wall
        finally:
            if station is not None:
                station.close()
            autopilot.close()
            for p in reversed(procs):
                p.terminate()
                p.wait(timeout=15)
    lat = np.array(lat)
    return {"n": len(lat), "sent": n, "median_ms": float(np.median(lat)),
            "p99_ms": float(np.percentile(lat, 99)), "stream_hz": stream}


class _Autopilot:
    """Just enough of a PX4 for the bridge to arm: armed in OFFBOARD, at its home (the
    mission's origin), a 3D fix, a full battery; every setpoint it hears, timestamped."""

    def __init__(self, url: str, origin):
        self.conn = mavutil.mavlink_connection(url, source_system=1, source_component=1)
        self.origin = origin
        self.setpoints: list[tuple[float, float]] = []  # (arrival, north m)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=f, daemon=True)
                         for f in (self._talk, self._listen)]
        for th in self._threads:
            th.start()

    def first_on(self, line_ft: float, since: int, timeout: float) -> float | None:
        """Arrival of the first setpoint from index `since` on, on the line y = line_ft."""
        want = 0.3048 * line_ft
        deadline = time.time() + timeout
        while time.time() < deadline:
            with self._lock:
                new = self.setpoints[since:]
            for t, north in new:
                if abs(north - want) < 5.0:
                    return t
            since += len(new)
            time.sleep(0.0002)
        return None

    def _talk(self) -> None:
        mav, o = self.conn.mav, self.origin
        lat, lon, alt = int(o.lat * 1e7), int(o.lon * 1e7), int(o.alt * 1e3)
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        k = 0
        while not self._stop.is_set():
            if k % 10 == 0:
                mav.heartbeat_send(mavlink.MAV_TYPE_HELICOPTER, mavlink.MAV_AUTOPILOT_PX4,
                                   base, 6 << 16, mavlink.MAV_STATE_ACTIVE)
                mav.home_position_send(lat, lon, alt, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
                mav.gps_raw_int_send(0, 3, lat, lon, alt, 100, 100, 0, 0, 12)
                mav.sys_status_send(0, 0, 0, 500, 12000, 100, 90, 0, 0, 0, 0, 0, 0)
            mav.local_position_ned_send(k * 100, 6.0, 12.0, -23.0, 2.4, 0.0, 0.0)
            mav.attitude_send(k * 100, 0.0, 0.0, 1.57, 0.0, 0.0, 0.0)
            k += 1
            self._stop.wait(0.1)

    def _listen(self) -> None:
        while not self._stop.is_set():
            msg = self.conn.recv_match(type="SET_POSITION_TARGET_LOCAL_NED", blocking=True,
                                       timeout=0.05)
            if msg is not None:
                with self._lock:
                    self.setpoints.append((time.time(), msg.x))

    def close(self) -> None:
        self._stop.set()
        for th in self._threads:
            th.join(timeout=2)
        self.conn.close()

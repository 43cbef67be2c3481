"""The simulator's MAVLink 2 link (pymavlink): a URL as pymavlink spells it (`udpout:HOST:PORT`,
as PX4 SITL sends to a ground station listening there, `udpin:HOST:PORT`, `tcpin:`, `tcp:`)
or as MAVSDK does (`udpin://`, `udpout://`, `tcp://`, `udp://` for listening); messages read
without blocking, a wait for the next datagram, what is sent stamped as autopilot 1 of the
vehicle's system."""

from __future__ import annotations

import os
import re
import select
import time

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2

from pymavlink import mavutil  # noqa: E402

mavutil.set_dialect("common")
mavlink = mavutil.mavlink

COMPONENT = mavlink.MAV_COMP_ID_AUTOPILOT1
_SCHEMES = {"udpin": "udpin", "udpout": "udpout", "udp": "udpin", "tcpin": "tcpin",
            "tcp": "tcp"}
_HOSTPORT = re.compile(r"^(?P<host>[A-Za-z0-9.\-]*):(?P<port>\d{1,5})$")


def device(url: str) -> str:
    """pymavlink's device string for a URL, e.g. 'udpout:127.0.0.1:14540' for
    'udpout://127.0.0.1:14540' or itself; ValueError naming what is wrong otherwise."""
    scheme, sep, rest = url.partition(":")
    rest = rest.removeprefix("//")
    m = _HOSTPORT.match(rest)
    if not sep or scheme not in _SCHEMES or m is None or not 0 < int(m["port"]) < 65536:
        raise ValueError(f"--mavlink {url!r}: expected udpin:HOST:PORT, udpout:HOST:PORT, "
                         f"tcpin:HOST:PORT or tcp:HOST:PORT (or MAVSDK's udpin://HOST:PORT)")
    host = m["host"] or "0.0.0.0"
    return f"{_SCHEMES[scheme]}:{host}:{m['port']}"


class Link:
    """One MAVLink connection, speaking as component 1 (the autopilot) of system `sysid`."""

    def __init__(self, url: str, sysid: int):
        self.conn = mavutil.mavlink_connection(device(url), source_system=sysid,
                                               source_component=COMPONENT)
        self.mav = self.conn.mav
        self.sysid = sysid

    def poll(self, limit: int = 100) -> list:
        """Messages waiting (at most `limit`), without blocking. Bytes that are no message
        come as BAD_DATA, for the caller to count."""
        out = []
        for _ in range(limit):
            try:
                msg = self.conn.recv_match(blocking=False)
            except (OSError, ValueError, mavlink.MAVError):  # garbled, refused datagram
                out.append(None)
                continue
            if msg is None:
                break
            out.append(msg)
        return out

    def wait(self, seconds: float) -> None:
        """Until a datagram may be waiting, or `seconds` have passed."""
        if seconds <= 0:
            return
        sock = getattr(self.conn, "port", None)
        try:
            select.select([sock], [], [], seconds)
        except (TypeError, ValueError, OSError):  # no socket to wait on (yet)
            time.sleep(seconds)

    def close(self) -> None:
        self.conn.close()

"""The MAVLink link to one autopilot (pymavlink, MAVLink 2): a URL as MAVSDK or pymavlink
spell it, opened as pymavlink opens it; messages read without blocking."""

from __future__ import annotations

import os
import re

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink is imported: MAVLink 2

from pymavlink import mavutil  # noqa: E402

SCHEMES = ("udpin", "udpout", "tcp", "tcpin", "serial")
_HOSTPORT = re.compile(r"^[A-Za-z0-9.\-\[\]:]*:\d{1,5}$")


def pymavlink_device(url: str) -> tuple[str, int | None]:
    """('udpin:0.0.0.0:14540', None) or ('/dev/ttyUSB0', 57600) from 'udpin://0.0.0.0:14540',
    'udpin:0.0.0.0:14540', 'udpout://HOST:PORT', 'tcp://HOST:PORT', 'serial:///dev/X:BAUD'.
    ValueError naming what is wrong otherwise."""
    scheme, sep, rest = url.partition(":")
    if not sep or scheme not in SCHEMES:
        raise ValueError(f"--mavlink {url!r}: expected one of "
                         f"{', '.join(s + '://...' for s in SCHEMES)}")
    rest = rest.removeprefix("//")
    if scheme == "serial":
        path, _, baud = rest.rpartition(":")
        if not path.startswith("/") or not baud.isdigit():
            raise ValueError(f"--mavlink {url!r}: expected serial:///dev/NAME:BAUD")
        return path, int(baud)
    if not _HOSTPORT.match(rest) or not 0 < int(rest.rpartition(":")[2]) < 65536:
        raise ValueError(f"--mavlink {url!r}: expected {scheme}://HOST:PORT")
    return f"{scheme}:{rest}", None


class Link:
    """One MAVLink connection; we speak as a companion computer of system `sysid`."""

    def __init__(self, url: str, sysid: int = 245, compid: int = 191):
        device, baud = pymavlink_device(url)
        kw = {"baud": baud} if baud else {}
        try:
            self.conn = mavutil.mavlink_connection(device, source_system=sysid,
                                                   source_component=compid, **kw)
        except OSError as e:  # a port in use, no such serial device, a host unknown
            raise ValueError(f"--mavlink {url!r}: cannot open it: {e.strerror or e}") \
                from None
        self.mav = self.conn.mav
        self.target = (1, 1)  # the autopilot's system and component, from its heartbeat

    def poll(self, limit: int = 200):
        """Messages waiting (at most `limit`), without blocking; bad bytes are skipped."""
        out = []
        for _ in range(limit):
            try:
                msg = self.conn.recv_match(blocking=False)
            except (OSError, ValueError):  # a garbled frame or a refused datagram
                continue
            if msg is None:
                break
            if msg.get_type() != "BAD_DATA":
                out.append(msg)
        return out

    def close(self) -> None:
        self.conn.close()

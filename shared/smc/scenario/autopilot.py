"""The [autopilot] section of a scenario: a real (or simulated) autopilot behind the
autopilot-bridge, over MAVLink."""

from __future__ import annotations

import math
from typing import Literal

from smc.scenario.sections import _Spec


class AutopilotSpec(_Spec):
    """A real autopilot behind the autopilot-bridge (MAVLink): its flavour, the setpoint
    stream, and the pre-flight checks the bridge makes before it arms."""

    flavour: Literal["px4", "ardupilot"] = "px4"  # PX4 offboard or ArduPilot guided
    setpoint_rate: float = 20.0  # Hz of SET_POSITION_TARGET_LOCAL_NED (PX4 needs > 2)
    stream_before_engage: float = 1.5  # s of setpoints before asking for offboard (> 1)
    battery_min: float = 30.0  # % remaining below which it does not arm
    gps_fix_min: int = 3  # GPS_RAW_INT fix_type: 3 = 3D fix
    heartbeat_timeout: float = 3.0  # s without a HEARTBEAT: the link is lost
    connect_timeout: float = 30.0  # s the bridge waits for its autopilot before it is ready
    system_id: int = 245  # ours on the link (a companion computer's)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.setpoint_rate) and 10 <= self.setpoint_rate <= 200):
            raise ValueError(f"setpoint_rate: expected 10..200 Hz, got {self.setpoint_rate}")
        if not (math.isfinite(self.stream_before_engage) and self.stream_before_engage > 1):
            raise ValueError("stream_before_engage: expected more than 1 s (PX4 needs it)")
        if not 0 <= self.battery_min <= 100:
            raise ValueError(f"battery_min: expected a percentage, got {self.battery_min}")
        if not 0 <= self.gps_fix_min <= 6:
            raise ValueError(f"gps_fix_min: expected a fix type 0..6, got {self.gps_fix_min}")
        for name in ("heartbeat_timeout", "connect_timeout"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name}: expected a positive time")
        if not 1 <= self.system_id <= 255:
            raise ValueError(f"system_id: expected 1..255, got {self.system_id}")

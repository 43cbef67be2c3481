"""What differs between autopilots: how a mode is named in HEARTBEAT.custom_mode, how to
ask for one (MAV_CMD_DO_SET_MODE), and which of our modes (messages.Mode) each is.

PX4 (px4_custom_mode.h): custom_mode = main << 16 | sub << 24; OFFBOARD is main mode 6,
AUTO (4) has sub modes READY 1, TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6.
ArduPilot Copter: custom_mode is the mode number; GUIDED 4, LOITER 5, RTL 6, LAND 9; in
GUIDED it follows position targets only once airborne (MAV_CMD_NAV_TAKEOFF after arming).
"""

from __future__ import annotations

from dataclasses import dataclass

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

PX4_MAIN = {"manual": 1, "altctl": 2, "posctl": 3, "auto": 4, "acro": 5, "offboard": 6,
            "stabilized": 7}
PX4_AUTO_SUB = {"ready": 1, "takeoff": 2, "loiter": 3, "mission": 4, "rtl": 5, "land": 6}
ARDUPILOT = {"stabilize": 0, "auto": 3, "guided": 4, "loiter": 5, "rtl": 6, "land": 9}


@dataclass(frozen=True)
class Flavour:
    name: str
    guided: str  # the mode that follows our setpoints
    hold: str  # where it is told to wait
    rtl: str  # home and land
    takeoff_first: bool = False  # armed on the ground, it must be told to take off

    def mode_name(self, custom_mode: int) -> str:
        """'offboard', 'auto.loiter', 'guided', ...; 'unknown(N)' for what we do not know."""
        if self.name == "px4":
            main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
            name = next((k for k, v in PX4_MAIN.items() if v == main), None)
            if name == "auto":
                sub_name = next((k for k, v in PX4_AUTO_SUB.items() if v == sub), None)
                return f"auto.{sub_name}" if sub_name else f"auto.unknown({sub})"
            return name or f"unknown({custom_mode})"
        return next((k for k, v in ARDUPILOT.items() if v == custom_mode),
                    f"unknown({custom_mode})")

    def set_mode_params(self, mode: str) -> tuple[float, float, float]:
        """param1..3 of MAV_CMD_DO_SET_MODE for one of our mode names."""
        if self.name == "px4":
            main, _, sub = mode.partition(".")
            return (MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(PX4_MAIN[main]),
                    float(PX4_AUTO_SUB[sub]) if sub else 0.0)
        return MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, float(ARDUPILOT[mode]), 0.0

    def our_mode(self, mode: str, armed: bool) -> str:
        """The vehicle's mode in VehicleState terms (messages.Mode)."""
        if not armed:
            return "waiting"
        if mode == self.guided:
            return "tracking"
        if mode == self.rtl:
            return "rtl"
        if mode in ("auto.land", "land"):
            return "landing"
        return "loiter"  # hold, position control, or anything else the autopilot flies


FLAVOURS = {"px4": Flavour("px4", "offboard", "auto.loiter", "auto.rtl"),
            "ardupilot": Flavour("ardupilot", "guided", "loiter", "rtl", takeoff_first=True)}

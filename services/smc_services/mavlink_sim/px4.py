"""PX4's face on MAVLink: its flight modes as HEARTBEAT.custom_mode carries them (PX4's
px4_custom_mode union: 16 reserved bits, main mode in bits 16-23, sub mode in 24-31), the
base-mode flags, the vehicle type by airframe and the version it reports."""

from __future__ import annotations

from dataclasses import dataclass

from smc_services.mavlink_sim.link import mavlink

# main modes
MANUAL, ALTCTL, POSCTL, AUTO, ACRO, OFFBOARD, STABILIZED, RATTITUDE = range(1, 9)
# sub modes of AUTO
READY, TAKEOFF, LOITER, MISSION, RTL, LAND = range(1, 7)

MAV_TYPE = {"helicopter": mavlink.MAV_TYPE_HELICOPTER,
            "fixed-wing": mavlink.MAV_TYPE_FIXED_WING}

# PX4 v1.15.0, an official release: major << 24 | minor << 16 | patch << 8 | type
FLIGHT_SW_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | 255
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)


@dataclass(frozen=True)
class Mode:
    """A PX4 flight mode: main mode and (for AUTO) sub mode."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    @classmethod
    def of(cls, custom_mode: int) -> Mode:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return cls(main, sub if main == AUTO else 0)

    @property
    def name(self) -> str:
        if self.main == AUTO:
            return _AUTO_NAMES.get(self.sub, f"AUTO.{self.sub}")
        return _MAIN_NAMES.get(self.main, f"mode {self.main}")

    def __str__(self) -> str:
        return self.name


HOLD = Mode(AUTO, LOITER)
TAKING_OFF = Mode(AUTO, TAKEOFF)
LANDING = Mode(AUTO, LAND)
RETURNING = Mode(AUTO, RTL)
OFFBOARD_MODE = Mode(OFFBOARD)

_MAIN_NAMES = {MANUAL: "MANUAL", ALTCTL: "ALTCTL", POSCTL: "POSCTL", ACRO: "ACRO",
               OFFBOARD: "OFFBOARD", STABILIZED: "STABILIZED", RATTITUDE: "RATTITUDE"}
_AUTO_NAMES = {READY: "AUTO.READY", TAKEOFF: "AUTO.TAKEOFF", LOITER: "AUTO.LOITER (Hold)",
               MISSION: "AUTO.MISSION", RTL: "AUTO.RTL (Return)", LAND: "AUTO.LAND"}


def base_mode(mode: Mode, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 fills it: custom mode enabled always, armed when armed,
    stabilised in every mode flown here, auto and guided in AUTO and OFFBOARD."""
    flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    if armed:
        flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    if mode.main in (AUTO, OFFBOARD):
        flags |= mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    return flags

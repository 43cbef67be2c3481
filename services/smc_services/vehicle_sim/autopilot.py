"""vehicle-sim's flight model is the core's `smc.autopilot`, shared with the MAVLink
simulator (smc_services.mavlink_sim); vehicle-sim imports it from here."""

from smc.autopilot import (  # noqa: F401
    AX,
    AY,
    GOTO,
    GX,
    GY,
    HEADING,
    HOLD_VELOCITY,
    STATE_SIZE,
    TRACK,
    VX,
    VY,
    VZ,
    X,
    Y,
    Z,
    command_reference,
    fly,
    params_vector,
)

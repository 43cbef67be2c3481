"""The smc-search services, one package each: vehicle_sim, atr_sensor, fusion, coordinator,
recorder. Each is runnable alone (`smc service NAME ...`, `python -m smc_services.NAME` or
its own console entry point); smc.runtime.roles lists them."""

from __future__ import annotations


def registry() -> dict:
    """Role name -> Service class, for every service role of smc.runtime.roles."""
    from smc.runtime import roles
    from smc_services.atr_sensor import AtrSensor
    from smc_services.coordinator import Coordinator
    from smc_services.fusion import Fusion
    from smc_services.recorder import Recorder
    from smc_services.vehicle_sim import VehicleSim

    classes = {cls.role: cls for cls in (VehicleSim, AtrSensor, Fusion, Coordinator, Recorder)}
    return {name: classes[name] for name in roles.SERVICES}  # in the table's order

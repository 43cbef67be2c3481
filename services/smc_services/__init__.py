"""The smc-search services, one package each: vehicle_sim, atr_sensor, fusion, coordinator,
recorder. Each is runnable alone (`smc service NAME ...` or its own console entry point)."""

from __future__ import annotations


def registry() -> dict:
    """Role name -> Service class."""
    from smc_services.atr_sensor import AtrSensor
    from smc_services.coordinator import Coordinator
    from smc_services.fusion import Fusion
    from smc_services.recorder import Recorder
    from smc_services.vehicle_sim import VehicleSim

    return {cls.role: cls for cls in (VehicleSim, AtrSensor, Fusion, Coordinator, Recorder)}

"""The smc-search services, one package each: vehicle_sim (or autopilot_bridge, to a real
autopilot over MAVLink), atr_sensor, fusion, coordinator, recorder; and mavlink_sim, no
service of the bus but a simulated PX4 for the bridge to fly; viewer, the live view in
Foxglove, started when asked for. Each is runnable alone
(`smc service NAME ...`, `python -m smc_services.NAME` or its own console entry point);
smc.runtime.roles lists them."""

from __future__ import annotations


def service_class(name: str) -> type:
    """The Service class of a service role of smc.runtime.roles, its module imported only
    now (a mission imports what it runs: the bridge's pymavlink is not the simulator's)."""
    import importlib

    from smc.runtime import roles
    from smc.runtime.service import Service

    module = roles.role(name).module
    if module is None:
        raise ValueError(f"role {name!r} is no service")
    found = [v for v in vars(importlib.import_module(module)).values()
             if isinstance(v, type) and issubclass(v, Service) and v.role == name]
    if len(found) != 1:
        raise LookupError(f"{module}: expected one Service with role {name!r}")
    return found[0]

"""Per-key rate limits the mission's router enforces on what each peer sends: Zenoh's
downsampling interceptor, in the router's Rust, one limiter per (link, key), before any
service sees a sample. A flood on a vehicle's state key from one peer then costs the
router's ingress alone; the real publisher, on its own link, keeps its full rate.

Only keys whose one publisher sends one sample a period are limited (states, true poses,
commands, status, health): a limiter drops a sample that follows the last it passed by
less than 1/freq, so keys with legitimate bursts (a sensor's delayed look sent beside a
new one, fusion's beliefs after several looks) are left to their subscribers' mailboxes.
"""

from __future__ import annotations

from smc.runtime import roles
from smc.runtime.bus import Keys
from smc.runtime.health import HEALTH_PERIOD

# How far above its publisher's nominal rate a key may run before the router drops: a
# publisher's loop that ran late and caught up sends two samples a tenth of a period apart.
HEADROOM = 10.0


def nominal_rates(sc, keys: Keys, n_vehicles: int, autopilot: str = "sim") \
        -> dict[str, float]:
    """Hz of mission time at which each limited key is published (its one publisher)."""
    state_hz = sc.vehicle_sim.state_rate
    replan_hz = 1.0 / sc.mission.replan_period
    rates: dict[str, float] = {keys.status(): replan_hz}
    for i in range(n_vehicles):
        rates[keys.state(i)] = rates[keys.truth(i)] = state_hz
        rates[keys.command(i)] = replan_hz
    for role, ident in roles.services(n_vehicles, autopilot, roles.OPTIONAL):
        rates[keys.health(role, ident)] = 1.0 / HEALTH_PERIOD
    return rates


def downsampling(sc, keys: Keys, n_vehicles: int, speed: float,
                 autopilot: str = "sim") -> list[dict]:
    """The router's `downsampling` config: ingress puts on each limited key at most
    HEADROOM x its nominal rate in wall time at this mission's `speed`."""
    if not speed > 0:
        raise ValueError(f"speed: expected a positive factor, got {speed}")
    rules = [{"key_expr": key, "freq": round(hz * speed * HEADROOM, 6)}
             for key, hz in nominal_rates(sc, keys, n_vehicles, autopilot).items()]
    return [{"id": "per-key-rates", "flows": ["ingress"], "messages": ["put"],
             "rules": rules}]

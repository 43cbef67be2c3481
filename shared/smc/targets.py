"""Ground truth and the ATR error model (sec. IV, "ATR algorithm abstraction").

The truth lives only in the scenario and in the simulated sensor: targets drawn uniformly
in the region from the seed (or listed), the terrain's detection probability, and a look's
detections: each target in the footprint is detected with p_d(place), its position
measured with Gaussian noise Q_s, its class reported right with p_class_correct; false
alarms arrive at a Poisson rate per look, uniform in the footprint.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from smc.domain import Region


@dataclass(frozen=True)
class Target:
    x: float
    y: float
    adversarial: bool


def ground_truth(scenario, region: Region, seed: int) -> list[Target]:
    """The mission's targets: listed in the scenario, or drawn from the seed."""
    ts = scenario.targets
    if ts.positions:
        return [Target(p.x, p.y, p.adversarial) for p in ts.positions]
    rng = np.random.default_rng([seed, 0x7A5])
    x = rng.uniform(region.x_min, region.x_max, ts.count)
    y = rng.uniform(region.y_min, region.y_max, ts.count)
    adv = np.zeros(ts.count, dtype=bool)
    adv[rng.permutation(ts.count)[: ts.adversarial]] = True
    return [Target(float(a), float(b), bool(c)) for a, b, c in zip(x, y, adv, strict=True)]


def detection_probability(sensor) -> Callable[[float, float], float]:
    """p_d(x, y): the sensor's p_detect, or a zone's where the terrain says otherwise
    (the last zone listed wins where zones overlap)."""
    zones = []
    if sensor.p_detect_zones:
        from matplotlib.path import Path  # imports matplotlib (~0.3 s): only where zones are

        zones = [(Path(np.asarray(z.polygon, float)), z.p_detect)
                 for z in sensor.p_detect_zones]
    base = sensor.p_detect

    def p_d(x: float, y: float) -> float:
        p = base
        for path, pz in zones:
            if path.contains_point((x, y)):
                p = pz
        return p

    return p_d


def look_detections(rng: np.random.Generator, cx: float, cy: float, radius: float,
                    targets: list[Target], p_d, sensor) -> list[tuple[float, float, bool]]:
    """What the ATR reports for one look centred at (cx, cy): [(x, y, adversarial)]."""
    out = []
    s = sensor.position_noise
    for t in targets:
        if (t.x - cx) ** 2 + (t.y - cy) ** 2 > radius * radius:
            continue
        if rng.random() >= p_d(t.x, t.y):
            continue
        nx, ny = rng.standard_normal(2)
        right = rng.random() < sensor.p_class_correct
        out.append((t.x + s * nx, t.y + s * ny, t.adversarial if right else not t.adversarial))
    for _ in range(rng.poisson(sensor.false_alarm_rate)):
        r = radius * np.sqrt(rng.random())
        a = 2 * np.pi * rng.random()
        out.append((cx + r * np.cos(a), cy + r * np.sin(a), bool(rng.random() < 0.5)))
    return [(float(x), float(y), bool(c)) for x, y, c in out]

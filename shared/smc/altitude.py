"""Altitude layers Z_d (eq. 33): each vehicle flies its own constant altitude for collision
avoidance, spread over a band with at least a minimum vertical separation."""

from __future__ import annotations

import math

import numpy as np


def layer_count(band: tuple[float, float], min_separation: float) -> int:
    """How many layers fit in the band at the minimum separation."""
    lo, hi = band
    if min_separation <= 0:
        raise ValueError("min_separation must be positive")
    return int(math.floor((hi - lo) / min_separation + 1e-9)) + 1


def assign_layers(n: int, band: tuple[float, float], min_separation: float) -> np.ndarray:
    """Z_d of n vehicles: evenly spread over the band (as far apart as it allows).

    With more vehicles than layers fit, the layers are reused in turn (vehicle i on layer
    i mod n_layers); callers can see that by comparing with `layer_count`.
    """
    lo, hi = band
    if hi < lo:
        raise ValueError("altitude band must satisfy min <= max")
    n_layers = min(n, layer_count(band, min_separation))
    if n_layers <= 1:
        levels = np.array([0.5 * (lo + hi)])
    else:
        levels = np.linspace(lo, hi, n_layers)
    return levels[np.arange(n) % n_layers]

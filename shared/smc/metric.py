"""The coverage metric phi (eq. 2-3) and the potential Phi (eq. 7)."""

from __future__ import annotations

import numpy as np


def phi(S: np.ndarray, vehicle_time: float, Lambda: np.ndarray) -> float:
    """phi(t) = sqrt(sum_k Lambda_k |s_k|^2) with s_k = S_k / (N t) (eq. 2-3, 8).

    `vehicle_time` is N t, or more generally the integral of the number of live
    vehicles over time, so that vehicles joining or leaving keep C_t a distribution.
    """
    if vehicle_time <= 0:
        return float("nan")
    s = S / vehicle_time
    return float(np.sqrt(np.sum(Lambda * s * s)))


def phi_from_coefficients(c: np.ndarray, mu: np.ndarray, Lambda: np.ndarray) -> float:
    """phi from the coefficients of the coverage distribution c_k and of the prior mu_k (eq. 2)."""
    s = c - mu
    return float(np.sqrt(np.sum(Lambda * s * s)))


def potential(S: np.ndarray, Lambda: np.ndarray) -> float:
    """Phi(t) = 1/2 sum_k Lambda_k S_k^2 = 1/2 N^2 t^2 phi^2 (eq. 7)."""
    return 0.5 * float(np.sum(Lambda * S * S))

"""The files a mission leaves behind: trajectory.csv, metric.csv and prior.npz.

Plain CSV with fixed headers so that any tool (pandas, a spreadsheet, gnuplot) reads them;
the layouts are part of the command-line interface and tested as such.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TRAJECTORY_HEADER = "t,vehicle,x,y,z,heading,speed,turn_rate"
METRIC_HEADER = "t,phi"


def write_tracks(path: Path, by_vehicle: dict[int, np.ndarray]) -> None:
    """trajectory.csv (and commands.csv): per vehicle an array (n, 7) of t, x, y, z,
    heading, speed, turn rate; one row per vehicle per sample, sorted by t then vehicle."""
    rows = [np.column_stack([a[:, 0], np.full(len(a), v), a[:, 1:]])
            for v, a in by_vehicle.items()]
    table = np.concatenate(rows) if rows else np.zeros((0, 8))
    table = table[np.lexsort((table[:, 1], table[:, 0]))]
    fmt = ["%.3f", "%d"] + ["%.6g"] * 6
    np.savetxt(path, table, fmt=fmt, delimiter=",", header=TRAJECTORY_HEADER, comments="")


def write_metric(path: Path, t, phi) -> None:
    np.savetxt(path, np.column_stack([t, phi]), fmt=["%.3f", "%.8g"], delimiter=",",
               header=METRIC_HEADER, comments="")


def write_prior(path: Path, grid, density) -> None:
    """Cell edges and the density (nx, ny) indexed [ix, iy]."""
    np.savez(path, x_edges=grid.x_edges, y_edges=grid.y_edges, density=np.asarray(density))


def read_trajectory(path: Path) -> dict[str, np.ndarray]:
    """trajectory.csv back into arrays of shape (n, N), plus t (n,)."""
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    vehicle = data[:, 1].astype(int)
    N = vehicle.max() + 1
    out = {"t": data[::N, 0]}
    for i, name in enumerate(TRAJECTORY_HEADER.split(",")[2:], start=2):
        out[name] = data[:, i].reshape(-1, N)
    return out

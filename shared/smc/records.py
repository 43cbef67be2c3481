"""The files a mission leaves behind: trajectory.csv, metric.csv, prior.npz, and the names
of the mission log's segments.

Plain CSV with fixed headers so that any tool (pandas, a spreadsheet, gnuplot) reads them;
the layouts are part of the command-line interface and tested as such.
"""

from __future__ import annotations

import glob
from pathlib import Path

import numpy as np

TRAJECTORY_HEADER = "t,vehicle,x,y,z,heading,speed,turn_rate"
METRIC_HEADER = "t,phi"


def write_trajectory(path: Path, t, x, y, z, heading, speed, turn_rate) -> None:
    """One row per vehicle per sample: arrays (n, N) and t (n,), sorted by t then vehicle."""
    n, N = np.shape(x)
    cols = [
        np.repeat(np.asarray(t, float), N), np.tile(np.arange(N), n),
        *(np.asarray(a, float).ravel() for a in (x, y, z, heading, speed, turn_rate)),
    ]
    table = np.column_stack(cols)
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


# -- the mission log's segments ---------------------------------------------------------------
def log_segments(path) -> list[Path]:
    """The segments of a mission log, in order: LOG.mcap, then LOG.1.mcap, LOG.2.mcap, ...
    (a recorder restarted during a mission writes a new segment, never over the last)."""
    p = Path(path)
    stem, suffix = _stem_suffix(p)
    numbered = []
    for q in p.parent.glob(f"{glob.escape(stem)}.*{glob.escape(suffix)}"):
        middle = q.name[len(stem) + 1:len(q.name) - len(suffix)]
        if middle.isdigit():
            numbered.append((int(middle), q))
    return ([p] if p.is_file() else []) + [q for _, q in sorted(numbered)]


def next_segment(path) -> Path:
    """Where a recorder asked to write `path` writes: `path` if no segment of it exists,
    else the segment after the last one."""
    p = Path(path)
    segments = log_segments(p)
    if not segments:
        return p
    stem, suffix = _stem_suffix(p)
    last = segments[-1].name[len(stem) + 1:len(segments[-1].name) - len(suffix)]
    return p.with_name(f"{stem}.{int(last) + 1 if last.isdigit() else 1}{suffix}")


def _stem_suffix(p: Path) -> tuple[str, str]:
    return (p.stem, p.suffix) if p.suffix else (p.name, "")

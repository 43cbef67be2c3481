"""Figures of a mission: trajectories over the prior (paper Fig. 6-7) and phi(t) log-log."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402


def trajectory_figure(path: Path, grid, density, x, y, zones=(), title: str = "",
                      units: str = "") -> None:
    """Trajectories (n, N) over the prior density, the region outlined, zones hatched."""
    fig, ax = plt.subplots(figsize=(7, 6.2), layout="constrained")
    r = grid.region
    density = np.asarray(density, float)
    mesh = ax.pcolormesh(grid.x_edges, grid.y_edges, density.T, cmap="Greens", shading="flat",
                         vmin=0.0, vmax=1.6 * density.max(), alpha=0.85)
    fig.colorbar(mesh, ax=ax, shrink=0.8, label="prior density (normalised)")
    for poly in zones:
        ax.add_patch(Polygon(poly, closed=True, facecolor="0.6", edgecolor="0.3", alpha=0.7,
                             hatch="//"))
    colours = plt.get_cmap("tab10")
    for j in range(np.shape(x)[1]):
        c = colours(j % 10)
        ax.plot(x[:, j], y[:, j], lw=0.8, color=c, label=f"vehicle {j}")
        ax.plot(x[0, j], y[0, j], "o", color=c, ms=6, mec="k")
        ax.plot(x[-1, j], y[-1, j], "s", color=c, ms=6, mec="k")
    ax.add_patch(Rectangle((r.x_min, r.y_min), r.width, r.height, fill=False, lw=2,
                           edgecolor="tab:green"))
    pad = 0.08 * max(r.width, r.height)
    ax.set_xlim(min(r.x_min, np.min(x)) - pad, max(r.x_max, np.max(x)) + pad)
    ax.set_ylim(min(r.y_min, np.min(y)) - pad, max(r.y_max, np.max(y)) + pad)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x [{units}]" if units else "x")
    ax.set_ylabel(f"y [{units}]" if units else "y")
    ax.set_title(title or "SMC trajectories (o start, \u25a1 end)")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def metric_figure(path: Path, t, phi, title: str = "") -> None:
    """phi(t) on log-log axes, with a t^-1 reference line (the ideal ergodic decay)."""
    t = np.asarray(t, float)
    phi = np.asarray(phi, float)
    ok = (t > 0) & np.isfinite(phi) & (phi > 0)
    fig, ax = plt.subplots(figsize=(6.5, 4.5), layout="constrained")
    ax.loglog(t[ok], phi[ok], lw=1.5, label="phi(t)")
    if ok.sum() > 2:
        t0, p0 = t[ok][len(t[ok]) // 10], phi[ok][len(t[ok]) // 10]
        tt = np.array([t0, t[ok][-1]])
        ax.loglog(tt, p0 * t0 / tt, "k--", lw=0.8, label="~ 1/t")
    ax.set_xlabel("mission time t [s]")
    ax.set_ylabel("coverage metric phi")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(title or "Coverage metric (eq. 2)")
    ax.legend()
    fig.savefig(path, dpi=120)
    plt.close(fig)

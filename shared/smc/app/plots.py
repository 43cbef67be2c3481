"""Figures of a mission: trajectories over the prior (paper Fig. 6-7) and phi(t) log-log."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon, Rectangle  # noqa: E402


def trajectory_figure(path: Path, grid, density, paths, zones=(), title: str = "",
                      units: str = "", labels=None, fence=None) -> None:
    """Trajectories [(x, y), ...] over the prior density, the region outlined, zones hatched,
    the geofence (a polygon, if any) dashed."""
    fig, ax = plt.subplots(figsize=(7, 6.2))
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.08, top=0.94)
    r = grid.region
    density = np.asarray(density, float)
    mesh = ax.pcolormesh(grid.x_edges, grid.y_edges, density.T, cmap="Greens", shading="flat",
                         vmin=0.0, vmax=1.6 * density.max(), alpha=0.85)
    fig.colorbar(mesh, ax=ax, shrink=0.8, pad=0.02, label="prior density (normalised)")
    for poly in zones:
        ax.add_patch(Polygon(poly, closed=True, facecolor="0.6", edgecolor="0.3", alpha=0.7,
                             hatch="//"))
    colours = plt.get_cmap("tab10")
    labels = list(range(len(paths))) if labels is None else list(labels)
    xs = [r.x_min, r.x_max]
    ys = [r.y_min, r.y_max]
    for j, (x, y) in enumerate(paths):
        if len(x) == 0:
            continue
        c = colours(labels[j] % 10)
        ax.plot(x, y, lw=0.8, color=c, label=f"vehicle {labels[j]}")
        ax.plot(x[0], y[0], "o", color=c, ms=6, mec="k")
        ax.plot(x[-1], y[-1], "s", color=c, ms=6, mec="k")
        xs += [np.min(x), np.max(x)]
        ys += [np.min(y), np.max(y)]
    ax.add_patch(Rectangle((r.x_min, r.y_min), r.width, r.height, fill=False, lw=2,
                           edgecolor="tab:green"))
    if fence is not None:
        xs, ys = _draw_fence(ax, fence, xs, ys)
    pad = 0.08 * max(r.width, r.height)
    ax.set_xlim(min(xs) - pad, max(xs) + pad)
    ax.set_ylim(min(ys) - pad, max(ys) + pad)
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
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    fig.subplots_adjust(left=0.13, right=0.97, bottom=0.12, top=0.92)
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


def tracking_figure(path: Path, actual: dict, commanded: dict, title: str = "",
                    units: str = "", max_vehicles: int = 4) -> None:
    """Commanded against actual x and y over time, per vehicle (like the paper's Fig. 8b).

    actual, commanded: vehicle -> array (n, 7) of t, x, y, z, heading, speed, turn_rate.
    """
    vehicles = sorted(actual)[:max_vehicles] or [None]
    rows = len(vehicles)
    fig, axes = plt.subplots(rows, 2, figsize=(10, 0.6 + 2.4 * rows), squeeze=False,
                             sharex=True)
    fig.subplots_adjust(left=0.09, right=0.98, bottom=0.5 / (0.6 + 2.4 * rows) + 0.03,
                        top=1 - 0.45 / (0.6 + 2.4 * rows), wspace=0.22, hspace=0.12)
    for row, v in enumerate(vehicles):
        for col, (k, name) in enumerate(((1, "x"), (2, "y"))):
            ax = axes[row, col]
            if v is not None:
                a = actual[v]
                ax.plot(a[:, 0], a[:, k], color="tab:blue", lw=1.2, label="actual")
                c = commanded.get(v)
                if c is not None and len(c):
                    ax.plot(c[:, 0], c[:, k], color="tab:red", lw=0.9, ls="--",
                            label="commanded")
            ax.set_ylabel(f"vehicle {v}: {name}" + (f" [{units}]" if units else ""))
            ax.grid(True, alpha=0.3)
            if row == 0:
                ax.legend(loc="upper right", fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("mission time t [s]")
    fig.suptitle(title or "Tracking of position: commanded (red) and actual (blue)")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def search_figure(path: Path, grid, paths, targets, beliefs, radius: float, title: str = "",
                  units: str = "", fence=None) -> None:
    """Adaptive search like the paper's Fig. 10: the trajectory, the estimated targets with
    circles of radius sqrt(tr P) (their uncertainty), the true targets, the footprint (and
    the geofence, if any, dashed)."""
    from matplotlib.patches import Circle

    fig, ax = plt.subplots(figsize=(7, 6.6))
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.08, top=0.93)
    r = grid.region
    for j, (x, y) in enumerate(paths):
        if len(x):
            ax.plot(x, y, lw=0.6, color=plt.get_cmap("tab10")(j % 10), alpha=0.55)
            ax.add_patch(Circle((x[-1], y[-1]), radius, color="0.5", alpha=0.35, lw=0))
    for t in targets:
        ax.plot(t.x, t.y, marker="X" if t.adversarial else "P", ms=12, ls="",
                color="tab:red" if t.adversarial else "tab:blue", mec="k")
    for b in beliefs:
        if b.status == "rejected":
            continue
        c = plt.get_cmap("coolwarm")(b.p_adversarial)
        ax.add_patch(Circle((b.x, b.y), np.sqrt(b.cov[0] + b.cov[2]), fill=False, lw=1.5,
                            ls="-" if b.status == "confirmed" else ":", edgecolor=c))
        ax.plot(b.x, b.y, "o", ms=4, color=c, mec="k")
    ax.add_patch(Rectangle((r.x_min, r.y_min), r.width, r.height, fill=False, lw=2,
                           edgecolor="tab:green"))
    xs, ys = [r.x_min, r.x_max], [r.y_min, r.y_max]
    if fence is not None:
        xs, ys = _draw_fence(ax, fence, xs, ys)
    from matplotlib.lines import Line2D

    handles = [
        Line2D([], [], marker="X", ls="", color="tab:red", mec="k", ms=10,
               label="true target, adversarial"),
        Line2D([], [], marker="P", ls="", color="tab:blue", mec="k", ms=10,
               label="true target, not adversarial"),
        Line2D([], [], marker="o", ls="-", color="0.3", mfc="none",
               label="estimate, circle sqrt(tr P) (dotted: tentative)"),
        Line2D([], [], marker="o", ls="", color="0.5", alpha=0.5, ms=12, label="footprint"),
    ]
    if fence is not None:
        handles.append(Line2D([], [], ls="--", color="tab:red", label="geofence"))
    ax.legend(handles=handles, loc="upper right", fontsize=8, framealpha=0.85)
    pad = 0.1 * max(r.width, r.height)
    ax.set_xlim(min(xs) - pad, max(xs) + pad)
    ax.set_ylim(min(ys) - pad, max(ys) + pad)
    ax.set_aspect("equal")
    ax.set_xlabel(f"x [{units}]" if units else "x")
    ax.set_ylabel(f"y [{units}]" if units else "y")
    ax.set_title(title or "Adaptive search")
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _draw_fence(ax, fence, xs=(), ys=()):
    """The geofence dashed; returns the x and y extents to show, with the fence's."""
    fence = np.asarray(fence, float)
    ax.add_patch(Polygon(fence, closed=True, fill=False, lw=1.2, ls="--", edgecolor="tab:red",
                         label="geofence"))
    return ([*xs, fence[:, 0].min(), fence[:, 0].max()],
            [*ys, fence[:, 1].min(), fence[:, 1].max()])

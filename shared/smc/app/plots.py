"""Figures of a mission: trajectories over the prior (paper Fig. 6-7), phi(t) log-log, the
tracking of the commanded trajectory (Fig. 8b) and adaptive search (Fig. 10).

Read at a glance: lengths in the scenario's unit, axis limits that hold the region, every
trajectory, target and fence with a margin (equal aspect), and the legend outside the
axes, so it covers no track. Each figure function saves, closes and returns its figure.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.cm import ScalarMappable  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle, Polygon, Rectangle  # noqa: E402

CLASS_CMAP = plt.get_cmap("coolwarm")  # class probability p_adversarial: 0 blue .. 1 red
FOOTPRINTS = 12  # footprints drawn along each vehicle's path, at most
VEHICLE_COLOURS = plt.get_cmap("tab10")


def trajectory_figure(path: Path, grid, density, paths, zones=(), title: str = "",
                      units: str = "", labels=None, fence=None):
    """Trajectories [(x, y), ...] over the prior density, each with its start (o) and end
    (square) marked, the region outlined, zones hatched, the geofence (if any) dashed."""
    labels = list(range(len(paths))) if labels is None else list(labels)
    handles = vehicle_handles(labels, paths) + _start_end_handles()
    if fence is not None:
        handles.append(_FENCE_HANDLE)
    fig, ax, cax = map_axes(limits(grid.region, paths, fence), bar=True,
                            legend_rows=_rows(handles, 4))
    draw_prior(ax, grid, density, cax)
    draw_region(ax, grid.region, zones, fence)
    for j, (x, y) in enumerate(paths):
        _draw_path(ax, x, y, VEHICLE_COLOURS(labels[j] % 10))
    _map_labels(ax, units, title or "SMC trajectories")
    map_legend(fig, ax, handles, 4)
    return _save(fig, path, 120)


def metric_figure(path: Path, t, phi, title: str = ""):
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
    ax.set_ylabel("coverage metric phi (no unit)")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title(title or "Coverage metric (eq. 2)")
    ax.legend()
    return _save(fig, path, 120)


def tracking_figure(path: Path, actual: dict, commanded: dict, title: str = "",
                    units: str = "", max_vehicles: int = 4, error: dict | None = None,
                    summary: str = ""):
    """Commanded against actual x and y over time, per vehicle (like the paper's Fig. 8b),
    and below them the error: the horizontal distance between the two.

    actual, commanded: vehicle -> array (n, 7) of t, x, y, z, heading, speed, turn_rate;
    error: vehicle -> array (n, 2) of t, distance; summary: the error's line, with its unit.
    """
    vehicles = sorted(actual)[:max_vehicles] or [None]
    rows = len(vehicles)
    height = 1.3 + 2.2 * (rows + 1)
    fig = plt.figure(figsize=(10, height))
    gs = fig.add_gridspec(rows + 1, 2, left=0.09, right=0.98, bottom=0.55 / height,
                          top=1 - 0.85 / height, wspace=0.22, hspace=0.35)
    first = fig.add_subplot(gs[0, 0])
    unit = f" [{units}]" if units else ""
    for row, v in enumerate(vehicles):
        for col, (k, name) in enumerate(((1, "x"), (2, "y"))):
            ax = first if row == col == 0 else fig.add_subplot(gs[row, col], sharex=first)
            if v is not None:
                a = actual[v]
                ax.plot(a[:, 0], a[:, k], color="tab:blue", lw=1.2, label="actual")
                c = commanded.get(v)
                if c is not None and len(c):
                    ax.plot(c[:, 0], c[:, k], color="tab:red", lw=0.9, ls="--",
                            label="commanded")
            ax.set_ylabel(f"vehicle {v}: {name}{unit}")
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelbottom=False)
            if row == 0:
                _legend_above(ax, 2)
    err_ax = fig.add_subplot(gs[rows, :], sharex=first)
    err_ax.set_label("error")
    for v in vehicles:
        e = (error or {}).get(v)
        if e is not None and len(e):
            err_ax.plot(e[:, 0], e[:, 1], lw=0.9, color=VEHICLE_COLOURS(v % 10),
                        label=f"vehicle {v}: median {np.median(e[:, 1]):.2f} {units}".rstrip())
    if err_ax.lines:
        _legend_above(err_ax, len(err_ax.lines))
    err_ax.set_ylim(bottom=0.0)
    err_ax.set_ylabel(f"error{unit}")
    err_ax.set_xlabel("mission time t [s]")
    err_ax.set_title("horizontal distance, commanded to actual", loc="right", fontsize=9)
    err_ax.grid(True, alpha=0.3)
    fig.suptitle("\n".join(s for s in (title or "Tracking of position", summary) if s))
    return _save(fig, path, 110)


def search_figure(path: Path, grid, paths, targets, beliefs, radius: float, title: str = "",
                  units: str = "", fence=None, looks=None, labels=None):
    """Adaptive search like the paper's Fig. 10: the trajectories, camera footprints along
    them (every k-th look, at most FOOTPRINTS a vehicle) and the last one filled, the
    estimated targets with circles of radius sqrt(tr P) coloured by their class
    probability (the colour bar), the true targets (and the geofence, if any, dashed).

    looks: per path, an array (n, 4) of t, x, y, radius of its camera's looks (None:
    footprints of `radius` at samples of the path)."""
    labels = list(range(len(paths))) if labels is None else list(labels)
    beliefs = [b for b in beliefs if b.status != "rejected"]
    handles = [*vehicle_handles(labels, paths), *_start_end_handles(), *TARGET_HANDLES,
               Line2D([], [], marker="o", ls="", mfc="0.9", mec="0.45", ms=11, alpha=0.5,
                      label="footprint (every k-th look)"),
               Line2D([], [], marker="o", ls="", color="0.5", alpha=0.5, ms=11,
                      label="last footprint")]
    if fence is not None:
        handles.append(_FENCE_HANDLE)
    points = [([t.x for t in targets], [t.y for t in targets])] + [
        ([b.x - belief_radius(b), b.x + belief_radius(b)], [b.y - belief_radius(b),
                                                             b.y + belief_radius(b)])
        for b in beliefs]
    fig, ax, cax = map_axes(limits(grid.region, [*paths, *points], fence), bar=True,
                            legend_rows=_rows(handles, 3))
    draw_region(ax, grid.region, (), fence)
    for j, (x, y) in enumerate(paths):
        foot = _footprints(x, y, radius, None if looks is None else looks[j])
        for fx, fy, fr in foot[:-1]:
            ax.add_patch(Circle((fx, fy), fr, facecolor="0.9", edgecolor="0.45", alpha=0.3,
                                lw=0.6))
        if len(foot):
            ax.add_patch(Circle(foot[-1][:2], foot[-1][2], color="0.5", alpha=0.35, lw=0))
        _draw_path(ax, x, y, VEHICLE_COLOURS(labels[j] % 10), lw=0.7)
    draw_targets(ax, targets)
    draw_beliefs(ax, beliefs)
    class_bar(fig, cax)
    _map_labels(ax, units, title or "Adaptive search")
    map_legend(fig, ax, handles, 3)
    return _save(fig, path, 120)


# -- the pieces the map figures (and the animation) share ----------------------------------
def limits(region, paths=(), fence=None, margin: float = 0.05):
    """Axis limits ((x0, x1), (y0, y1)) holding the region, every point of `paths`
    [(xs, ys), ...] and the fence, with `margin` of the larger span on each side."""
    xs = [[region.x_min, region.x_max], *(np.ravel(x) for x, _ in paths)]
    ys = [[region.y_min, region.y_max], *(np.ravel(y) for _, y in paths)]
    if fence is not None:
        xs.append(np.asarray(fence, float)[:, 0])
        ys.append(np.asarray(fence, float)[:, 1])
    x = np.concatenate([np.asarray(a, float) for a in xs])
    y = np.concatenate([np.asarray(a, float) for a in ys])
    x, y = x[np.isfinite(x)], y[np.isfinite(y)]
    pad = margin * max(np.ptp(x), np.ptp(y))
    return (x.min() - pad, x.max() + pad), (y.min() - pad, y.max() + pad)


def map_axes(lims, bar: bool, legend_rows: int, width: float = 5.2, dpi: float = 100):
    """A figure whose map axes show `lims` at equal aspect (limits only ever widened), a
    colour bar's axes on the right if `bar`, and room below for `legend_rows` rows of a
    legend (map_legend) outside the axes. Returns fig, ax, cax (None without a bar)."""
    (x0, x1), (y0, y1) = lims
    h = width * float(np.clip((y1 - y0) / (x1 - x0), 0.55, 1.5))
    left, right, top = 0.8, (1.3 if bar else 0.3), 0.45
    bottom = 0.62 + (0.2 * legend_rows + 0.12 if legend_rows else 0.0)
    w_fig, h_fig = left + width + right, bottom + h + top
    fig = plt.figure(figsize=(w_fig, h_fig), dpi=dpi)
    ax = fig.add_axes((left / w_fig, bottom / h_fig, width / w_fig, h / h_fig))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="datalim")
    cax = fig.add_axes(((left + width + 0.15) / w_fig, (bottom + 0.1 * h) / h_fig,
                        0.16 / w_fig, 0.8 * h / h_fig)) if bar else None
    return fig, ax, cax


def map_legend(fig, ax, handles, ncol: int):
    """The legend in the room map_axes left below the axes (outside them)."""
    box = ax.get_position()
    return fig.legend(handles=handles, loc="lower center", ncol=ncol, fontsize=8,
                      frameon=False, bbox_to_anchor=(box.x0 + box.width / 2, 0.0),
                      bbox_transform=fig.transFigure, handlelength=1.8, columnspacing=1.2)


def draw_prior(ax, grid, density, cax=None):
    """The prior density (normalised) in greens, with its colour bar in `cax`."""
    density = np.asarray(density, float)
    mesh = ax.pcolormesh(grid.x_edges, grid.y_edges, density.T, cmap="Greens",
                         shading="flat", vmin=0.0, vmax=1.6 * density.max(), alpha=0.85)
    if cax is not None:
        ax.figure.colorbar(mesh, cax=cax, label="prior density (normalised)")
    return mesh


def draw_region(ax, region, zones=(), fence=None) -> None:
    """The region outlined, zero-prior zones hatched, the geofence dashed."""
    for poly in zones:
        ax.add_patch(Polygon(poly, closed=True, facecolor="0.6", edgecolor="0.3", alpha=0.7,
                             hatch="//"))
    ax.add_patch(Rectangle((region.x_min, region.y_min), region.width, region.height,
                           fill=False, lw=2, edgecolor="tab:green"))
    if fence is not None:
        ax.add_patch(Polygon(np.asarray(fence, float), closed=True, fill=False, lw=1.2,
                             ls="--", edgecolor="tab:red"))


def draw_targets(ax, targets) -> None:
    """The true targets: X adversarial, P not, in the class colours."""
    for t in targets:
        ax.plot(t.x, t.y, marker="X" if t.adversarial else "P", ms=12, ls="",
                color=CLASS_CMAP(1.0 if t.adversarial else 0.0), mec="k")


def draw_beliefs(ax, beliefs) -> list:
    """Each estimate: its centre and a circle of radius sqrt(tr P) in its class colour,
    solid once confirmed, dotted while tentative. Returns the artists."""
    out = []
    for b in beliefs:
        c = CLASS_CMAP(b.p_adversarial)
        out.append(ax.add_patch(Circle((b.x, b.y), belief_radius(b), fill=False, lw=1.5,
                                       ls="-" if b.status == "confirmed" else ":",
                                       edgecolor=c)))
        out.extend(ax.plot(b.x, b.y, "o", ms=4, color=c, mec="k"))
    return out


def belief_radius(b) -> float:
    """sqrt(tr P): the uncertainty of an estimate's position."""
    return float(np.sqrt(b.cov[0] + b.cov[2]))


def class_bar(fig, cax):
    """The colour bar of the estimates' class probability."""
    bar = fig.colorbar(ScalarMappable(Normalize(0.0, 1.0), CLASS_CMAP), cax=cax)
    bar.set_label("estimate's class probability p_adversarial")
    return bar


def _footprints(x, y, radius, looks) -> list[tuple[float, float, float]]:
    """Every k-th footprint (x, y, r), at most FOOTPRINTS, and always the last one."""
    rows = (np.column_stack([x, y, np.full(len(x), radius)]) if looks is None
            else np.asarray(looks, float).reshape(-1, 4)[:, 1:])
    if not len(rows):
        return []
    k = max(1, -(-len(rows) // FOOTPRINTS))
    picked = list(range(0, len(rows), k))
    if picked[-1] != len(rows) - 1:
        picked.append(len(rows) - 1)
    return [tuple(rows[i]) for i in picked]


def _draw_path(ax, x, y, colour, lw: float = 0.8) -> None:
    if len(x):
        ax.plot(x, y, lw=lw, color=colour)
        ax.plot(x[0], y[0], "o", color=colour, ms=6, mec="k")
        ax.plot(x[-1], y[-1], "s", color=colour, ms=6, mec="k")


def vehicle_handles(labels, paths) -> list:
    return [Line2D([], [], lw=1.5, color=VEHICLE_COLOURS(v % 10), label=f"vehicle {v}")
            for v, (x, _) in zip(labels, paths, strict=True) if len(x)]


def _start_end_handles() -> list:
    return [Line2D([], [], marker="o", ls="", color="0.6", mec="k", ms=6, label="start"),
            Line2D([], [], marker="s", ls="", color="0.6", mec="k", ms=6, label="end")]


_FENCE_HANDLE = Line2D([], [], ls="--", color="tab:red", label="geofence")
TARGET_HANDLES = [
    Line2D([], [], marker="X", ls="", color=CLASS_CMAP(1.0), mec="k", ms=10,
           label="true target, adversarial"),
    Line2D([], [], marker="P", ls="", color=CLASS_CMAP(0.0), mec="k", ms=10,
           label="true target, not adversarial"),
    Line2D([], [], marker="o", ls="-", color="0.3", mfc="none",
           label="estimate, circle sqrt(tr P) (dotted: tentative)")]


def _legend_above(ax, ncol: int) -> None:
    """A legend in the band over the axes, where it covers no curve."""
    ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.0), ncol=ncol, fontsize=8,
              frameon=False, borderaxespad=0.2)


def _rows(handles, ncol: int) -> int:
    return -(-len(handles) // ncol)


def _map_labels(ax, units: str, title: str) -> None:
    ax.set_xlabel(f"x [{units}]" if units else "x")
    ax.set_ylabel(f"y [{units}]" if units else "y")
    ax.set_title(title, fontsize=10)


def _save(fig, path: Path, dpi: int):
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return fig

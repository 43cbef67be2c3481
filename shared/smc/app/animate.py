"""The mission as an animation (`smc export LOG --out DIR --animate`), for people who would
rather watch than read: DIR/mission.gif, and DIR/mission.mp4 too where ffmpeg is installed.

Over the prior: each vehicle (a triangle along its heading) with a short trail, the
commanded trajectory in effect (eq. 33, dashed), its camera's last footprint, the target
estimates of the moment (circles of radius sqrt(tr P) in their class colour) and the true
targets. At most MAX_FRAMES frames evenly spaced in mission time, at a fixed size: a few
seconds to write, whatever the mission's length. The static layers (prior, region,
legend, colour bar, axes) are drawn once; a frame redraws only what moves over them.
"""

from __future__ import annotations

from contextlib import ExitStack
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib import animation
from matplotlib.lines import Line2D
from matplotlib.markers import MarkerStyle
from matplotlib.patches import Circle
from PIL import Image

from smc.app import plots

MAX_FRAMES = 200
FPS = 12  # frames per second of the animation
DPI = 80
TRAIL = 10.0  # s of each vehicle's past drawn behind it (more if the frames are sparser)


def mission_animation(out: Path, mission, states: dict, commands: dict, looks: dict,
                      beliefs: list, targets=(), title: str = "",
                      max_frames: int | None = None, fps: int = FPS) -> list[Path]:
    """Write the animation into the folder `out` (at most max_frames frames, default
    MAX_FRAMES); returns the files written (none without states).

    states: vehicle -> (n, 7) t, x, y, z, heading, speed, turn_rate (time order);
    commands: vehicle -> [TrajectoryCommand]; looks: vehicle -> (n, 4) t, x, y, radius;
    beliefs: the fusion's TargetBeliefs, in time order; targets: the ground truth."""
    times = frame_times(states, max_frames or MAX_FRAMES)
    if not len(times):
        return []
    step = (times[-1] - times[0]) / max(len(times) - 1, 1)
    scene = _Scene(mission, states, commands, looks, beliefs, targets, title, step)
    files = []
    with ExitStack() as stack:
        writers = []
        for writer, name in _writers(fps):
            stack.enter_context(writer.saving(scene.fig, out / name, DPI))
            writers.append(writer)
            files.append(out / name)
        scene.draw_background()
        for t in times:
            scene.show(t)
            for writer in writers:
                writer.grab_frame()
    plt.close(scene.fig)
    return files


def frame_times(states: dict, max_frames: int = MAX_FRAMES) -> np.ndarray:
    """Evenly spaced mission times from the first state to the last: one a state sample,
    at most max_frames."""
    ts = [a[:, 0] for a in states.values() if len(a)]
    if not ts:
        return np.array([])
    t0, t1 = min(t[0] for t in ts), max(t[-1] for t in ts)
    n = min(max_frames, max(len(t) for t in ts))
    return np.linspace(t0, t1, max(n, 1))


class _Scene:
    """The figure: static layers drawn once, each vehicle's artists moved frame by frame."""

    def __init__(self, mission, states, commands, looks, beliefs, targets, title, step):
        region = mission.grid.region
        self.states = {v: states[v] for v in sorted(states) if len(states[v])}
        self.commands = {v: sorted(commands.get(v, []), key=lambda c: (c.issued, c.seq))
                         for v in self.states}
        self.looks = {v: np.asarray(looks.get(v, np.empty((0, 4))), float).reshape(-1, 4)
                      for v in self.states}
        self.beliefs = list(beliefs)
        self.belief_t = np.array([b.t for b in self.beliefs])
        self.trail = max(TRAIL, 4 * step)  # s of mission time
        self.title = title or mission.scenario.name
        paths = [(a[:, 1], a[:, 2]) for a in self.states.values()]
        handles = [*plots.vehicle_handles(list(self.states), paths),
                   Line2D([], [], ls="--", lw=0.9, color="0.3", label="commanded (eq. 33)"),
                   Line2D([], [], marker="o", ls="", mfc="0.85", mec="0.4", ms=10,
                          label="footprint"), *plots.TARGET_HANDLES]
        paths += [(c.x, c.y) for cs in self.commands.values() for c in cs]
        self.fig, self.ax, cax = plots.map_axes(
            plots.limits(region, paths, mission.fence), bar=True,
            legend_rows=-(-len(handles) // 2), width=4.4, dpi=DPI)
        plots.draw_prior(self.ax, mission.grid, mission.density)
        plots.draw_region(self.ax, region, mission.zones, mission.fence)
        plots.draw_targets(self.ax, targets)
        plots.class_bar(self.fig, cax)
        plots.map_legend(self.fig, self.ax, handles, 2)
        units = mission.scenario.region.units
        self.ax.set_xlabel(f"x [{units}]")
        self.ax.set_ylabel(f"y [{units}]")
        self.ax.set_title(self.title, loc="left", fontsize=10)
        self.clock = self.ax.text(1.0, 1.015, "", transform=self.ax.transAxes, ha="right",
                                  va="bottom", fontsize=10)
        self.vehicles = {}
        for v in self.states:
            c = plots.VEHICLE_COLOURS(v % 10)
            self.vehicles[v] = (
                self.ax.plot([], [], lw=1.3, color=c)[0],
                self.ax.plot([], [], ls="--", lw=0.9, color=c, alpha=0.8)[0],
                self.ax.add_patch(Circle((0, 0), 1.0, facecolor="0.85", edgecolor="0.4",
                                         alpha=0.45, lw=0.6, visible=False)),
                self.ax.plot([], [], ls="", ms=9, color=c, mec="k")[0])
        self.shown: list = []  # the estimates' artists of the frame
        self.moving = [self.clock, *(a for group in self.vehicles.values() for a in group)]
        self.background = None

    def draw_background(self) -> None:
        """Draw the static layers once, and keep them."""
        for a in self.moving:
            a.set_visible(False)
        self.fig.canvas.draw()
        self.background = self.fig.canvas.copy_from_bbox(self.fig.bbox)
        for a in self.moving:
            a.set_visible(True)

    def show(self, t: float) -> None:
        """Move every artist to mission time t, and draw the frame on the canvas."""
        for v, (trail, cmd, foot, pose) in self.vehicles.items():
            a = self.states[v]
            i = np.searchsorted(a[:, 0], t, side="right")
            j = np.searchsorted(a[:, 0], t - self.trail)
            trail.set_data(a[j:i, 1], a[j:i, 2])
            if i:
                pose.set_data([a[i - 1, 1]], [a[i - 1, 2]])
                pose.set_marker(MarkerStyle((3, 0, np.degrees(a[i - 1, 4]) - 90.0)))
            k = np.searchsorted([c.issued for c in self.commands[v]], t, side="right")
            c = self.commands[v][k - 1] if k else None
            cmd.set_data(c.x if c else [], c.y if c else [])
            looks = self.looks[v]
            n = np.searchsorted(looks[:, 0], t, side="right")
            foot.set_visible(bool(n))
            if n:
                foot.set_center(looks[n - 1, 1:3])
                foot.set_radius(looks[n - 1, 3])
        for artist in self.shown:
            artist.remove()
        k = np.searchsorted(self.belief_t, t, side="right")
        now = self.beliefs[k - 1].tracks if k else []
        self.shown = plots.draw_beliefs(self.ax, [b for b in now if b.status != "rejected"])
        self.clock.set_text(f"t = {t:.0f} s")
        self.fig.canvas.restore_region(self.background)
        for a in (*self.shown, *self.moving):
            if a.get_visible():
                self.ax.draw_artist(a)


class _Gif(animation.PillowWriter):
    """The Pillow writer, taking the frame as drawn on the canvas (_Scene.show) rather than
    drawing the whole figure again, and reducing it to the first frame's palette: a byte a
    pixel held, not three, and one palette throughout (no flicker)."""

    def grab_frame(self, **savefig_kwargs):
        canvas = self.fig.canvas
        im = Image.frombuffer("RGBA", canvas.get_width_height(), canvas.buffer_rgba(), "raw",
                              "RGBA", 0, 1).convert("RGB")
        self._frames.append(im)
        if len(self._frames) == 1:
            self._palette = im.quantize(255, method=Image.Quantize.MEDIANCUT)
            self._frames[-1] = self._palette
        else:
            self._frames[-1] = im.quantize(palette=self._palette, dither=Image.Dither.NONE)


def _writers(fps: int) -> list[tuple[animation.AbstractMovieWriter, str]]:
    """The GIF writer, and an mp4 one where ffmpeg is installed."""
    out = [(_Gif(fps=fps), "mission.gif")]
    if animation.FFMpegWriter.isAvailable():
        out.append((animation.FFMpegWriter(fps=fps, codec="h264"), "mission.mp4"))
    return out

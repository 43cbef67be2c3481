"""The figures read at a glance (issue 14, item 5): limits that clip no trajectory, a legend
that covers no track, the class colour bar, the tracking error panel, units in the
summary; and the mission's animation (`smc export --animate`), a GIF of several frames."""

from __future__ import annotations

import re

import numpy as np
import pytest
from matplotlib import animation as mpl_animation
from PIL import Image

from smc import scenario
from smc.app import animate, export, plots
from smc.app.simulated import build
from smc.messages import TargetBelief
from smc.mission import Mission
from smc_services.recorder.mcap_log import McapSink

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def flown():
    """A short search mission of two vehicles through the services, in process."""
    mission = Mission.from_scenario(scenario.load("search"), vehicles=2, duration=30.0,
                                    seed=3)
    sm = build(mission)
    sm.run_until(mission.duration)
    sm.stop()
    return mission, sm.sink.messages


def test_every_figure_is_written_and_the_summary_has_units(flown, tmp_path):
    mission, messages = flown
    summary = export.write_outputs(messages, mission, tmp_path, title="t")
    for name in ("trajectory.png", "metric.png", "tracking.png", "search.png"):
        assert (tmp_path / name).read_bytes()[:8] == PNG, name
    assert not (tmp_path / "mission.gif").exists() and summary["animation"] == []
    assert summary["units"] == "ft"
    line = export.tracking_summary(summary["tracking_error"], summary["units"])
    assert re.fullmatch(r"tracking error median \d+\.\d\d ft, p99 \d+\.\d\d ft, "
                        r"max \d+\.\d\d ft", line), line
    assert export.tracking_summary({}, "ft") == ""
    assert export.tracking_summary(summary["tracking_error"], "m").endswith(" m")


def _wide_paths():
    """Two tracks, one flying well outside the region (200 x 200 ft) and back."""
    s = np.linspace(0.0, 1.0, 400)
    return [(20 + 160 * s, 100 + 60 * np.sin(6 * s)),
            (100 + 180 * np.cos(4 * s), 100 + 170 * np.sin(4 * s))]


def _points_in(fig, artist_box, x, y) -> int:
    """How many of the data points (x, y) of the map axes fall inside a display box."""
    ax = fig.axes[0]
    xy = ax.transData.transform(np.column_stack([x, y]))
    (b0, c0), (b1, c1) = artist_box.get_points()
    return int(((xy[:, 0] >= b0) & (xy[:, 0] <= b1) & (xy[:, 1] >= c0) & (xy[:, 1] <= c1))
               .sum())


def _check_map(fig, paths) -> None:
    fig.canvas.draw()
    ax = fig.axes[0]
    (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
    for x, y in paths:
        assert x0 < x.min() and x.max() < x1 and y0 < y.min() and y.max() < y1
    box = ax.get_window_extent()
    assert (x1 - x0) / (y1 - y0) == pytest.approx(box.width / box.height, rel=1e-3)  # equal
    legend = fig.legends[0].get_window_extent()
    assert not legend.overlaps(ax.get_window_extent())  # outside the axes
    for x, y in paths:
        assert _points_in(fig, legend, x, y) == 0


def test_trajectory_figure_limits_legend_and_start_end_markers(flown, tmp_path):
    mission, _ = flown
    paths = _wide_paths()
    fig = plots.trajectory_figure(tmp_path / "trajectory.png", mission.grid, mission.density,
                                  paths, units="ft", labels=[3, 5])
    _check_map(fig, paths)
    texts = [t.get_text() for t in fig.legends[0].get_texts()]
    assert texts == ["vehicle 3", "vehicle 5", "start", "end"]
    ax = fig.axes[0]
    assert ax.get_xlabel() == "x [ft]" and ax.get_ylabel() == "y [ft]"


def test_search_figure_class_bar_footprints_and_legend(flown, tmp_path):
    mission, _ = flown
    paths = _wide_paths()
    beliefs = [TargetBelief(track=0, x=150.0, y=40.0, cov=(30.0, 0.0, 30.0), p_detect=0.9,
                            p_adversarial=0.9, status="confirmed", weight=0.5),
               TargetBelief(track=1, x=60.0, y=150.0, cov=(50.0, 0.0, 40.0), p_detect=0.5,
                            p_adversarial=0.1, status="tentative", weight=0.5)]
    t = np.linspace(0.0, 100.0, 300)
    looks = [np.column_stack([t, x[:300], y[:300], np.full(300, 25.0)]) for x, y in paths]
    fig = plots.search_figure(tmp_path / "search.png", mission.grid, paths, [], beliefs,
                              25.0, units="ft", looks=looks)
    _check_map(fig, paths)
    bar = [a for a in fig.axes if "p_adversarial" in a.get_ylabel()]
    assert len(bar) == 1 and bar[0].get_ylim() == (0.0, 1.0)
    # footprints along each path: a dozen, not one a look
    circles = [p for p in fig.axes[0].patches if type(p).__name__ == "Circle"]
    assert 2 * 3 <= len(circles) - len(beliefs) <= 2 * (plots.FOOTPRINTS + 1)
    foot = plots._footprints(None, None, 0.0, looks[0])
    assert len(foot) <= plots.FOOTPRINTS + 1 and foot[-1] == tuple(looks[0][-1, 1:])


def test_tracking_figure_has_the_error_panel(flown, tmp_path):
    mission, messages = flown
    tracks, commands, _ = export.collect(messages)
    cmd = export.commanded(tracks, commands, mission.scenario.vehicle_sim.latency)
    err = export.tracking_error(tracks, cmd)
    line = export.tracking_summary(err, "ft")
    fig = plots.tracking_figure(tmp_path / "tracking.png", tracks.by_vehicle, cmd.by_vehicle,
                                units="ft", error=err, summary=line)
    panel = [a for a in fig.axes if a.get_label() == "error"]
    assert len(panel) == 1 and len(panel[0].lines) == 2
    assert panel[0].get_ylabel() == "error [ft]"
    assert panel[0].get_xlabel() == "mission time t [s]"
    assert line in fig._suptitle.get_text()
    legend = [t.get_text() for t in panel[0].get_legend().get_texts()]
    assert all(re.fullmatch(r"vehicle \d: median \d+\.\d\d ft", s) for s in legend), legend
    # the curve is the distance the summary speaks of
    assert np.allclose(panel[0].lines[0].get_ydata(), err[0][:, 1])


def test_animation_is_a_gif_of_the_mission(flown, tmp_path):
    mission, messages = flown
    tracks, commands, _ = export.collect(messages)
    beliefs = [m for _, _, m in messages if type(m).__name__ == "TargetBeliefs"]
    files = animate.mission_animation(tmp_path, mission, tracks.by_vehicle, commands,
                                      export.looks(messages), beliefs, max_frames=12)
    assert files == [tmp_path / "mission.gif"]
    with Image.open(files[0]) as im:
        assert im.format == "GIF" and im.n_frames == 12
        assert max(im.size) <= 800  # a bounded size
        first = np.asarray(im.convert("RGB"))
        im.seek(im.n_frames - 1)
        last = np.asarray(im.convert("RGB"))
    assert (first != last).any(axis=2).sum() > 200  # the vehicles moved
    assert animate.mission_animation(tmp_path, mission, {}, {}, {}, []) == []


def test_export_of_a_log_with_animate(flown, tmp_path, monkeypatch):
    mission, messages = flown
    log = tmp_path / "mission.mcap"
    sink = McapSink(log, mission.scenario, "sim", run=0.0)
    for t, key, msg in messages:
        sink.write(t, key, msg)
    sink.close()
    monkeypatch.setattr(animate, "MAX_FRAMES", 8)
    summary = export.export_mcap(log, tmp_path / "out", animate=True)
    assert summary["animation"] == [tmp_path / "out" / "mission.gif"]
    with Image.open(summary["animation"][0]) as im:
        assert im.n_frames == 8


def test_frames_are_bounded_and_mp4_only_with_ffmpeg(monkeypatch):
    t = np.arange(0.0, 600.0, 0.1)
    states = {0: np.column_stack([t, *np.zeros((6, len(t)))])}
    times = animate.frame_times(states)
    assert len(times) == animate.MAX_FRAMES and times[0] == 0.0 and times[-1] == t[-1]
    assert len(animate.frame_times({0: states[0][:5]})) == 5
    monkeypatch.setattr(mpl_animation.FFMpegWriter, "isAvailable", classmethod(lambda c: False))
    assert [name for _, name in animate._writers(10)] == ["mission.gif"]
    monkeypatch.setattr(mpl_animation.FFMpegWriter, "isAvailable", classmethod(lambda c: True))
    assert [name for _, name in animate._writers(10)] == ["mission.gif", "mission.mp4"]

"""The Foxglove layout of a mission (deploy/foxglove/layout.json), built with foxglove-sdk's
layout API from the topics of `smc.view.scene`: the 3D scene (region, vehicles, targets,
the coverage deficit under them), the map of the vehicles' fixes, and plots of phi (eq. 2)
and of each vehicle's tracking error.

    python -m smc.view.layout > deploy/foxglove/layout.json
"""

from __future__ import annotations

import json
import sys

from foxglove import layouts as fl

from smc.view.scene import MISSION_FRAME

MAX_VEHICLES_PLOTTED = 4  # tracking-error series in the plot (more are one edit away)


def layout(vehicles: int = MAX_VEHICLES_PLOTTED) -> fl.Layout:
    scene = fl.BaseRendererSceneUpdateTopicSettings
    grid = fl.BaseRendererGridTopicSettings
    three_d = fl.ThreeDeePanel(title="mission (3D)", config=fl.ThreeDeeConfig(
        follow_tf=MISSION_FRAME, fixed_frame=MISSION_FRAME, follow_mode="follow-none",
        topics={"/scene/region": scene(visible=True),
                "/scene/vehicles": scene(visible=True),
                "/scene/targets": scene(visible=True),
                "/grid/coverage_deficit": grid(visible=True, color_mode="colormap",
                                               color_map="turbo", color_field="value",
                                               explicit_alpha=0.6),
                "/grid/adapted_prior": grid(visible=False, color_mode="colormap",
                                            color_map="turbo", color_field="value"),
                "/grid/prior": grid(visible=False, color_mode="colormap", color_map="turbo",
                                    color_field="value")}))
    fixes = {f"/vehicle/{i}/fix": fl.MapTopicSettings(history_mode="all", show_heading=True)
             for i in range(vehicles)}
    the_map = fl.MapPanel(title="map", config=fl.MapConfig(layer="map", zoom_level=18,
                                                           topic_config=fixes))
    phi = fl.PlotPanel(title="phi (eq. 2)", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value="/mission/status.phi", label="phi", enabled=True,
                             timestamp_method="receiveTime")],
        show_legend=True, x_axis_val="timestamp", y_axis_label="phi"))
    tracking = fl.PlotPanel(title="tracking error [m]", config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"/mission/status.tracking_error[{i}]",
                             label=f"vehicle {i}", enabled=True,
                             timestamp_method="receiveTime") for i in range(vehicles)],
        show_legend=True, x_axis_val="timestamp", y_axis_label="m"))
    side = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=the_map), fl.SplitItem(content=phi),
        fl.SplitItem(content=tracking)])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d), fl.SplitItem(proportion=2, content=side)]))


def layout_json() -> str:
    """The layout file's text (indented, for a readable diff)."""
    return json.dumps(json.loads(layout().to_json()), indent=1) + "\n"


if __name__ == "__main__":
    sys.stdout.write(layout_json())

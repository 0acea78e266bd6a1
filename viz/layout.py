"""``python -m viz.layout``: the Foxglove layout of ``deploy/foxglove/layout.json``.

Built with foxglove-sdk's own layout types (``foxglove.layouts``), so the file follows the
layout schema of the installed SDK: a 3D panel on the ``/viz/scene/*`` topics (frame
``aoi``, looking down at the paper's 100 m AOI), a Map panel (every ``/viz/map/*``
LocationFix), plots of P_S and of the game's counters (``/viz/metrics``), the events
(``/viz/events``, a Log panel) and fusion's raw tracks. ``deploy/foxglove/layout.json`` is
this module's output (a test keeps them equal); regenerate it with

    python -m viz.layout > deploy/foxglove/layout.json
"""

from __future__ import annotations

import argparse
import json
import sys

import foxglove.layouts as fl

from protocol import cli
from viz.convert import FRAME, SCENE_TOPICS, T_EVENTS, T_METRICS

__all__ = ["build_layout", "layout_json"]

#: the Plot panel's series: (field of /viz/metrics, label, colour)
P_S_SERIES = (("p_s", "P_S (eq. 19)", "#8a2be2"),)
COUNT_SERIES = (
    ("captured", "captured", "#12a012"),
    ("escaped", "escaped", "#8c8c8c"),
    ("active", "active targets", "#1f3cff"),
    ("tracks_full", "fully observed tracks", "#0b1f66"),
    ("tracks_partial", "partially observed tracks", "#4aa8e8"),
    ("pursuing", "UGVs in pursuit", "#e8141c"),
)


def _plot(title: str, series: tuple[tuple[str, str, str], ...], y_min: float | None = None,
          y_max: float | None = None) -> fl.PlotPanel:
    return fl.PlotPanel(title=title, config=fl.PlotConfig(
        paths=[fl.PlotSeries(value=f"{T_METRICS}.{name}", label=label, color=colour, timestamp_method="receiveTime",
                             line_interpolation="step")
               for name, label, colour in series],
        show_legend=True, legend_display="top", min_y_value=y_min, max_y_value=y_max,
    ))


def build_layout(aoi_size_m: float = 100.0) -> fl.Layout:
    """The layout: 3D | (Map / P_S / counters / events and tracks)."""
    c = 0.5 * aoi_size_m
    three_d = fl.ThreeDeePanel(title="game (AOI frame)", config=fl.ThreeDeeConfig(
        fixed_frame=FRAME, follow_tf=FRAME, follow_mode="follow-none",
        camera_state=fl.ThreeDeeCameraState(distance=1.6 * aoi_size_m, perspective=True, phi=35.0,
                                            target_offset=(c, c, 0.0), theta_offset=-90.0, fovy=45.0,
                                            near=0.5, far=20.0 * aoi_size_m),
        scene=fl.BaseRendererSceneSettings(background_color="#f4f4f4", label_scale_factor=1.0),
        topics={t: fl.BaseRendererSceneUpdateTopicSettings(visible=True) for t in SCENE_TOPICS},
    ))
    side = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=fl.MapPanel(title="WGS84 (scenario origin)", config=fl.MapConfig(
            layer="map", zoom_level=19.0))),
        fl.SplitItem(proportion=2, content=_plot("P_S", P_S_SERIES, 0.0, 1.0)),
        fl.SplitItem(proportion=2, content=_plot("targets, tracks, pursuers", COUNT_SERIES, 0.0)),
        fl.SplitItem(proportion=2, content=fl.TabContainer(tabs=[
            fl.TabItem(title="events", content=fl.LogPanel(config=fl.LogConfig(topic_to_render=T_EVENTS))),
            fl.TabItem(title="fusion/tracks", content=fl.RawMessagesPanel(
                config=fl.RawMessagesConfig(topic_path="fusion/tracks.msg.tracks"))),
        ])),
    ])
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=three_d),
        fl.SplitItem(proportion=2, content=side),
    ]))


def layout_json(aoi_size_m: float = 100.0) -> str:
    """The layout as indented JSON (what ``deploy/foxglove/layout.json`` holds)."""
    return json.dumps(json.loads(build_layout(aoi_size_m).to_json()), indent=2) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(prog="python -m viz.layout", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--aoi", type=float, default=100.0, metavar="M", help="AOI side the 3D camera frames (m)")
    cli.add_common_args(p)
    args = p.parse_args()
    if not args.aoi > 0:
        print("error: --aoi must be positive", file=sys.stderr)
        return 2
    sys.stdout.write(layout_json(args.aoi))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

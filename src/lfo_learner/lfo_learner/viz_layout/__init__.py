"""The Foxglove layout that goes with ``lfo viz``: the file shipped here, and the code that writes it.

Why code: a hand-edited layout goes stale silently when a channel is renamed. This one is built with the
SDK's own typed layout model (:mod:`foxglove.layouts`, so every panel and setting is one the app knows) from
the channel names the viz node uses, and a test checks that the shipped ``lfo.json`` is what
:func:`build_layout` produces. Regenerate it with ``python -m lfo_learner.viz_layout`` (or
write a copy anywhere with ``lfo viz --save-layout FILE``).

The view: the 3-D panel (map, dirt, vacuum pose and frame, scan; fixed frame ``map``, seen from above) on
the left; on the right the learner's accuracy over time, the belief over C_t and the action distribution
as bars (latest message, one point per state, drawn as steps), and the predicted against the actual action.
"""

from __future__ import annotations

import json
from pathlib import Path

#: The shipped layout (Foxglove: Layouts > Import from file).
LAYOUT_FILE = Path(__file__).resolve().with_name("lfo.json")

# The derived channels the viz node publishes and this layout draws (JSON, or foxglove.FrameTransforms).
# They live here, beside their one reader, and not in the node, so building the layout needs no rclpy.
VIZ_BELIEF = "/lfo/viz/belief"
VIZ_ACTION_PROBS = "/lfo/viz/action_probs"
VIZ_ACCURACY = "/lfo/viz/accuracy"
VIZ_ACTIONS = "/lfo/viz/actions"
VIZ_TF = "/lfo/viz/tf"


def derived_sources() -> dict[str, tuple[str, ...]]:
    """Each derived channel and the topics it is built from: what the viz subscribes to while it is watched."""
    from lfo_msgs_py import contract as C

    return {VIZ_TF: (C.TOPIC_POSE,), VIZ_BELIEF: (C.TOPIC_PREDICTED_BELIEF,),
            VIZ_ACTION_PROBS: (C.TOPIC_PREDICTED_ACTION_PROBS,), VIZ_ACCURACY: (C.TOPIC_LEARNER_STATUS,),
            VIZ_ACTIONS: (C.TOPIC_CMD_VEL, C.TOPIC_PREDICTED_CMD_VEL)}


def layout_channels() -> tuple[str, ...]:
    """The channels a Foxglove client showing this layout subscribes to (needs foxglove-sdk).

    The panels' topics, read from :func:`build_layout` (3-D panel topics, plot series), and the transform
    channels, which the 3-D panel follows whichever topics it shows.
    """
    from lfo_msgs_py import contract as C

    found: list[str] = []

    def walk(node: object) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                if key == "topics" and isinstance(value, dict):
                    found.extend(k for k in value if k.startswith("/"))
                elif key == "value" and isinstance(value, str) and value.startswith("/"):
                    found.append(value.split(".", 1)[0])
                walk(value)
        elif isinstance(node, list):
            for item in node:
                walk(item)

    walk(build_layout())
    return tuple(dict.fromkeys([*found, C.TOPIC_TF, C.TOPIC_TF_STATIC, VIZ_TF]))


def build_layout() -> dict:
    """The layout as a JSON-ready dict (needs foxglove-sdk)."""
    import foxglove.layouts as fl

    from lfo_msgs_py import contract as C

    world = fl.ThreeDeePanel(
        title="vacuum world",
        config=fl.ThreeDeeConfig(
            fixed_frame=C.FRAME_MAP,
            follow_tf=C.FRAME_MAP,
            follow_mode="follow-none",
            camera_state=fl.ThreeDeeCameraState(perspective=False, distance=24.0, phi=0.0, theta_offset=0.0,
                                                target=(4.0, 4.0, 0.0)),
            topics={
                C.TOPIC_MAP: fl.BaseRendererRosOccupancyGridTopicSettings(visible=True, color_mode="map"),
                C.TOPIC_DIRT: fl.BaseRendererRosMarkerTopicSettings(visible=True),
                C.TOPIC_POSE: fl.BaseRendererPoseTopicSettings(visible=True, type="axis", axis_scale=1.0),
                C.TOPIC_SCAN: fl.BaseRendererLaserScanTopicSettings(visible=True, point_size=10.0,
                                                                     color_mode="flat", flat_color="#ff3b30"),
            },
        ),
    )

    def bars(title: str, topic: str, label: str) -> fl.PlotPanel:
        return fl.PlotPanel(title=title, config=fl.PlotConfig(
            x_axis_val="index", min_y_value=0.0, max_y_value=1.0, show_legend=True,
            paths=[fl.PlotSeries(value=f"{topic}.probabilities[:]", label=label, line_interpolation="step",
                                 line_size=3.0)],
        ))

    accuracy = fl.PlotPanel(title="accuracy", config=fl.PlotConfig(
        x_axis_val="timestamp", min_y_value=0.0, max_y_value=100.0, show_legend=True,
        paths=[fl.PlotSeries(value=f"{VIZ_ACCURACY}.accuracy_percent", label="learner accuracy (%)",
                             timestamp_method="receiveTime")],
    ))
    actions = fl.PlotPanel(title="predicted vs actual action", config=fl.PlotConfig(
        x_axis_val="timestamp", min_y_value=-0.5, max_y_value=4.5, show_legend=True,
        y_axis_label="0 up, 1 down, 2 left, 3 right, 4 stand",
        paths=[fl.PlotSeries(value=f"{VIZ_ACTIONS}.actual", label="expert", line_interpolation="step"),
               fl.PlotSeries(value=f"{VIZ_ACTIONS}.predicted", label="learner", line_interpolation="step")],
    ))
    side = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(content=accuracy),
        fl.SplitItem(content=bars("belief over C_t", VIZ_BELIEF, "p(C_t = c)")),
        fl.SplitItem(content=bars("predicted action distribution", VIZ_ACTION_PROBS,
                                  "p(Y_t): up, down, left, right, stand")),
        fl.SplitItem(content=actions),
    ])
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=2, content=world), fl.SplitItem(proportion=1, content=side),
    ]))
    return json.loads(layout.to_json())


def layout_text() -> str:
    """The layout file's text: :func:`build_layout`, indented, with a final newline."""
    return json.dumps(build_layout(), indent=2) + "\n"


"""The contract's message side: every topic type is a real ROS message, and the codecs round-trip through them.

A unit test of the package (run by ``colcon test --packages-select lfo_msgs_py`` and by the top-level pytest):
it builds rclpy message objects but starts no node, so it needs no DDS and no ROS environment variables.
"""

from __future__ import annotations

import importlib
import math

import pytest

from lfo_msgs_py import codecs
from lfo_msgs_py.contract import ACTION_DELTAS, ACTIONS, BEAM_ACTION, BEAMS, N_ACTIONS, STAND, TOPICS, topic


def _message_class(type_name: str):
    pkg, kind, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{kind}"), name)


@pytest.mark.parametrize("name", sorted(TOPICS))
def test_every_topic_type_is_an_installed_message(name):
    spec = TOPICS[name]
    assert spec.type.count("/") == 2 and spec.type.split("/")[1] == "msg", spec.type
    cls = _message_class(spec.type)
    assert cls.__module__.startswith(spec.type.split("/")[0] + ".msg")
    assert topic(name) is spec


def test_unknown_topic_names_the_known_ones():
    with pytest.raises(KeyError, match="/lfo/scan"):
        topic("/lfo/nope")


def test_beams_and_actions_agree_with_the_scan_geometry():
    """Beam i points at angle i * pi/2 (angle_min = 0, increment = pi/2); its action moves along it."""
    assert len(ACTIONS) == len(ACTION_DELTAS) == N_ACTIONS and ACTION_DELTAS[STAND] == (0, 0)
    for i, (beam, action) in enumerate(zip(BEAMS, BEAM_ACTION)):
        angle = i * math.pi / 2
        assert ACTION_DELTAS[action] == (round(math.cos(angle)), round(math.sin(angle))), beam


@pytest.mark.parametrize("action", range(N_ACTIONS))
def test_action_round_trips_through_twist_stamped(action):
    stamp = 12_345_678_901
    msg = codecs.encode_action(action, stamp)
    assert type(msg) is _message_class(TOPICS["/lfo/cmd_vel"].type)
    assert codecs.decode_action(msg) == (stamp, action)


def test_bad_action_is_a_codec_error():
    with pytest.raises(codecs.CodecError, match="not one of"):
        codecs.encode_action(N_ACTIONS, 0)


def test_scan_round_trips_and_checks_the_beam_count():
    msg = codecs.encode_scan([1, 3, 2, 7], [True, False, False, True], 5_000_000_001, range_max=8)
    assert type(msg) is _message_class(TOPICS["/lfo/scan"].type)
    stamp, ranges, intensities = codecs.decode_scan(msg)
    assert stamp == 5_000_000_001 and ranges == (1.0, 3.0, 2.0, 7.0) and intensities == (1.0, 0.0, 0.0, 1.0)
    assert codecs.scan_features(ranges, intensities) == (1, 1, 0, 0, 0, 0, 1, 0)
    msg.ranges = [1.0, 2.0]
    with pytest.raises(codecs.CodecError, match="4 beams"):
        codecs.decode_scan(msg)


def test_distribution_round_trips_through_diagnostic_status():
    """The older form (bags recorded before the typed messages) still decodes."""
    msg = codecs.encode_distribution("action_probs", ACTIONS, [0.1, 0.2, 0.3, 0.4, 0.0], 42, message="right")
    assert type(msg) is _message_class("diagnostic_msgs/msg/DiagnosticStatus")
    assert codecs.decode_distribution(msg) == (42, list(ACTIONS), [0.1, 0.2, 0.3, 0.4, 0.0])
    msg.hardware_id = "not a stamp"
    with pytest.raises(codecs.CodecError):
        codecs.decode_distribution(msg)


def test_tf_encoders_round_trip():
    (tf,) = codecs.decode_tf(codecs.encode_grid_tf(2.5, 3.5, 7))
    assert tf == (7, "map", "base_link", (2.5, 3.5, 0.0), 0.0)
    ((stamp, parent, child, (x, y, _z), heading),) = codecs.decode_tf(codecs.encode_odom_tf((1.0, -2.0, 0.75), 9))
    assert (stamp, parent, child, x, y) == (9, "odom", "base_link", 1.0, -2.0)
    assert math.isclose(heading, 0.75)
    ((_s, parent, child, (x, y, z), _h),) = codecs.decode_tf(codecs.encode_scan_mount_tf(0, 0.0, 0.17))
    assert (parent, child, x, y, z) == ("base_link", "base_scan", 0.0, 0.0, 0.17)
    assert type(codecs.encode_tf()).__name__ == "TFMessage"


def test_typed_distributions_round_trip_and_refuse_mismatches():
    msg = codecs.encode_action_distribution(ACTIONS, [0.1, 0.2, 0.3, 0.4, 0.0], 3, 42)
    assert type(msg) is _message_class(TOPICS["/lfo/predicted/action_probs"].type)
    assert (msg.chosen, msg.chosen_name) == (3, "right")
    assert codecs.decode_distribution(msg) == (42, list(ACTIONS), [0.1, 0.2, 0.3, 0.4, 0.0])
    belief = codecs.encode_belief([0.25, 0.75], 5)
    assert type(belief) is _message_class(TOPICS["/lfo/predicted/belief"].type)
    assert codecs.decode_distribution(belief) == (5, ["c0", "c1"], [0.25, 0.75])
    with pytest.raises(codecs.CodecError):
        codecs.encode_action_distribution(ACTIONS, [1.0], 0, 0)
    with pytest.raises(codecs.CodecError):
        codecs.encode_action_distribution(ACTIONS, [0.2] * 5, 5, 0)


def test_names_are_relative_but_clock_and_resolve_in_a_namespace():
    from lfo_msgs_py import contract as C

    assert C.node_topic(C.TOPIC_SCAN) == "lfo/scan" and C.node_topic(C.TOPIC_TF) == "tf"
    assert C.node_topic(C.TOPIC_CLOCK) == "/clock" and C.node_topic("scan") == "scan"
    assert C.resolve(C.TOPIC_SCAN) == "/lfo/scan" and C.resolve(C.TOPIC_SCAN, "/robot2") == "/robot2/lfo/scan"
    assert C.resolve(C.TOPIC_CLOCK, "/robot2") == "/clock"
    for name in C.TOPICS:
        assert C.root_name(C.resolve(name, "/a/b"), "/a/b") == name
    assert C.root_name("/other/lfo/scan", "/robot2") == "/other/lfo/scan"
    assert C.topic(C.TOPIC_TF).type == "tf2_msgs/msg/TFMessage"
    assert {C.TOPIC_TF, C.TOPIC_TF_STATIC} <= set(C.recorded_topics("grid")) & set(C.recorded_topics("diffdrive"))

"""TF from both worlds over DDS (``map -> base_link``; ``odom -> base_link`` and ``base_link -> base_scan``), and
bags on sim time: the recorder takes /tf and /tf_static by default and writes /clock as the log time."""

from __future__ import annotations

import math

import pytest
from rosutil import Probe

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C

pytestmark = pytest.mark.ros


def test_grid_world_publishes_map_to_base_link_on_tf_every_step(start):
    steps = 60
    with Probe([C.TOPIC_TF, C.TOPIC_POSE, C.TOPIC_SCAN]) as probe:
        start("expert", "lfo_sim", "expert", {"expert": "exp", "min_subscribers": 1})
        sim = start("simulator", "lfo_sim", "simulator", {"map": "8x8", "steps": steps, "expert": "exp",
                                                          "min_subscribers": 2})
        probe.wait_for(lambda: probe.count(C.TOPIC_TF) >= steps and probe.count(C.TOPIC_POSE) >= steps, 60,
                       f"{steps} TF messages")
        assert sim.wait(60) == 0, sim.output()
        tfs, poses = list(probe.msgs[C.TOPIC_TF]), list(probe.msgs[C.TOPIC_POSE])
    assert type(tfs[0]).__name__ == "TFMessage"
    assert len(tfs) == len(poses) == steps
    for tf, pose in zip(tfs, poses):
        (stamp, parent, child, (x, y, z), heading), = codecs.decode_tf(tf)  # exactly one transform per step
        assert (parent, child) == (C.FRAME_MAP, C.FRAME_BASE)
        assert stamp == codecs.stamp_to_ns(pose.header.stamp)  # stamped like the step
        assert (x, y, z, heading) == (pose.pose.position.x, pose.pose.position.y, 0.0, 0.0)


def test_robot_world_publishes_odom_tf_at_the_odometry_rate_and_the_lidar_mount_static(start):
    with Probe([C.TOPIC_TF, C.TOPIC_TF_STATIC, C.TOPIC_ROBOT_ODOM, C.TOPIC_ROBOT_SCAN]) as probe:
        start("expert", "lfo_sim", "expert", {"world": "diffdrive", "expert": "alternating", "min_subscribers": 1})
        sim = start("simulator", "lfo_sim", "simulator", {"world": "diffdrive", "room": "box-3x3", "seconds": 2.0,
                                                          "expert": "alternating", "min_subscribers": 2})
        assert sim.wait(60) == 0, sim.output()
        probe.wait_for(lambda: probe.count(C.TOPIC_TF) >= 40 and probe.count(C.TOPIC_TF_STATIC) >= 1, 30,
                       "the robot's TF")
        tfs, odoms = list(probe.msgs[C.TOPIC_TF]), list(probe.msgs[C.TOPIC_ROBOT_ODOM])
        static = list(probe.msgs[C.TOPIC_TF_STATIC])
    assert len(tfs) == len(odoms) == 40  # 2 s at 20 Hz: one transform per odometry message
    for tf, odom in zip(tfs, odoms):
        (stamp, parent, child, (x, y, _z), heading), = codecs.decode_tf(tf)
        o_stamp, (ox, oy, oth), _twist = codecs.decode_odometry(odom)
        assert (parent, child) == (C.FRAME_ODOM, C.FRAME_BASE)
        assert stamp == o_stamp and (x, y) == (ox, oy) and math.isclose(heading, oth, abs_tol=1e-6)
    (_s, parent, child, (x, y, z), _h), = codecs.decode_tf(static[0])
    assert (parent, child) == (C.FRAME_BASE, C.FRAME_SCAN) and (x, y) == (0.0, 0.0) and z > 0


@pytest.mark.parametrize("log_time", ["auto", "receive"])
def test_recorded_bag_has_tf_and_lasts_its_sim_time(start, ros_tmp, log_time):
    from lfo_learner.bag.info import bag_info
    from lfo_learner.data.dataset import load_traces

    out, steps = ros_tmp / "bags", 300
    rec = start("recorder", "lfo_learner", "recorder", {"output_dir": str(out), "log_time": log_time})
    start("expert", "lfo_sim", "expert", {"expert": "exp", "min_subscribers": 2, "min_state_subscribers": 1})
    sim = start("simulator", "lfo_sim", "simulator", {"map": "8x8", "steps": steps, "expert": "exp",
                                                      "min_subscribers": 2})
    assert sim.wait(120) == 0, sim.output()
    assert rec.stop() == 0, rec.output()
    (bag,) = sorted(out.glob("*.mcap"))
    info = bag_info(bag)
    counts = {t["name"]: t["count"] for t in info["topics"]}
    assert counts[C.TOPIC_TF] == steps
    assert C.TOPIC_TF_STATIC not in counts  # the grid world has no static frames
    seconds = info["duration_ns"] / 1e9
    if log_time == "auto":  # /clock recorded: sim time, steps 1..300 plus the closing tick, 0.1 s each
        assert 29.9 <= seconds <= 30.11, seconds
        assert "(log time: sim)" in rec.output()
    else:
        assert seconds < 20, seconds
    assert len(load_traces([bag])[0]) == steps  # the extra topics change nothing for the data set

"""The robot world (world:=diffdrive) as real processes over Fast DDS, against the pure core; its recording."""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
from rosutil import Probe

from lfo_learner.tools.processes import ros_env
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C

pytestmark = pytest.mark.ros

BAGS = Path(__file__).resolve().parent.parent / "bags"
ROBOT = [C.TOPIC_ROBOT_SCAN, C.TOPIC_ROBOT_ODOM, C.TOPIC_ROBOT_CMD_VEL, C.TOPIC_EXPERT_STATE, C.TOPIC_EPISODE]


@pytest.fixture
def start(start):
    """start(name, exe, params, pkg="lfo_sim"): conftest's ``start`` with lfo_sim as the default package."""
    return lambda name, exe, params, pkg="lfo_sim": start(name, pkg, exe, params)


def _summaries(log: str) -> list[dict]:
    return [json.loads(m) for m in re.findall(r"episode \d+ done: (\{.*?\}) counts", log)]


@pytest.mark.parametrize("demonstrator,room", [("alternating", "box-3x3"), ("patrol", "hall-6x4")])
def test_dds_run_equals_pure_core_run(start, demonstrator, room):
    """Every scan, odometry reading, command, state and distribution over DDS equals the core run."""
    from lfo_sim.diffdrive.episode import run_diffdrive_episode

    seed, seconds = 3, 8.0
    with Probe(ROBOT) as probe:
        dem = start("expert", "expert", {"world": "diffdrive", "expert": demonstrator, "seed": seed,
                                         "min_subscribers": 2, "min_state_subscribers": 1})
        probe.wait_matched([C.TOPIC_ROBOT_CMD_VEL, C.TOPIC_EXPERT_STATE])
        sim = start("simulator", "simulator", {"world": "diffdrive", "room": room, "seconds": seconds,
                                               "seed": seed, "expert": demonstrator, "min_subscribers": 2})
        n_cmd = int(seconds * 10)
        try:
            assert sim.wait(120) == 0, sim.output()
            probe.wait_for(lambda: probe.count(C.TOPIC_EXPERT_STATE) >= n_cmd, 30, "all expert states")
        finally:
            sim.stop()
            assert dem.stop() == 0, dem.output()
        scans = [codecs.decode_laser_scan(m) for m in probe.msgs[C.TOPIC_ROBOT_SCAN]]
        odoms = [codecs.decode_odometry(m) for m in probe.msgs[C.TOPIC_ROBOT_ODOM]]
        cmds = [codecs.decode_twist(m) for m in probe.msgs[C.TOPIC_ROBOT_CMD_VEL]]
        states = [codecs.decode_json(m) for m in probe.msgs[C.TOPIC_EXPERT_STATE]]
        frames = {(m.header.frame_id, m.child_frame_id) for m in probe.msgs[C.TOPIC_ROBOT_ODOM]}
        scan_frames = {m.header.frame_id for m in probe.msgs[C.TOPIC_ROBOT_SCAN]}
        episode = codecs.decode_episode(probe.msgs[C.TOPIC_EPISODE][0])

    rec = run_diffdrive_episode(room, demonstrator, seconds=seconds, seed=seed)
    assert episode.map == room and episode.extra["world"] == "diffdrive" and episode.extra["commands"] == n_cmd
    assert frames == {("odom", "base_link")} and scan_frames == {"base_scan"}
    assert len(scans) == len(rec.scan_tick) and len(odoms) == len(rec.odom_tick)
    assert len(cmds) == len(states) == len(rec.cmd_tick) == n_cmd
    for i, (stamp, f) in enumerate(scans):  # stamp = acquisition time (the tick's)
        assert stamp == episode.stamp_ns(int(rec.scan_tick[i]))
        np.testing.assert_array_equal(np.asarray(f["ranges"], dtype=np.float32), rec.ranges[i], err_msg=str(i))
    if room == "hall-6x4":
        assert np.isinf(rec.ranges).any()  # "no return" travels as inf (checked equal above)
    for i, (stamp, pose, twist) in enumerate(odoms):
        assert stamp == episode.stamp_ns(int(rec.odom_tick[i]))
        assert pose[:2] == tuple(rec.odom_pose[i][:2]) and twist == tuple(rec.odom_twist[i]), i
        assert pose[2] == pytest.approx(rec.odom_pose[i][2], abs=1e-12)
    for i in range(n_cmd):
        assert cmds[i] == tuple(rec.commands[i]), i
        assert states[i]["action"] == int(rec.actions[i]), i
        assert states[i]["stamp_ns"] == episode.stamp_ns(int(rec.cmd_tick[i]))
        assert states[i]["state"] == json.loads(json.dumps(rec.states[i])), i
        assert states[i]["probs"] == pytest.approx(list(rec.probs[i]), abs=1e-12), i
    summary = _summaries(sim.output())[0]
    assert summary["bumps"] == rec.bumps and summary["timeouts"] == 0
    assert summary["final_pose"] == [round(v, 6) for v in rec.final_pose]


def _bag_steps(path) -> dict:
    """What a robot bag holds, decoded (rosbags' CDR reader): scans, odometry, commands, expert states."""
    from lfo_learner.bag.msgdefs import jazzy_typestore
    from lfo_learner.bag.reader import BagReader

    ts = jazzy_typestore()
    out: dict = {"scan": [], "odom": [], "cmd": [], "state": []}
    with BagReader(path) as r:
        episodes = r.episodes
        for m in r.messages():
            if m.topic == C.TOPIC_ROBOT_SCAN:
                msg = ts.deserialize_cdr(m.data, m.type)
                out["scan"].append((codecs.stamp_to_ns(msg.header.stamp), np.asarray(msg.ranges).tolist()))
            elif m.topic == C.TOPIC_ROBOT_ODOM:
                out["odom"].append(codecs.decode_odometry(ts.deserialize_cdr(m.data, m.type)))
            elif m.topic == C.TOPIC_ROBOT_CMD_VEL:
                out["cmd"].append(codecs.decode_twist(ts.deserialize_cdr(m.data, m.type)))
            elif m.topic == C.TOPIC_EXPERT_STATE:
                out["state"].append(json.loads(ts.deserialize_cdr(m.data, m.type).data))
    out["episodes"] = episodes
    return out


def test_recorder_puts_every_command_in_its_episodes_file(start, ros_tmp):
    """Three robot episodes over two rooms: each file holds all (and only) its episode's commands and states."""
    from lfo_sim.diffdrive.episode import run_diffdrive_episode

    out, seconds = ros_tmp / "bags", 3.0
    rec = start("recorder", "recorder", {"output_dir": str(out), "world": "diffdrive"}, pkg="lfo_learner")
    start("expert", "expert", {"world": "diffdrive", "expert": "reactive", "min_subscribers": 2,
                               "min_state_subscribers": 1})
    sim = start("simulator", "simulator", {"world": "diffdrive", "room": "box-3x3,nook-4x3", "episodes": 3,
                                           "seconds": seconds, "expert": "reactive", "min_subscribers": 2})
    assert sim.wait(120) == 0, sim.output()
    assert rec.stop() == 0, rec.output()
    files = sorted(out.glob("*.mcap"))
    assert [f.name for f in files] == ["reactive-box-3x3-0-1.mcap", "reactive-box-3x3-0.mcap",
                                       "reactive-nook-4x3-0.mcap"]
    for f in files:
        got = _bag_steps(f)
        (ep,) = got["episodes"]
        core = run_diffdrive_episode(ep["room"], "reactive", seconds=seconds, seed=0, episode_index=ep["index"])
        assert len(got["cmd"]) == len(got["state"]) == ep["commands"] == len(core.cmd_tick), f.name
        assert got["cmd"] == [tuple(c) for c in core.commands], f.name
        assert [s["episode"] for s in got["state"]] == [ep["id"]] * ep["commands"]
        assert len(got["scan"]) == len(core.scan_tick) and len(got["odom"]) == len(core.odom_tick)
    assert "/cmd_vel: received 90, written 90" in rec.output()


def test_bad_robot_parameters_exit_2_with_a_clear_message(start):
    for exe, params, needle in [("simulator", {"world": "diffdrive", "room": "nowhere"}, "box-3x3"),
                                ("simulator", {"world": "moon"}, "world"),
                                ("expert", {"world": "diffdrive", "expert": "zz"}, "alternating")]:
        proc = start(exe, exe, params)
        assert proc.wait(60) == 2, proc.output()
        out = proc.output()
        assert needle in out and "Traceback" not in out, out


def test_robot_dataset_regenerates_the_committed_bags_step_for_step(tmp_path):
    """``lfo dataset record --world diffdrive`` gives the committed bags' steps again (one room, four
    demonstrators): scans, odometry, commands, states and stamps; only receive times differ."""
    import subprocess
    import sys
    from pathlib import Path

    repo = Path(__file__).resolve().parent.parent
    out = tmp_path / "bags"
    lfo = str(Path(sys.prefix) / "bin" / "lfo")
    proc = subprocess.run([lfo, "dataset", "record", "--world", "diffdrive", "--maps", "box-3x3", "--out", str(out)],
                          env=ros_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    names = sorted(p.name for p in out.glob("*.mcap"))
    assert names == [f"{d}-box-3x3-0.mcap" for d in ("alternating", "patrol", "reactive", "wall_follower")]
    for name in names:
        new, ref = _bag_steps(out / name), _bag_steps(repo / "bags" / "diffdrive" / name)
        assert len(new["cmd"]) == len(ref["cmd"]) == 1200, name  # 120 s at 10 Hz
        for key in ("scan", "odom", "cmd", "state", "episodes"):
            assert new[key] == ref[key], (name, key)


def test_ticked_control_answers_a_tick_that_came_before_its_episode(start, tmp_path):
    """Topics are not ordered among each other: a control tick's /clock may reach the learner before the episode
    that holds it. The learner keeps such ticks and answers them once the episode is known (else the simulator
    waits for the first tick's command in vain and aborts)."""
    from lfo_learner.data.spec import FeatureSpec
    from lfo_learner.learning.training import train_from_bags
    from lfo_sim.diffdrive.session import plan_robot_session
    from lfo_sim.diffdrive.world import DiffDriveWorld

    bags = sorted((BAGS / "diffdrive").glob("alternating-*.mcap"))
    model = tmp_path / "robot.npz"
    train_from_bags(bags, model, kind="lfodbn", spec=FeatureSpec.load("turtlebot3"),
                    config={"n_states": 4, "n_iter": 3, "n_restarts": 1})
    (plan,) = plan_robot_session(["box-3x3"], episodes=1, seconds=2.0, seed=0)
    world = DiffDriveWorld(plan.room, seed=0, episode_index=0)
    lidar, stamp = world.lidar.config, plan.stamp_ns(0)
    with Probe([C.TOPIC_ROBOT_CMD_VEL]) as probe:
        # feature_spec names the shipped spec, whose bins are learned: the node uses the model's fitted spec
        start("learner", "learner", {"model_path": str(model), "mode": "control", "use_sim_time": True,
                                     "feature_spec": "turtlebot3"}, pkg="lfo_learner")
        clock, episode, scan = (probe.publisher(t) for t in (C.TOPIC_CLOCK, C.TOPIC_EPISODE, C.TOPIC_ROBOT_SCAN))
        probe.wait_for(lambda: all(p.get_subscription_count() >= 1 for p in (clock, episode, scan)), 60,
                       "the learner's clock, episode and scan subscriptions")
        probe.wait_matched([C.TOPIC_ROBOT_CMD_VEL])
        from rclpy.duration import Duration
        from rosgraph_msgs.msg import Clock

        clock.publish(Clock(clock=codecs.ns_to_stamp(stamp)))
        assert clock.wait_for_all_acked(Duration(seconds=10))
        time.sleep(0.5)  # the learner, idle, takes the acknowledged /clock long before the episode is sent
        episode.publish(codecs.encode_episode(plan.description))
        ranges = world.scan(0.0).ranges.tolist()
        scan.publish(codecs.encode_laser_scan(ranges, stamp, angle_min=lidar.angle_min,
                                              angle_increment=lidar.angle_increment, range_min=lidar.range_min,
                                              range_max=lidar.range_max, scan_time=0.2))
        probe.wait_for(lambda: probe.count(C.TOPIC_ROBOT_CMD_VEL) >= 1, 30, "the first tick's command")

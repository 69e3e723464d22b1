"""The robot world's closed-loop environment (``lfo.worlds`` entry point ``diffdrive``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_sim.diffdrive.demonstrators import COMMANDS
from lfo_sim.diffdrive.env import DiffDriveEnv, nearest_action
from lfo_sim.diffdrive.episode import run_diffdrive_episode


def test_found_through_the_worlds_entry_point():
    from lfo_learner.learning.closed_loop import world_class

    assert world_class("diffdrive") is DiffDriveEnv
    assert "box-3x3" in DiffDriveEnv.maps() and DiffDriveEnv.action_names[0] == "forward"


@pytest.mark.parametrize("demo,room", [("alternating", "box-3x3"), ("patrol", "hall-6x4")])
def test_expert_steps_reproduce_the_demonstration(demo, room):
    steps = 300  # 30 s of control ticks
    env = DiffDriveEnv(room, demo, seed=4)
    got = [env.expert_step() for _ in range(steps)]
    rec = run_diffdrive_episode(room, demo, ticks=steps * 2, seed=4)
    assert [a for a, _ in got] == rec.actions.tolist()
    np.testing.assert_array_equal(np.array([p for _, p in got]), rec.probs)
    assert json.dumps(env.states) == json.dumps(rec.states)
    s = env.summary()
    assert s.steps == steps and s.bumps == rec.bumps and s.distance_m == pytest.approx(rec.summary()["distance_m"])
    assert len(env.positions) == steps + 1
    x, y, _ = rec.final_pose
    assert env.positions[-1] == pytest.approx((round(x, 1), round(y, 1)), abs=1e-9)
    if demo == "patrol":
        assert env.task_metrics(s)["waypoints_reached"] >= 2


def test_observe_gives_the_messages_the_decision_sees():
    env = DiffDriveEnv("box-3x3", "reactive", seed=1)
    for _ in range(3):
        msgs = env.observe()
        assert set(msgs) == {C.TOPIC_ROBOT_SCAN, C.TOPIC_ROBOT_ODOM}
        stamp, f = codecs.decode_laser_scan(msgs[C.TOPIC_ROBOT_SCAN])
        assert len(f["ranges"]) == 360 and msgs[C.TOPIC_ROBOT_SCAN].header.frame_id == "base_scan"
        _, pose, _ = codecs.decode_odometry(msgs[C.TOPIC_ROBOT_ODOM])
        assert pose[:2] == env.world.pose[:2]
        env.step_action(0)


def test_a_twist_command_drives_like_its_action_and_metrics_are_defined():
    a, b = DiffDriveEnv("nook-4x3", "alternating", seed=2), DiffDriveEnv("nook-4x3", "alternating", seed=2)
    rng = np.random.default_rng(0)
    for _ in range(100):
        act = int(rng.integers(4))
        a.step_action(act)
        b.step(codecs.encode_twist(*COMMANDS[act]))
        assert a.expert_state() == b.expert_state()
    assert a.positions == b.positions and a.summary() == b.summary()
    assert set(a.task_metrics(a.summary())) == {"bumps", "distance_m", "waypoints_reached", "area_m2", "steps"}
    assert all(nearest_action(*c) == i for i, c in enumerate(COMMANDS))
    assert a.summary().area_m2 > 0


def test_expert_reference_of_the_closed_loop_experiment():
    from lfo_learner.learning.closed_loop import expert_reference

    ref = expert_reference(DiffDriveEnv, "box-3x3", "wall_follower", 50, seed=0)
    assert len(ref["positions"]) == 51 and ref["task"]["steps"] == 50 and not ref["deterministic"]

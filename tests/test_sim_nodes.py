"""The simulator and expert nodes as real processes over Fast DDS (loopback), against the pure core."""

from __future__ import annotations

import json
import re
import signal

import pytest
from rosutil import Probe

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C

pytestmark = pytest.mark.ros


@pytest.fixture
def start(start):
    """start(name, exe, params, pkg="lfo_sim"): conftest's ``start`` with lfo_sim as the default package."""
    return lambda name, exe, params, pkg="lfo_sim": start(name, pkg, exe, params)


def _episode_summaries(log: str) -> list[dict]:
    return [json.loads(m) for m in re.findall(r"episode \d+ done: (\{.*?\}) counts", log)]


@pytest.mark.parametrize("expert,map_name,steps", [("exp", "8x8-4", 300), ("str", "32x32", 200)])
def test_dds_run_equals_pure_core_run(start, expert, map_name, steps):
    """Every step over DDS (perception, action, expert state, distribution) equals the core run."""
    from lfo_sim.episode import run_episode
    from lfo_sim.experts.registry import make_expert
    from lfo_sim.maps import load_map

    seed = 7
    topics = [C.TOPIC_SCAN, C.TOPIC_CMD_VEL, C.TOPIC_EXPERT_STATE, C.TOPIC_EPISODE]
    with Probe(topics) as probe:
        exp_proc = start("expert", "expert", {"expert": expert, "seed": seed})
        probe.wait_matched([C.TOPIC_CMD_VEL, C.TOPIC_EXPERT_STATE])
        sim = start("simulator", "simulator", {
            "map": map_name, "episodes": 1, "steps": steps, "seed": seed, "expert": expert, "min_subscribers": 2,
        })
        try:
            assert sim.wait(120) == 0, sim.output()
            probe.wait_for(lambda: probe.count(C.TOPIC_CMD_VEL) >= steps, 30, "all cmd_vel")
            probe.wait_for(lambda: probe.count(C.TOPIC_EXPERT_STATE) >= steps, 30, "all expert states")
        finally:
            sim.stop()
            assert exp_proc.stop() == 0, exp_proc.output()
        scans = [codecs.decode_scan(m) for m in probe.msgs[C.TOPIC_SCAN]]
        cmds = [codecs.decode_action(m) for m in probe.msgs[C.TOPIC_CMD_VEL]]
        states = [codecs.decode_json(m) for m in probe.msgs[C.TOPIC_EXPERT_STATE]]
        episode = codecs.decode_json(probe.msgs[C.TOPIC_EPISODE][0])

    record = run_episode(load_map(map_name), make_expert(expert, seed=seed), steps=steps, episode_index=0)
    assert episode["map"] == map_name and episode["steps"] == steps
    assert len(scans) == len(cmds) == len(states) == steps
    for t in range(steps):
        stamp, ranges, intens = scans[t]
        assert stamp == cmds[t][0] == states[t]["stamp_ns"]
        assert ranges == tuple(float(d) for d in record.distances[t]), t
        assert intens == tuple(1.0 if d else 0.0 for d in record.dirt[t]), t
        assert cmds[t][1] == int(record.actions[t]), t
        assert states[t]["state"] == json.loads(json.dumps(record.states[t])), t
        assert states[t]["probs"] == pytest.approx(list(record.probs[t]), abs=1e-12), t
    summary = _episode_summaries(sim.output())[0]
    assert summary["path_length"] == record.summary.path_length
    assert summary["dirt_cleaned"] == record.summary.dirt_cleaned


def test_several_episodes_cycle_over_maps(start):
    with Probe([C.TOPIC_EPISODE]):
        exp_proc = start("expert", "expert", {"expert": "zz"})
        sim = start("simulator", "simulator", {
            "map": "8x8,8x8-2", "episodes": 3, "steps": 50, "expert": "zz", "min_subscribers": 1,
        })
        try:
            assert sim.wait(120) == 0, sim.output()
        finally:
            exp_proc.stop()
    summaries = _episode_summaries(sim.output())
    assert [s["episode"] for s in summaries] == ["zz-8x8-0-0", "zz-8x8-2-0-1", "zz-8x8-0-2"]
    assert all(s["steps"] == 50 for s in summaries)


@pytest.mark.parametrize("exe,params,needle", [
    ("simulator", {"map": "nowhere"}, "8x8-2"),  # unknown map: the valid names are listed
    ("simulator", {"steps": 0}, "steps"),
    ("simulator", {"step_period": -1.0}, "step_period"),
    ("simulator", {"timeout_policy": "pray"}, "timeout_policy"),
    ("expert", {"expert": "picasso"}, "zz"),  # unknown expert: the valid names are listed
    ("expert", {"sequence_length": 0}, "sequence_length"),
])
def test_bad_parameters_exit_2_with_a_clear_message(start, exe, params, needle):
    proc = start(exe, exe, params)
    assert proc.wait(60) == 2, proc.output()
    assert needle in proc.output()


def test_malformed_map_file_says_where(ros_tmp, start):
    bad = ros_tmp / "bad.txt"
    bad.write_text("name: bad\nvacuum_size: 1\n#####\n#V..#\n#.?.#\n#####\n")
    proc = start("simulator", "simulator", {"map": str(bad)})
    assert proc.wait(60) == 2
    out = proc.output()
    assert "bad.txt:5:3" in out and "unknown character" in out, out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signals_end_both_nodes_cleanly(start, sig):
    with Probe([C.TOPIC_CMD_VEL]) as probe:
        exp_proc = start("expert", "expert", {"expert": "rnd"})
        probe.wait_matched([C.TOPIC_CMD_VEL])
        sim = start("simulator", "simulator", {
            "map": "8x8", "steps": 1_000_000, "min_subscribers": 1, "realtime": True, "step_period": 0.01,
        })
        probe.wait_for(lambda: probe.count(C.TOPIC_CMD_VEL) >= 5, 60, "the run to start")
        assert sim.stop(sig=sig) == 0, sim.output()
        assert exp_proc.stop(sig=sig) == 0, exp_proc.output()
        assert not sim.killed and not exp_proc.killed


def test_sigusr1_dumps_the_stacks_and_the_node_goes_on(start):
    """What a supervisor asks for before it kills a node that ignored SIGINT/SIGTERM (NodeProcess.stop)."""
    import time

    proc = start("expert", "expert", {"expert": "rnd"})
    assert proc.wait_for_output("expert", 30), proc.output()
    proc.proc.send_signal(signal.SIGUSR1)
    deadline = time.monotonic() + 10
    while "most recent call first" not in proc.output() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert "most recent call first" in proc.output(), proc.output()
    assert proc.poll() is None  # still running: the dump is not a stop
    assert proc.stop(sig=signal.SIGTERM) == 0 and not proc.killed


def test_missing_reply_times_out_and_is_counted(start):
    """A driver that answers three steps then goes silent: timeouts are logged, counted, then abort."""
    answered = []
    with Probe([C.TOPIC_SCAN]) as probe:
        pub = probe.publisher(C.TOPIC_CMD_VEL)
        sim = start("simulator", "simulator", {
            "map": "8x8", "steps": 100, "step_timeout": 0.3, "max_timeouts": 3, "min_subscribers": 1,
        })
        try:
            while len(answered) < 3:
                probe.wait_for(lambda: probe.count(C.TOPIC_SCAN) > len(answered), 60, "a scan")
                stamp, _, _ = codecs.decode_scan(probe.msgs[C.TOPIC_SCAN][len(answered)])
                pub.publish(codecs.encode_action(C.RIGHT, stamp))
                pub.publish(codecs.encode_action(C.LEFT, stamp))  # a duplicate for the same step: ignored
                answered.append(stamp)
            assert sim.wait(60) == 1
        finally:
            sim.stop()
    out = sim.output()
    assert "timeout" in out and "aborting: 3 consecutive timeout(s)" in out, out

"""A shared domain: worlds side by side in namespaces, refusals instead of mixing, and ``use_sim_time``.

Measured before the fix: two simulators on one domain made the expert mix both worlds (``mismatch 24, missed
53``) and one simulator still exited 0. Now names are relative (``lfo/scan`` in the node's namespace), and a
simulator that meets another world refuses with exit code 1 and one line naming the other publisher.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
from rosutil import Probe

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.qos import qos_profile

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parent.parent


def _expert_counts(log: str) -> dict:
    found = re.findall(r"stopping \(\w+\): (\{.*?\})", log)
    assert found, log
    return ast.literal_eval(found[-1])


def _one_error_line(out: str, needle: str) -> str:
    assert "Traceback" not in out, out
    lines = [ln for ln in out.splitlines() if needle in ln]
    assert len(lines) == 1, out
    return lines[0]


def test_two_worlds_in_two_namespaces_run_side_by_side_cleanly(start, ros_tmp):
    from lfo_learner.data.dataset import load_traces

    steps, out = 300, ros_tmp / "bags"
    worlds = {"/w1": "exp", "/w2": "zz"}
    rec = start("recorder-w2", "lfo_learner", "recorder", {"output_dir": str(out)}, ns="/w2")
    experts, sims = {}, {}
    for ns, expert in worlds.items():
        readers = 2 if ns == "/w2" else 1
        experts[ns] = start(f"expert{ns[1:]}", "lfo_sim", "expert",
                            {"expert": expert, "min_subscribers": readers, "min_state_subscribers": readers - 1},
                            ns=ns)
        sims[ns] = start(f"simulator{ns[1:]}", "lfo_sim", "simulator",
                         {"map": "8x8", "steps": steps, "expert": expert, "min_subscribers": readers}, ns=ns)
    for ns, sim in sims.items():
        assert sim.wait(120) == 0, sim.output() + "\n--- its expert:\n" + experts[ns].output()
    for ns, exp in experts.items():
        assert exp.stop() == 0
        counts = _expert_counts(exp.output())
        assert counts["steps"] == steps, (ns, counts)
        assert counts["mismatch"] == counts["missed"] == counts["late"] == 0, (ns, counts)
    assert rec.stop() == 0, rec.output()
    (bag,) = sorted(out.glob("*.mcap"))
    assert bag.name == "zz-8x8-0.mcap"  # only its own namespace's world
    trace = load_traces([bag])[0]  # the bag holds root names (/lfo/scan...): the feature spec matches
    assert len(trace) == steps


def test_two_simulators_in_one_namespace_refuse_to_mix(start):
    with Probe([C.TOPIC_SCAN]) as probe:
        start("expert", "lfo_sim", "expert", {"expert": "rnd"})
        first = start("simulator-1", "lfo_sim", "simulator", {"map": "8x8", "steps": 1_000_000, "realtime": True,
                                                               "step_period": 0.01, "min_subscribers": 2})
        probe.wait_for(lambda: probe.count(C.TOPIC_SCAN) >= 5, 60, "the first world to run")
        second = start("simulator-2", "lfo_sim", "simulator", {"map": "8x8-2", "steps": 1000, "min_subscribers": 1})
        assert second.wait(60) == 1, second.output()
        line = _one_error_line(second.output(), "refusing to mix worlds")
        assert "publishers of /lfo/scan" in line and "/simulator" in line, line
        assert first.wait(60) == 1, first.output()  # the first one sees the intruder too: no silent exit 0
        _one_error_line(first.output(), "refusing to mix worlds")


def test_a_cmd_vel_with_a_foreign_stamp_is_refused(start):
    with Probe([C.TOPIC_SCAN]) as probe:
        pub = probe.publisher(C.TOPIC_CMD_VEL)
        sim = start("simulator", "lfo_sim", "simulator", {"map": "8x8", "steps": 100, "min_subscribers": 1,
                                                          "step_timeout": 30.0})
        probe.wait_for(lambda: probe.count(C.TOPIC_SCAN) >= 1, 60, "the first scan")
        stamp, _, _ = codecs.decode_scan(probe.msgs[C.TOPIC_SCAN][0])
        pub.publish(codecs.encode_action(C.STAND, stamp + 500 * 100_000_000))  # step 500 of another world
        assert sim.wait(60) == 1, sim.output()
        line = _one_error_line(sim.output(), "refusing to mix worlds")
        assert "none of this simulator's steps" in line and "cmd_vel publishers:" in line and "/probe" in line, line


def test_a_player_in_a_namespace_publishes_the_bags_topics_under_it(start):
    from sensor_msgs.msg import LaserScan

    with Probe([]) as probe:
        probe.subs["scan"] = probe.node.create_subscription(LaserScan, "/p1/lfo/scan", probe._cb("/p1/lfo/scan"),
                                                            qos_profile(C.TOPIC_SCAN))
        player = start("player", "lfo_learner", "player",
                       {"bags": [str(REPO / "bags" / "zz-8x8-0.mcap")], "rate": 0.0, "topics": [C.TOPIC_SCAN],
                        "wait_topics": [C.TOPIC_SCAN]}, ns="/p1")
        assert player.wait(60) == 0, player.output()
        probe.wait_for(lambda: probe.count("/p1/lfo/scan") >= 1000, 30, "1000 scans under /p1")


def test_nodes_honour_use_sim_time_and_the_simulator_refuses_it(start, ros_tmp):
    sim = start("simulator-sim-time", "lfo_sim", "simulator", {"use_sim_time": True})
    assert sim.wait(60) == 2, sim.output()
    line = _one_error_line(sim.output(), "use_sim_time")
    assert "source of /clock" in line, line
    # The followers run on /clock; their housekeeping timers (graph polls, retries, flushes) must not.
    out = ros_tmp / "bags"
    rec = start("recorder", "lfo_learner", "recorder", {"output_dir": str(out), "use_sim_time": True})
    exp = start("expert", "lfo_sim", "expert", {"expert": "zz", "min_subscribers": 2, "min_state_subscribers": 1,
                                                "use_sim_time": True})
    sim = start("simulator", "lfo_sim", "simulator", {"map": "8x8", "steps": 200, "expert": "zz",
                                                      "min_subscribers": 2})
    assert sim.wait(120) == 0, sim.output()
    assert exp.stop() == 0 and _expert_counts(exp.output())["steps"] == 200
    assert rec.stop() == 0, rec.output()
    assert "/lfo/scan: received 200, written 200" in rec.output()

"""The player node: a bag's messages as recorded, the bag's /clock, start paused / resume, loop, bad input."""

from __future__ import annotations

import signal
import time
from pathlib import Path

import pytest
from rosutil import Probe

from lfo_learner.tools.processes import NodeProcess, node_command, ros_env
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C

pytestmark = pytest.mark.ros

BAG = Path(__file__).resolve().parent.parent / "bags" / "seq-8x8-0.mcap"


@pytest.fixture
def player(ros_tmp, procs):
    def _start(params, bags=(str(BAG),), name="player"):
        return procs(NodeProcess(node_command("lfo_learner", "player", params, extra_args=list(bags)), name=name,
                                 env=ros_env(), log_path=ros_tmp / f"{name}.log"))

    return _start


def test_start_paused_then_resume_plays_everything_with_the_bags_clock(player):
    from lfo_learner.data.dataset import load_traces

    trace = load_traces([BAG])[0]
    with Probe([C.TOPIC_SCAN, C.TOPIC_CLOCK, C.TOPIC_CMD_VEL]) as probe:
        proc = player({"start_paused": True, "rate": 0.0})
        probe.wait_matched([C.TOPIC_SCAN, C.TOPIC_CLOCK, C.TOPIC_CMD_VEL])
        from std_srvs.srv import Trigger

        client = probe.node.create_client(Trigger, "/player/resume")
        assert client.wait_for_service(timeout_sec=30)
        time.sleep(1.0)  # measuring an absence: nothing may arrive while paused
        assert probe.count(C.TOPIC_SCAN) == 0
        future = client.call_async(Trigger.Request())
        probe.wait_for(future.done, 30, "the resume reply")
        assert future.result().success
        assert proc.wait(120) == 0, proc.output()
        probe.wait_for(lambda: probe.count(C.TOPIC_SCAN) == len(trace), 30, "every scan")
        probe.wait_for(lambda: probe.count(C.TOPIC_CLOCK) >= len(trace), 30, "the clock")
        stamps = [codecs.decode_scan(m)[0] for m in probe.msgs[C.TOPIC_SCAN]]
        clock = [codecs.stamp_to_ns(m.clock) for m in probe.msgs[C.TOPIC_CLOCK]]
    assert stamps == list(trace.stamps_ns)  # in order, as recorded
    assert clock[:len(stamps)] == stamps  # the bag's own sim time


def test_loop_replays_until_stopped(player):
    with Probe([C.TOPIC_SCAN]) as probe:
        proc = player({"loop": True, "rate": 0.0, "topics": [C.TOPIC_SCAN]})
        probe.wait_matched([C.TOPIC_SCAN])
        probe.wait_for(lambda: probe.count(C.TOPIC_SCAN) > 1500, 60, "a second pass")
        assert proc.stop(sig=signal.SIGINT) == 0


def test_bad_bag_and_unknown_topic_exit_2(player, tmp_path):
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(BAG.read_bytes()[:5000])
    p1 = player({}, bags=(str(broken),), name="p1")
    assert p1.wait(60) == 2 and "recover" in p1.output()
    p2 = player({"topics": ["/no/such/topic"]}, name="p2")
    assert p2.wait(60) == 2 and "/no/such/topic" in p2.output()
    p3 = player({}, bags=(), name="p3")
    assert p3.wait(60) == 2 and "no bag given" in p3.output()


def test_a_damaged_chunk_is_refused_at_start_up_in_one_line(player, tmp_path):
    """One flipped bit inside a chunk's compressed data: refused before anything plays, with the repair command."""
    from lfo_learner.bag.reader import McapFile

    f = McapFile(BAG)
    chunk = list(f.iter_chunks())[2]
    f.close()
    data = bytearray(BAG.read_bytes())
    data[chunk.data_offset + chunk.data_length // 2] ^= 0x08
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    proc = player({"rate": 0.0}, bags=(str(damaged),))
    assert proc.wait(60) == 2
    out = proc.output()
    assert "Traceback" not in out and "damaged span" in out and f"lfo bag recover {damaged}" in out


@pytest.mark.parametrize("clock", ["bag", "pace"])
def test_a_bag_on_sim_time_replays_at_sim_speed(player, clock):
    """The committed bags are on sim time (the recorder's log_time:=sim): 1000 steps last 100 s, so rate 40 takes
    2.5 s of wall time, whether paced by the log times (``clock:=bag``) or by the recorded /clock (``pace``)."""
    with Probe([C.TOPIC_CLOCK]) as probe:
        proc = player({"rate": 40.0, "clock": clock, "topics": [C.TOPIC_CLOCK], "wait_topics": [C.TOPIC_CLOCK]})
        probe.wait_for(lambda: probe.count(C.TOPIC_CLOCK) >= 1, 60, "the first /clock")
        t0 = time.monotonic()
        assert proc.wait(60) == 0, proc.output()
        elapsed = time.monotonic() - t0
        probe.wait_for(lambda: probe.count(C.TOPIC_CLOCK) >= 1000, 10, "the whole clock")
        clock_ns = [codecs.stamp_to_ns(m.clock) for m in probe.msgs[C.TOPIC_CLOCK]]
    sim_span = (clock_ns[-1] - clock_ns[0]) / 1e9
    assert 99.0 <= sim_span <= 100.2, sim_span
    assert 2.0 <= elapsed <= 6.0, elapsed  # sim span / rate, plus start-up and the final acknowledgements

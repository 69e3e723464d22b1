"""The recorder node as a real process: signals finish the file, SIGKILL is recoverable, the data set regenerates."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosutil import Probe

from lfo_learner.tools.processes import ros_env, shm_clean
from lfo_msgs_py import contract as C

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parent.parent
LFO = str(Path(sys.prefix) / "bin" / "lfo")


def _mcap_summary(path: Path):
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return make_reader(f).get_summary()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_finishes_a_complete_bag(start, ros_tmp, sig):
    out = ros_tmp / "bags"
    rec = start("recorder", "lfo_learner", "recorder", {"output_dir": str(out)})
    start("expert", "lfo_sim", "expert", {"expert": "exp", "min_subscribers": 2, "min_state_subscribers": 1})
    sim = start("simulator", "lfo_sim", "simulator", {"map": "8x8", "steps": 300, "expert": "exp",
                                                      "min_subscribers": 2})
    assert sim.wait(120) == 0, sim.output()
    assert rec.stop(sig=sig) == 0 and not rec.killed, rec.output()
    files = sorted(out.glob("*.mcap"))
    assert [f.name for f in files] == ["exp-8x8-0.mcap"]
    summary = _mcap_summary(files[0])
    assert summary is not None and summary.statistics is not None
    by_topic = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    assert by_topic[C.TOPIC_SCAN] == by_topic[C.TOPIC_CMD_VEL] == by_topic[C.TOPIC_EXPERT_STATE] == 300
    assert "/lfo/scan: received 300, written 300" in rec.output()


def test_sigkill_then_recover_keeps_at_least_99_percent(start, ros_tmp):
    out = ros_tmp / "bags"
    topics = [C.TOPIC_SCAN, C.TOPIC_CMD_VEL, C.TOPIC_EXPERT_STATE, C.TOPIC_POSE, C.TOPIC_CLOCK]
    with Probe(topics, raw=True) as probe:
        rec = start("recorder", "lfo_learner", "recorder", {"output_dir": str(out), "flush_period": 0.05})
        exp = start("expert", "lfo_sim", "expert", {"expert": "rnd", "min_subscribers": 3,
                                                    "min_state_subscribers": 2})
        probe.wait_matched([C.TOPIC_CMD_VEL, C.TOPIC_EXPERT_STATE])
        sim = start("simulator", "lfo_sim", "simulator", {"map": "32x32", "steps": 1_000_000, "expert": "rnd",
                                                          "realtime": True, "step_period": 0.006,
                                                          "min_subscribers": 3})
        probe.wait_for(lambda: probe.count(C.TOPIC_SCAN) >= 2000, 120, "2000 steps")
        rec.send(signal.SIGKILL)
        rec.wait(10)
        seen = sum(probe.count(t) for t in topics)
        sim.stop()
        exp.stop()
    shm_clean()  # after every partner exited: until then they keep the killed recorder's port files mapped
    files = sorted(out.glob("*.mcap"))
    assert len(files) == 1
    from lfo_learner.bag.errors import BagError
    from lfo_learner.bag.reader import BagReader

    assert _mcap_summary_or_none(files[0]) is None  # normal readers see no summary
    with pytest.raises(BagError, match="recover"):
        with BagReader(files[0]) as r:
            list(r.messages())
    fixed = ros_tmp / "fixed.mcap"
    proc = subprocess.run([LFO, "bag", "recover", str(files[0]), "-o", str(fixed), "--json"], capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    summary = _mcap_summary(fixed)
    by_topic = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
    recovered = sum(by_topic.get(t, 0) for t in topics)
    assert recovered >= 0.99 * seen, (recovered, seen, by_topic)


def _mcap_summary_or_none(path: Path):
    try:
        return _mcap_summary(path)
    except Exception:  # the mcap library raises several types on a file without footer
        return None


def test_dataset_regenerates_the_committed_bags_step_for_step(tmp_path):
    """Same seeds, same steps (perception, action, expert state, stamps); only receive times differ."""
    from lfo_learner.data.dataset import load_traces

    out = tmp_path / "bags"
    proc = subprocess.run([LFO, "dataset", "record", "--experts", "exp", "--out", str(out)],
                          env=ros_env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    names = sorted(p.name for p in out.glob("*.mcap"))
    assert len(names) == 7
    for name in names:
        new = load_traces([out / name])[0]
        ref = load_traces([REPO / "bags" / name])[0]
        assert len(new) == len(ref) == 1000
        np.testing.assert_array_equal(new.x, ref.x, err_msg=name)
        np.testing.assert_array_equal(new.y, ref.y, err_msg=name)
        np.testing.assert_array_equal(new.stamps_ns, ref.stamps_ns, err_msg=name)
        np.testing.assert_array_equal(new.oracle_probs, ref.oracle_probs, err_msg=name)
        assert json.dumps(new.expert_state) == json.dumps(ref.expert_state), name

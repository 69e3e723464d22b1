"""Bags -> traces: pairing by stamp, episode splitting, expert state, typed errors, and bags written by
rosbags' own Writer (rosbag2 directories, mcap and sqlite3 storage) giving the same traces as ours."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from bagutil import TS, make_vacuum_traces

from lfo_learner.bag.errors import (
    BagFormatError,
    MissingTopicError,
    SchemaMismatchError,
)
from lfo_learner.bag.reader import BagReader
from lfo_learner.bag.writer import BagWriter
from lfo_learner.data.dataset import bag_paths, load_traces, write_bag
from lfo_learner.data.errors import StampOrderError, UnpairedStepsError
from lfo_learner.data.spec import default_spec
from lfo_msgs_py import contract as C


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = tmp_path_factory.mktemp("dataset")
    traces = make_vacuum_traces(3, 40, seed=3)
    path = d / "demo.mcap"
    write_bag(path, traces, step_period=0.05)
    return traces, path


def _copy(src: Path, dst: Path, keep=lambda i, m: True, change=lambda i, m: m, drop_topics=()) -> None:
    """Rewrite a bag message by message (the i-th message of its topic), dropping or changing some."""
    seen: dict[str, int] = {}
    with BagReader(src) as r, BagWriter(dst) as w:
        for t in r.topics.values():
            if t.name not in drop_topics:
                w.add_topic(t.name, t.type, t.qos_profiles)
        for m in r.messages():
            i = seen[m.topic] = seen.get(m.topic, -1) + 1
            if keep(i, m):
                m = change(i, m)
                w.write(m.topic, m.data, m.log_time_ns, m.publish_time_ns)


def _same(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x.x == y.x).all() and (x.y == y.y).all() and (x.stamps_ns == y.stamps_ns).all()
        assert x.meta["id"] == y.meta["id"] and x.x_cards == y.x_cards and x.n_actions == y.n_actions
        if x.oracle_probs is None:
            assert y.oracle_probs is None
        else:
            np.testing.assert_allclose(x.oracle_probs, y.oracle_probs)


def test_round_trip_traces_episodes_and_expert_state(demo):
    traces, path = demo
    got = load_traces(path)
    assert len(got) == 3
    for src, tr in zip(traces, got):
        assert (tr.x == src.x).all() and (tr.y == src.y).all()
        np.testing.assert_allclose(tr.oracle_probs, src.oracle_probs)
        assert tr.oracle_probs.shape == (40, 5) and len(tr.expert_state) == 40
        assert tr.expert_state[0]["step"] == 0 and tr.expert_state[0]["episode"] == src.meta["id"]
        assert tr.meta["id"] == src.meta["id"] and tr.meta["map"] == src.meta["map"]
        assert tr.meta["steps"] == 40 and tr.meta["bag"] == str(path) and tr.meta["feature_spec"] == "vacuum-4beam"
        assert tr.feature_names == C.FEATURE_NAMES and tr.action_names == C.ACTIONS
        assert (np.diff(tr.stamps_ns) > 0).all() and tr.stamps_ns[0] == tr.meta["start_stamp_ns"]
    (whole,) = load_traces(path, split_episodes=False)
    assert len(whole) == 120 and [e["id"] for e in whole.meta["episodes"]] == ["ep0", "ep1", "ep2"]
    assert len(load_traces([path, path])) == 6


def test_unpaired_steps_strict_and_lenient(demo, tmp_path):
    _traces, path = demo
    bad = tmp_path / "unpaired.mcap"
    _copy(path, bad, keep=lambda i, m: not (m.topic == C.TOPIC_CMD_VEL and i in (5, 77)))
    with pytest.raises(UnpairedStepsError) as err:
        load_traces(bad)
    e = err.value
    assert (e.n_perception, e.n_action) == (2, 0) and e.perception_indices == [5, 77]
    assert "2 perception message(s) without an action" in str(e) and "strict=False" in str(e)
    with pytest.warns(UserWarning, match="dropped 2 perception"):
        got = load_traces(bad, strict=False)
    assert [len(t) for t in got] == [39, 39, 40]
    assert got[0].meta["unpaired_dropped"] == {"perception": 2, "action": 0}


def test_stamps_out_of_order(demo, tmp_path):
    _traces, path = demo
    with BagReader(path) as r:
        scans = [m for m in r.messages([C.TOPIC_SCAN])]
    swapped = tmp_path / "swapped.mcap"

    def change(i, m):  # scans 10 and 11 trade payloads: stamps go back in arrival order
        if m.topic == C.TOPIC_SCAN and i in (10, 11):
            return m._replace(data=scans[21 - i].data)
        return m

    _copy(path, swapped, change=change)
    with pytest.raises(StampOrderError, match="/lfo/scan message 11"):
        load_traces(swapped)


def test_missing_topic_and_wrong_type(demo, tmp_path):
    _traces, path = demo
    no_cmd = tmp_path / "nocmd.mcap"
    _copy(path, no_cmd, keep=lambda i, m: m.topic != C.TOPIC_CMD_VEL, drop_topics=[C.TOPIC_CMD_VEL])
    with pytest.raises(MissingTopicError, match=r"'/lfo/cmd_vel' not found .* topics present: .*/lfo/scan"):
        load_traces(no_cmd)
    wrong = tmp_path / "wrong.mcap"
    with BagWriter(wrong) as w:
        w.add_topic(C.TOPIC_SCAN, "std_msgs/msg/String")
        w.add_topic(C.TOPIC_CMD_VEL, "geometry_msgs/msg/TwistStamped")
    with pytest.raises(SchemaMismatchError, match="has type std_msgs/msg/String.*expects sensor_msgs/msg/LaserScan"):
        load_traces(wrong)


def test_partial_expert_state_and_no_expert_state(demo, tmp_path):
    _traces, path = demo
    partial = tmp_path / "partial.mcap"
    _copy(path, partial, keep=lambda i, m: not (m.topic == C.TOPIC_EXPERT_STATE and i == 3))
    got = load_traces(partial)
    assert got[0].oracle_probs is None and got[0].meta["expert_state_missing"] == 1
    assert got[1].oracle_probs is not None
    none = tmp_path / "none.mcap"
    write_bag(none, make_vacuum_traces(1, 10, oracle=False))
    (tr,) = load_traces(none)
    assert tr.oracle_probs is None and tr.expert_state is None


def test_rosbags_written_bags_give_the_same_traces(demo, tmp_path):
    """A bag written by rosbags' Writer (rosbag2 directory: metadata.yaml + mcap or sqlite3) reads the same."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    _traces, path = demo
    ours = load_traces(path)
    for plugin in (StoragePlugin.MCAP, StoragePlugin.SQLITE3):
        out = tmp_path / f"rosbags-{plugin.name.lower()}"
        with BagReader(path) as r, Writer(out, version=9, storage_plugin=plugin) as w:
            conns = {t.name: w.add_connection(t.name, t.type, typestore=TS) for t in r.topics.values()}
            for m in r.messages():
                w.write(conns[m.topic], m.log_time_ns, m.data)
        assert (out / "metadata.yaml").is_file()
        theirs = load_traces(out)
        _same(ours, theirs)
        assert theirs[0].meta["bag"] == str(out)
        with BagReader(out) as r:
            assert r.storage_identifier == plugin.name.lower()
            assert r.topics[C.TOPIC_SCAN].count == 120 and [e["id"] for e in r.episodes] == ["ep0", "ep1", "ep2"]


def test_directories_of_bags(demo, tmp_path):
    traces, path = demo
    d = tmp_path / "many"
    d.mkdir()
    for k, tr in enumerate(traces):
        write_bag(d / f"b{k}.mcap", [tr])
    (d / "notes.txt").write_text("not a bag")
    assert [p.name for p in bag_paths(d)] == ["b0.mcap", "b1.mcap", "b2.mcap"]
    got = load_traces(d)  # (each file restarts the step count, so stamps differ from the one-file bag)
    assert [(t.x.tolist(), t.y.tolist(), t.meta["id"]) for t in got] == [
        (t.x.tolist(), t.y.tolist(), t.meta["id"]) for t in traces
    ]
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(BagFormatError, match="no .mcap files"):
        load_traces(empty)
    with pytest.raises(FileNotFoundError):
        load_traces(tmp_path / "nothing-here")


def test_spec_argument_forms(demo, tmp_path):
    _traces, path = demo
    spec_file = tmp_path / "s.json"
    spec_file.write_text(json.dumps(default_spec().to_dict()))
    _same(load_traces(path), load_traces(path, spec_file))
    _same(load_traces(path), load_traces(path, "default"))
    _same(load_traces(path), load_traces(path, default_spec()))

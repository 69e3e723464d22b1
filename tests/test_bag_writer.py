"""The MCAP writer: rosbag2's file structure and metadata, QoS forms, chunking and crash behaviour, and
interop: what it writes reads back identically through rosbags, mcap-ros2-support and our reader.
"""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from bagutil import CONTRACT_TYPES, NS, TS, random_message, serialize
from mcap.reader import make_reader

from lfo_learner.bag.errors import BagError, SchemaMismatchError, TruncatedBagError
from lfo_learner.bag.msgdefs import message_definition, type_hash
from lfo_learner.bag.reader import BagReader
from lfo_learner.bag.recover import recover
from lfo_learner.bag.writer import BagWriter, normalize_qos, qos_yaml
from lfo_msgs_py import contract as C


def to_plain(obj):
    """rosbags dataclasses and mcap_ros2 objects alike as nested dicts/lists/floats (for comparison)."""
    if isinstance(obj, np.ndarray):
        return [to_plain(v) for v in obj.tolist()]
    if isinstance(obj, (list, tuple)):
        return [to_plain(v) for v in obj]
    if isinstance(obj, bytes):
        return list(obj)
    if dataclasses.is_dataclass(obj):  # rosbags: the type's fields only (not constants, not __msgtype__)
        return {name: to_plain(getattr(obj, name)) for name, _d in TS.fielddefs[obj.__msgtype__][1]}
    if hasattr(obj, "__slots__") and not isinstance(obj, (int, float, str, bool)):
        return {k: to_plain(getattr(obj, k)) for k in obj.__slots__}
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    return obj


def _write_all_types(path: Path, rng: np.random.Generator, n_per_topic: int = 20, **kw) -> dict[str, list]:
    """One topic per contract type, random messages; returns topic -> [(obj, log, pub)]."""
    sent: dict[str, list] = {}
    with BagWriter(path, **kw) as w:
        for i, t in enumerate(CONTRACT_TYPES):
            topic = f"/test/t{i}"
            w.add_topic(topic, t, C.QOS_LATCHED if i % 2 else C.QOS_STREAM)
            sent[topic] = []
        for k in range(n_per_topic):
            for i, t in enumerate(CONTRACT_TYPES):
                topic = f"/test/t{i}"
                msg = random_message(t, rng)
                log, pub = 10 * NS + (k * len(CONTRACT_TYPES) + i) * 1000, 9 * NS + k
                w.write(topic, serialize(msg, t), log, pub)
                sent[topic].append((msg, log, pub))
        w.add_episode({"id": "e0", "map": "m"})
    return sent


# --- QoS and file structure -------------------------------------------------------------------------------
def test_qos_forms_normalise_to_rosbag2_v9():
    v8 = C.QOS_LATCHED.to_rosbag2()
    out = normalize_qos(v8)
    assert out == normalize_qos(C.QOS_LATCHED) == normalize_qos([v8]) == normalize_qos(qos_yaml(out))
    p = out[0]
    assert (p["history"], p["depth"], p["reliability"], p["durability"], p["liveliness"]) == (
        "keep_last",
        C.QOS_LATCHED.depth,
        "reliable",
        "transient_local",
        "automatic",
    )
    assert p["deadline"] == {"sec": 9223372036, "nsec": 854775807}
    assert list(p) == list(v8)  # rosbag2's key order
    assert normalize_qos(None) == [] and qos_yaml([]) == "[]"
    # rosbags reads what we write
    from rosbags.interfaces import QosDurability
    from rosbags.rosbag2.metadata import parse_qos

    assert parse_qos(qos_yaml(out))[0].durability == QosDurability.TRANSIENT_LOCAL


def test_file_has_rosbag2_structure(tmp_path):
    path = tmp_path / "all.mcap"
    sent = _write_all_types(path, np.random.default_rng(1), chunk_size=4096)
    with open(path, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        summary = reader.get_summary()
        assert header.profile == "ros2"
        assert {s.name for s in summary.schemas.values()} == set(CONTRACT_TYPES)
        for s in summary.schemas.values():
            assert s.encoding == "ros2msg" and s.data.decode() == message_definition(s.name)[1]
        for ch in summary.channels.values():
            assert ch.message_encoding == "cdr"
            assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
            schema = summary.schemas[ch.schema_id]
            assert ch.metadata["topic_type_hash"] == type_hash(schema.name)
            profiles = yaml.safe_load(ch.metadata["offered_qos_profiles"])
            assert isinstance(profiles, list) and profiles[0]["reliability"] == "reliable"
        assert summary.statistics.message_count == sum(len(v) for v in sent.values())
        assert len(summary.chunk_indexes) > 1
        assert all(ci.compression == "zstd" and ci.message_index_offsets for ci in summary.chunk_indexes)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    rb = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
    assert list(rb)[:6] == [
        "version",
        "storage_identifier",
        "duration",
        "starting_time",
        "message_count",
        "topics_with_message_count",
    ]
    assert rb["version"] == 9 and rb["storage_identifier"] == "mcap" and rb["ros_distro"] == "jazzy"
    assert rb["relative_file_paths"] == ["all.mcap"] and rb["files"][0]["path"] == "all.mcap"
    assert rb["message_count"] == summary.statistics.message_count
    assert rb["compression_format"] == "" and rb["compression_mode"] == ""
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in rb["topics_with_message_count"]}
    assert counts == {k: len(v) for k, v in sent.items()}
    tm = rb["topics_with_message_count"][0]["topic_metadata"]
    assert set(tm) == {"name", "type", "serialization_format", "offered_qos_profiles", "type_description_hash"}
    assert json.loads(meta["lfo"]["episodes"]) == [{"id": "e0", "map": "m"}]
    assert "lfo_learner.bag" in json.loads(meta["lfo"]["writer"])["library"]


def test_every_reader_decodes_the_same_contents(tmp_path):
    """Our bags through rosbags' AnyReader, mcap-ros2-support and our BagReader: identical contents."""
    from rosbags.highlevel import AnyReader

    path = tmp_path / "all.mcap"
    sent = _write_all_types(path, np.random.default_rng(2), chunk_size=2048)
    expected = {t: [(to_plain(m), log, pub) for m, log, pub in v] for t, v in sent.items()}

    got_rosbags: dict[str, list] = {}
    with AnyReader([path]) as ar:
        for conn, ts, raw in ar.messages():
            got_rosbags.setdefault(conn.topic, []).append((to_plain(ar.deserialize(raw, conn.msgtype)), ts))
        qos = {c.topic: c.ext.offered_qos_profiles for c in ar.connections}
    assert {t: [(m, log) for m, log, _ in v] for t, v in expected.items()} == got_rosbags
    assert all(len(q) == 1 for q in qos.values())

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the module warns about itself on import
        from mcap_ros2.reader import read_ros2_messages
    got_mcap: dict[str, list] = {}
    for m in read_ros2_messages(str(path)):
        got_mcap.setdefault(m.channel.topic, []).append((to_plain(m.ros_msg), m.log_time_ns, m.publish_time_ns))
    assert got_mcap == expected

    got_ours: dict[str, list] = {}
    with BagReader(path) as r:
        for m in r.messages():
            got_ours.setdefault(m.topic, []).append(
                (to_plain(TS.deserialize_cdr(m.data, m.type)), m.log_time_ns, m.publish_time_ns)
            )
        assert {t: i.count for t, i in r.topics.items()} == {t: len(v) for t, v in sent.items()}
        assert r.episodes == [{"id": "e0", "map": "m"}]
    assert got_ours == expected


def test_add_topic_is_idempotent_and_checks_types(tmp_path):
    with BagWriter(tmp_path / "a.mcap") as w:
        a = w.add_topic("/lfo/scan", "sensor_msgs/LaserScan")
        assert w.add_topic("/lfo/scan", "sensor_msgs/msg/LaserScan") == a
        with pytest.raises(SchemaMismatchError):
            w.add_topic("/lfo/scan", "std_msgs/msg/String")
        with pytest.raises(BagError, match="add_topic"):
            w.write("/nope", b"\x00\x01\x00\x00", 1)
    with pytest.raises(FileExistsError):
        BagWriter(tmp_path / "a.mcap")


def test_completed_chunks_reach_the_os_before_close(tmp_path):
    """Size- and time-based chunk closing: the file grows while recording, a copy of it recovers."""
    path = tmp_path / "live.mcap"
    w = BagWriter(path, chunk_size=1 << 20, flush_interval_ns=NS)
    w.add_topic("/c", "rosgraph_msgs/msg/Clock")
    clock = TS.types["rosgraph_msgs/msg/Clock"]
    for k in range(50):  # 0.5 s of log time: below the interval, nothing written yet but the header
        w.write(
            "/c",
            serialize(
                clock(clock=TS.types["builtin_interfaces/msg/Time"](sec=k, nanosec=0)), "rosgraph_msgs/msg/Clock"
            ),
            k * NS // 100,
        )
    small = path.stat().st_size
    assert small == w.bytes_written < 100
    for k in range(50, 150):  # crosses 1 s of log time: the chunk is closed and written
        w.write(
            "/c",
            serialize(
                clock(clock=TS.types["builtin_interfaces/msg/Time"](sec=k, nanosec=0)), "rosgraph_msgs/msg/Clock"
            ),
            k * NS // 100,
        )
    assert path.stat().st_size > small
    w.flush_chunk()
    snapshot = tmp_path / "snapshot.mcap"
    snapshot.write_bytes(path.read_bytes())  # what a SIGKILL now would leave behind
    rep = recover(snapshot)
    assert rep.total_messages == 150 and not rep.had_footer
    w.close()
    with BagReader(path) as r:
        assert r.message_count == 150


def test_sigkill_loses_at_most_the_open_chunk(tmp_path):
    path = tmp_path / "killed.mcap"
    code = f"""
import os, signal, sys
from lfo_learner.bag.writer import BagWriter
w = BagWriter({str(path)!r}, chunk_size=2000)
w.add_topic("/s", "std_msgs/msg/String")
for i in range(1000):
    d = ("m%05d" % i).encode() + b"\\x00"
    w.write("/s", b"\\x00\\x01\\x00\\x00" + len(d).to_bytes(4, "little") + d, 1000 + i)
print(w.bytes_written, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert path.stat().st_size == int(proc.stdout.strip())
    with pytest.raises(TruncatedBagError, match="lfo bag recover"):
        BagReader(path)
    rep = recover(path)
    assert 950 <= rep.total_messages < 1000  # all but the open chunk (~2 KB of ~40 messages)
    with BagReader(rep.output) as r:
        datas = [m.data[8:-1].decode() for m in r.messages()]
    assert datas == [f"m{i:05d}" for i in range(rep.total_messages)]

"""The MCAP writer (rosbag2 format, interop with rosbags and mcap-ros2), the reader, the recording session
and the ``lfo bag`` commands.

Messages are built and serialised with rosbags' typestore (no rclpy). ``random_message`` and
``make_vacuum_traces`` are imported by the other bag tests.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import signal
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from lfo_learner.bag.errors import (
    BagError,
    BagFormatError,
    MissingSchemaError,
    SchemaMismatchError,
    TruncatedBagError,
    UnknownTypeError,
    WrongProfileError,
)
from lfo_learner.bag.msgdefs import (
    SEPARATOR,
    jazzy_typestore,
    message_definition,
    share_dirs,
    type_hash,
    typestore_for,
)
from lfo_learner.bag.reader import BagReader
from lfo_learner.bag.recover import recover
from lfo_learner.bag.routing import RecordingSession, stamp_from_cdr
from lfo_learner.bag.writer import BagWriter, normalize_qos, qos_yaml
from lfo_learner.data.dataset import load_traces, write_bag
from lfo_learner.data.traces import Trace
from lfo_msgs_py import contract as C

TS = jazzy_typestore()
NS = 1_000_000_000
CONTRACT_TYPES = sorted({t.type for t in C.TOPICS.values()})


# --- helpers shared with the other bag tests ---------------------------------------------------------------
def random_message(type_name: str, rng: np.random.Generator, store=TS):
    """A random instance of any type of the store (all fields filled, sequences of 0..3 elements)."""
    from rosbags.typesys.base import Nodetype

    ints = {"int8": 7, "int16": 15, "int32": 31, "int64": 62, "uint8": 8, "uint16": 16, "uint32": 32, "uint64": 63}
    np_dtype = {
        "bool": np.bool_,
        "byte": np.uint8,
        "char": np.uint8,
        "int8": np.int8,
        "uint8": np.uint8,
        "int16": np.int16,
        "uint16": np.uint16,
        "int32": np.int32,
        "uint32": np.uint32,
        "int64": np.int64,
        "uint64": np.uint64,
        "float32": np.float32,
        "float64": np.float64,
    }

    def scalar(t: str):
        if t == "bool":
            return bool(rng.integers(0, 2))
        if t in ("byte", "char"):
            return int(rng.integers(0, 128))
        if t in ints:
            bits = ints[t]
            lo = -(2**bits) if t.startswith("int") else 0
            return int(rng.integers(lo, 2**bits - 1))
        if t == "string":
            return "".join(chr(int(c)) for c in rng.integers(97, 123, int(rng.integers(0, 12))))
        return float(np.float32(rng.normal() * 10)) if t == "float32" else float(rng.normal() * 10)

    def value(desc):
        kind = desc[0]
        if kind == Nodetype.BASE:
            return scalar(desc[1][0])
        if kind == Nodetype.NAME:
            return build(desc[1])
        sub, count = desc[1]
        n = count if kind == Nodetype.ARRAY else int(rng.integers(0, 4))
        if sub[0] == Nodetype.BASE and sub[1][0] != "string":
            return np.array([scalar(sub[1][0]) for _ in range(n)], dtype=np_dtype[sub[1][0]])
        return [value(sub) for _ in range(n)]

    def build(t: str):
        fields = store.fielddefs[t][1]
        return store.types[t](**{name: value(desc) for name, desc in fields})

    return build(type_name)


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


def serialize(msg, type_name: str) -> bytes:
    return bytes(TS.serialize_cdr(msg, type_name))


def make_vacuum_traces(n_traces: int = 3, steps: int = 50, seed: int = 0, oracle: bool = True) -> list[Trace]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n_traces):
        x = rng.integers(0, 2, (steps, 8))
        y = rng.integers(0, 5, steps)
        probs = rng.dirichlet(np.ones(5), steps) if oracle else None
        meta = {"id": f"ep{k}", "map": f"map{k % 2}", "expert": "zz", "seed": seed + k}
        out.append(Trace(x=x, y=y, x_cards=(2,) * 8, n_actions=5, oracle_probs=probs, meta=meta))
    return out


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


# --- message definitions -----------------------------------------------------------------------------------
@pytest.mark.parametrize("type_name", CONTRACT_TYPES)
def test_definition_is_rosbag2_full_text_and_hash_agrees(type_name):
    encoding, text = message_definition(type_name)
    assert encoding == "ros2msg"
    pkg, _, name = type_name.split("/")
    raw = next(d / pkg / "msg" / f"{name}.msg" for d in share_dirs() if (d / pkg / "msg" / f"{name}.msg").is_file())
    assert text.startswith(raw.read_text())  # root definition first, verbatim (comments included)
    parts = text.split(f"\n{SEPARATOR}\n")
    deps = [p.split("\n", 1)[0] for p in parts[1:]]
    assert all(d.startswith("MSG: ") and d.count("/") == 1 for d in deps)  # pkg/Name, as rosbag2 writes it
    assert len(set(deps)) == len(deps)
    # the full text describes the type completely: parsing it gives the same RIHS01 hash as the .json
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(text, type_name))
    assert store.hash_rihs01(type_name) == type_hash(type_name) == TS.hash_rihs01(type_name)
    assert type_hash(type_name).startswith("RIHS01_")


def test_header_dependency_order_follows_rosbag2():
    _enc, text = message_definition("geometry_msgs/msg/TwistStamped")
    deps = [p.split("\n", 1)[0][5:] for p in text.split(f"\n{SEPARATOR}\n")[1:]]
    # depth first, each definition's dependencies in sorted order: Twist (then Vector3), then std_msgs/Header
    assert deps == ["geometry_msgs/Twist", "geometry_msgs/Vector3", "std_msgs/Header", "builtin_interfaces/Time"]


def test_unknown_type_is_a_clear_error(tmp_path):
    with pytest.raises(UnknownTypeError, match="no message definition for nosuch_msgs/msg/Thing"):
        message_definition("nosuch_msgs/msg/Thing")
    with pytest.raises(UnknownTypeError, match="not a ROS type name"):
        message_definition("not a type")
    with BagWriter(tmp_path / "a.mcap") as w:
        with pytest.raises(UnknownTypeError):
            w.add_topic("/x", "nosuch_msgs/Thing")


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


# --- file structure ----------------------------------------------------------------------------------------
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


def test_reader_yields_log_time_order_across_chunks(tmp_path):
    path = tmp_path / "order.mcap"
    rng = np.random.default_rng(3)
    times = rng.permutation(400) * 1000 + NS  # written out of order, over many small chunks
    with BagWriter(path, chunk_size=512) as w:
        w.add_topic("/a", "std_msgs/msg/String")
        w.add_topic("/b", "std_msgs/msg/String")
        for i, t in enumerate(times):
            w.write(
                "/a" if i % 3 else "/b",
                serialize(TS.types["std_msgs/msg/String"](data=str(i)), "std_msgs/msg/String"),
                int(t),
                int(t) + 5,
            )
    with BagReader(path) as r:
        ours = [(m.log_time_ns, m.topic, m.data) for m in r.messages()]
        only_b = [m.log_time_ns for m in r.messages(["/b"])]
    with open(path, "rb") as f:
        ref = [(m.log_time, c.topic, m.data) for _s, c, m in make_reader(f).iter_messages(log_time_order=True)]
    assert [t for t, _, _ in ours] == sorted(times.tolist())
    assert sorted(ours) == sorted(ref) and [t for t, _, _ in ours] == [t for t, _, _ in ref]
    assert only_b == sorted(int(t) for i, t in enumerate(times) if i % 3 == 0)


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
sys.path[:0] = {[str(Path(__file__).resolve().parents[1] / "src" / p) for p in ("lfo_msgs_py", "lfo_learner")]!r}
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


# --- reader errors -----------------------------------------------------------------------------------------
def test_reader_typed_errors(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(BagFormatError, match="not an MCAP file"):
        BagReader(junk)
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(TruncatedBagError):
        BagReader(empty)
    with pytest.raises(FileNotFoundError):
        BagReader(tmp_path / "missing.mcap")
    with pytest.raises(BagFormatError, match="metadata.yaml"):
        BagReader(tmp_path)

    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = McapWriter(f)
        w.start(profile="", library="test")
        w.finish()
    with pytest.raises(WrongProfileError, match="profile"):
        BagReader(other)

    noschema = tmp_path / "noschema.mcap"
    with open(noschema, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros2", library="test")
        cid = w.register_channel("/x", "cdr", schema_id=7)
        w.add_message(cid, 1, b"\x00\x01\x00\x00", 1)
        w.finish()
    with pytest.raises(MissingSchemaError, match="schema 7"):
        BagReader(noschema)


# --- recording session -------------------------------------------------------------------------------------
def _episode_msg(ep: dict) -> bytes:
    return serialize(TS.types["std_msgs/msg/String"](data=json.dumps(ep)), "std_msgs/msg/String")


def _session_stream(n_eps: int = 3, steps: int = 20, period: float = 0.1, seed: int = 0):
    """Messages of a simulated run as (topic, type, data, receive_ns), with DDS-like cross-topic reordering:
    the first scan of episode k+1 arrives before its /lfo/episode message, the last cmd_vel of episode k after."""
    traces = make_vacuum_traces(n_eps, steps, seed)
    tmp = Path(os.environ.get("TMPDIR", "/tmp")) / f"lfo-src-{os.getpid()}-{seed}.mcap"
    tmp.unlink(missing_ok=True)
    write_bag(tmp, traces, step_period=period)
    with BagReader(tmp) as r:
        msgs = [(m.topic, m.type, m.data, m.log_time_ns) for m in r.messages()]
    tmp.unlink()
    grid = TS.types["nav_msgs/msg/OccupancyGrid"]
    stream = []
    recv = 0
    ep_idx = -1
    for topic, typ, data, _log in msgs:
        if topic == C.TOPIC_EPISODE and ep_idx < 0:  # one latched map, published before the first episode
            ep_idx += 1
            start = json.loads(TS.deserialize_cdr(data, typ).data)["start_stamp_ns"]
            # the map of the episode (latched), stamped with the episode start
            hdr = TS.types["std_msgs/msg/Header"](
                stamp=TS.types["builtin_interfaces/msg/Time"](sec=start // NS, nanosec=start % NS), frame_id="map"
            )
            m = random_message("nav_msgs/msg/OccupancyGrid", np.random.default_rng(ep_idx))
            m = grid(header=hdr, info=m.info, data=np.zeros(4, dtype=np.int8))
            stream.append([C.TOPIC_MAP, "nav_msgs/msg/OccupancyGrid", serialize(m, "nav_msgs/msg/OccupancyGrid")])
        stream.append([topic, typ, data])
    # reorder: each episode message (but the first) moves after the first scan of its episode, and the
    # last cmd_vel of the previous episode moves after that episode message
    keys = [float(i) for i in range(len(stream))]
    ep_pos = [i for i, s in enumerate(stream) if s[0] == C.TOPIC_EPISODE]
    for k in ep_pos[1:]:
        j = next(i for i in range(k + 1, len(stream)) if stream[i][0] == C.TOPIC_SCAN)
        c = max(i for i in range(k) if stream[i][0] == C.TOPIC_CMD_VEL)
        keys[k], keys[c] = j + 0.5, j + 0.6
    stream = [s for _k, s in sorted(zip(keys, stream), key=lambda ks: ks[0])]
    for s in stream:
        recv += 1000
        s.append(recv)
    return traces, [tuple(s) for s in stream]


def _feed(session: RecordingSession, stream) -> None:
    for topic, typ, data, recv in stream:
        qos = C.TOPICS[topic].qos.to_rosbag2() if topic in C.TOPICS else None
        session.on_message(topic, typ, qos, data, recv, recv - 7)


def test_recording_routes_by_stamp_one_file_per_episode(tmp_path):
    traces, stream = _session_stream()
    session = RecordingSession(tmp_path, split="episode")
    _feed(session, stream)
    stats = session.close()
    files = [Path(f) for f in stats["files"]]
    assert [f.name for f in files] == ["zz-map0-0.mcap", "zz-map1-1.mcap", "zz-map0-2.mcap"]
    assert stats["not_yet_written"] == {} and stats["pending"] == 0
    assert stats["received"] == stats["written"]
    assert stats["topics"][C.TOPIC_SCAN] == {"received": 60, "written": 60, "rewritten": 0}
    assert stats["rewritten"][C.TOPIC_MAP] == 2  # the latched map repeated in files 2 and 3
    for f, tr in zip(files, traces):
        (got,) = load_traces(f)  # strict: every scan has its cmd_vel in the same file
        assert (got.x == tr.x).all() and (got.y == tr.y).all() and got.meta["id"] == tr.meta["id"]
        np.testing.assert_allclose(got.oracle_probs, tr.oracle_probs)
        with BagReader(f) as r:
            assert C.TOPIC_MAP in r.topics and r.topics[C.TOPIC_EPISODE].count == 1
            assert [e["id"] for e in r.episodes] == [tr.meta["id"]]
            m = next(r.messages([C.TOPIC_SCAN]))
            assert m.publish_time_ns == m.log_time_ns - 7  # source time = publish time, receive = log time
            assert r.topics[C.TOPIC_MAP].qos_profiles[0]["durability"] == "transient_local"


def test_recording_session_split_and_name_collisions(tmp_path):
    traces, stream = _session_stream(seed=1)
    (tmp_path / "zz-map0-1.mcap").write_bytes(b"exists")
    s = RecordingSession(tmp_path / "ep", split="episode", name_pattern="{expert}/{map}:{seed}")
    _feed(s, stream)
    names = [Path(f).name for f in s.close()["files"]]
    assert names == ["zz_map0_1.mcap", "zz_map1_2.mcap", "zz_map0_3.mcap"]
    s2 = RecordingSession(tmp_path / "ep", split="episode", name_pattern="{expert}/{map}:{seed}")
    _feed(s2, stream[:5])
    assert Path(s2.close()["files"][0]).name == "zz_map0_1-1.mcap"  # counter when the name exists

    sess = RecordingSession(tmp_path / "sess", split="session", session_pattern="run-{start}.mcap")
    _feed(sess, stream)
    stats = sess.close()
    (f,) = stats["files"]
    assert Path(f).name.startswith("run-") and stats["received"] == stats["written"]
    got = load_traces(f)
    assert [len(t) for t in got] == [len(t) for t in traces]
    assert all((a.x == b.x).all() and (a.y == b.y).all() for a, b in zip(got, traces))
    with pytest.raises(ValueError):
        RecordingSession(tmp_path, split="daily")


def test_recording_buffer_is_bounded_and_close_writes_everything(tmp_path):
    _traces, stream = _session_stream(n_eps=1, steps=30, seed=2)
    no_episode = [s for s in stream if s[0] != C.TOPIC_EPISODE]
    s = RecordingSession(tmp_path, split="episode", max_pending=10)
    _feed(s, no_episode)  # stamps never get an episode: the buffer stays bounded
    assert s.stats()["pending"] <= 10 and s.stats()["overflow"] > 0
    stats = s.close()
    assert stats["not_yet_written"] == {} and stats["unassigned"] <= 10
    assert sum(stats["written"].values()) == len(no_episode)


def test_recording_keeps_files_open_until_every_stream_has_passed_them(tmp_path):
    """A cmd_vel arriving after the next episode began still lands in its own episode's file."""
    traces, stream = _session_stream(seed=3)
    s = RecordingSession(tmp_path, split="episode", max_open_files=1)
    _feed(s, stream)
    stats = s.close()
    assert stats["late"] == 0
    assert stats["received"] == stats["written"] and stats["not_yet_written"] == {}
    for f, tr in zip(stats["files"], traces):
        (got,) = load_traces(f)
        assert (got.y == tr.y).all()


def test_recording_absorbs_a_backlog_behind_the_announcements(tmp_path):
    """Announcements (their own, quiet topic) overtake a long backlog of steps: nothing is misfiled."""
    traces, stream = _session_stream(n_eps=4, steps=150, seed=4)
    announcements = [m for m in stream if m[0] in (C.TOPIC_EPISODE, C.TOPIC_MAP)]
    steps = [m for m in stream if m[0] not in (C.TOPIC_EPISODE, C.TOPIC_MAP)]
    s = RecordingSession(tmp_path, split="episode", max_open_files=2)
    _feed(s, announcements + steps)
    stats = s.close()
    assert stats["late"] == 0 and stats["received"] == stats["written"]
    for f, tr in zip(stats["files"], traces):
        (got,) = load_traces(f)
        assert len(got) == len(tr) and (got.y == tr.y).all() and got.meta["id"] == tr.meta["id"]


def test_recording_late_messages_go_to_an_open_file_and_are_counted(tmp_path):
    """Truly late (its episode's file already closed, streams long past it): kept and counted."""
    traces, stream = _session_stream(n_eps=3, steps=150, seed=5)
    first_ep_cmd = next(i for i, m in enumerate(stream) if m[0] == C.TOPIC_CMD_VEL)
    late = stream[first_ep_cmd]
    s = RecordingSession(tmp_path, split="episode", max_open_files=1)
    _feed(s, stream[:first_ep_cmd] + stream[first_ep_cmd + 1:] + [late])
    stats = s.close()
    assert stats["late"] == 1
    assert stats["received"] == stats["written"] and stats["not_yet_written"] == {}
    with pytest.raises(BagError):  # ... so episode 0's file misses that action
        load_traces(stats["files"][0])


def test_stamp_from_cdr_reads_both_endiannesses():
    hdr = TS.types["std_msgs/msg/Header"](
        stamp=TS.types["builtin_interfaces/msg/Time"](sec=12, nanosec=34), frame_id="f"
    )
    pose = TS.types["geometry_msgs/msg/PoseStamped"](
        header=hdr, pose=random_message("geometry_msgs/msg/Pose", np.random.default_rng(0))
    )
    for little in (True, False):
        data = bytes(TS.serialize_cdr(pose, "geometry_msgs/msg/PoseStamped", little_endian=little))
        assert stamp_from_cdr(data) == 12 * NS + 34
    assert stamp_from_cdr(b"\x00\x01") is None


# --- commands ----------------------------------------------------------------------------------------------
def _run(argv: list[str]) -> int:
    from lfo_learner.commands import bag

    parser = argparse.ArgumentParser(prog="lfo")
    bag.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def test_bag_info_and_recover_commands(tmp_path, capsys):
    path = tmp_path / "demo.mcap"
    write_bag(path, make_vacuum_traces(2, 10))
    assert _run(["bag", "info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "Topic: /lfo/scan | Type: sensor_msgs/msg/LaserScan | Count: 20 | Serialization Format: cdr" in out
    assert "ep1  map=map1  expert=zz  seed=1  steps=10" in out and "ROS Distro:        jazzy" in out
    assert _run(["bag", "info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["message_count"] == 2 + 4 * 20 and [e["id"] for e in info["episodes"]] == ["ep0", "ep1"]

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    assert _run(["bag", "info", str(path), str(cut)]) == 2
    captured = capsys.readouterr()
    assert "Files:             demo.mcap" in captured.out
    assert f"lfo bag recover {cut}" in captured.err and "truncated" in captured.err
    assert _run(["bag", "recover", str(cut)]) == 0
    assert "Messages:" in capsys.readouterr().out
    recovered = tmp_path / "cut.recovered.mcap"
    assert _run(["bag", "info", str(recovered)]) == 0
    assert _run(["bag", "recover", str(cut)]) == 2  # exists: refuses to overwrite without -f
    assert "exists" in capsys.readouterr().err
    assert _run(["bag", "recover", str(cut), "-o", str(tmp_path / "x.mcap"), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["output"] == str(tmp_path / "x.mcap")


def test_typestore_for_uses_the_bags_definitions():
    text = "int32 a\nstring b\n"
    store = typestore_for({"my_msgs/msg/Thing": ("ros2msg", text)})
    thing = store.types["my_msgs/msg/Thing"](a=5, b="x")
    data = bytes(store.serialize_cdr(thing, "my_msgs/msg/Thing"))
    assert store.deserialize_cdr(data, "my_msgs/msg/Thing").a == 5
    assert "sensor_msgs/msg/LaserScan" in store.fielddefs  # Jazzy types stay available

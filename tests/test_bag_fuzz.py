"""Damaged bags either read or raise one of the typed bag errors: never another exception, never a hang; and
recovery of a damaged bag keeps only messages that are in the original, byte for byte.

Seeded mutations of small valid bags: truncations at random offsets, bit flips, overwritten spans,
inserted garbage records, duplicated spans. Two source bags: ours (zstd chunks with CRCs) and one without
chunk compression or CRCs (written with the plain mcap writer), so damage also reaches the CDR payloads
and the JSON/YAML texts instead of being caught by a checksum.
"""

from __future__ import annotations

import signal
import struct
import warnings

import numpy as np
import pytest
from bagutil import make_vacuum_traces
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from lfo_learner.bag.errors import BagError
from lfo_learner.bag.info import bag_info
from lfo_learner.bag.reader import BagReader
from lfo_learner.bag.recover import recover
from lfo_learner.data.dataset import load_traces, write_bag

CASES_PER_KIND = 40
CASE_TIMEOUT_S = 10


class _Hang(Exception):
    pass


@pytest.fixture(scope="module")
def sources(tmp_path_factory):
    d = tmp_path_factory.mktemp("fuzz")
    ours = d / "ours.mcap"
    write_bag(ours, make_vacuum_traces(2, 15, seed=9))
    plain = d / "plain.mcap"
    with BagReader(ours) as r, open(plain, "wb") as f:  # same content: no compression, no CRCs
        w = McapWriter(f, chunk_size=700, compression=CompressionType.NONE, enable_crcs=False)
        w.start(profile="ros2", library="fuzz")
        schemas, chans = {}, {}
        for t in r.topics.values():
            if t.type not in schemas:
                schemas[t.type] = w.register_schema(t.type, t.schema_encoding, t.definition.encode())
            chans[t.name] = w.register_channel(t.name, "cdr", schemas[t.type], {"offered_qos_profiles": "[]"})
        for m in r.messages():
            w.add_message(chans[m.topic], m.log_time_ns, m.data, m.publish_time_ns)
        for name, data in r.metadata_records:
            w.add_metadata(name, data)
        w.finish()
    return {"ours": ours.read_bytes(), "plain": plain.read_bytes()}


def _read_everything(path) -> None:
    with BagReader(path) as r:
        _ = (r.topics, r.metadata, r.rosbag2_info, r.lfo_info, r.episodes, r.start_ns, r.duration_ns)
        for _m in r.messages():
            pass
    bag_info(path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        load_traces(path, strict=False)


def _mutate(data: bytes, kind: str, rng: np.random.Generator) -> bytes:
    b = bytearray(data)
    n = len(b)
    if kind == "truncate":
        return bytes(b[: int(rng.integers(0, n))])
    if kind == "bitflip":
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(0, n))
            b[i] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if kind == "overwrite":
        i = int(rng.integers(0, n))
        k = int(rng.integers(1, 64))
        b[i : i + k] = rng.integers(0, 256, min(k, n - i), dtype=np.uint8).tobytes()
        return bytes(b)
    if kind == "garbage_record":
        i = int(rng.integers(8, n))
        op = int(rng.integers(0, 256))
        body = rng.integers(0, 256, int(rng.integers(0, 40)), dtype=np.uint8).tobytes()
        length = len(body) if rng.random() < 0.7 else int(rng.integers(0, 2**63))
        return bytes(b[:i]) + struct.pack("<BQ", op, length) + body + bytes(b[i:])
    if kind == "duplicate":
        i = int(rng.integers(0, n))
        k = int(rng.integers(1, 200))
        j = int(rng.integers(0, n))
        return bytes(b[:j]) + bytes(b[i : i + k]) + bytes(b[j:])
    raise AssertionError(kind)


def _alarm(_signum, _frame):
    raise _Hang()


@pytest.mark.parametrize("source", ["ours", "plain"])
@pytest.mark.parametrize("kind", ["truncate", "bitflip", "overwrite", "garbage_record", "duplicate"])
def test_damaged_bag_reads_or_raises_a_typed_error(sources, tmp_path, source, kind):
    seed = {"truncate": 1, "bitflip": 2, "overwrite": 3, "garbage_record": 4, "duplicate": 5}[kind]
    rng = np.random.default_rng(seed * 100 + (source == "plain"))
    path = tmp_path / "damaged.mcap"
    _read_everything_ok = 0
    typed: dict[str, int] = {}
    old = signal.signal(signal.SIGALRM, _alarm)
    try:
        for case in range(CASES_PER_KIND):
            damaged = _mutate(sources[source], kind, rng)
            path.write_bytes(damaged)
            signal.alarm(CASE_TIMEOUT_S)
            try:
                _read_everything(path)
                _read_everything_ok += 1
            except BagError as exc:
                typed[type(exc).__name__] = typed.get(type(exc).__name__, 0) + 1
            except _Hang:
                pytest.fail(f"{source}/{kind} case {case}: reading took more than {CASE_TIMEOUT_S} s")
            except Exception as exc:  # noqa: BLE001 - the point of the test
                (tmp_path / "failing.mcap").write_bytes(damaged)
                pytest.fail(f"{source}/{kind} case {case}: untyped {type(exc).__name__}: {exc}")
            finally:
                signal.alarm(0)
    finally:
        signal.signal(signal.SIGALRM, old)
    assert _read_everything_ok + sum(typed.values()) == CASES_PER_KIND
    if kind == "truncate":
        assert typed  # truncations are detected (TruncatedBagError and friends)


def test_undamaged_sources_read(sources, tmp_path):
    for name, data in sources.items():
        p = tmp_path / f"{name}.mcap"
        p.write_bytes(data)
        _read_everything(p)
        assert [len(t) for t in load_traces(p)] == [15, 15]


def _message_set(path) -> list[tuple]:
    with open(path, "rb") as f:
        return [
            (c.topic, m.sequence, m.log_time, m.publish_time, m.data)
            for _s, c, m in make_reader(f).iter_messages(log_time_order=False)
        ]


@pytest.mark.parametrize("kind", ["truncate", "bitflip", "overwrite", "garbage_record", "duplicate"])
def test_recovery_of_a_damaged_bag_keeps_only_original_messages(sources, tmp_path, kind):
    """Our bags have CRC-checked chunks: whatever the damage, nothing corrupt comes back, and the counts add up."""
    seed = {"truncate": 1, "bitflip": 2, "overwrite": 3, "garbage_record": 4, "duplicate": 5}[kind]
    rng = np.random.default_rng(seed * 100 + 7)
    orig = tmp_path / "orig.mcap"
    orig.write_bytes(sources["ours"])
    original = _message_set(orig)
    path, out = tmp_path / "damaged.mcap", tmp_path / "out.mcap"
    old = signal.signal(signal.SIGALRM, _alarm)
    try:
        for case in range(CASES_PER_KIND // 2):
            damaged = _mutate(sources["ours"], kind, rng)
            path.write_bytes(damaged)
            signal.alarm(CASE_TIMEOUT_S)
            try:
                rep = recover(path, out, overwrite=True)
            except BagError:
                continue
            except _Hang:
                pytest.fail(f"{kind} case {case}: recovery took more than {CASE_TIMEOUT_S} s")
            finally:
                signal.alarm(0)
            got = _message_set(out)
            assert set(got) <= set(original), f"{kind} case {case}: a recovered message is not in the original"
            assert rep.kept_messages == len(got)
            if rep.dropped_messages_exact and kind in ("truncate", "bitflip"):  # no message added or duplicated
                assert rep.kept_messages + rep.dropped_messages == len(original), f"{kind} case {case}"
    finally:
        signal.signal(signal.SIGALRM, old)

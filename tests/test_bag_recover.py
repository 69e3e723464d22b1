"""Crash recovery: a bag cut anywhere (or missing only its summary) is rebuilt with every message of every
complete chunk; the expected messages are computed with the mcap library, independently of our reader.
(Damage in the middle of a file: tests/test_bag_recover_resync.py.)"""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import yaml
from bagutil import make_vacuum_traces
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from lfo_learner.bag.errors import BagFormatError, TruncatedBagError
from lfo_learner.bag.reader import BagReader
from lfo_learner.bag.recover import default_output, recover
from lfo_learner.data.dataset import load_traces, write_bag


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("recover") / "src.mcap"
    write_bag(path, make_vacuum_traces(3, 120, seed=4))
    return path


def _chunks(path):
    """(end offset, [(topic, log_time, publish_time, data)]) of each chunk, via the mcap library."""
    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out = []
    for ci in summary.chunk_indexes:
        rec = next(
            iter(StreamReader(io.BytesIO(data[ci.chunk_start_offset :]), skip_magic=True, emit_chunks=True).records)
        )
        assert isinstance(rec, Chunk)
        msgs = [
            (summary.channels[m.channel_id].topic, m.log_time, m.publish_time, m.data)
            for m in breakup_chunk(rec)
            if isinstance(m, Message)
        ]
        out.append((ci.chunk_start_offset + ci.chunk_length, msgs))
    return out, summary


def _messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [
            (c.topic, m.log_time, m.publish_time, m.data) for _s, c, m in reader.iter_messages(log_time_order=False)
        ]


def test_recover_every_complete_chunk_at_many_cut_points(bag, tmp_path):
    chunks, summary = _chunks(bag)
    assert len(chunks) >= 4
    data = bag.read_bytes()
    rng = np.random.default_rng(11)
    ends = [e for e, _ in chunks][::5] + [chunks[-1][0]]  # a sample of chunk boundaries (keeps it fast)
    cuts = sorted({*ends, *(e - 1 for e in ends), *(e + 1 for e in ends), *rng.integers(60, len(data), 12).tolist()})
    for cut in cuts:
        src = tmp_path / "cut.mcap"
        src.write_bytes(data[:cut])
        with pytest.raises(TruncatedBagError):
            BagReader(src)
        out = tmp_path / "cut.recovered.mcap"
        out.unlink(missing_ok=True)
        rep = recover(src)
        assert rep.output == str(out) and not rep.had_footer
        expected = [m for end, msgs in chunks if end <= cut for m in msgs]
        got = _messages(out)
        assert got == expected, f"cut at {cut}"
        assert rep.total_messages == len(expected)
        if rep.stop_reason == "end of data section":  # what follows DataEnd is the old summary: rebuilt
            assert rep.bytes_dropped == 0 and rep.bytes_recovered <= cut
        else:
            assert rep.bytes_recovered + rep.bytes_dropped == cut
        with open(out, "rb") as f:
            reader = make_reader(f)
            s = reader.get_summary()
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert s.statistics.message_count == len(expected)
        assert all(ci.message_index_offsets for ci in s.chunk_indexes)  # indexed again
        rb = yaml.safe_load(meta["rosbag2"]["serialized_metadata"])
        assert rb["message_count"] == len(expected)
        per_topic = {t["topic_metadata"]["name"]: t["message_count"] for t in rb["topics_with_message_count"]}
        assert per_topic == {t: n for t, n in rep.messages.items()}
        # channels keep their metadata (QoS, type hash) and schemas their definitions
        for ch in s.channels.values():
            orig = next(c for c in summary.channels.values() if c.topic == ch.topic)
            assert ch.metadata == orig.metadata
            assert s.schemas[ch.schema_id].data == summary.schemas[orig.schema_id].data
        # episodes are rebuilt from the /lfo/episode messages that survived
        n_eps = sum(1 for t, *_ in expected if t == "/lfo/episode")
        assert len(json.loads(meta["lfo"]["episodes"])) == n_eps == rep.episodes


def test_recover_a_file_missing_only_its_summary(bag, tmp_path):
    data = bag.read_bytes()
    summary_start = int.from_bytes(data[-8 - 20 : -8 - 12], "little")  # footer: summary_start, offsets, crc
    src = tmp_path / "nosummary.mcap"
    src.write_bytes(data[:summary_start])  # data section complete, DataEnd included
    rep = recover(src, tmp_path / "fixed.mcap")
    assert rep.bytes_dropped == 0 and rep.stop_reason == "end of data section"
    assert _messages(tmp_path / "fixed.mcap") == _messages(bag)
    a, b = load_traces(bag), load_traces(tmp_path / "fixed.mcap")
    assert [(t.x.tolist(), t.y.tolist(), t.meta["id"]) for t in a] == [
        (t.x.tolist(), t.y.tolist(), t.meta["id"]) for t in b
    ]
    np.testing.assert_allclose(a[0].oracle_probs, b[0].oracle_probs)


def test_recover_complete_file_and_refusals(bag, tmp_path):
    out = tmp_path / "copy.mcap"
    rep = recover(bag, out)
    assert rep.had_footer and rep.bytes_dropped == 0 and "lfo" in rep.metadata_kept
    with BagReader(out) as r, BagReader(bag) as o:
        assert {t: i.count for t, i in r.topics.items()} == {t: i.count for t, i in o.topics.items()}
        assert r.episodes == o.episodes
    with pytest.raises(FileExistsError):
        recover(bag, out)
    recover(bag, out, overwrite=True)
    with pytest.raises(ValueError):
        recover(bag, bag)
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x00" * 100)
    with pytest.raises(BagFormatError):
        recover(junk)
    assert default_output("/x/a.mcap").name == "a.recovered.mcap"
    assert "Messages:" in rep.summary()


def test_recover_header_only_and_empty_files(tmp_path, bag):
    for n in (4, 12):
        src = tmp_path / f"h{n}.mcap"
        src.write_bytes(bag.read_bytes()[:n])
        rep = recover(src)
        assert rep.total_messages == 0
        with BagReader(rep.output) as r:
            assert r.message_count == 0
    empty = tmp_path / "h0.mcap"  # nothing was recorded: an "empty recovered bag" would be a false success
    empty.write_bytes(b"")
    with pytest.raises(BagFormatError, match="empty"):
        recover(empty)
    assert not default_output(empty).exists()


def test_recover_keeps_the_chunks_after_a_corrupt_chunk(bag, tmp_path):
    chunks, _summary = _chunks(bag)
    data = bytearray(bag.read_bytes())
    # flip a byte inside the compressed data of the third chunk: every other chunk survives
    start_third = chunks[1][0]
    while data[start_third] != 0x06:  # skip message index records to the chunk record itself
        start_third += 9 + int.from_bytes(data[start_third + 1 : start_third + 9], "little")
    data[start_third + 80] ^= 0xFF
    src = tmp_path / "flipped.mcap"
    src.write_bytes(bytes(data))
    rep = recover(src)
    assert rep.chunks == len(chunks) - 1 and rep.dropped_chunks == 1
    assert _messages(tmp_path / "flipped.recovered.mcap") == [
        m for i, (_e, msgs) in enumerate(chunks) if i != 2 for m in msgs
    ]
    assert rep.dropped_messages == len(chunks[2][1]) and rep.dropped_messages_exact
    assert [d["offset"] for d in rep.damaged] == [start_third] and "chunk" in rep.damaged[0]["reason"]

"""Recovery that keeps every intact chunk (lfo issue 13): damage in the middle of a file drops only the damaged
span, and the report counts exactly what was kept and dropped (messages, chunks, metadata), or says it cannot.

Expected contents come from the mcap library (chunk indexes of the undamaged original), independently of our
reader; messages are compared byte for byte, with their times and sequence numbers.
"""

from __future__ import annotations

import argparse
import io
import json
import struct

import pytest
from bagutil import make_vacuum_traces
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from lfo_learner.bag.errors import BagFormatError
from lfo_learner.bag.recover import recover
from lfo_learner.data.dataset import write_bag


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("resync") / "src.mcap"
    write_bag(path, make_vacuum_traces(3, 60, seed=5))
    return path


def _layout(path):
    """Per chunk, in file order: (record offset, data offset, data length, messages); plus the summary start."""
    data = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        off = ci.chunk_start_offset
        rec = next(iter(StreamReader(io.BytesIO(data[off:]), skip_magic=True, emit_chunks=True).records))
        assert isinstance(rec, Chunk)
        msgs = [
            (summary.channels[m.channel_id].topic, m.sequence, m.log_time, m.publish_time, m.data)
            for m in breakup_chunk(rec)
            if isinstance(m, Message)
        ]
        clen = struct.unpack_from("<I", data, off + 9 + 28)[0]
        data_len_at = off + 9 + 32 + clen
        data_len = struct.unpack_from("<Q", data, data_len_at)[0]
        out.append((off, data_len_at + 8, data_len, msgs))
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    return out, summary_start


def _messages(path):
    with open(path, "rb") as f:
        return [
            (c.topic, m.sequence, m.log_time, m.publish_time, m.data)
            for _s, c, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def _cli(argv: list[str]) -> int:
    from lfo_learner.commands import bag

    parser = argparse.ArgumentParser(prog="lfo")
    bag.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(argv)
    return args.func(args)


def _recover_json(src, out, capsys) -> dict:
    assert _cli(["bag", "recover", str(src), "-o", str(out), "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.parametrize("which", ["first", "middle", "last"])
@pytest.mark.parametrize("summary", ["intact", "cut off"])
def test_one_flipped_bit_in_chunk_k_of_n_loses_only_chunk_k(bag, tmp_path, capsys, which, summary):
    chunks, summary_start = _layout(bag)
    n = len(chunks)
    assert n >= 8
    k = {"first": 0, "middle": n // 2, "last": n - 1}[which]
    data = bytearray(bag.read_bytes())
    _off, data_at, data_len, lost = chunks[k]
    data[data_at + data_len // 2] ^= 0x10  # inside the zstd frame: the frame or the CRC fails
    if summary == "cut off":  # no summary: counts must come from the message index records after the chunk
        data = data[:summary_start]
    src = tmp_path / "flipped.mcap"
    src.write_bytes(bytes(data))
    rep = _recover_json(src, tmp_path / "out.mcap", capsys)
    kept = [m for i, (*_h, msgs) in enumerate(chunks) if i != k for m in msgs]
    if k == 0 and summary == "cut off":
        # the first chunk held every schema and channel, and the summary's copies are gone: the other chunks
        # decode, but their messages have no topic to go to; counted as such, not hidden
        assert _messages(tmp_path / "out.mcap") == []
        assert rep["kept_messages"] == 0 and rep["dropped_unknown_channel"] == len(kept)
        assert rep["dropped_messages"] == len(kept) + len(lost) and rep["dropped_messages_exact"] is True
        assert rep["kept_chunks"] == n - 1 and rep["dropped_chunks"] == 1
        return
    assert _messages(tmp_path / "out.mcap") == kept
    assert rep["kept_messages"] == len(kept) and rep["dropped_messages"] == len(lost)
    assert rep["dropped_messages_exact"] is True and rep["dropped_unknown_channel"] == 0
    assert rep["kept_chunks"] == n - 1 and rep["dropped_chunks"] == 1
    assert [d["offset"] for d in rep["damaged"]] == [chunks[k][0]] and rep["damaged"][0]["messages"] == len(lost)
    assert rep["metadata_dropped"] == 0 and "lfo" in rep["metadata_kept"] and rep["episodes"] == 3
    chunk_record_length = 9 + struct.unpack_from("<Q", data, chunks[k][0] + 1)[0]
    assert rep["bytes_dropped"] == chunk_record_length  # the chunk record, nothing more


def test_a_damaged_chunk_length_is_stepped_over_by_resynchronising(bag, tmp_path, capsys):
    """The length of chunk k is wrong, so its end is unknown: the next chunk is found by scanning."""
    chunks, _summary_start = _layout(bag)
    k = 3
    data = bytearray(bag.read_bytes())
    data[chunks[k][0] + 1 + 2] ^= 0x01  # length += 64 KiB: past the next records, not past the file
    src = tmp_path / "badlen.mcap"
    src.write_bytes(bytes(data))
    rep = _recover_json(src, tmp_path / "out.mcap", capsys)
    kept = [m for i, (*_h, msgs) in enumerate(chunks) if i != k for m in msgs]
    assert _messages(tmp_path / "out.mcap") == kept
    assert rep["dropped_chunks"] == 1 and rep["dropped_messages"] == len(chunks[k][3])
    assert rep["dropped_messages_exact"] is True


def test_two_damaged_chunks_and_a_damaged_metadata_record(bag, tmp_path, capsys):
    chunks, summary_start = _layout(bag)
    data = bytearray(bag.read_bytes())
    for k in (1, 5):
        _off, data_at, data_len, _m = chunks[k]
        data[data_at + 3] ^= 0x01
    # the "lfo" metadata record: its name length runs past the record
    with open(bag, "rb") as f:
        meta_idx = {m.name: m for m in make_reader(f).get_summary().metadata_indexes}
    lfo = meta_idx["lfo"].offset
    data[lfo + 9] ^= 0x40
    src = tmp_path / "two.mcap"
    src.write_bytes(bytes(data))
    rep = _recover_json(src, tmp_path / "out.mcap", capsys)
    kept = [m for i, (*_h, msgs) in enumerate(chunks) if i not in (1, 5) for m in msgs]
    assert _messages(tmp_path / "out.mcap") == kept
    assert rep["dropped_chunks"] == 2 and rep["dropped_messages"] == len(chunks[1][3]) + len(chunks[5][3])
    assert rep["metadata_dropped"] == 1 and rep["metadata_dropped_names"] == ["lfo"]
    assert "lfo" not in rep["metadata_kept"] and "lfo" in rep["metadata_rebuilt"]
    # the same file without its summary: the metadata loss is still counted (its name is not known then)
    src.write_bytes(bytes(data[:summary_start]))
    rep = _recover_json(src, tmp_path / "out2.mcap", capsys)
    assert rep["metadata_dropped"] == 1 and rep["metadata_dropped_names"] == []
    assert rep["dropped_messages"] == len(chunks[1][3]) + len(chunks[5][3]) and rep["dropped_messages_exact"]


def test_truncated_in_the_middle_of_a_chunk(bag, tmp_path, capsys):
    chunks, _summary_start = _layout(bag)
    k = len(chunks) // 2
    _off, data_at, data_len, _m = chunks[k]
    src = tmp_path / "cut.mcap"
    src.write_bytes(bag.read_bytes()[: data_at + data_len // 2])
    rep = _recover_json(src, tmp_path / "out.mcap", capsys)
    kept = [m for *_h, msgs in chunks[:k] for m in msgs]
    assert _messages(tmp_path / "out.mcap") == kept
    assert rep["kept_messages"] == len(kept) and rep["kept_chunks"] == k and rep["dropped_chunks"] == 1
    # the torn chunk's message indexes were never written: how many messages it held is unknown
    assert rep["dropped_messages"] == 0 and rep["dropped_messages_exact"] is False
    assert rep["damaged"][-1]["messages"] is None and rep["damaged"][-1]["end"] == src.stat().st_size
    assert rep["bytes_recovered"] + rep["bytes_dropped"] == src.stat().st_size
    assert _cli(["bag", "recover", str(src), "-o", str(tmp_path / "out3.mcap")]) == 0
    assert "unknown" in capsys.readouterr().out


def test_damage_in_the_summary_only_loses_nothing(bag, tmp_path, capsys):
    chunks, summary_start = _layout(bag)
    data = bytearray(bag.read_bytes())
    data[summary_start + 40] ^= 0x01  # inside the summary: its CRC fails
    src = tmp_path / "badsummary.mcap"
    src.write_bytes(bytes(data))
    assert _cli(["bag", "info", str(src)]) == 2
    err = capsys.readouterr().err
    assert "summary CRC mismatch" in err and f"lfo bag recover {src}" in err
    rep = _recover_json(src, tmp_path / "out.mcap", capsys)
    assert _messages(tmp_path / "out.mcap") == _messages(bag)
    assert rep["dropped_messages"] == 0 and rep["dropped_chunks"] == 0 and rep["dropped_messages_exact"]
    assert rep["metadata_dropped"] == 0 and rep["damaged"] == [] and rep["bytes_dropped"] == 0
    assert rep["summary_state"].startswith("damaged") and rep["kept_chunks"] == len(chunks)


def test_empty_file_is_refused_not_recovered(tmp_path, capsys):
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    with pytest.raises(BagFormatError, match="empty"):
        recover(empty)
    assert _cli(["bag", "recover", str(empty)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "empty" in err and "Traceback" not in err
    assert not (tmp_path / "empty.recovered.mcap").exists()
    assert _cli(["bag", "info", str(empty)]) == 2  # and info does not send the user to recover it
    err = capsys.readouterr().err
    assert "lfo bag recover" not in err and "nothing to recover" in err


def test_info_on_a_directory_names_the_file_to_recover(bag, tmp_path, capsys):
    d = tmp_path / "rosbag2_dir"
    d.mkdir()
    (d / "part_0.mcap").write_bytes(bag.read_bytes()[: bag.stat().st_size // 2])
    (d / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  version: 9\n  storage_identifier: mcap\n"
        "  relative_file_paths: [part_0.mcap]\n  compression_mode: ''\n",
        encoding="utf-8",
    )
    assert _cli(["bag", "info", "--json", str(d)]) == 2
    captured = capsys.readouterr()
    suggestion = json.loads(captured.out)["recover"]
    assert suggestion == f"lfo bag recover {d / 'part_0.mcap'}" and suggestion in captured.err
    assert _cli(suggestion.split()[1:]) == 0  # the suggested command works
    capsys.readouterr()
    assert _cli(["bag", "recover", str(d)]) == 2  # the directory itself: a one-line refusal naming what to do
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "directory" in err and f"lfo bag info {d}" in err


def test_file_names_too_long_are_one_line_errors(tmp_path, capsys):
    long_name = str(tmp_path / ("x" * 300 + ".mcap"))
    assert _cli(["bag", "info", long_name]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "too long" in err.lower()
    assert _cli(["bag", "recover", long_name]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "too long" in err.lower()

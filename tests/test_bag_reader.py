"""The MCAP reader: log-time order across chunks, topic filters, and typed errors for files it cannot read."""

from __future__ import annotations

import numpy as np
import pytest
from bagutil import NS, TS, serialize
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter

from lfo_learner.bag.errors import BagFormatError, MissingSchemaError, TruncatedBagError, WrongProfileError
from lfo_learner.bag.reader import BagReader
from lfo_learner.bag.writer import BagWriter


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

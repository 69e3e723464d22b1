"""Rebuild a complete, indexed MCAP file from one the recorder did not finish (SIGKILL, power loss).

The writer hands every finished chunk to the OS, so a killed recording is a valid MCAP prefix: header,
complete chunks (with their schemas and channels), message indexes, maybe metadata records, and a torn
last record. :func:`recover` reads that prefix record by record (length-checked, chunk CRCs verified),
stops cleanly at the first truncated or corrupt record, and writes a new file through
:class:`~lfo_learner.bag.writer.BagWriter` with the same schemas, channels (QoS and type hash metadata
included), messages (times and sequence numbers), the metadata records it could read, a recomputed
``rosbag2`` record, and the ``lfo`` record (taken over, or rebuilt from the /lfo/episode messages).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from lfo_learner.bag.errors import BagFormatError
from lfo_learner.bag.reader import (
    _MSG_HEAD,
    EPISODE_TOPIC,
    OP_MESSAGE,
    McapFile,
    decode_string_cdr,
)
from lfo_learner.bag.writer import BagWriter


@dataclass
class RecoverReport:
    """What :func:`recover` kept and what it had to drop."""

    source: str
    output: str
    messages: dict[str, int] = field(default_factory=dict)
    total_messages: int = 0
    chunks: int = 0
    bytes_total: int = 0
    bytes_recovered: int = 0
    bytes_dropped: int = 0
    dropped_messages: int = 0
    had_footer: bool = False
    stop_reason: str = ""
    episodes: int = 0
    metadata_kept: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def summary(self) -> str:
        """Human-readable report, one fact per line."""
        lines = [
            f"Recovered:         {self.source} -> {self.output}",
            f"Source state:      {'complete (had a footer)' if self.had_footer else 'unfinished (no footer)'}",
            f"Stopped at:        {self.stop_reason or 'end of file'}",
            f"Chunks recovered:  {self.chunks}",
            f"Messages:          {self.total_messages}"
            + (f" ({self.dropped_messages} dropped: unknown channel/schema)" if self.dropped_messages else ""),
            f"Bytes:             {self.bytes_recovered} of {self.bytes_total} kept, {self.bytes_dropped} dropped",
            f"Episodes:          {self.episodes}",
            f"Metadata kept:     {', '.join(self.metadata_kept) or '(none)'}",
        ]
        for topic, n in sorted(self.messages.items()):
            lines.append(f"  {topic}: {n}")
        return "\n".join(lines)


def default_output(path: str | os.PathLike[str]) -> Path:
    """``x.mcap`` -> ``x.recovered.mcap`` (next to the input)."""
    p = Path(path)
    stem = p.name[: -len(".mcap")] if p.name.endswith(".mcap") else p.name
    return p.with_name(f"{stem}.recovered.mcap")


def recover(
    path: str | os.PathLike[str],
    out: str | os.PathLike[str] | None = None,
    *,
    overwrite: bool = False,
    compression: str = "zstd",
) -> RecoverReport:
    """Rebuild ``path`` into ``out`` (default :func:`default_output`); see the module docstring.

    Raises :class:`BagFormatError` (or a subclass) if ``path`` is not an MCAP file at all; any damage
    after the header only shortens what is recovered.
    """
    src = Path(path)
    dst = Path(out) if out is not None else default_output(src)
    if dst.resolve() == src.resolve():
        raise ValueError("recover writes a new file; choose an output path other than the input")
    mf = McapFile(src, tolerant=True)
    report = RecoverReport(source=str(src), output=str(dst), bytes_total=mf.size, had_footer=mf.has_footer)
    tmp = dst.with_name(dst.name + ".part")
    tmp.unlink(missing_ok=True)
    try:
        writer = BagWriter(tmp, compression=compression, flush_interval_ns=None, info={"recovered_from": src.name})
        try:
            episodes = _copy(mf, writer, report)
            lfo = next((d for n, d in mf.metadata if n == "lfo"), None)
            kept_eps = _episodes_from_lfo(lfo)
            for ep in kept_eps if kept_eps is not None else episodes:
                writer.add_episode(ep)
            report.episodes = len(writer.episodes)
            for name, data in mf.metadata:
                if name in ("rosbag2", "lfo"):
                    continue
                writer.add_metadata(name, data)
                report.metadata_kept.append(name)
            if lfo is not None:
                report.metadata_kept.append("lfo")
        finally:
            writer.close()
        if dst.exists() and not overwrite:
            raise FileExistsError(f"{dst} exists already; not overwriting (pass overwrite=True / choose -o)")
        os.replace(tmp, dst)
    finally:
        mf.close()
        tmp.unlink(missing_ok=True)
    report.bytes_recovered = mf.good_end
    # bytes after an intact data section are the old summary: rebuilt, not lost
    report.bytes_dropped = 0 if mf.reached_data_end else max(0, (mf.data_end or mf.size) - mf.good_end)
    report.stop_reason = mf.stop_reason
    return report


def _copy(mf: McapFile, writer: BagWriter, report: RecoverReport) -> list[dict]:
    """Copy every message of every intact chunk (and loose message) in file order; returns episodes seen."""
    channel_topic: dict[int, str] = {}
    episodes: list[dict] = []
    seen_eps: set[str] = set()

    def topic_of(cid: int) -> str | None:
        if cid in channel_topic:
            return channel_topic[cid]
        ch = mf.channels.get(cid)
        if ch is None:
            return None
        sc = mf.schemas.get(ch.schema_id)
        if sc is None:
            return None
        writer.add_raw_topic(ch.topic, sc.name, sc.encoding, sc.data, ch.message_encoding, ch.metadata)
        channel_topic[cid] = ch.topic
        return ch.topic

    def emit(cid: int, seq: int, lt: int, pt: int, data: bytes) -> None:
        topic = topic_of(cid)
        if topic is None:
            report.dropped_messages += 1
            return
        writer.write(topic, data, lt, pt, sequence=seq)
        report.messages[topic] = report.messages.get(topic, 0) + 1
        report.total_messages += 1
        if topic == EPISODE_TOPIC:
            try:
                ep = json.loads(decode_string_cdr(data))
            except (BagFormatError, ValueError):
                return
            if isinstance(ep, dict):
                key = str(ep.get("id", len(episodes)))
                if key not in seen_eps:
                    seen_eps.add(key)
                    episodes.append(ep)

    # interleave chunks and loose records by file offset, like the original file
    items: list[tuple[int, str, Any]] = [(ref.offset, "chunk", ref) for ref in mf.chunks]
    items += [(pos, "loose", (op, body)) for pos, op, body in mf.loose if op == OP_MESSAGE]
    items.sort(key=lambda it: it[0])
    for _off, kind, obj in items:
        if kind == "chunk":
            report.chunks += 1
            for op, raw, s, e in mf.chunk_records(obj):
                if op == OP_MESSAGE:
                    cid, seq, lt, pt = _MSG_HEAD.unpack_from(raw, s)
                    emit(cid, seq, lt, pt, raw[s + 22 : e])
        else:
            _op, body = obj
            cid, seq, lt, pt = _MSG_HEAD.unpack_from(body, 0)
            emit(cid, seq, lt, pt, body[22:])
    return episodes


def _episodes_from_lfo(rec: dict[str, str] | None) -> list[dict] | None:
    if rec is None or "episodes" not in rec:
        return None
    try:
        eps = json.loads(rec["episodes"])
    except ValueError:
        return None
    if not isinstance(eps, list):
        return None
    return [e for e in eps if isinstance(e, dict)]

"""Rebuild a complete, indexed MCAP file from a damaged one: unfinished (SIGKILL, power loss) or corrupted.

The writer hands every finished chunk to the OS, so a killed recording is a valid MCAP prefix: header,
complete chunks (with their schemas and channels), message indexes, maybe metadata records, and a torn
last record. A bit flip or an overwritten span damages one record in the middle instead. :func:`recover`
reads the file record by record (length-checked, chunk CRCs verified) with a tolerant
:class:`~lfo_learner.bag.reader.McapFile`, which steps over each damaged span to the next intact record, and
writes a new file through :class:`~lfo_learner.bag.writer.BagWriter` with the same schemas, channels (QoS and
type hash metadata included), messages (times and sequence numbers), the metadata records it could read, a
recomputed ``rosbag2`` record, and the ``lfo`` record (taken over, or rebuilt from the /lfo/episode messages).

Why the report counts losses from several sources: a lost chunk's messages are known only from what
survives about it. In order of trust: the summary's statistics and chunk/metadata indexes (if the summary
is intact), else the message index records that follow the lost chunk; when neither survives the count is
a floor and ``dropped_messages_exact`` is False, never a silent 0.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode

from lfo_learner.bag.errors import BagFormatError
from lfo_learner.bag.reader import EPISODE_TOPIC, McapFile, decode_string_cdr
from lfo_learner.bag.writer import BagWriter


@dataclass
class RecoverReport:
    """What :func:`recover` kept and what it had to drop (messages, chunks, metadata, bytes)."""

    source: str
    output: str
    messages: dict[str, int] = field(default_factory=dict)  # kept, per topic
    kept_messages: int = 0
    dropped_messages: int = 0  # known to be lost (a floor when dropped_messages_exact is False)
    dropped_messages_exact: bool = True
    dropped_unknown_channel: int = 0  # of dropped_messages: read, but their channel or schema was lost
    kept_chunks: int = 0
    dropped_chunks: int = 0
    damaged: list[dict[str, Any]] = field(default_factory=list)  # one entry per damaged span
    summary_state: str = ""  # "intact", "missing" or "damaged (why)": the summary is rebuilt in any case
    data_section_complete: bool = True  # False: the file was cut, what followed the cut is unknown
    bytes_total: int = 0
    bytes_recovered: int = 0
    bytes_dropped: int = 0
    had_footer: bool = False
    stop_reason: str = ""
    episodes: int = 0
    metadata_kept: list[str] = field(default_factory=list)
    metadata_rebuilt: list[str] = field(default_factory=list)
    metadata_dropped: int = 0
    metadata_dropped_names: list[str] = field(default_factory=list)  # those the summary's index names

    @property
    def total_messages(self) -> int:
        """Messages in the recovered file (the name older callers use for :attr:`kept_messages`)."""
        return self.kept_messages

    @property
    def chunks(self) -> int:
        """Chunks recovered (the name older callers use for :attr:`kept_chunks`)."""
        return self.kept_chunks

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "total_messages": self.total_messages, "chunks": self.chunks}

    def summary(self) -> str:
        """Human-readable report, one fact per line."""
        unknown = [f"in {n} damaged span(s) whose message indexes are lost"] if (
            n := sum(1 for d in self.damaged if d["messages"] is None)
        ) else []
        if not self.data_section_complete:
            unknown.append("after the point where the file was cut")
        dropped = f"{self.dropped_messages} dropped" if self.dropped_messages_exact else (
            f"{self.dropped_messages} dropped, plus an unknown number {' and '.join(unknown)}"
        )
        if self.dropped_unknown_channel:
            dropped += f", {self.dropped_unknown_channel} of them on a lost channel/schema"
        meta_dropped = str(self.metadata_dropped)
        if self.metadata_dropped_names:
            meta_dropped += f" ({', '.join(self.metadata_dropped_names)})"
        lines = [
            f"Recovered:         {self.source} -> {self.output}",
            f"Source state:      {'complete (had a footer)' if self.had_footer else 'unfinished (no footer)'}",
            f"Summary:           {self.summary_state} (rebuilt)",
            f"Stopped at:        {self.stop_reason or 'end of file'}",
            f"Chunks:            {self.kept_chunks} kept, {self.dropped_chunks} dropped",
            f"Messages:          {self.kept_messages} kept, {dropped}",
            f"Bytes:             {self.bytes_recovered} of {self.bytes_total} kept, {self.bytes_dropped} dropped",
            f"Episodes:          {self.episodes}",
            f"Metadata kept:     {', '.join(self.metadata_kept) or '(none)'}",
            f"Metadata rebuilt:  {', '.join(self.metadata_rebuilt) or '(none)'}",
            f"Metadata dropped:  {meta_dropped}",
        ]
        for d in self.damaged:
            lost = "unknown" if d["messages"] is None else str(d["messages"])
            lines.append(f"Damaged:           bytes {d['offset']}-{d['end']}: {d['reason']} ({lost} messages lost)")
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

    Raises :class:`BagFormatError` (or a subclass) if ``path`` is empty or not an MCAP file at all; any
    damage after the header only drops the damaged spans (each intact chunk after them is kept).
    """
    src = Path(path)
    dst = Path(out) if out is not None else default_output(src)
    if dst.resolve() == src.resolve():
        raise ValueError("recover writes a new file; choose an output path other than the input")
    if src.is_file() and src.stat().st_size == 0:
        raise BagFormatError(f"{src} is empty (0 bytes): nothing was recorded, there is nothing to recover")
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
            report.metadata_rebuilt = ["rosbag2"] + ([] if lfo is not None else ["lfo"])
        finally:
            writer.close()
        if dst.exists() and not overwrite:
            raise FileExistsError(f"{dst} exists already; not overwriting (pass overwrite=True / choose -o)")
        os.replace(tmp, dst)
    finally:
        mf.close()
        tmp.unlink(missing_ok=True)
    _count_losses(mf, report)
    return report


def _count_losses(mf: McapFile, report: RecoverReport) -> None:
    """Fill in what was dropped, from the most trustworthy source that survived (see the module docstring)."""
    report.stop_reason = mf.stop_reason
    report.summary_state = (
        "intact" if mf.summary_ok else f"damaged ({mf.summary_damage})" if mf.summary_damage else "missing"
    )
    report.bytes_dropped = sum(d.end - d.offset for d in mf.damage)
    # bytes after an intact data section are the old summary: rebuilt, not lost
    walk_end = mf.good_end if mf.reached_data_end else (mf.data_end or mf.size)
    report.bytes_recovered = walk_end - report.bytes_dropped
    report.damaged = [
        {
            "offset": d.offset,
            "end": d.end,
            "reason": d.reason,
            "record": _record_name(d.opcode),
            "kind": d.kind,
            "messages": d.messages if d.messages_known else None,
        }
        for d in mf.damage
    ]
    kept_offsets = {c.offset for c in mf.iter_chunks()}
    if mf.summary_ok and mf.chunk_index_offsets:
        report.dropped_chunks = len(set(mf.chunk_index_offsets) - kept_offsets)
    else:
        report.dropped_chunks = sum(1 for d in mf.damage if d.kind == "chunk")
    lost = sum(d.messages for d in mf.damage)
    # without footer or DataEnd the file was cut: nothing says how much was recorded after the cut
    report.data_section_complete = mf.has_footer or mf.reached_data_end
    report.dropped_messages_exact = report.data_section_complete and all(d.messages_known for d in mf.damage)
    if mf.summary_ok and mf.statistics is not None:  # the writer's own total: exact whatever else was lost
        read = report.kept_messages + report.dropped_unknown_channel
        lost = max(lost, int(mf.statistics["message_count"]) - read)
        report.dropped_messages_exact = True
    report.dropped_messages = report.dropped_unknown_channel + lost
    if mf.summary_ok and mf.metadata_index:
        kept = set(mf.metadata_offsets)
        report.metadata_dropped_names = [name for off, name in mf.metadata_index if off not in kept]
        report.metadata_dropped = len(report.metadata_dropped_names)
    else:
        report.metadata_dropped = sum(1 for d in mf.damage if d.opcode == Opcode.METADATA and d.kind == "other")


def _record_name(opcode: int | None) -> str:
    try:
        return Opcode(opcode).name.lower() if opcode is not None else "unreadable"
    except ValueError:
        return f"opcode {opcode:#x}"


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
            report.dropped_unknown_channel += 1
            return
        writer.write(topic, data, lt, pt, sequence=seq)
        report.messages[topic] = report.messages.get(topic, 0) + 1
        report.kept_messages += 1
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

    report.kept_chunks = sum(1 for _ in mf.iter_chunks())
    for m in mf.message_records():
        emit(m.channel_id, m.sequence, m.log_time, m.publish_time, m.data)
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

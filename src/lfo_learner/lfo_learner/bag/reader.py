"""Read bags: MCAP files (ours, rosbag2's, rosbags') and rosbag2 directories (metadata.yaml + files).

Why our own MCAP record parser instead of ``mcap.reader``: a damaged file must end in one typed
:mod:`~lfo_learner.bag.errors` error (never ``struct.error``, ``KeyError`` or a multi-GiB allocation from a
flipped length byte), recovery needs exact byte offsets of the last intact record, and reading only
the records the dataset needs is faster. The parser checks every length against the file, chunk CRCs,
the summary CRC, decompressed sizes, and that each chunk's messages lie in its declared time range.

Messages come out in log-time order across chunks and files (k-way merge over chunks sorted by start
time; ties keep file order), as ``rosbag2`` plays them. rosbag2 directories stored as sqlite3, or with
file/message compression, are read through ``rosbags.rosbag2.Reader``.
"""

from __future__ import annotations

import heapq
import json
import mmap
import operator
import os
import re
import struct
import zlib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, NamedTuple

import yaml
from mcap.opcode import Opcode

from lfo_learner.bag.errors import (
    BagError,
    BagFormatError,
    MissingSchemaError,
    TruncatedBagError,
    WrongProfileError,
)
from lfo_msgs_py.contract import TOPIC_EPISODE
from lfo_msgs_py.episode import order_key
from lfo_msgs_py.qos import parse_rosbag2_yaml, rosbag2_profiles

MAGIC = b"\x89MCAP0\r\n"
FOOTER_SIZE = 1 + 8 + 20  # opcode, length, summary_start, summary_offset_start, summary_crc
#: Refuse chunks that claim to decompress to more than this (a flipped size byte must not allocate GiBs).
MAX_CHUNK_BYTES = 1 << 30
EPISODE_TOPIC = TOPIC_EPISODE

_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_first = operator.itemgetter(0)
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_OPLEN = struct.Struct("<BQ")
_MSG_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK_HEAD = struct.Struct("<QQQI")
#: Bytes before a message record's data: what the body of a message record must at least hold.
MESSAGE_HEADER_SIZE = _MSG_HEAD.size
#: Records that may follow one another in the data section; recovery resynchronises only at these.
_RESYNC_OPS = frozenset(
    int(op)
    for op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.CHUNK, Opcode.MESSAGE_INDEX, Opcode.METADATA,
               Opcode.DATA_END)
)
#: Records that never sit inside a chunk: the only ones trusted after a damaged chunk (an uncompressed chunk's
#: own message, schema and channel records must not come back as loose records).
_OUTSIDE_CHUNK_OPS = frozenset(int(op) for op in (Opcode.CHUNK, Opcode.MESSAGE_INDEX, Opcode.METADATA, Opcode.DATA_END))
#: Candidate record starts: one of the resync opcodes, then a length below 4 GiB (its upper 4 bytes are zero).
_RESYNC_AT = re.compile(rb"(?=[\x03-\x07\x0c\x0f].{4}\x00\x00\x00\x00)", re.DOTALL)


# --- plain data --------------------------------------------------------------------------------------------
class BagMessage(NamedTuple):
    """One raw message: ``data`` is the CDR bytes; times in ns (log = receive, publish = source)."""

    topic: str
    type: str
    data: bytes
    log_time_ns: int
    publish_time_ns: int
    sequence: int = 0


@dataclass(frozen=True)
class SchemaRec:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRec:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class TopicInfo:
    """What a bag says about one topic."""

    name: str
    type: str
    count: int
    message_encoding: str = "cdr"
    qos_profiles: list[dict] = field(default_factory=list)
    type_hash: str = ""
    schema_encoding: str = ""
    definition: str = ""


@dataclass(frozen=True, slots=True)
class ChunkInfo:
    """One chunk record of the data section, located and checked but not decompressed (mcap's ``Chunk``
    without its data, named like its fields). ``offset``/``length`` span the whole record."""

    offset: int
    length: int
    message_start_time: int
    message_end_time: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data_offset: int
    data_length: int


class MessageRecord(NamedTuple):
    """One MCAP message record as stored (mcap's ``Message``): channel id, sequence, times in ns, CDR bytes."""

    channel_id: int
    sequence: int
    log_time: int
    publish_time: int
    data: bytes


@dataclass
class Damage:
    """A span of the data section that a tolerant walk could not read, and what it is known to have held.

    ``opcode`` is what the span's first record header claimed (None if not even that was readable);
    ``kind`` is what the span most likely was: ``"chunk"`` (its opcode says so, or its body has a chunk's
    shape: a flipped opcode bit must not hide a lost chunk), ``"message"``, ``"other"`` (a record that holds
    no messages) or ``"unknown"``. A lost chunk's messages are counted from the message index records that
    follow it; ``messages_known`` stays False when none survive, so a report can say "unknown" instead of a
    wrong 0.
    """

    offset: int
    end: int
    reason: str
    opcode: int | None
    kind: str = "unknown"
    messages: int = 0
    messages_known: bool = True


_KNOWN_OPS = frozenset(int(op) for op in Opcode)
#: Data-section records that hold no messages (a damaged one loses none).
_NO_MESSAGE_OPS = frozenset(
    int(op)
    for op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE_INDEX, Opcode.METADATA, Opcode.ATTACHMENT, Opcode.DATA_END)
)


# --- byte cursors ------------------------------------------------------------------------------------------
class _Cur:
    """Bounds-checked little-endian reader over one record body."""

    __slots__ = ("b", "p", "end", "what")

    def __init__(self, b: bytes | memoryview, start: int = 0, end: int | None = None, what: str = "record") -> None:
        self.b, self.p, self.end, self.what = b, start, len(b) if end is None else end, what

    def _need(self, n: int) -> int:
        p = self.p
        if n < 0 or p + n > self.end:
            raise BagFormatError(f"corrupt {self.what}: field runs past the end of the record")
        self.p = p + n
        return p

    def u16(self) -> int:
        return _U16.unpack_from(self.b, self._need(2))[0]

    def u32(self) -> int:
        return _U32.unpack_from(self.b, self._need(4))[0]

    def u64(self) -> int:
        return _U64.unpack_from(self.b, self._need(8))[0]

    def raw(self, n: int) -> bytes:
        p = self._need(n)
        return bytes(self.b[p : p + n])

    def str(self) -> str:
        n = self.u32()
        try:
            return self.raw(n).decode("utf-8")
        except UnicodeDecodeError:
            raise BagFormatError(f"corrupt {self.what}: string is not UTF-8") from None

    def bytes32(self) -> bytes:
        return self.raw(self.u32())

    def strmap(self) -> dict[str, str]:
        n = self.u32()
        end = self.p + n
        if end > self.end:
            raise BagFormatError(f"corrupt {self.what}: map runs past the end of the record")
        out: dict[str, str] = {}
        while self.p < end:
            k = self.str()
            out[k] = self.str()
        if self.p != end:
            raise BagFormatError(f"corrupt {self.what}: map length does not match its entries")
        return out


def parse_schema(body: bytes | memoryview) -> SchemaRec:
    c = _Cur(body, what="schema record")
    return SchemaRec(c.u16(), c.str(), c.str(), c.bytes32())


def parse_channel(body: bytes | memoryview) -> ChannelRec:
    c = _Cur(body, what="channel record")
    return ChannelRec(c.u16(), c.u16(), c.str(), c.str(), c.strmap())


def parse_metadata(body: bytes | memoryview) -> tuple[str, dict[str, str]]:
    c = _Cur(body, what="metadata record")
    return c.str(), c.strmap()


def decompress_chunk(compression: str, data: bytes, usize: int, crc: int) -> bytes:
    """Decompressed chunk records; BagFormatError on unknown compression, size or CRC mismatch."""
    if usize > MAX_CHUNK_BYTES:
        raise BagFormatError(f"corrupt chunk: claims {usize} uncompressed bytes")
    try:
        if compression == "":
            raw = data
        elif compression == "zstd":
            import zstandard

            declared = zstandard.frame_content_size(data)
            if declared not in (-1, usize):
                raise BagFormatError(f"corrupt chunk: zstd frame holds {declared} bytes, chunk says {usize}")
            raw = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
        elif compression == "lz4":
            import lz4.frame

            raw = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=usize)
        else:
            raise BagFormatError(f"unsupported chunk compression {compression!r}")
    except BagFormatError:
        raise
    except Exception as exc:  # zstd/lz4 raise their own error types on garbage
        raise BagFormatError(f"corrupt chunk: {compression} decompression failed ({exc})") from None
    if len(raw) != usize:
        raise BagFormatError(f"corrupt chunk: decompressed to {len(raw)} bytes, expected {usize}")
    if crc and zlib.crc32(raw) != crc:
        raise BagFormatError("corrupt chunk: CRC mismatch")
    return raw


def decode_string_cdr(data: bytes) -> str:
    """The ``data`` of a serialized ``std_msgs/String`` (either CDR endianness)."""
    if len(data) < 8 or data[0] != 0:
        raise BagFormatError("not a CDR std_msgs/String")
    little = bool(data[1] & 1)
    (n,) = struct.unpack_from("<I" if little else ">I", data, 4)
    if n == 0 or 8 + n > len(data):
        raise BagFormatError("corrupt std_msgs/String: length runs past the message")
    try:
        return bytes(data[8 : 8 + n - 1]).decode("utf-8")
    except UnicodeDecodeError:
        raise BagFormatError("corrupt std_msgs/String: not UTF-8") from None


# --- one MCAP file -----------------------------------------------------------------------------------------
class McapFile:
    """Index of one MCAP file: header, summary, chunk list, metadata, standalone records.

    ``tolerant=False`` (reading) raises TruncatedBagError for a file without footer and BagFormatError
    for anything corrupt. ``tolerant=True`` (recovery) records each damaged span in :attr:`damage` and
    resynchronises at the next intact record (the end of the damaged one if its length still leads to a
    record, else the next chunk or message record found by scanning), so every intact chunk stays listed.

    Public API: :meth:`iter_chunks` (:class:`ChunkInfo`), :meth:`chunk_messages` (one chunk, log-time
    order), :meth:`message_records` (everything, file order, as :class:`MessageRecord`), ``schemas``,
    ``channels``, ``metadata``, ``statistics`` and, for recovery, ``damage``, ``summary_ok``,
    ``chunk_index_offsets``, ``metadata_index`` and ``metadata_offsets``.
    """

    def __init__(self, path: str | os.PathLike[str], *, tolerant: bool = False) -> None:
        self.path = Path(path)
        self.tolerant = tolerant
        self.schemas: dict[int, SchemaRec] = {}
        self.channels: dict[int, ChannelRec] = {}
        self._chunks: list[ChunkInfo] = []
        self._loose: list[tuple[int, int, bytes]] = []  # (offset, opcode, body) of records outside chunks
        self.metadata: list[tuple[str, dict[str, str]]] = []
        self.metadata_offsets: list[int] = []  # file offset of each entry of ``metadata``
        self.statistics: dict[str, Any] | None = None
        self.profile = ""
        self.library = ""
        self.has_footer = False
        self.summary_ok = False  # a summary section was present and read without damage
        self.summary_damage = ""  # why the summary was not used, if it was there
        self.chunk_index_offsets: list[int] = []  # chunk offsets the summary lists (tolerant mode only)
        self.metadata_index: list[tuple[int, str]] = []  # (offset, name) the summary lists (tolerant mode only)
        self.damage: list[Damage] = []
        self.good_end = 0  # end offset of the last intact data-section record
        self.data_end = 0
        self.stop_reason = ""
        self.reached_data_end = False  # the walk ended at a DataEnd record (data section complete)
        self._lost_chunk: Damage | None = None  # the damaged chunk the next message indexes belong to
        self._mmap: mmap.mmap | None = None
        try:
            self._f: BinaryIO = open(self.path, "rb")  # noqa: SIM115 - closed in close()
        except IsADirectoryError:
            raise BagFormatError(
                f"{self.path} is a directory, not an MCAP file; name one of its .mcap files "
                f"(lfo bag info {self.path} names a damaged one)"
            ) from None
        try:
            self.size = os.fstat(self._f.fileno()).st_size
            self._open()
        except BaseException:
            self.close()
            raise
        finally:
            if self._mmap is not None:
                self._mmap.close()
                self._mmap = None

    def close(self) -> None:
        self._f.close()

    # low-level I/O
    def _read_at(self, off: int, n: int) -> bytes:
        self._f.seek(off)
        b = self._f.read(n)
        if len(b) != n:
            raise BagFormatError(f"unexpected end of file at offset {off}")
        return b

    def _open(self) -> None:
        head = self._f.read(8 + 9)
        if not head and not self.tolerant:
            raise TruncatedBagError(str(self.path), "empty file, 0 bytes", recoverable=False)
        if len(head) < 8:
            if MAGIC.startswith(head):
                self._truncated_head(f"only {len(head)} bytes")
                return
            raise BagFormatError(f"{self.path} is not an MCAP file (bad magic)")
        if head[:8] != MAGIC:
            raise BagFormatError(f"{self.path} is not an MCAP file (bad magic)")
        if len(head) < 17:
            self._truncated_head("no complete header record")
            return
        op, ln = _OPLEN.unpack_from(head, 8)
        if op != Opcode.HEADER:
            raise BagFormatError(f"{self.path}: first record is not an MCAP header (opcode {op:#x})")
        if 17 + ln > self.size:
            self._truncated_head("header record incomplete")
            return
        c = _Cur(self._read_at(17, ln), what="header record")
        self.profile, self.library = c.str(), c.str()
        if self.profile != "ros2":
            raise WrongProfileError(f"{self.path} has MCAP profile {self.profile!r}, expected 'ros2' (ROS 2 CDR)")
        self.data_start = 17 + ln
        footer = self._footer()
        if footer is None:
            if not self.tolerant:
                raise TruncatedBagError(str(self.path), "no footer")
            data_end = self.size
        else:
            self.has_footer = True
            summary_start, summary_offset_start, summary_crc = footer
            footer_pos = self.size - 8 - FOOTER_SIZE
            if summary_start:
                if not self.data_start <= summary_start <= footer_pos:
                    self._bad("footer points outside the file")
                    summary_start = 0
                elif not self._summary(summary_start, summary_offset_start, summary_crc, footer_pos):
                    summary_start = 0  # (tolerant) a damaged summary says nothing, not even where it starts
            data_end = summary_start or footer_pos
        self.data_end = data_end
        self._walk(self.data_start, data_end)

    def _truncated_head(self, detail: str) -> None:
        """A file cut before its header ended: nothing to read (recovery yields an empty bag)."""
        if not self.tolerant:
            raise TruncatedBagError(str(self.path), detail)
        self.data_start = self.good_end = self.data_end = self.size
        self.stop_reason = detail

    def _bad(self, msg: str) -> None:
        if not self.tolerant:
            raise BagFormatError(f"{self.path}: {msg}")
        self.summary_damage = msg

    def _footer(self) -> tuple[int, int, int] | None:
        if self.size < 8 + 9 + FOOTER_SIZE + 8:
            return None
        tail = self._read_at(self.size - 8 - FOOTER_SIZE, FOOTER_SIZE + 8)
        if tail[-8:] != MAGIC:
            return None
        op, ln = _OPLEN.unpack_from(tail, 0)
        if op != Opcode.FOOTER or ln != 20:
            return None
        return struct.unpack_from("<QQI", tail, 9)

    def _summary(self, start: int, offset_start: int, crc: int, footer_pos: int) -> bool:
        """Read the summary section; False (tolerant mode) if it is damaged."""
        blob = self._read_at(start, footer_pos - start)
        if crc:
            tail = self._read_at(footer_pos, 1 + 8 + 16)
            if zlib.crc32(tail, zlib.crc32(blob)) != crc:
                self._bad("summary CRC mismatch")
                return False
        pos, n = 0, len(blob)
        try:
            while pos < n:
                if pos + 9 > n:
                    raise BagFormatError("summary record header runs past the summary")
                op, ln = _OPLEN.unpack_from(blob, pos)
                body_start, body_end = pos + 9, pos + 9 + ln
                if body_end > n:
                    raise BagFormatError("summary record runs past the summary")
                body = memoryview(blob)[body_start:body_end]
                if op == Opcode.SCHEMA:
                    s = parse_schema(body)
                    self.schemas[s.id] = s
                elif op == Opcode.CHANNEL:
                    ch = parse_channel(body)
                    self.channels[ch.id] = ch
                elif op == Opcode.STATISTICS:
                    self.statistics = _parse_statistics(body)
                elif self.tolerant and op == Opcode.CHUNK_INDEX:
                    c = _Cur(body, what="chunk index record")
                    c.u64(), c.u64()  # message start and end time
                    self.chunk_index_offsets.append(c.u64())
                elif self.tolerant and op == Opcode.METADATA_INDEX:
                    c = _Cur(body, what="metadata index record")
                    off, _ln = c.u64(), c.u64()
                    self.metadata_index.append((off, c.str()))
                pos = body_end
        except BagFormatError as exc:
            self._bad(str(exc))
            self.statistics = None
            self.chunk_index_offsets, self.metadata_index = [], []
            return False
        self.summary_ok = True
        return True

    def _walk(self, start: int, end: int) -> None:
        """Index the data section: chunk headers, loose records; stop at DataEnd, footer or (reading) damage."""
        pos = start
        self.good_end = start
        f = self._f
        while pos < end:
            try:
                if pos + 9 > end:
                    raise BagFormatError("truncated record header")
                f.seek(pos)
                hdr = f.read(9)
                if len(hdr) != 9:
                    raise BagFormatError("truncated record header")
                op, ln = _OPLEN.unpack_from(hdr, 0)
                body_start = pos + 9
                body_end = body_start + ln
                if body_end > end:
                    raise BagFormatError(f"record (opcode {op:#x}) runs past the end of the data")
                if op == Opcode.DATA_END:
                    self.good_end = body_end
                    self.reached_data_end = True
                    self.stop_reason = "end of data section"
                    return
                if op == Opcode.FOOTER:
                    self.stop_reason = "footer"
                    return
                self._take(op, pos, body_start, ln)
            except BagFormatError as exc:
                if not self.tolerant:
                    raise BagFormatError(f"{self.path} at offset {pos}: {exc}") from None
                pos = self._skip_damage(pos, end, str(exc))
                continue
            pos = body_end
            self.good_end = pos
        self.stop_reason = self.stop_reason or "end of file"

    def _take(self, op: int, pos: int, body_start: int, ln: int) -> None:
        """Index one data-section record that fits in the data section (BagFormatError if it is corrupt)."""
        if op != Opcode.MESSAGE_INDEX:
            self._lost_chunk = None  # message indexes follow their chunk directly: attribution ends here
        if op == Opcode.CHUNK:
            self._chunks.append(self._chunk_info(pos, body_start, ln))
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE, Opcode.METADATA):
            body = self._read_at(body_start, ln)
            if op == Opcode.SCHEMA:
                s = parse_schema(body)
                self.schemas.setdefault(s.id, s)
            elif op == Opcode.CHANNEL:
                ch = parse_channel(body)
                self.channels.setdefault(ch.id, ch)
            elif op == Opcode.METADATA:
                self.metadata.append(parse_metadata(body))
                self.metadata_offsets.append(pos)
            elif ln < MESSAGE_HEADER_SIZE:
                raise BagFormatError("corrupt message record: too short")
            self._loose.append((pos, op, body))
        elif op == Opcode.MESSAGE_INDEX:
            if self.tolerant:  # the index of a lost chunk tells how many messages it held
                n = _message_index_entries(self._read_at(body_start, ln))
                if self._lost_chunk is not None:
                    self._lost_chunk.messages += n
                    self._lost_chunk.messages_known = True
        elif op in (Opcode.ATTACHMENT, Opcode.HEADER) or op >= 0x80:
            pass  # attachments are unused, 0x80+ are private records
        else:
            raise BagFormatError(f"unexpected record opcode {op:#x} in the data section")

    def _chunk_info(self, pos: int, body_start: int, ln: int) -> ChunkInfo:
        """The chunk record at ``pos``, its header checked (tolerant mode: its content too)."""
        if ln < _CHUNK_HEAD.size + 4 + 8:
            raise BagFormatError("corrupt chunk record: too short")
        head = self._read_at(body_start, min(ln, _CHUNK_HEAD.size + 4 + 256))
        start_ns, end_ns, usize, crc = _CHUNK_HEAD.unpack_from(head, 0)
        c = _Cur(head, _CHUNK_HEAD.size, what="chunk record")
        clen = c.u32()
        if clen > 64:
            raise BagFormatError("corrupt chunk record: compression name too long")
        try:
            compression = c.raw(clen).decode("ascii")
        except UnicodeDecodeError:
            raise BagFormatError("corrupt chunk record: bad compression name") from None
        data_len_off = body_start + _CHUNK_HEAD.size + 4 + clen
        (data_len,) = _U64.unpack(self._read_at(data_len_off, 8))
        data_offset = data_len_off + 8
        if data_offset + data_len > body_start + ln:
            raise BagFormatError("corrupt chunk record: data runs past the record")
        if end_ns < start_ns:
            raise BagFormatError("corrupt chunk record: end time before start time")
        chunk = ChunkInfo(pos, 9 + ln, start_ns, end_ns, usize, crc, compression, data_offset, data_len)
        if self.tolerant:  # recovery keeps only chunks that decode; find out now
            self._walk_chunk(chunk, None)
        return chunk

    # recovery: damaged spans and resynchronisation
    def _skip_damage(self, pos: int, end: int, reason: str) -> int:
        """Record the damaged span from ``pos``; return the offset of the next intact record (or ``end``).

        Resumes at the damaged record's own end if a record starts there, else at the first intact record a
        scan finds. Bytes between the record's own end and that one are a span of their own, classified by
        their own header: an overwrite may have hit a message index and the chunk after it.
        """
        op, ln, kind = self._classify(pos, end)
        body_end = pos + 9 + ln if ln is not None and pos + 9 + ln <= end else None
        if body_end is not None and self._intact_at(body_end, end, kind != "chunk"):
            nxt = body_end
        else:
            nxt = self._scan(pos + 1, end, kind != "chunk")
        if body_end is not None and body_end < nxt:
            self._add_damage(pos, body_end, reason, op, kind)
            gop, _gln, gkind = self._classify(body_end, end)
            self._add_damage(body_end, nxt, "unreadable record", gop, gkind)
        else:
            self._add_damage(pos, nxt, reason, op, kind)
        return nxt

    def _classify(self, pos: int, end: int) -> tuple[int | None, int | None, str]:
        """(opcode, length, kind) of the possibly damaged record at ``pos`` (see :class:`Damage`)."""
        hdr = self._read_at(pos, min(9, end - pos))
        op = hdr[0] if hdr else None
        ln = _U64.unpack_from(hdr, 1)[0] if len(hdr) == 9 else None
        if op == Opcode.CHUNK or (ln is not None and self._chunk_shaped(pos, ln, end)):
            kind = "chunk"
        elif op == Opcode.MESSAGE:
            kind = "message"
        elif op in _NO_MESSAGE_OPS:
            kind = "other"
        else:
            kind = "unknown"
        return op, ln, kind

    def _add_damage(self, pos: int, nxt: int, reason: str, op: int | None, kind: str) -> None:
        d = Damage(pos, nxt, f"{reason} at offset {pos}", op, kind)
        if self._lost_chunk is not None and kind != "chunk":  # the lost chunk's index may be (partly) in here
            self._lost_chunk.messages_known = False
        self._lost_chunk = None
        if kind == "chunk":
            d.messages_known = False  # until its message indexes turn up
            self._lost_chunk = d
        elif kind == "message":
            d.messages = 1
        elif kind == "unknown":
            d.messages_known = False
        self.damage.append(d)
        if nxt >= self.data_end:
            self.stop_reason = d.reason

    def _chunk_shaped(self, pos: int, ln: int, end: int) -> bool:
        """Whether the record body at ``pos`` is laid out like a chunk (whatever its opcode byte says)."""
        if ln < _CHUNK_HEAD.size + 4 + 8 or pos + 9 + _CHUNK_HEAD.size + 4 > end:
            return False
        head = self._read_at(pos + 9, min(_CHUNK_HEAD.size + 4 + 4 + 8, end - pos - 9))
        clen = _U32.unpack_from(head, _CHUNK_HEAD.size)[0]
        name_at = _CHUNK_HEAD.size + 4
        if clen not in (0, 3, 4) or name_at + clen + 8 > len(head):
            return False
        if head[name_at : name_at + clen] not in (b"", b"lz4", b"zstd"):
            return False
        (data_len,) = _U64.unpack_from(head, name_at + clen)
        return name_at + clen + 8 + data_len == ln

    def _scan(self, start: int, end: int, inner_ok: bool) -> int:
        """Offset of the first record from ``start`` that checks out as intact, else ``end``."""
        if start >= end:
            return end
        if self._mmap is None:
            self._mmap = mmap.mmap(self._f.fileno(), 0, access=mmap.ACCESS_READ)
        for m in _RESYNC_AT.finditer(self._mmap, start, end):
            q = m.start()
            if self._intact_at(q, end, inner_ok):
                return q
        return end

    def _intact_at(self, q: int, end: int, inner_ok: bool) -> bool:
        """Whether a plausible record starts at ``q`` (a chunk must decode; others must parse and be followed
        by a plausible record header). ``inner_ok=False`` refuses kinds that also live inside chunks."""
        if q == end:
            return True
        if q + 9 > end:
            return False
        op, ln = _OPLEN.unpack_from(self._read_at(q, 9), 0)
        body_end = q + 9 + ln
        if op not in _RESYNC_OPS or body_end > end or (not inner_ok and op not in _OUTSIDE_CHUNK_OPS):
            return False
        try:
            if op == Opcode.CHUNK:
                self._chunk_info(q, q + 9, ln)  # decoded, CRC checked: nothing more convincing
                return True
            if op == Opcode.DATA_END:
                return ln == 4
            if ln > MAX_CHUNK_BYTES:
                return False
            body = self._read_at(q + 9, ln)
            if op == Opcode.MESSAGE_INDEX:
                _message_index_entries(body)
            elif op == Opcode.MESSAGE:
                if ln < MESSAGE_HEADER_SIZE or (self.channels and _U16.unpack_from(body, 0)[0] not in self.channels):
                    return False
            elif op == Opcode.METADATA:
                _parse_whole(body, "metadata record", lambda c: (c.str(), c.strmap()))
            elif op == Opcode.SCHEMA:
                _parse_whole(body, "schema record", lambda c: (c.u16(), c.str(), c.str(), c.bytes32()))
            elif op == Opcode.CHANNEL:
                _parse_whole(body, "channel record", lambda c: (c.u16(), c.u16(), c.str(), c.str(), c.strmap()))
        except BagFormatError:
            return False
        if body_end == end:
            return True
        if body_end + 9 > end:
            return False
        nop, nln = _OPLEN.unpack_from(self._read_at(body_end, 9), 0)
        return (nop in _KNOWN_OPS or nop >= 0x80) and body_end + 9 + nln <= end

    # chunk content
    def iter_chunks(self) -> Iterator[ChunkInfo]:
        """The intact chunks, in file order."""
        return iter(self._chunks)

    def chunk_raw(self, chunk: ChunkInfo) -> bytes:
        """A chunk's records, decompressed and CRC-checked."""
        return decompress_chunk(
            chunk.compression, self._read_at(chunk.data_offset, chunk.data_length), chunk.uncompressed_size,
            chunk.uncompressed_crc,
        )

    def _walk_chunk(self, chunk: ChunkInfo, channel_ids: set[int] | None) -> list[tuple[int, int, int, int, bytes]]:
        """The one walk over a chunk's records: (log_time, channel_id, publish_time, sequence, data) of its
        messages in record order; registers the schemas and channels it holds; BagFormatError if corrupt.

        The hot loop of reading: one unpack per record header and per message header, opcodes as locals.
        """
        raw = self.chunk_raw(chunk)
        out: list[tuple[int, int, int, int, bytes]] = []
        append = out.append
        unpack_oplen, unpack_msg, head = _OPLEN.unpack_from, _MSG_HEAD.unpack_from, MESSAGE_HEADER_SIZE
        op_message, op_schema, op_channel = int(Opcode.MESSAGE), int(Opcode.SCHEMA), int(Opcode.CHANNEL)
        lo, hi = chunk.message_start_time, chunk.message_end_time
        pos, n = 0, len(raw)
        while pos < n:
            if pos + 9 > n:
                raise BagFormatError(f"{self.path}: corrupt chunk at {chunk.offset}: record header past the chunk end")
            op, ln = unpack_oplen(raw, pos)
            s = pos + 9
            pos = s + ln
            if pos > n:
                raise BagFormatError(f"{self.path}: corrupt chunk at {chunk.offset}: record past the chunk end")
            if op == op_message:
                if ln < head:
                    raise BagFormatError(f"{self.path}: corrupt message record in chunk at {chunk.offset}")
                cid, seq, lt, pt = unpack_msg(raw, s)
                if lt < lo or lt > hi:
                    raise BagFormatError(
                        f"{self.path}: corrupt chunk at {chunk.offset}: message time outside the chunk's range"
                    )
                if channel_ids is None or cid in channel_ids:
                    append((lt, cid, pt, seq, raw[s + head : pos]))
            elif op == op_schema:
                sc = parse_schema(memoryview(raw)[s:pos])
                self.schemas.setdefault(sc.id, sc)
            elif op == op_channel:
                ch = parse_channel(memoryview(raw)[s:pos])
                self.channels.setdefault(ch.id, ch)
        return out

    def chunk_messages(self, chunk: ChunkInfo, channel_ids: set[int] | None) -> list[tuple[int, int, int, int, bytes]]:
        """(log_time, channel_id, publish_time, sequence, data) of a chunk's messages, sorted by log time."""
        out = self._walk_chunk(chunk, channel_ids)
        out.sort(key=_first)
        return out

    def _loose_messages(self) -> Iterator[tuple[int, MessageRecord]]:
        """(offset, record) of the message records outside chunks."""
        head = MESSAGE_HEADER_SIZE
        for pos, op, body in self._loose:
            if op == Opcode.MESSAGE:
                cid, seq, lt, pt = _MSG_HEAD.unpack_from(body, 0)
                yield pos, MessageRecord(cid, seq, lt, pt, body[head:])

    def message_records(self) -> Iterator[MessageRecord]:
        """Every message of the intact chunks and loose message records, in file order (what recovery copies).

        A chunk's schemas and channels are registered before its first message is yielded.
        """
        loose = list(self._loose_messages())
        k = 0
        for chunk in self._chunks:
            while k < len(loose) and loose[k][0] < chunk.offset:
                yield loose[k][1]
                k += 1
            for lt, cid, pt, seq, data in self._walk_chunk(chunk, None):
                yield MessageRecord(cid, seq, lt, pt, data)
        for _pos, rec in loose[k:]:
            yield rec

    def ensure_channels(self) -> None:
        """Make sure every channel and schema is known (files without summary keep them in chunks)."""
        if self.statistics is not None and self.channels:
            return
        counts: dict[int, int] = {}
        start, end = None, None
        for chunk in self._chunks:
            for lt, cid, _pt, _seq, _d in self._walk_chunk(chunk, None):
                counts[cid] = counts.get(cid, 0) + 1
                start = lt if start is None else min(start, lt)
                end = lt if end is None else max(end, lt)
        for _pos, m in self._loose_messages():
            counts[m.channel_id] = counts.get(m.channel_id, 0) + 1
            start = m.log_time if start is None else min(start, m.log_time)
            end = m.log_time if end is None else max(end, m.log_time)
        self.statistics = {
            "message_count": sum(counts.values()),
            "message_start_time": start or 0,
            "message_end_time": end or 0,
            "channel_message_counts": counts,
        }

    def sources(self, channel_ids: set[int] | None) -> list[_Source]:
        """Message sources (chunks and loose messages) for the merge, in file order."""
        out: list[_Source] = []
        for chunk in self._chunks:
            out.append(_Source(chunk.message_start_time, chunk.message_end_time, self, chunk, None))
        for _pos, m in self._loose_messages():
            if channel_ids is None or m.channel_id in channel_ids:
                lt = m.log_time
                out.append(_Source(lt, lt, self, None, [(lt, m.channel_id, m.publish_time, m.sequence, m.data)]))
        return out


def _parse_statistics(body: bytes | memoryview) -> dict[str, Any]:
    c = _Cur(body, what="statistics record")
    stats: dict[str, Any] = {
        "message_count": c.u64(),
        "schema_count": c.u16(),
        "channel_count": c.u32(),
        "attachment_count": c.u32(),
        "metadata_count": c.u32(),
        "chunk_count": c.u32(),
        "message_start_time": c.u64(),
        "message_end_time": c.u64(),
    }
    m = c.u32()
    if m % 10:
        raise BagFormatError("corrupt statistics record")
    counts = {}
    for _ in range(m // 10):
        cid = c.u16()
        counts[cid] = c.u64()
    stats["channel_message_counts"] = counts
    return stats


def _message_index_entries(body: bytes) -> int:
    """How many messages a message index record lists (BagFormatError if its array does not fill it)."""
    c = _Cur(body, what="message index record")
    c.u16()
    n = c.u32()
    if n % 16 or c.p + n != len(body):
        raise BagFormatError("corrupt message index record")
    return n // 16


def _parse_whole(body: bytes, what: str, parse: Callable[[_Cur], object]) -> None:
    """Parse ``body`` with ``parse`` and insist it used every byte (how a resync candidate proves itself)."""
    c = _Cur(body, what=what)
    parse(c)
    if c.p != len(body):
        raise BagFormatError(f"corrupt {what}: trailing bytes")


class _Source:
    __slots__ = ("start", "end", "file", "ref", "msgs")

    def __init__(self, start: int, end: int, file: McapFile, ref: ChunkInfo | None, msgs: list | None) -> None:
        self.start, self.end, self.file, self.ref, self.msgs = start, end, file, ref, msgs

    def load(self, channel_ids: set[int] | None) -> list:
        if self.msgs is None:
            assert self.ref is not None
            self.msgs = self.file.chunk_messages(self.ref, channel_ids)
        return self.msgs


def merge_sources(
    sources: list[tuple[int, _Source]], channel_ids: dict[int, set[int] | None]
) -> Iterator[tuple[int, _Source, tuple]]:
    """k-way merge of (file index, source) by log time; yields (file index, source, message tuple)."""
    order = sorted(range(len(sources)), key=lambda i: (sources[i][1].start, i))
    heap: list[tuple[int, int, int]] = []  # (log_time, source order, position)
    loaded: dict[int, list] = {}
    nxt = 0
    while heap or nxt < len(order):
        # Load the next source when nothing is active, or when it starts before the earliest active message.
        if nxt < len(order) and (not heap or sources[order[nxt]][1].start <= heap[0][0]):
            i = order[nxt]
            nxt += 1
            msgs = sources[i][1].load(channel_ids[sources[i][0]])
            if msgs:
                loaded[i] = msgs
                heapq.heappush(heap, (msgs[0][0], i, 0))
            continue
        if len(heap) == 1:  # fast path: one active source that ends before the next one starts
            _t, i, p = heap[0]
            msgs = loaded[i]
            limit = sources[order[nxt]][1].start if nxt < len(order) else None
            if limit is None or msgs[-1][0] < limit:
                heap.clear()
                fi, src = sources[i]
                for k in range(p, len(msgs)):
                    yield fi, src, msgs[k]
                del loaded[i]
                continue
        _t, i, p = heapq.heappop(heap)
        msgs = loaded[i]
        fi, src = sources[i]
        yield fi, src, msgs[p]
        if p + 1 < len(msgs):
            heapq.heappush(heap, (msgs[p + 1][0], i, p + 1))
        else:
            del loaded[i]


# --- the public reader -------------------------------------------------------------------------------------
class BagReader:
    """A bag: one ``.mcap`` file or a rosbag2 directory. Use as a context manager.

    ``messages(topics)`` yields :class:`BagMessage` in log-time order. ``topics``, ``metadata`` (records
    by name), ``rosbag2_info`` (the parsed ``rosbag2_bagfile_information``), ``lfo_info`` and ``episodes``
    describe the bag.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._files: list[McapFile] = []
        self._rosbags: Any = None
        self.metadata_records: list[tuple[str, dict[str, str]]] = []
        self._rosbag2_info: dict[str, Any] | None = None
        self._rosbag2_parsed = False
        self.storage_identifier = "mcap"
        self._topics: dict[str, TopicInfo] = {}
        self._channel_topic: list[dict[int, tuple[str, str]]] = []
        self._episodes: list[dict] | None = None
        try:
            self._open()
        except BaseException:
            self.close()
            raise

    # opening
    def _open(self) -> None:
        if not self.path.exists():
            raise FileNotFoundError(f"no such bag: {self.path}")
        if self.path.is_dir():
            self._open_dir()
        else:
            self._open_files([self.path])

    def _open_dir(self) -> None:
        meta_path = self.path / "metadata.yaml"
        if not meta_path.is_file():
            raise BagFormatError(f"{self.path} is a directory without metadata.yaml (not a rosbag2 bag)")
        try:
            doc = yaml.load(meta_path.read_text(encoding="utf-8"), Loader=_YAML_LOADER)
            info = doc["rosbag2_bagfile_information"]
            storage = info["storage_identifier"]
            rel = [self.path / Path(p).name for p in info["relative_file_paths"]]
            compression = (info.get("compression_mode") or "").lower()
        except (yaml.YAMLError, KeyError, TypeError, OSError, UnicodeDecodeError) as exc:
            raise BagFormatError(f"{meta_path}: not rosbag2 metadata ({exc})") from None
        self._rosbag2_info, self._rosbag2_parsed = info, True
        self.storage_identifier = str(storage)
        missing = [str(p) for p in rel if not p.exists()]
        if missing:
            raise BagFormatError(f"{self.path}: files listed in metadata.yaml are missing: {', '.join(missing)}")
        if storage == "mcap" and compression in ("", "none"):
            self._open_files(rel)
        elif storage in ("mcap", "sqlite3"):
            self._open_rosbags()
        else:
            raise BagFormatError(f"{self.path}: storage {storage!r} is not supported (mcap, sqlite3)")

    def _open_files(self, paths: list[Path]) -> None:
        counts: dict[str, int] = {}
        for p in paths:
            try:
                mf = McapFile(p)
                self._files.append(mf)
                mf.ensure_channels()
            except BagError as exc:
                exc.file = exc.file or str(p)
                raise
            self.metadata_records.extend(mf.metadata)
            cmap: dict[int, tuple[str, str]] = {}
            per_channel = (mf.statistics or {}).get("channel_message_counts", {})
            for cid, ch in mf.channels.items():
                schema = mf.schemas.get(ch.schema_id)
                if schema is None:
                    raise MissingSchemaError(
                        f"{p}: channel {ch.topic!r} refers to schema {ch.schema_id}, which is not in the file"
                    )
                cmap[cid] = (ch.topic, schema.name)
                counts[ch.topic] = counts.get(ch.topic, 0) + int(per_channel.get(cid, 0))
                if ch.topic not in self._topics:
                    try:
                        qos = parse_rosbag2_yaml(ch.metadata.get("offered_qos_profiles", ""))
                    except ValueError as exc:
                        raise BagFormatError(f"{p}: channel {ch.topic!r} has bad offered_qos_profiles: {exc}") from None
                    self._topics[ch.topic] = TopicInfo(
                        ch.topic,
                        schema.name,
                        0,
                        ch.message_encoding,
                        qos,
                        ch.metadata.get("topic_type_hash", ""),
                        schema.encoding,
                        _text(schema.data),
                    )
            self._channel_topic.append(cmap)
        for name, t in list(self._topics.items()):
            self._topics[name] = _replace_count(t, counts.get(name, 0))

    def _open_rosbags(self) -> None:
        from rosbags.rosbag2 import Reader

        try:
            self._rosbags = Reader(self.path)
            self._rosbags.open()
            for conn in self._rosbags.connections:
                if conn.topic in self._topics:
                    continue
                self._topics[conn.topic] = TopicInfo(
                    conn.topic,
                    conn.msgtype,
                    int(self._rosbags.topics[conn.topic].msgcount),
                    getattr(conn.ext, "serialization_format", "cdr"),
                    [_qos_to_dict(q) for q in getattr(conn.ext, "offered_qos_profiles", [])],
                    conn.digest or "",
                    {1: "ros2msg", 2: "ros2idl"}.get(int(conn.msgdef.format.value), ""),
                    conn.msgdef.data or "",
                )
        except BagError:
            raise
        except Exception as exc:  # rosbags' ReaderError, sqlite3 errors, ...
            raise BagFormatError(f"{self.path}: rosbags could not read it ({exc})") from None

    def close(self) -> None:
        for f in self._files:
            f.close()
        self._files = []
        if self._rosbags is not None:
            try:
                self._rosbags.close()
            except Exception:  # noqa: BLE001 - closing a half-opened reader
                pass
            self._rosbags = None

    def __enter__(self) -> BagReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    # description
    @property
    def mcap_files(self) -> tuple[McapFile, ...]:
        """The MCAP files this reader indexed (empty for bags read through rosbags), for chunk-level views."""
        return tuple(self._files)

    @property
    def files(self) -> list[Path]:
        if self._rosbags is not None:
            return [Path(p) for p in getattr(self._rosbags.storage, "paths", [])] or [self.path]
        return [f.path for f in self._files]

    @property
    def profile(self) -> str:
        return self._files[0].profile if self._files else "ros2"

    @property
    def library(self) -> str:
        return self._files[0].library if self._files else "rosbags"

    @property
    def topics(self) -> dict[str, TopicInfo]:
        """Topic name -> :class:`TopicInfo`, in first-seen order."""
        return dict(self._topics)

    @property
    def size_bytes(self) -> int:
        if self.path.is_dir():
            return sum(p.stat().st_size for p in self.path.iterdir() if p.is_file())
        return self.path.stat().st_size

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self._topics.values())

    @property
    def start_ns(self) -> int | None:
        if self._rosbags is not None:
            return int(self._rosbags.start_time) if self._rosbags.message_count else None
        starts = [
            f.statistics["message_start_time"]
            for f in self._files
            if f.statistics and f.statistics.get("message_count")
        ]
        return min(starts) if starts else None

    @property
    def end_ns(self) -> int | None:
        if self._rosbags is not None:
            return int(self._rosbags.end_time) - 1 if self._rosbags.message_count else None
        ends = [
            f.statistics["message_end_time"] for f in self._files if f.statistics and f.statistics.get("message_count")
        ]
        return max(ends) if ends else None

    @property
    def duration_ns(self) -> int:
        s, e = self.start_ns, self.end_ns
        return 0 if s is None or e is None else e - s

    @property
    def rosbag2_info(self) -> dict[str, Any] | None:
        """``rosbag2_bagfile_information``: from metadata.yaml, or the file's ``rosbag2`` metadata record."""
        if not self._rosbag2_parsed:
            self._rosbag2_parsed = True
            rec = self.metadata.get("rosbag2", {})
            if "serialized_metadata" in rec:
                try:
                    doc = yaml.load(rec["serialized_metadata"], Loader=_YAML_LOADER)
                except yaml.YAMLError as exc:
                    raise BagFormatError(f"{self.path}: rosbag2 metadata record is not YAML ({exc})") from None
                if isinstance(doc, dict):
                    self._rosbag2_info = doc.get("rosbag2_bagfile_information", doc)
        return self._rosbag2_info

    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (the last one wins when a name repeats)."""
        return {name: dict(data) for name, data in self.metadata_records}

    @property
    def lfo_info(self) -> dict[str, Any] | None:
        """The ``lfo`` metadata record, JSON-decoded (``episodes`` list, ``writer`` info), if present."""
        rec = self.metadata.get("lfo")
        if rec is None:
            return None
        out: dict[str, Any] = {}
        for k, v in rec.items():
            try:
                out[k] = json.loads(v)
            except ValueError:
                raise BagFormatError(f"{self.path}: lfo metadata field {k!r} is not JSON") from None
        return out

    @property
    def definitions(self) -> dict[str, tuple[str, str]]:
        """Type -> (schema encoding, definition text) as stored in the bag."""
        return {t.type: (t.schema_encoding, t.definition) for t in self._topics.values() if t.definition}

    @property
    def episodes(self) -> list[dict]:
        """Episode descriptions: the /lfo/episode messages, completed by the ``lfo`` metadata record."""
        if self._episodes is None:
            from_msgs = []
            if EPISODE_TOPIC in self._topics:
                from_msgs = [_episode_json(m.data, self.path) for m in self.messages([EPISODE_TOPIC])]
            self._episodes = merge_episodes(from_msgs, self.lfo_info)
        return [dict(e) for e in self._episodes]

    # messages
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
        """Messages of the given topics (all if None) in log-time order."""
        wanted = None if topics is None else set(topics)
        if self._rosbags is not None:
            yield from self._messages_rosbags(wanted)
            return
        sources: list[tuple[int, _Source]] = []
        ids: dict[int, set[int] | None] = {}
        for fi, f in enumerate(self._files):
            cmap = self._channel_topic[fi]
            ids[fi] = None if wanted is None else {cid for cid, (t, _ty) in cmap.items() if t in wanted}
            if ids[fi] == set():
                continue
            for src in f.sources(ids[fi]):
                sources.append((fi, src))
        for fi, _src, (lt, cid, pt, seq, data) in merge_sources(sources, ids):
            tt = self._channel_topic[fi].get(cid)
            if tt is None:
                ch = self._files[fi].channels.get(cid)
                if ch is None:
                    raise BagFormatError(f"{self._files[fi].path}: message on unknown channel {cid}")
                sc = self._files[fi].schemas.get(ch.schema_id)
                if sc is None:
                    raise MissingSchemaError(f"{self._files[fi].path}: channel {ch.topic!r} has no schema")
                tt = (ch.topic, sc.name)
                self._channel_topic[fi][cid] = tt
                if wanted is not None and tt[0] not in wanted:
                    continue
            yield BagMessage(tt[0], tt[1], data, lt, pt, seq)

    def _messages_rosbags(self, wanted: set[str] | None) -> Iterator[BagMessage]:
        conns = [c for c in self._rosbags.connections if wanted is None or c.topic in wanted]
        if not conns:
            return
        try:
            for conn, ts, data in self._rosbags.messages(connections=conns):
                yield BagMessage(conn.topic, conn.msgtype, bytes(data), int(ts), int(ts), 0)
        except Exception as exc:  # noqa: BLE001 - any rosbags/sqlite failure is a damaged bag
            raise BagFormatError(f"{self.path}: rosbags failed while reading messages ({exc})") from None


# --- helpers -----------------------------------------------------------------------------------------------
def _text(b: bytes) -> str:
    try:
        return b.decode("utf-8")
    except UnicodeDecodeError:
        raise BagFormatError("message definition is not UTF-8") from None


def _qos_to_dict(q: Any) -> dict:
    """A rosbags ``Qos`` (enum members) in rosbag2's profile form."""
    return rosbag2_profiles({"history": q.history.name.lower(), "depth": int(q.depth),
                             "reliability": q.reliability.name.lower(), "durability": q.durability.name.lower()})[0]


def _replace_count(t: TopicInfo, count: int) -> TopicInfo:
    return TopicInfo(
        t.name, t.type, count, t.message_encoding, t.qos_profiles, t.type_hash, t.schema_encoding, t.definition
    )


def _episode_json(data: bytes, path: Path) -> dict:
    text = decode_string_cdr(data)
    try:
        ep = json.loads(text)
    except ValueError:
        raise BagFormatError(f"{path}: an /lfo/episode message is not JSON") from None
    if not isinstance(ep, dict):
        raise BagFormatError(f"{path}: an /lfo/episode message is not a JSON object")
    return ep


def merge_episodes(from_messages: Iterable[dict], lfo_info: dict[str, Any] | None) -> list[dict]:
    """Episode descriptions from the /lfo/episode messages and the ``lfo`` record, one per id, by start stamp."""
    eps: list[dict] = []
    seen: set[str] = set()
    extra = (lfo_info or {}).get("episodes", [])
    for ep in [*from_messages, *(extra if isinstance(extra, list) else [])]:
        if not isinstance(ep, dict):
            continue
        key = str(ep.get("id", json.dumps(ep, sort_keys=True, default=str)))
        if key not in seen:
            seen.add(key)
            eps.append(ep)
    eps.sort(key=order_key)
    return eps

"""The recorder's logic without ROS: route raw messages into per-episode (or per-session) MCAP files.

The recorder node is a thin rclpy shell: it subscribes with ``raw=True`` and calls
:meth:`RecordingSession.on_message` with the CDR bytes, receive time and source time of every message.

Why routing is by stamp: DDS orders messages only within a topic, so the first scan of episode k+1 can
arrive before the /lfo/episode message that announces it, and the last cmd_vel of episode k after it.
A message therefore belongs to the episode that holds its stamp (:meth:`lfo_msgs_py.episode.Episode.holds`);
stamps come from the CDR bytes directly (types whose first field is a
``std_msgs/Header`` or ``builtin_interfaces/Time``: int32 sec + uint32 nanosec after the 4-byte
encapsulation header), or from the JSON ``stamp_ns`` of /lfo/expert/state. Stamped messages beyond the
newest announced episode wait in a bounded buffer; messages without a stamp go to the newest file, except
*counted* ones (below).

Counted unstamped topics: a description may say how many messages of an unstamped topic belong to its episode
(``"counts": {"/cmd_vel": 600}``, the robot world's unstamped ``Twist`` commands, one per control tick). DDS
keeps one topic's order, so the n-th message of such a topic in the session belongs to the episode whose
cumulative count (episodes in start order) first exceeds n; one beyond every announced episode waits like a
stamped one. Why not "the newest file": the last commands of an episode can arrive after the next episode's
announcement. A file is not closed while some of its counted messages are still to come.
Stamps in a gap between two episodes go to the earlier one, stamps before the first episode to the
first. Files stay open (``max_open_files``, more while a backlog drains) until every stream's newest stamp
is past their episode's end; anything later still is written to the oldest open file and counted as
``late``. Nothing is ever dropped: ``stats()``
counts received and written messages per topic so the node can log "nothing lost".

Latched (transient_local) topics, e.g. /lfo/map and /lfo/dirt, are re-written at the start of every new
file so each file stands alone; every episode file starts with its own /lfo/episode message.

``tf2_msgs/TFMessage`` (/tf, /tf_static) has no header of its own: it is routed by the stamp of its first
transform (a sequence length, then that transform's header), so a step's TF lands in its step's file.

Log times (``log_time``): ``receive`` writes each message's receive time (wall clock). ``sim`` writes sim time,
as ``ros2 bag record --use-sim-time`` does, so a bag's duration is its sim duration (a 1000-step episode at
0.1 s per step lasts 100 s) and ``ros2 bag play`` replays it at sim speed. Before the first ``/clock`` the log
time is 0 (rosbag2 does the same: its clock has no time yet).

Which sim time: with ``/clock`` recorded (it comes through :meth:`RecordingSession.on_message`), a message's log
time is the value of the latest /clock *published* at or before it: the /clock whose source time is the
latest not after the message's source time (``source_ns``), i.e. the clock in force when it was sent. Why not
the newest /clock taken so far: the recorder's executor takes its subscriptions round-robin, so when it falls
behind, /clock (the busiest topic) is taken late and every other topic's log times would lag their sim time,
each by its own amount, and a headerless command would sit next to the wrong scan (the loader's
:func:`lfo_learner.data.dataset._retime` re-derives the same log times for older bags).

How: a message sent after the newest /clock taken so far cannot be timed yet, so every message (a /clock
too) is *held*, before any routing, until a /clock with a later source time has been taken, and then
``clock_grace`` more; then it is processed as if it had just arrived (log time, latched, episode, stamp,
route), in source-time order with the /clocks among them, so log times stay non-decreasing in the order
messages are written. The grace (2 by default, 0 = as soon as it is certain) is for the other direction:
the executor may take the next /clock before a message sent just before it (same round, /clock first); such
a message is still timed right if it comes within the grace. One that comes later still, after messages sent
after it went out, gets the clock as it is then (log times never go back; counted as ``clock_late``).
:meth:`close` first processes everything still held, in order (after the last /clock: the newest clock). At
most ``max_held`` messages are held: beyond, the oldest goes out with the clock as it is (at worst the newest;
counted as ``held_overflow``). A message without a source time gets the newest clock taken when it came, as
without holding. Nothing is held when /clock is not recorded (``clock_recorded=False``, or once
:meth:`RecordingSession.on_clock` is called: the node follows /clock itself, and the log time is the newest
clock it has seen) nor under ``log_time="receive"``.
"""

from __future__ import annotations

import dataclasses
import json
import re
import string
import struct
import threading
import time
from bisect import bisect_right, insort
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from heapq import heappop, heappush
from pathlib import Path
from typing import Any

from lfo_learner.bag.errors import BagFormatError
from lfo_learner.bag.msgdefs import has_leading_stamp
from lfo_learner.bag.reader import decode_string_cdr
from lfo_learner.bag.writer import DEFAULT_CHUNK_SIZE, BagWriter
from lfo_msgs_py.contract import TOPIC_CLOCK, TOPIC_EPISODE, TOPIC_EXPERT_STATE, TOPICS
from lfo_msgs_py.episode import NS, Episode, EpisodeError

#: What a file name pattern may name: the episode's fields, the robot world's extra ones, and the session's.
PATTERN_FIELDS = frozenset({f.name for f in dataclasses.fields(Episode)} - {"extra", "map_text"}) | {
    "world", "room", "demonstrator", "session", "start", "n"}
_SAFE = re.compile(r"[^A-Za-z0-9._-]+")
#: Messages waiting for the /clock in force at their source time, at most (see the module docstring).
DEFAULT_MAX_HELD = 10000
#: Later /clocks to take, beyond the first, before a held message goes out (see the module docstring).
DEFAULT_CLOCK_GRACE = 2


def sanitize(text: str) -> str:
    """A string safe as one file-name component (no separators, no leading dot)."""
    s = _SAFE.sub("_", str(text)).strip("._") or "x"
    return s[:120]


class _Fields(dict):
    """format_map mapping: episode fields, sanitised, ``unknown`` for missing ones."""

    def __missing__(self, key: str) -> str:
        return "unknown"


def stamp_from_cdr(data: bytes | memoryview) -> int | None:
    """The leading (sec, nanosec) of a header-first / Time-first message in ns; None if absent or zero."""
    if len(data) < 12 or data[0] != 0:
        return None
    fmt = "<iI" if data[1] & 1 else ">iI"
    sec, nsec = struct.unpack_from(fmt, data, 4)
    if sec < 0 or nsec >= NS:
        return None
    ns = sec * NS + nsec
    return ns or None


def stamp_from_tf_cdr(data: bytes | memoryview) -> int | None:
    """The stamp of the first transform of a CDR ``tf2_msgs/TFMessage``; None if it has none."""
    if len(data) < 16 or data[0] != 0:
        return None
    fmt = "<IiI" if data[1] & 1 else ">IiI"
    n, sec, nsec = struct.unpack_from(fmt, data, 4)
    if n == 0 or sec < 0 or nsec >= NS:
        return None
    return sec * NS + nsec or None


#: Types routed by a stamp that is not their first field.
_STAMP_READERS = {"tf2_msgs/msg/TFMessage": stamp_from_tf_cdr}


def _counts(value: Any) -> dict[str, int]:
    """The ``counts`` of a description ({topic: n >= 0}); anything malformed counts as none."""
    if not isinstance(value, Mapping):
        return {}
    out = {}
    for k, v in value.items():
        if isinstance(k, str) and isinstance(v, int) and not isinstance(v, bool) and v >= 0:
            out[k] = v
    return out


def _qos_latched(qos: Any) -> bool | None:
    """True/False if a QoS (dict, list of dicts, QosSpec) says transient_local or not; None if unknown."""
    if qos is None:
        return None
    if hasattr(qos, "durability") and not isinstance(qos, Mapping):
        return str(qos.durability).lower() in ("transient_local", "1")
    profiles = [qos] if isinstance(qos, Mapping) else list(qos) if isinstance(qos, list | tuple) else []
    if not profiles:
        return None
    d = profiles[0].get("durability") if isinstance(profiles[0], Mapping) else None
    if d is None:
        return None
    return d in (1, "transient_local") or str(d).lower() == "transient_local"


@dataclass
class _Msg:
    topic: str
    type: str
    qos: Any
    data: bytes
    receive_ns: int
    source_ns: int
    stamp: int | None
    written: bool = False
    ordinal: int | None = None  # n-th message of its topic in the session (unstamped messages only)


@dataclass
class _Episode:
    start: int
    end: int
    desc: dict
    order: int
    writer: BagWriter | None = None
    closed: bool = False
    counts: dict[str, int] = field(default_factory=dict)  # unstamped topic -> messages of this episode

    def __lt__(self, other: _Episode) -> bool:
        return (self.start, self.order) < (other.start, other.order)


@dataclass
class _Stats:
    received: dict[str, int] = field(default_factory=dict)
    written: dict[str, int] = field(default_factory=dict)
    rewritten: dict[str, int] = field(default_factory=dict)
    late: int = 0
    overflow: int = 0
    unassigned: int = 0
    bad_episodes: int = 0
    held_overflow: int = 0  # held beyond max_held: went out before their clock was certain
    clock_late: int = 0  # came after messages sent after them went out: logged at a later clock than theirs


class RecordingSession:
    """Routes every received message into MCAP files (see the module docstring).

    ``split="episode"``: one file per /lfo/episode, named by ``name_pattern`` (fields of the episode JSON,
    sanitised; ``-1``, ``-2``... added if the name exists). ``split="session"``: one file for everything,
    named by ``session_pattern`` (``{start}`` or ``{date}`` = UTC start time). Thread-safe (one lock).

    ``log_time="sim"``: ``clock_recorded`` says whether /clock comes through :meth:`on_message` (then messages
    are held for the clock in force at their source time, ``max_held`` at most, until ``clock_grace`` /clocks
    after the first later one; see the module docstring); None = yes, until :meth:`on_clock` is called.
    """

    def __init__(
        self,
        output_dir: str | Path,
        *,
        split: str = "episode",
        name_pattern: str = "{expert}-{map}-{seed}.mcap",
        session_pattern: str = "session-{start}.mcap",
        max_pending: int = 20000,
        max_open_files: int = 2,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        episode_topic: str = TOPIC_EPISODE,
        expert_state_topic: str = TOPIC_EXPERT_STATE,
        latched_topics: set[str] | None = None,
        fsync: bool = False,
        log_time: str = "receive",
        clock_topic: str = TOPIC_CLOCK,
        clock_recorded: bool | None = None,
        max_held: int = DEFAULT_MAX_HELD,
        clock_grace: int = DEFAULT_CLOCK_GRACE,
    ) -> None:
        if split not in ("episode", "session"):
            raise ValueError(f"split must be 'episode' or 'session', not {split!r}")
        if log_time not in ("receive", "sim"):
            raise ValueError(f"log_time must be 'receive' or 'sim', not {log_time!r}")
        for pat in (name_pattern, session_pattern):
            try:
                pat.format_map(_Fields())
                fields = {f.split(".")[0].split("[")[0] for _, f, _, _ in string.Formatter().parse(pat) if f}
            except (ValueError, IndexError, AttributeError) as exc:
                raise ValueError(f"bad file name pattern {pat!r}: {exc}") from None
            unknown = sorted(fields - PATTERN_FIELDS)
            if unknown:
                raise ValueError(f"file name pattern {pat!r} names {', '.join(unknown)}, not an episode field "
                                 f"(fields: {', '.join(sorted(PATTERN_FIELDS))})")
        if max_open_files < 1 or max_pending < 1 or max_held < 1:
            raise ValueError("max_open_files, max_pending and max_held must be >= 1")
        if clock_grace < 0:
            raise ValueError("clock_grace must be >= 0")
        self.output_dir = Path(output_dir)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        self.split = split
        self.name_pattern = name_pattern
        self.session_pattern = session_pattern
        self.max_pending = max_pending
        self.max_open_files = max_open_files
        self.episode_topic = episode_topic
        self.expert_state_topic = expert_state_topic
        self._latched_override = set(latched_topics) if latched_topics is not None else None
        self.log_time = log_time
        self.clock_topic = clock_topic
        self._sim_ns = 0  # newest /clock processed (log time under log_time="sim")
        # Holding for the clock in force (log_time="sim", /clock through on_message; None: until on_clock is called).
        self._hold = log_time == "sim" and clock_recorded is not False
        self.max_held = max_held
        self.clock_grace = clock_grace
        self._held: list[tuple[int, int, tuple]] = []  # heap of (source time, arrival, _take arguments)
        self._held_n = 0  # arrivals held so far (tie-break: arrival order)
        self._clock_srcs: deque[int] = deque(maxlen=clock_grace + 1)  # source times of the newest /clocks taken
        self._released_src: int | None = None  # everything held up to this source time has gone out
        self._sim_src: int | None = None  # source time of the /clock that set _sim_ns
        self._writer_kw: dict[str, Any] = {"chunk_size": chunk_size, "compression": compression, "fsync": fsync}
        if log_time == "sim":  # sim time may run 100x wall time: the node's wall-clock flush bounds the loss
            self._writer_kw["flush_interval_ns"] = None
        self._date = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        self._lock = threading.Lock()
        self._episodes: list[_Episode] = []  # sorted by start
        self._starts: list[int] = []
        self._max_end = 0
        self._episode_ids: dict[str, _Episode] = {}
        self._open: list[BagWriter] = []  # oldest first
        self._current: BagWriter | None = None
        self._session_writer: BagWriter | None = None
        self._pending: deque[_Msg] = deque()
        self._last_latched: dict[str, _Msg] = {}
        self._stamp_kind: dict[str, bool] = {}
        self._writer_topics: dict[int, set[str]] = {}
        self._stats = _Stats()
        self._latest: dict[str, tuple[int, int]] = {}  # topic -> (stamped messages, newest stamp)
        self._unstamped_seen: dict[str, int] = {}  # topic -> unstamped messages received so far
        self._counted: set[str] = set()  # unstamped topics routed by order (some episode counts them)
        self.files: list[Path] = []
        self._closed = False

    # --- input -----------------------------------------------------------------------------------------
    def on_message(
        self,
        topic: str,
        type: str,  # noqa: A002 - mirrors the ROS name
        qos: Any,
        data: bytes,
        receive_ns: int,
        source_ns: int | None = None,
    ) -> None:
        """Take one received message (raw CDR bytes, receive time, source time)."""
        with self._lock:
            if self._closed:
                raise RuntimeError("recording session is closed")
            s = self._stats
            s.received[topic] = s.received.get(topic, 0) + 1
            if self._hold:
                self._hold_for_clock(topic, type, qos, bytes(data), int(receive_ns),
                                     int(source_ns) if source_ns else None)
            else:
                self._take(topic, type, qos, data, receive_ns, source_ns)

    def _take(self, topic: str, type: str, qos: Any, data: bytes, receive_ns: int,  # noqa: A002
              source_ns: int | None) -> None:
        """Process one message now: log time, latched, episode, stamp, route."""
        s = self._stats
        if topic == self.clock_topic:
            value = stamp_from_cdr(data)
            if value is not None and value > self._sim_ns and source_ns:
                self._sim_src = int(source_ns)
            self._advance_clock(value)
        log_ns = self._sim_ns if self.log_time == "sim" else int(receive_ns)
        msg = _Msg(topic, type, qos, bytes(data), log_ns, int(source_ns or receive_ns), None)
        if self._is_latched(topic, qos):
            self._last_latched[topic] = msg
        if topic == self.episode_topic:
            ep = self._parse_episode(msg)
            if ep is not None:
                self._on_episode(msg, ep)
                return
            s.bad_episodes += 1
        msg.stamp = self._stamp(msg)
        if msg.stamp is None:
            msg.ordinal = self._unstamped_seen.get(topic, 0)
            self._unstamped_seen[topic] = msg.ordinal + 1
        self._route(msg)

    def on_clock(self, stamp_ns: int) -> None:
        """The sim time now, for ``log_time="sim"`` when /clock is not recorded (the node subscribes for it).

        From the first call on, messages are no longer held for a recorded /clock (none is recorded); what was
        held until then is processed first, with the clock as it was."""
        with self._lock:
            if self._hold:
                self._hold = False
                self._release_held()
            self._advance_clock(stamp_ns)

    # --- sim log time: holding messages until the clock in force at their source time is known ------------
    def _hold_for_clock(self, topic: str, type: str, qos: Any, data: bytes, receive_ns: int,  # noqa: A002
                        source_ns: int | None) -> None:
        """Hold a message (a /clock too) until the clock in force at its source time is certain, or take it now
        if messages sent after it went out already; release what the /clocks taken so far resolve."""
        args = (topic, type, qos, data, receive_ns, source_ns)
        clocks = self._clock_srcs
        # Without a source time: logged at the newest clock taken, as without holding, in order after it.
        key = source_ns if source_ns is not None else clocks[-1] if clocks else -1
        if self._released_src is not None and key <= self._released_src:  # its place in the order is gone
            if source_ns is not None and self._sim_src is not None and source_ns < self._sim_src:
                self._stats.clock_late += 1  # ... and a later /clock with it: log times never go back
            self._take(*args)
            return
        heappush(self._held, (key, self._held_n, args))
        self._held_n += 1
        if topic == self.clock_topic and source_ns is not None and (not clocks or source_ns > clocks[-1]):
            clocks.append(source_ns)
            if len(clocks) > self.clock_grace:
                self._release_held(upto=clocks[0])
        if len(self._held) > self.max_held:
            self._stats.held_overflow += 1
            key, _n, args = heappop(self._held)
            self._mark_released(key)
            self._take(*args)

    def _release_held(self, upto: int | None = None) -> None:
        """Process the held messages sent up to ``upto`` (all if None) in source-time order: each /clock among
        them advances the clock before the messages sent after it."""
        held = self._held
        while held and (upto is None or held[0][0] <= upto):
            key, _n, args = heappop(held)
            self._mark_released(key)
            self._take(*args)
        if upto is not None:
            self._mark_released(upto)

    def _mark_released(self, source_ns: int) -> None:
        """Everything held up to ``source_ns`` has gone out (the mark only moves forward)."""
        if self._released_src is None or source_ns > self._released_src:
            self._released_src = source_ns

    def _advance_clock(self, stamp_ns: int | None) -> None:
        # Never backwards: log times of one file stay ordered even if an old /clock arrives late.
        if stamp_ns is not None and stamp_ns > self._sim_ns:
            self._sim_ns = int(stamp_ns)

    def flush(self) -> None:
        """Hand the open chunks of every open file to the OS (call from a timer, e.g. once a second)."""
        with self._lock:
            for w in self._open:
                w.flush_chunk()

    def close(self) -> dict[str, Any]:
        """Write what is still buffered, finish every file, return :meth:`stats`."""
        with self._lock:
            if not self._closed:
                self._release_held()  # first: held messages may still be routed to their files, or pend
                while self._pending:
                    m = self._pending.popleft()
                    w = self._current or self._fallback_writer()
                    self._stats.unassigned += 1
                    self._write(w, m)
                for w in list(self._open):
                    self._close_writer(w)
                self._closed = True
            return self._stats_dict()

    def __enter__(self) -> RecordingSession:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- bookkeeping -----------------------------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counts: ``topics`` = {topic: {received, written, rewritten}}, the same per kind (``received``...),
        ``late``/``overflow``/``unassigned``/``bad_episodes``, ``pending``, ``held`` (waiting for their clock),
        ``held_overflow``/``clock_late`` (sim log times, see the module docstring), ``files``, and
        ``not_yet_written`` (received minus written per topic; empty after :meth:`close`: nothing lost)."""
        with self._lock:
            return self._stats_dict()

    def _stats_dict(self) -> dict[str, Any]:
        s = self._stats
        lost = {t: n - s.written.get(t, 0) for t, n in s.received.items() if n - s.written.get(t, 0)}
        topics = {
            t: {"received": n, "written": s.written.get(t, 0), "rewritten": s.rewritten.get(t, 0)}
            for t, n in s.received.items()
        }
        return {
            "topics": topics,
            "received": dict(s.received),
            "written": dict(s.written),
            "rewritten": dict(s.rewritten),
            "late": s.late,
            "overflow": s.overflow,
            "unassigned": s.unassigned,
            "bad_episodes": s.bad_episodes,
            "pending": len(self._pending),
            "held": len(self._held),
            "held_overflow": s.held_overflow,
            "clock_late": s.clock_late,
            "episodes": len(self._episodes),
            "files": [str(p) for p in self.files],
            "not_yet_written": lost,
        }

    @property
    def episodes(self) -> list[dict]:
        return [dict(e.desc) for e in self._episodes]

    # --- classification --------------------------------------------------------------------------------
    def _is_latched(self, topic: str, qos: Any) -> bool:
        if self._latched_override is not None:
            return topic in self._latched_override
        q = _qos_latched(qos)
        if q is not None:
            return q
        t = TOPICS.get(topic)
        return t is not None and t.qos.durability == "transient_local"

    def _stamp(self, msg: _Msg) -> int | None:
        if msg.topic == self.expert_state_topic:
            try:
                v = json.loads(decode_string_cdr(msg.data)).get("stamp_ns")
                return int(v) if v else None
            except (BagFormatError, ValueError, TypeError, AttributeError):
                return None
        reader = _STAMP_READERS.get(msg.type)
        if reader is not None:
            return reader(msg.data)
        kind = self._stamp_kind.get(msg.type)
        if kind is None:
            kind = self._stamp_kind[msg.type] = has_leading_stamp(msg.type)
        return stamp_from_cdr(msg.data) if kind else None

    def _parse_episode(self, msg: _Msg) -> Episode | None:
        try:
            return Episode.from_json(decode_string_cdr(msg.data))
        except (BagFormatError, EpisodeError):
            return None

    # --- routing ---------------------------------------------------------------------------------------
    def _on_episode(self, msg: _Msg, episode: Episode) -> None:
        start, end = episode.start_stamp_ns, episode.end_stamp_ns
        key = episode.id or f"{start}"
        ep = episode.to_dict()
        known = self._episode_ids.get(key)
        if known is not None:  # a re-delivered latched description: keep it with its episode
            w = known.writer if known.writer is not None and not known.closed else self._current
            self._write(w or self._fallback_writer(), msg)
            return
        e = _Episode(start, end, ep, len(self._episode_ids), counts=_counts(ep.get("counts")))
        self._counted.update(e.counts)
        self._episode_ids[key] = e
        insort(self._episodes, e)
        self._starts = [x.start for x in self._episodes]
        self._max_end = max(self._max_end, end)
        if self.split == "session":
            w = self._session()
            e.writer = w
            w.add_episode(ep)
            self._write(w, msg)
        else:
            w = self._new_writer(self.name_pattern, ep)
            e.writer = w
            w.add_episode(ep)
            self._write(w, msg)
            for t, last in self._last_latched.items():  # so the file stands alone
                if t != self.episode_topic and last.written:
                    self._write(w, last, rewrite=True)
        self._release_pending()

    def _target(self, stamp: int) -> BagWriter | None:
        """The writer for a stamp, or None if the stamp's episode has not been announced yet."""
        if not self._episodes or stamp >= self._max_end:
            return None
        idx = max(bisect_right(self._starts, stamp) - 1, 0)
        ep = self._episodes[idx]
        if ep.writer is not None and not ep.closed:
            return ep.writer
        self._stats.late += 1
        return self._open[0] if self._open else self._current

    def _target_unstamped(self, msg: _Msg) -> BagWriter | None:
        """The writer of an unstamped message: by order for counted topics, else the newest file."""
        if msg.topic not in self._counted or msg.ordinal is None:
            return self._current
        n = msg.ordinal
        for ep in self._episodes:
            c = ep.counts.get(msg.topic, 0)
            if n < c:
                if ep.writer is not None and not ep.closed:
                    return ep.writer
                self._stats.late += 1
                return self._open[0] if self._open else self._current
            n -= c
        return None

    def _counts_complete(self, w: BagWriter) -> bool:
        """Whether every counted message of the episodes up to ``w``'s has arrived."""
        need: dict[str, int] = {}
        for ep in self._episodes:
            for t, c in ep.counts.items():
                need[t] = need.get(t, 0) + c
            if ep.writer is w:
                break
        return all(self._unstamped_seen.get(t, 0) >= c for t, c in need.items())

    def _route(self, msg: _Msg) -> None:
        if msg.stamp is not None:
            n, last = self._latest.get(msg.topic, (0, 0))
            self._latest[msg.topic] = (n + 1, max(last, msg.stamp))
            if len(self._open) > self.max_open_files:
                self._close_finished()
        if self.split == "session":
            self._write(self._session(), msg)
            return
        w = self._target(msg.stamp) if msg.stamp is not None else self._target_unstamped(msg)
        if w is None:
            self._pending.append(msg)
            if len(self._pending) > self.max_pending:
                old = self._pending.popleft()
                self._stats.overflow += 1
                self._write(self._current or self._fallback_writer(), old)
            return
        self._write(w, msg)

    def _release_pending(self) -> None:
        keep: deque[_Msg] = deque()
        while self._pending:
            m = self._pending.popleft()
            w = self._target(m.stamp) if m.stamp is not None else self._target_unstamped(m)
            if w is None:
                keep.append(m)
            else:
                self._write(w, m)
        self._pending = keep

    # --- files -----------------------------------------------------------------------------------------
    def _session(self) -> BagWriter:
        if self._session_writer is None:
            self._session_writer = self._new_writer(self.session_pattern, {})
        return self._session_writer

    def _fallback_writer(self) -> BagWriter:
        """A file for messages that arrive when no episode ever started (episode split)."""
        if self._current is None:
            self._current = self._new_writer(f"no-episode-{self._date}.mcap", {})
        return self._current

    def _new_writer(self, pattern: str, fields: Mapping[str, Any]) -> BagWriter:
        values = _Fields({k: sanitize(v) for k, v in fields.items() if not str(k).startswith("_")})
        values.setdefault("date", self._date)
        values.setdefault("start", self._date)
        name = sanitize(pattern.format_map(values))
        if not name.endswith(".mcap"):
            name += ".mcap"
        stem = name[: -len(".mcap")]
        path = self.output_dir / name
        n = 0
        while path.exists():
            n += 1
            path = self.output_dir / f"{stem}-{n}.mcap"
        w = BagWriter(path, **self._writer_kw)  # type: ignore[arg-type]
        self.files.append(path)
        self._open.append(w)
        self._current = w
        self._writer_topics[id(w)] = set()
        self._close_finished()
        return w

    def _close_finished(self) -> None:
        """Close the oldest files beyond ``max_open_files`` once every stream has moved past their episode.

        Announcements travel on their own topic and can run far ahead of a backlog of steps (a recorder short
        of CPU): a file is only closed when the slowest stream's newest stamp is past its episode's end, so
        no step of it can still be on its way.
        """
        while len(self._open) > self.max_open_files:
            oldest = self._open[0]
            ends = [e.end for e in self._episodes if e.writer is oldest]
            if ends and self._watermark() < max(ends):
                return
            if ends and not self._counts_complete(oldest):
                return
            self._close_writer(oldest)

    def _watermark(self) -> int:
        """The newest stamp every stream (a topic with many stamped messages) has reached."""
        streams = [v for t, (n, v) in self._latest.items() if n >= 100]
        return min(streams) if streams else 0

    def _close_writer(self, w: BagWriter) -> None:
        for e in self._episodes:
            if e.writer is w:
                e.closed = True
        if w in self._open:
            self._open.remove(w)
        if self._current is w:
            self._current = self._open[-1] if self._open else None
        if self._session_writer is w:
            self._session_writer = None
        w.close()

    def _write(self, w: BagWriter, m: _Msg, rewrite: bool = False) -> None:
        topics = self._writer_topics.setdefault(id(w), set())
        if m.topic not in topics:
            qos = m.qos if m.qos is not None else None
            w.add_topic(m.topic, m.type, qos)
            topics.add(m.topic)
        w.write(m.topic, m.data, m.receive_ns, m.source_ns)
        s = self._stats
        if rewrite or m.written:
            s.rewritten[m.topic] = s.rewritten.get(m.topic, 0) + 1
        else:
            m.written = True
            s.written[m.topic] = s.written.get(m.topic, 0) + 1

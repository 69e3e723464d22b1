"""Write MCAP bags the way rosbag2's MCAP storage plugin (Jazzy) does, from raw CDR bytes.

What a file holds, and why:

* profile ``ros2``; one schema per type (encoding ``ros2msg``, the full concatenated .msg text, see
  :mod:`lfo_learner.bag.msgdefs`); one channel per topic (``cdr``) whose metadata carries
  ``offered_qos_profiles`` (rosbag2's YAML list, version-9 string enums) and ``topic_type_hash`` (RIHS01),
  so ``ros2 bag play`` can re-offer the right QoS and check types;
* messages with ``log_time`` = receive time (wall clock, or sim time from /clock when the recorder runs with
  ``log_time:=sim``, as ``ros2 bag record --use-sim-time``) and ``publish_time`` = source time, like rosbag2;
* zstd-compressed chunks (never whole-file compression, which would make a crashed file unreadable),
  message indexes, chunk indexes, statistics and summary offsets written on :meth:`BagWriter.close`;
* a metadata record ``rosbag2`` with ``serialized_metadata`` = the YAML rosbag2 writes there, and one
  named ``lfo`` with the episode descriptions (JSON list) and writer info.

Crash safety: every completed chunk goes straight to the OS (the stream below has no user-space buffer),
chunks are small (:data:`DEFAULT_CHUNK_SIZE`) and also closed after :data:`DEFAULT_FLUSH_INTERVAL_NS` of
log time (with sim log times the recorder passes ``flush_interval_ns=None`` and flushes on its own wall-clock
timer instead: sim time may run a hundred times faster), so a SIGKILL loses at most the open chunk;
:func:`lfo_learner.bag.recover.recover` rebuilds the summary. Not thread-safe: call it from one thread (the
recorder's executor).
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any

import yaml
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, IndexType, Writer

from lfo_learner.bag.errors import BagError, SchemaMismatchError
from lfo_learner.bag.msgdefs import message_definition, normalize_type, type_hash
from lfo_msgs_py.contract import TOPICS
from lfo_msgs_py.qos import rosbag2_profiles as normalize_qos
from lfo_msgs_py.qos import rosbag2_yaml as qos_yaml

WRITER_VERSION = "0.1.0"
LIBRARY = f"lfo_learner.bag/{WRITER_VERSION} ({LIBRARY_IDENTIFIER})"
#: 64 KiB: about 0.1 s of the vacuum world's topics at 1 kHz, i.e. what a SIGKILL can lose at most.
DEFAULT_CHUNK_SIZE = 64 * 1024
#: A chunk is also closed once it spans this much log time, so slow topics are not held in memory for long.
DEFAULT_FLUSH_INTERVAL_NS = 1_000_000_000
ROSBAG2_VERSION = 9
ROS_DISTRO = "jazzy"

# mcap 1.6.0 has no public "close the current chunk now"; the private method is stable across 1.x.
_FINALIZE_CHUNK = "_Writer__finalize_chunk"
if not hasattr(Writer, _FINALIZE_CHUNK):  # pragma: no cover - guards an mcap upgrade
    raise ImportError("mcap.writer.Writer lost its chunk finaliser; lfo_learner.bag.writer needs updating")


def default_qos(topic: str) -> list[dict[str, Any]]:
    """The contract's QoS for a topic of the /lfo contract, else none (rosbag2 then writes an empty list)."""
    t = TOPICS.get(topic)
    return normalize_qos(t.qos) if t is not None else []


class _WriteThrough:
    """The stream the mcap Writer writes to: no user-space buffer, so each finished record reaches the OS."""

    def __init__(self, path: Path, fsync: bool) -> None:
        self._f = open(path, "xb", buffering=0)  # noqa: SIM115 - closed in close()
        self._fsync = fsync
        self.position = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = self._f.write(view)
            if n is None:  # pragma: no cover - only for non-blocking files
                continue
            view = view[n:]
            self.position += n
        return len(data)

    def tell(self) -> int:
        return self.position

    def flush(self) -> None:
        if self._fsync:
            os.fsync(self._f.fileno())

    def close(self) -> None:
        if not self._f.closed:
            self.flush()
            self._f.close()


@dataclass(slots=True)
class _Topic:
    name: str
    type: str
    channel_id: int
    qos: list[dict]
    hash: str
    encoding: str


class BagWriter:
    """Writes one MCAP file, rosbag2 style (see the module docstring). Use as a context manager."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        flush_interval_ns: int | None = DEFAULT_FLUSH_INTERVAL_NS,
        fsync: bool = False,
        overwrite: bool = False,
        info: Mapping[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE, "": None}
        if compression not in comp:
            raise ValueError(f"compression must be one of zstd, lz4, none, not {compression!r}")
        self.compression = compression if compression != "" else "none"
        if chunk_size <= 0:
            raise ValueError("chunk_size must be positive")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if overwrite and self.path.exists():
            self.path.unlink()
        try:
            self._stream = _WriteThrough(self.path, fsync)
        except FileExistsError:
            raise FileExistsError(f"{self.path} exists already; not overwriting (pass overwrite=True)") from None
        self._mcap = Writer(
            self._stream,  # type: ignore[arg-type]
            chunk_size=chunk_size,
            compression=comp[compression] or CompressionType.NONE,
            index_types=IndexType.ALL,
            repeat_channels=True,
            repeat_schemas=True,
            use_chunking=True,
            use_statistics=True,
            use_summary_offsets=True,
            enable_crcs=True,
        )
        self._mcap.start(profile="ros2", library=LIBRARY)
        self._flush_interval_ns = flush_interval_ns
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._topics: dict[str, _Topic] = {}
        self._episodes: list[dict] = []
        self._extra_metadata: list[tuple[str, dict[str, str]]] = []
        self._info: dict[str, Any] = {"library": LIBRARY, **dict(info or {})}
        self.counts: dict[str, int] = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None
        self._chunk_first_ns: int | None = None
        self._closed = False

    # --- topics ----------------------------------------------------------------------------------------
    def add_topic(
        self,
        name: str,
        type: str,  # noqa: A002 - the brief's API
        qos: Mapping[str, Any] | Sequence[Mapping[str, Any]] | str | None = None,
        *,
        definition: tuple[str, str] | None = None,
        digest: str | None = None,
    ) -> int:
        """Register a topic (idempotent) and return its channel id.

        The definition is looked up by type name (UnknownTypeError if there is none) unless given as
        (encoding, text). ``qos=None`` uses the contract's QoS for /lfo topics.
        """
        self._check_open()
        type_name = normalize_type(type)
        known = self._topics.get(name)
        if known is not None:
            if known.type != type_name:
                raise SchemaMismatchError(f"topic {name} was added as {known.type}, cannot add it again as {type_name}")
            return known.channel_id
        encoding, text = definition if definition is not None else message_definition(type_name)
        digest = digest if digest is not None else type_hash(type_name)
        profiles = normalize_qos(qos) if qos is not None else default_qos(name)
        metadata = {"offered_qos_profiles": qos_yaml(profiles), "topic_type_hash": digest}
        return self._register(name, type_name, encoding, text.encode("utf-8"), "cdr", metadata, profiles, digest)

    def add_raw_topic(
        self,
        name: str,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        channel_metadata: Mapping[str, str],
    ) -> int:
        """Register a channel with its schema exactly as read from another file (used by recovery)."""
        self._check_open()
        known = self._topics.get(name)
        if known is not None:
            return known.channel_id
        meta = dict(channel_metadata)
        try:
            profiles = normalize_qos(meta.get("offered_qos_profiles", ""))
        except ValueError:
            profiles = []
        digest = meta.get("topic_type_hash", "")
        return self._register(name, schema_name, schema_encoding, schema_data, message_encoding, meta, profiles, digest)

    def _register(
        self,
        name: str,
        type_name: str,
        encoding: str,
        data: bytes,
        message_encoding: str,
        metadata: dict[str, str],
        profiles: list[dict],
        digest: str,
    ) -> int:
        key = (type_name, encoding, data)
        schema_id = self._schemas.get(key)
        if schema_id is None:
            schema_id = self._mcap.register_schema(name=type_name, encoding=encoding, data=data)
            self._schemas[key] = schema_id
        channel_id = self._mcap.register_channel(
            topic=name, message_encoding=message_encoding, schema_id=schema_id, metadata=metadata
        )
        self._topics[name] = _Topic(name, type_name, channel_id, profiles, digest, message_encoding)
        self.counts[name] = 0
        return channel_id

    @property
    def topics(self) -> dict[str, str]:
        """Topic name -> type of every registered topic."""
        return {k: v.type for k, v in self._topics.items()}

    # --- data ------------------------------------------------------------------------------------------
    def write(
        self,
        topic: str,
        data: bytes | bytearray | memoryview,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        *,
        sequence: int = 0,
    ) -> None:
        """Append one serialized (CDR) message; ``log_time`` = receive (or sim) time, ``publish_time`` = source time."""
        self._check_open()
        t = self._topics.get(topic)
        if t is None:
            raise BagError(f"topic {topic!r} was not added; call add_topic({topic!r}, type) first")
        log_time_ns = int(log_time_ns)
        pub = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        before = self._stream.position
        self._mcap.add_message(
            channel_id=t.channel_id, log_time=log_time_ns, data=bytes(data), publish_time=pub, sequence=sequence
        )
        self.counts[topic] += 1
        self.start_ns = log_time_ns if self.start_ns is None else min(self.start_ns, log_time_ns)
        self.end_ns = log_time_ns if self.end_ns is None else max(self.end_ns, log_time_ns)
        if self._stream.position != before:  # the chunk holding this message was just written out
            self._chunk_first_ns = None
        elif self._chunk_first_ns is None:
            self._chunk_first_ns = log_time_ns
        elif self._flush_interval_ns is not None and log_time_ns - self._chunk_first_ns >= self._flush_interval_ns:
            self.flush_chunk()

    def flush_chunk(self) -> None:
        """Close the open chunk now and hand it to the OS (the recorder calls this from a timer)."""
        self._check_open()
        getattr(self._mcap, _FINALIZE_CHUNK)()
        self._chunk_first_ns = None
        self._stream.flush()

    @property
    def bytes_written(self) -> int:
        """Bytes handed to the OS so far (completed chunks and records)."""
        return self._stream.position

    def add_episode(self, episode: Mapping[str, Any]) -> None:
        """Remember an episode description for the ``lfo`` metadata record written on close."""
        self._check_open()
        self._episodes.append(json.loads(json.dumps(dict(episode))))

    @property
    def episodes(self) -> list[dict]:
        return [dict(e) for e in self._episodes]

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """An extra metadata record (``rosbag2`` and ``lfo`` are written by :meth:`close` and reserved)."""
        self._check_open()
        if name in ("rosbag2", "lfo"):
            raise ValueError(f"metadata record {name!r} is written by close()")
        self._extra_metadata.append((name, {str(k): str(v) for k, v in data.items()}))

    # --- finish ----------------------------------------------------------------------------------------
    def rosbag2_metadata(self) -> dict[str, Any]:
        """``rosbag2_bagfile_information`` as rosbag2 (version 9) serialises it for this file."""
        total = sum(self.counts.values())
        start = self.start_ns or 0
        duration = (self.end_ns - self.start_ns) if self.start_ns is not None and self.end_ns is not None else 0
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": "mcap",
            "duration": {"nanoseconds": duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": total,
            "topics_with_message_count": [
                {
                    "topic_metadata": {
                        "name": t.name,
                        "type": t.type,
                        "serialization_format": t.encoding,
                        "offered_qos_profiles": t.qos,
                        "type_description_hash": t.hash,
                    },
                    "message_count": self.counts[t.name],
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.path.name],
            "files": [
                {
                    "path": self.path.name,
                    "starting_time": {"nanoseconds_since_epoch": start},
                    "duration": {"nanoseconds": duration},
                    "message_count": total,
                }
            ],
            "custom_data": {"lfo.writer": LIBRARY, "lfo.episodes": str(len(self._episodes))},
            "ros_distro": ROS_DISTRO,
        }

    def close(self) -> None:
        """Finish the file: metadata records, then summary (schemas, channels, statistics, indexes), footer."""
        if self._closed:
            return
        self._closed = True
        try:
            for name, data in self._extra_metadata:
                self._mcap.add_metadata(name, data)
            self._mcap.add_metadata(
                "lfo",
                {
                    "episodes": json.dumps(self._episodes, separators=(",", ":"), sort_keys=True),
                    "writer": json.dumps(self._info, separators=(",", ":"), sort_keys=True),
                },
            )
            serialized = yaml.safe_dump(self.rosbag2_metadata(), sort_keys=False, default_flow_style=False)
            self._mcap.add_metadata("rosbag2", {"serialized_metadata": serialized})
            self._mcap.finish()
        finally:
            self._stream.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path} is closed")

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

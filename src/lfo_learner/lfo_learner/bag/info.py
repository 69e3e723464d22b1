"""What ``lfo bag info`` shows: a bag's files, size, time span, topics and episodes, as data and as text.

The text mirrors ``ros2 bag info`` (same labels and topic line), plus the episodes the bag holds, so a
user can check a recording without ROS installed.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from lfo_learner.bag.reader import BagReader
from lfo_msgs_py.episode import SUMMARY_FIELDS

NS = 1_000_000_000


def bag_info(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Plain-data description of a bag (raises the typed bag errors on damage)."""
    with BagReader(path) as r:
        info = r.rosbag2_info or {}
        compressions = sorted({c.compression or "none" for f in r.mcap_files for c in f.iter_chunks()})
        episodes = r.episodes
        return {
            "path": str(path),
            "files": [str(p) for p in r.files],
            "size_bytes": r.size_bytes,
            "storage": r.storage_identifier,
            "profile": r.profile,
            "library": r.library,
            "ros_distro": info.get("ros_distro") if isinstance(info, dict) else None,
            "chunk_compression": compressions,
            "message_count": r.message_count,
            "start_ns": r.start_ns,
            "end_ns": r.end_ns,
            "duration_ns": r.duration_ns,
            "topics": [
                {
                    "name": t.name,
                    "type": t.type,
                    "count": t.count,
                    "serialization_format": t.message_encoding,
                    "type_hash": t.type_hash,
                    "qos": t.qos_profiles,
                }
                for t in r.topics.values()
            ],
            "episodes": [{k: e.get(k) for k in SUMMARY_FIELDS} for e in episodes],
            "metadata_records": sorted({n for n, _ in r.metadata_records}),
        }


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024  # type: ignore[assignment]
    return f"{n} B"  # pragma: no cover


def _stamp(ns: int | None) -> str:
    if ns is None:
        return "-"
    t = time.localtime(ns // NS)
    return f"{time.strftime('%b %e %Y %H:%M:%S', t)}.{ns % NS:09d} ({ns // NS}.{ns % NS:09d})"


def format_info(info: dict[str, Any]) -> str:
    """``ros2 bag info`` style text of :func:`bag_info`'s result."""
    label = "{:<19}".format
    lines = [
        label("Files:") + "\n".ljust(20).join(Path(f).name for f in info["files"]),
        label("Bag size:") + _size(info["size_bytes"]),
        label("Storage id:") + str(info["storage"]),
        label("ROS Distro:") + str(info.get("ros_distro") or "-"),
        label("Duration:") + f"{info['duration_ns'] / NS:.9f}s",
        label("Start:") + _stamp(info["start_ns"]),
        label("End:") + _stamp(info["end_ns"]),
        label("Messages:") + str(info["message_count"]),
    ]
    topics = info["topics"]
    for i, t in enumerate(topics):
        lines.append(
            (label("Topic information:") if i == 0 else " " * 19)
            + f"Topic: {t['name']} | Type: {t['type']} | Count: {t['count']} | "
            f"Serialization Format: {t['serialization_format']}"
        )
    if not topics:
        lines.append(label("Topic information:") + "(none)")
    eps = info["episodes"]
    lines.append(label("Episodes:") + str(len(eps)))
    for e in eps:
        lines.append(
            " " * 19 + f"{e.get('id')}  map={e.get('map')}  expert={e.get('expert')}  "
            f"seed={e.get('seed')}  steps={e.get('steps')}"
        )
    return "\n".join(lines)

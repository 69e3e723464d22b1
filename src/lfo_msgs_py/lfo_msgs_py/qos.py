"""QoS, in one place: the contract's plain :class:`QosSpec`, rclpy profiles and rosbag2's ``offered_qos_profiles``.

Why one module: the contract states QoS as data, the nodes need rclpy profiles, the recorder and the bag writer
need rosbag2's YAML form, and the player needs the way back. Each of these used to convert on its own; now
each conversion is a method or function here. rclpy is imported lazily, so pure cores (the bag writer and
reader) can use this module without a ROS environment.

rosbag2 form: Jazzy (bag format version 9) writes the policies as lower-case names (``keep_last``,
``reliable``, ``transient_local`` ...); older versions wrote integers (the rmw enum values). Both are read.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

#: rmw enum values, as rosbag2 <= 8 wrote them, and the names version 9 writes.
_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown", 4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown", 4: "best_available"}
_LIVELINESS = {0: "system_default", 1: "automatic", 2: "manual_by_node", 3: "manual_by_topic", 4: "unknown",
               5: "best_available"}
#: rosbag2's "infinite" duration (what rclpy's default deadline / lifespan / lease mean).
INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}


@dataclass(frozen=True)
class QosSpec:
    """A QoS profile as plain data (so cores can reason about it without rclpy)."""

    reliability: str = "reliable"  # "reliable" | "best_effort"
    durability: str = "volatile"  # "volatile" | "transient_local"
    history: str = "keep_last"  # "keep_last" | "keep_all"
    depth: int = 100

    @property
    def latched(self) -> bool:
        return self.durability == "transient_local"

    def with_depth(self, depth: int) -> QosSpec:
        return replace(self, depth=int(depth))

    # --- rosbag2 ------------------------------------------------------------------------------------------
    def to_rosbag2(self) -> dict[str, Any]:
        """The profile as rosbag2 (version 9) writes it into ``offered_qos_profiles``."""
        return {
            "history": self.history,
            "depth": int(self.depth),
            "reliability": self.reliability,
            "durability": self.durability,
            "deadline": dict(INFINITE_DURATION),
            "lifespan": dict(INFINITE_DURATION),
            "liveliness": "automatic",
            "liveliness_lease_duration": dict(INFINITE_DURATION),
            "avoid_ros_namespace_conventions": False,
        }

    @classmethod
    def from_rosbag2(cls, profile: Mapping[str, Any]) -> QosSpec:
        """A spec from one rosbag2 profile (integer or name enums); unknown values fall back to the defaults."""
        rel = _enum(profile.get("reliability"), _RELIABILITY, "reliable")
        dur = _enum(profile.get("durability"), _DURABILITY, "volatile")
        hist = _enum(profile.get("history"), _HISTORY, "keep_last")
        return cls(
            reliability="best_effort" if rel == "best_effort" else "reliable",
            durability="transient_local" if dur == "transient_local" else "volatile",
            history="keep_all" if hist == "keep_all" else "keep_last",
            depth=int(profile.get("depth", 0) or 0),
        )

    # --- rclpy --------------------------------------------------------------------------------------------
    @classmethod
    def from_rclpy(cls, q: Any) -> QosSpec:
        """A spec from an rclpy ``QoSProfile`` (e.g. a publisher's, from ``get_publishers_info_by_topic``)."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, ReliabilityPolicy

        return cls(
            reliability="best_effort" if q.reliability == ReliabilityPolicy.BEST_EFFORT else "reliable",
            durability="transient_local" if q.durability == DurabilityPolicy.TRANSIENT_LOCAL else "volatile",
            history="keep_all" if q.history == HistoryPolicy.KEEP_ALL else "keep_last",
            depth=max(int(q.depth), 1),
        )

    def to_rclpy(self):
        """The rclpy ``QoSProfile`` of this spec."""
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        return QoSProfile(
            reliability=ReliabilityPolicy.RELIABLE if self.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if self.latched else DurabilityPolicy.VOLATILE,
            history=HistoryPolicy.KEEP_LAST if self.history == "keep_last" else HistoryPolicy.KEEP_ALL,
            depth=max(int(self.depth), 1),
        )


def qos_profile(spec: QosSpec | str):
    """The rclpy profile for a spec, or for a contract topic given by name."""
    if isinstance(spec, str):
        from lfo_msgs_py.contract import topic

        spec = topic(spec).qos
    return spec.to_rclpy()


def compatible_subscription(offered: Sequence[QosSpec], depth: int) -> QosSpec:
    """A subscription that matches every offered profile: best effort if any publisher is, latched if all are.

    Why: a reliable reader does not match a best-effort writer, and a transient-local reader does not match a
    volatile one; a recorder must take whatever the publishers offer.
    """
    best_effort = any(p.reliability == "best_effort" for p in offered)
    latched = bool(offered) and all(p.latched for p in offered)
    return QosSpec(reliability="best_effort" if best_effort else "reliable",
                   durability="transient_local" if latched else "volatile", depth=depth)


# --- rosbag2's offered_qos_profiles -------------------------------------------------------------------------
def rosbag2_profiles(qos: Any) -> list[dict[str, Any]]:
    """Any QoS form (QosSpec, rosbag2 dict with int or str enums, list of them, YAML string) to version-9 dicts.

    Every policy rosbag2 stores is kept (deadline, lifespan, liveliness ...), in the order rosbag2 writes them;
    integers of older versions become names. Raises ``ValueError`` for a form it cannot read.
    """
    if qos is None or qos == "":
        return []
    if isinstance(qos, str):
        qos = parse_rosbag2_yaml(qos)
    if isinstance(qos, QosSpec | Mapping):
        qos = [qos]
    if not isinstance(qos, Sequence):
        raise ValueError(f"QoS must be a dict, a list of dicts or a YAML string, not {type(qos).__name__}")
    out: list[dict[str, Any]] = []
    for p in qos:
        if isinstance(p, QosSpec):
            p = p.to_rosbag2()
        if not isinstance(p, Mapping):
            raise ValueError(f"QoS profile must be a dict, not {type(p).__name__}")
        out.append(
            {
                "history": _enum(p.get("history"), _HISTORY, "keep_last"),
                "depth": int(p.get("depth", 0) or 0),
                "reliability": _enum(p.get("reliability"), _RELIABILITY, "reliable"),
                "durability": _enum(p.get("durability"), _DURABILITY, "volatile"),
                "deadline": _duration(p.get("deadline")),
                "lifespan": _duration(p.get("lifespan")),
                "liveliness": _enum(p.get("liveliness"), _LIVELINESS, "automatic"),
                "liveliness_lease_duration": _duration(p.get("liveliness_lease_duration")),
                "avoid_ros_namespace_conventions": bool(p.get("avoid_ros_namespace_conventions", False)),
            }
        )
    return out


def rosbag2_yaml(profiles: Sequence[Mapping[str, Any]]) -> str:
    """The YAML string rosbag2 stores in a channel's ``offered_qos_profiles`` (``[]`` when none)."""
    import yaml

    if not profiles:
        return "[]"
    return yaml.safe_dump([dict(p) for p in profiles], sort_keys=False, default_flow_style=False).rstrip("\n")


def parse_rosbag2_yaml(text: str) -> list[dict[str, Any]]:
    """The profiles of an ``offered_qos_profiles`` string; ``ValueError`` if it is not a YAML list.

    rosbag2 may write ``!!python``-free YAML only, so the safe loader suffices; entries that are not mappings
    are skipped (a reader must not fail on a profile it does not need).
    """
    import yaml

    if not text:
        return []
    try:
        doc = yaml.load(text, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))
    except yaml.YAMLError as exc:
        raise ValueError(f"offered_qos_profiles is not YAML: {exc}") from None
    if doc is None:
        return []
    if isinstance(doc, Mapping):
        doc = [doc]
    if not isinstance(doc, list):
        raise ValueError("offered_qos_profiles is not a YAML list")
    return [dict(d) for d in doc if isinstance(d, Mapping)]


def spec_of_profiles(profiles: Sequence[Mapping[str, Any]]) -> QosSpec | None:
    """The spec of a topic's first recorded profile (what a player offers again); None if there is none."""
    return QosSpec.from_rosbag2(profiles[0]) if profiles else None


def _enum(value: Any, table: dict[int, str], default: str) -> str:
    if value is None:
        return default
    if isinstance(value, bool):
        raise ValueError(f"bad QoS enum value {value!r}")
    if isinstance(value, int):
        return table.get(value, "unknown")
    s = str(value).strip().lower()
    return s if s in table.values() else "unknown"


def _duration(value: Any) -> dict[str, int]:
    if isinstance(value, Mapping):
        return {"sec": int(value.get("sec", 0)), "nsec": int(value.get("nsec", 0))}
    return dict(INFINITE_DURATION)


__all__ = [
    "INFINITE_DURATION",
    "QosSpec",
    "compatible_subscription",
    "parse_rosbag2_yaml",
    "qos_profile",
    "rosbag2_profiles",
    "rosbag2_yaml",
    "spec_of_profiles",
]

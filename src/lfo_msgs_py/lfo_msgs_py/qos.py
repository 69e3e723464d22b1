"""rclpy QoS profiles built from the contract's plain :class:`~lfo_msgs_py.contract.QosSpec` values."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from lfo_msgs_py.contract import QosSpec, topic


def qos_profile(spec: QosSpec | str) -> QoSProfile:
    """The rclpy profile for a spec, or for a contract topic given by name."""
    if isinstance(spec, str):
        spec = topic(spec).qos
    return QoSProfile(
        reliability=ReliabilityPolicy.RELIABLE if spec.reliability == "reliable" else ReliabilityPolicy.BEST_EFFORT,
        durability=(
            DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == "transient_local" else DurabilityPolicy.VOLATILE
        ),
        history=HistoryPolicy.KEEP_LAST if spec.history == "keep_last" else HistoryPolicy.KEEP_ALL,
        depth=spec.depth,
    )


def qos_from_rosbag2(profile: dict) -> QoSProfile:
    """Rebuild a publisher profile from rosbag2's ``offered_qos_profiles`` entry (used by the player)."""
    rel = profile.get("reliability", 1)
    dur = profile.get("durability", 2)
    return QoSProfile(
        reliability=ReliabilityPolicy.BEST_EFFORT if rel in (2, "best_effort") else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if dur in (1, "transient_local") else DurabilityPolicy.VOLATILE,
        history=HistoryPolicy.KEEP_LAST,
        depth=max(int(profile.get("depth", 0) or 0), 1000),
    )

"""Conversions between /lfo messages and plain Python values.

Decoders are duck-typed: they read attributes only, so they accept rclpy messages and the dataclasses that
``rosbags`` deserialises into alike. Encoders build rclpy message objects (imported lazily, so importing this
module costs nothing and needs no ROS environment).

JSON payloads (``std_msgs/String``):

* ``/lfo/episode``: an :class:`lfo_msgs_py.episode.Episode` (its fields, as JSON; :func:`encode_episode`,
  :func:`decode_episode`)
* ``/lfo/expert/state``: ``{"stamp_ns": int, "step": int, "episode": str, "expert": str, "state": {...},
  "probs": [p_up, p_down, p_left, p_right, p_stand], "action": int}`` (robot world: ``probs`` over the
  demonstrator's actions, ``actions`` their names, ``step`` the control tick, ``stamp_ns`` its time)
"""

from __future__ import annotations

import json
import math
from typing import Any, Sequence

from lfo_msgs_py.contract import ACTION_DELTAS, ACTIONS, FRAME_BASE, FRAME_MAP, FRAME_ODOM, FRAME_SCAN, STAND
from lfo_msgs_py.episode import NS, Episode, EpisodeError


class CodecError(ValueError):
    """A message that does not follow the /lfo contract."""


# --- time --------------------------------------------------------------------------------------------------
def stamp_to_ns(stamp: Any) -> int:
    """``builtin_interfaces/Time`` (or anything with sec/nanosec) to integer nanoseconds."""
    return int(stamp.sec) * NS + int(stamp.nanosec)


def ns_to_stamp(ns: int):
    """Integer nanoseconds to a ``builtin_interfaces.msg.Time``."""
    from builtin_interfaces.msg import Time

    return Time(sec=int(ns // NS), nanosec=int(ns % NS))


def step_stamp_ns(global_step: int, step_period: float) -> int:
    """Sim time of a step: steps are numbered from 1 across a whole session, so stamps never repeat."""
    return int(round(global_step * step_period * NS))


# --- scan --------------------------------------------------------------------------------------------------
def encode_scan(distances: Sequence[float], dirt: Sequence[bool], stamp_ns: int, range_max: float):
    """The 4-beam ``LaserScan`` of one step (beam order right, up, left, down; ranges in cells)."""
    from sensor_msgs.msg import LaserScan

    msg = LaserScan()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME_BASE
    msg.angle_min = 0.0
    msg.angle_increment = math.pi / 2
    msg.angle_max = 3 * math.pi / 2
    msg.time_increment = 0.0
    msg.scan_time = 0.0
    msg.range_min = 1.0
    msg.range_max = float(range_max)
    msg.ranges = [float(d) for d in distances]
    msg.intensities = [1.0 if d else 0.0 for d in dirt]
    return msg


def decode_scan(msg: Any) -> tuple[int, tuple[float, ...], tuple[float, ...]]:
    """(stamp_ns, ranges, intensities) of a scan; raises :class:`CodecError` if it is not a 4-beam scan."""
    ranges = tuple(float(r) for r in msg.ranges)
    intens = tuple(float(i) for i in msg.intensities)
    if len(ranges) != 4 or len(intens) != 4:
        raise CodecError(f"scan has {len(ranges)} ranges and {len(intens)} intensities; the contract has 4 beams")
    return stamp_to_ns(msg.header.stamp), ranges, intens


def scan_features(ranges: Sequence[float], intensities: Sequence[float]) -> tuple[int, ...]:
    """The paper's 8 binary features: per beam (right, up, left, down), sees-dirt then is-adjacent."""
    out: list[int] = []
    for r, i in zip(ranges, intensities):
        out.append(1 if i >= 0.5 else 0)
        out.append(1 if r <= 1.5 else 0)
    return tuple(out)


# --- action ------------------------------------------------------------------------------------------------
def encode_action(action: int, stamp_ns: int):
    """``TwistStamped`` of an action id: linear.x = +1 right / -1 left, linear.y = +1 up / -1 down."""
    from geometry_msgs.msg import TwistStamped

    if not 0 <= int(action) < len(ACTIONS):
        raise CodecError(f"action {action!r} is not one of 0..{len(ACTIONS) - 1} ({', '.join(ACTIONS)})")
    dx, dy = ACTION_DELTAS[int(action)]
    msg = TwistStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME_BASE
    msg.twist.linear.x = float(dx)
    msg.twist.linear.y = float(dy)
    return msg


def action_from_velocity(vx: float, vy: float) -> int:
    """The action id of a planar velocity; the dominant axis wins, |v| < 0.5 on both axes is stand."""
    if abs(vx) < 0.5 and abs(vy) < 0.5:
        return STAND
    if abs(vx) >= abs(vy):
        return ACTION_DELTAS.index((1 if vx > 0 else -1, 0))
    return ACTION_DELTAS.index((0, 1 if vy > 0 else -1))


def decode_action(msg: Any) -> tuple[int, int]:
    """(stamp_ns, action id) of a ``TwistStamped``."""
    lin = msg.twist.linear
    return stamp_to_ns(msg.header.stamp), action_from_velocity(float(lin.x), float(lin.y))


# --- JSON strings ------------------------------------------------------------------------------------------
def encode_json(obj: Any):
    """A ``std_msgs/String`` holding compact JSON."""
    from std_msgs.msg import String

    return String(data=json.dumps(obj, separators=(",", ":"), sort_keys=True))


def decode_json(msg: Any) -> dict:
    """The JSON object in a ``std_msgs/String``; :class:`CodecError` if it is not a JSON object."""
    try:
        obj = json.loads(msg.data)
    except (TypeError, ValueError) as exc:
        raise CodecError(f"not a JSON string message: {exc}") from None
    if not isinstance(obj, dict):
        raise CodecError("JSON payload is not an object")
    return obj


def encode_episode(episode: Episode):
    """The ``std_msgs/String`` announcing an episode on ``/lfo/episode``."""
    from std_msgs.msg import String

    return String(data=episode.to_json())


def decode_episode(msg: Any) -> Episode:
    """The :class:`Episode` in an ``/lfo/episode`` message; :class:`CodecError` if it is not one."""
    try:
        return Episode.from_json(msg.data)
    except EpisodeError as exc:
        raise CodecError(str(exc)) from None


# --- world visuals -----------------------------------------------------------------------------------------
def encode_pose(x: float, y: float, stamp_ns: int):
    """``PoseStamped`` (frame map) of the vacuum's centre, in cells (1 cell = 1 m)."""
    from geometry_msgs.msg import PoseStamped

    msg = PoseStamped()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME_MAP
    msg.pose.position.x = float(x)
    msg.pose.position.y = float(y)
    msg.pose.orientation.w = 1.0
    return msg


def encode_occupancy(width: int, height: int, occupied_rows_bottom_up: Sequence[Sequence[bool]], stamp_ns: int):
    """``OccupancyGrid`` (frame map, 1 m cells, origin at the map's lower-left corner; row 0 = bottom)."""
    from nav_msgs.msg import OccupancyGrid

    msg = OccupancyGrid()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME_MAP
    msg.info.map_load_time = ns_to_stamp(stamp_ns)
    msg.info.resolution = 1.0
    msg.info.width = int(width)
    msg.info.height = int(height)
    msg.info.origin.orientation.w = 1.0
    msg.data = [100 if occ else 0 for row in occupied_rows_bottom_up for occ in row]
    return msg


def encode_dirt_markers(cells: Sequence[tuple[int, int]], stamp_ns: int):
    """``MarkerArray`` of the remaining dirt: one cube list (DELETEALL first, so removed dirt disappears)."""
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker, MarkerArray

    clear = Marker(action=Marker.DELETEALL)
    cubes = Marker()
    cubes.header.stamp = ns_to_stamp(stamp_ns)
    cubes.header.frame_id = FRAME_MAP
    cubes.ns = "dirt"
    cubes.id = 0
    cubes.type = Marker.CUBE_LIST
    cubes.action = Marker.ADD
    cubes.pose.orientation.w = 1.0
    cubes.scale.x = cubes.scale.y = 0.8
    cubes.scale.z = 0.1
    cubes.color.r, cubes.color.g, cubes.color.b, cubes.color.a = 0.55, 0.35, 0.1, 1.0
    cubes.points = [Point(x=cx + 0.5, y=cy + 0.5, z=0.0) for cx, cy in cells]
    return MarkerArray(markers=[clear, cubes])


# --- TF ----------------------------------------------------------------------------------------------------
def encode_transform(parent: str, child: str, stamp_ns: int, x: float = 0.0, y: float = 0.0, z: float = 0.0,
                     heading: float = 0.0):
    """One planar ``geometry_msgs/TransformStamped``: ``child``'s pose in ``parent`` (translation, yaw)."""
    from geometry_msgs.msg import TransformStamped

    tf = TransformStamped()
    tf.header.stamp = ns_to_stamp(stamp_ns)
    tf.header.frame_id = parent
    tf.child_frame_id = child
    tf.transform.translation.x = float(x)
    tf.transform.translation.y = float(y)
    tf.transform.translation.z = float(z)
    qz, qw = heading_quaternion(float(heading))
    tf.transform.rotation.z = qz
    tf.transform.rotation.w = qw
    return tf


def encode_tf(*transforms: Any):
    """A ``tf2_msgs/TFMessage`` (``/tf`` or ``/tf_static``) of the given ``TransformStamped`` values."""
    from tf2_msgs.msg import TFMessage

    return TFMessage(transforms=list(transforms))


def encode_grid_tf(x: float, y: float, stamp_ns: int):
    """The vacuum world's ``/tf`` of one step: ``map -> base_link`` at the vacuum's centre (cells = metres)."""
    return encode_tf(encode_transform(FRAME_MAP, FRAME_BASE, stamp_ns, x, y))


def encode_odom_tf(pose: Sequence[float], stamp_ns: int):
    """The robot world's ``/tf`` of one odometry tick: ``odom -> base_link`` from the odometry pose."""
    return encode_tf(encode_transform(FRAME_ODOM, FRAME_BASE, stamp_ns, pose[0], pose[1], heading=pose[2]))


def encode_scan_mount_tf(stamp_ns: int, x: float = 0.0, z: float = 0.0):
    """The robot world's ``/tf_static``: ``base_link -> base_scan`` (where the lidar sits on the robot)."""
    return encode_tf(encode_transform(FRAME_BASE, FRAME_SCAN, stamp_ns, x, 0.0, z))


def decode_tf(msg: Any) -> list[tuple[int, str, str, tuple[float, float, float], float]]:
    """Every transform of a ``TFMessage``: (stamp_ns, parent, child, (x, y, z), heading)."""
    out = []
    for tf in msg.transforms:
        t, q = tf.transform.translation, tf.transform.rotation
        out.append((stamp_to_ns(tf.header.stamp), str(tf.header.frame_id), str(tf.child_frame_id),
                    (float(t.x), float(t.y), float(t.z)), quaternion_heading(float(q.z), float(q.w))))
    return out


# --- the robot world (diffdrive): LaserScan, Twist, Odometry as a real robot's driver sends them ------------
def encode_laser_scan(ranges: Sequence[float], stamp_ns: int, *, angle_min: float, angle_increment: float,
                      range_min: float, range_max: float, scan_time: float = 0.0):
    """A robot ``LaserScan`` (frame ``base_scan``, stamp = acquisition time; ``inf`` = no return, 0 = invalid)."""
    from sensor_msgs.msg import LaserScan

    msg = LaserScan()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME_SCAN
    msg.angle_min = float(angle_min)
    msg.angle_increment = float(angle_increment)
    msg.angle_max = float(angle_min + (len(ranges) - 1) * angle_increment)
    msg.time_increment = 0.0  # the simulated scan is instantaneous
    msg.scan_time = float(scan_time)
    msg.range_min = float(range_min)
    msg.range_max = float(range_max)
    msg.ranges = [float(r) for r in ranges]
    return msg


def decode_laser_scan(msg: Any) -> tuple[int, dict[str, Any]]:
    """(stamp_ns, fields) of a robot scan: fields ``ranges`` (a sequence of float32 values), ``angle_min``,
    ``angle_increment``, ``range_min``, ``range_max`` (the float32 values of the message, as Python floats)."""
    if not len(msg.ranges):
        raise CodecError("scan has no ranges")
    return stamp_to_ns(msg.header.stamp), {
        "ranges": msg.ranges, "angle_min": float(msg.angle_min), "angle_increment": float(msg.angle_increment),
        "range_min": float(msg.range_min), "range_max": float(msg.range_max),
    }


def encode_twist(linear_x: float, angular_z: float):
    """An unstamped ``geometry_msgs/Twist`` (the robot world's ``cmd_vel``)."""
    from geometry_msgs.msg import Twist

    msg = Twist()
    msg.linear.x = float(linear_x)
    msg.angular.z = float(angular_z)
    return msg


def decode_twist(msg: Any) -> tuple[float, float]:
    """(linear.x, angular.z) of a ``Twist`` (or of a ``TwistStamped``'s twist)."""
    tw = getattr(msg, "twist", msg)
    return float(tw.linear.x), float(tw.angular.z)


def heading_quaternion(heading: float) -> tuple[float, float]:
    """(z, w) of the quaternion of a planar heading (x = y = 0)."""
    return math.sin(heading / 2.0), math.cos(heading / 2.0)


def quaternion_heading(z: float, w: float) -> float:
    """The planar heading of a quaternion about z (what a receiver of :func:`encode_odometry` reads)."""
    return 2.0 * math.atan2(z, w)


def encode_odometry(pose: Sequence[float], twist: Sequence[float], stamp_ns: int):
    """``nav_msgs/Odometry`` (frame ``odom``, child ``base_link``) of pose (x, y, heading) and twist (v, w)."""
    from nav_msgs.msg import Odometry

    msg = Odometry()
    msg.header.stamp = ns_to_stamp(stamp_ns)
    msg.header.frame_id = FRAME_ODOM
    msg.child_frame_id = FRAME_BASE
    msg.pose.pose.position.x = float(pose[0])
    msg.pose.pose.position.y = float(pose[1])
    z, w = heading_quaternion(float(pose[2]))
    msg.pose.pose.orientation.z = z
    msg.pose.pose.orientation.w = w
    msg.twist.twist.linear.x = float(twist[0])
    msg.twist.twist.angular.z = float(twist[1])
    return msg


def decode_odometry(msg: Any) -> tuple[int, tuple[float, float, float], tuple[float, float]]:
    """(stamp_ns, (x, y, heading), (v, w)) of an ``Odometry``."""
    p, q, t = msg.pose.pose.position, msg.pose.pose.orientation, msg.twist.twist
    return (stamp_to_ns(msg.header.stamp), (float(p.x), float(p.y), quaternion_heading(float(q.z), float(q.w))),
            (float(t.linear.x), float(t.angular.z)))


# --- learner outputs ---------------------------------------------------------------------------------------
def encode_action_distribution(names: Sequence[str], probs: Sequence[float], chosen: int, stamp_ns: int,
                               reuse: Any = None):
    """An ``lfo_interfaces/ActionDistribution`` (``/lfo/predicted/action_probs``), stamped like the step's scan.

    ``reuse``: a message this function returned for the same ``names``, filled again in place (a publisher
    that sends one per step saves building it: rclpy serialises at publish, so reuse is safe).
    """
    from lfo_interfaces.msg import ActionDistribution

    n = len(reuse.action_names) if reuse is not None else len(names)
    if n != len(probs):
        raise CodecError(f"{n} action names but {len(probs)} probabilities")
    if not 0 <= int(chosen) < n:
        raise CodecError(f"chosen action {chosen} is not one of 0..{n - 1}")
    if reuse is None:
        msg = ActionDistribution()
        msg.action_names = [str(x) for x in names]
    else:
        msg = reuse
    _set_stamp(msg.header.stamp, stamp_ns)
    msg.probabilities = [float(p) for p in probs]
    msg.chosen = int(chosen)
    msg.chosen_name = msg.action_names[int(chosen)]
    return msg


def encode_belief(probs: Sequence[float], stamp_ns: int, labels: Sequence[str] | None = None, reuse: Any = None):
    """An ``lfo_interfaces/Belief`` (``/lfo/predicted/belief``); labels default to ``c0``, ``c1``, ...

    ``reuse``: a message this function returned for as many states, filled again in place (as above).
    """
    from lfo_interfaces.msg import Belief

    if reuse is not None and len(reuse.labels) == len(probs) and labels is None:
        msg = reuse
    else:
        labels = [str(x) for x in labels] if labels is not None else [f"c{i}" for i in range(len(probs))]
        if len(labels) != len(probs):
            raise CodecError(f"{len(labels)} labels but {len(probs)} probabilities")
        msg = Belief()
        msg.labels = labels
    _set_stamp(msg.header.stamp, stamp_ns)
    msg.probabilities = [float(p) for p in probs]
    return msg


def _set_stamp(stamp: Any, ns: int) -> None:
    """Write integer nanoseconds into an existing ``builtin_interfaces/Time`` (no new message)."""
    ns = int(ns)
    stamp.sec, stamp.nanosec = ns // NS, ns % NS


def encode_distribution(name: str, labels: Sequence[str], probs: Sequence[float], stamp_ns: int, message: str = ""):
    """A ``diagnostic_msgs/DiagnosticStatus`` whose key/value pairs are label -> probability.

    ``hardware_id`` carries the stamp (ns) of the step it belongs to, so the pairs can be joined with
    the scan; ``message`` names the argmax (readable in ``ros2 topic echo``).
    """
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

    st = DiagnosticStatus()
    st.level = DiagnosticStatus.OK
    st.name = name
    st.hardware_id = str(int(stamp_ns))
    st.message = message
    st.values = [KeyValue(key=str(k), value=f"{float(p):.6f}") for k, p in zip(labels, probs)]
    return st


def decode_distribution(msg: Any) -> tuple[int, list[str], list[float]]:
    """(stamp_ns, labels, probabilities) of a learner distribution, in any of its forms.

    ``lfo_interfaces/ActionDistribution`` (labels = action names), ``lfo_interfaces/Belief`` (labels), or the
    older ``DiagnosticStatus`` of :func:`encode_distribution` (bags recorded before the typed messages).
    """
    if hasattr(msg, "probabilities"):
        try:
            labels = [str(x) for x in (msg.action_names if hasattr(msg, "action_names") else msg.labels)]
            return stamp_to_ns(msg.header.stamp), labels, [float(p) for p in msg.probabilities]
        except (AttributeError, TypeError, ValueError) as exc:
            raise CodecError(f"not an lfo distribution: {exc}") from None
    try:
        stamp = int(msg.hardware_id)
        labels = [kv.key for kv in msg.values]
        probs = [float(kv.value) for kv in msg.values]
    except (TypeError, ValueError) as exc:
        raise CodecError(f"not an lfo distribution: {exc}") from None
    return stamp, labels, probs

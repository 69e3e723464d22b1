"""Topic names, message types and QoS specifications of the /lfo contract.

No rclpy import here: the bag reader and other pure cores need the names and type strings too. QoS is
given as plain :class:`~lfo_msgs_py.qos.QosSpec` values; :mod:`lfo_msgs_py.qos` holds every conversion of them
(rclpy profiles, rosbag2's ``offered_qos_profiles``).
"""

from __future__ import annotations

from dataclasses import dataclass

from lfo_msgs_py.qos import QosSpec

# --- actions -----------------------------------------------------------------------------------------------
#: The five actions of the vacuum world, in the paper's order. Index = action id everywhere in lfo.
ACTIONS: tuple[str, ...] = ("up", "down", "left", "right", "stand")
UP, DOWN, LEFT, RIGHT, STAND = range(5)
N_ACTIONS = len(ACTIONS)
#: Displacement (dx, dy) in ROS map coordinates (x right, y up, REP 103) of each action, in cells.
ACTION_DELTAS: tuple[tuple[int, int], ...] = ((0, 1), (0, -1), (-1, 0), (1, 0), (0, 0))

# --- perception --------------------------------------------------------------------------------------------
#: Beam order of ``/lfo/scan``: angle_min = 0, increment = pi/2, so beam 0 = +x = right, 1 = +y = up, ...
BEAMS: tuple[str, ...] = ("right", "up", "left", "down")
#: The action that moves along each beam.
BEAM_ACTION: tuple[int, ...] = (RIGHT, UP, LEFT, DOWN)
#: The paper's 8 binary perception features, in this order: per beam, "sees dirt", then "is adjacent".
FEATURE_NAMES: tuple[str, ...] = tuple(f"{b}_{k}" for b in BEAMS for k in ("dirt", "near"))

# --- topics ------------------------------------------------------------------------------------------------
TOPIC_CLOCK = "/clock"
TOPIC_SCAN = "/lfo/scan"
TOPIC_CMD_VEL = "/lfo/cmd_vel"
TOPIC_POSE = "/lfo/pose"
TOPIC_MAP = "/lfo/map"
TOPIC_DIRT = "/lfo/dirt"
TOPIC_EPISODE = "/lfo/episode"
TOPIC_EXPERT_STATE = "/lfo/expert/state"
TOPIC_PREDICTED_CMD_VEL = "/lfo/predicted/cmd_vel"
TOPIC_PREDICTED_ACTION_PROBS = "/lfo/predicted/action_probs"
TOPIC_PREDICTED_BELIEF = "/lfo/predicted/belief"
TOPIC_LEARNER_STATUS = "/lfo/learner/status"

#: Frames.
FRAME_BASE = "base_link"
FRAME_MAP = "map"

# --- the differential-drive robot world (``world:=diffdrive``) ----------------------------------------------
# Why other names than /lfo/...: the robot world speaks as a real robot does (a TurtleBot3-like driver), so the
# same learner, recorder and feature spec work on a real robot's bag. Nodes create these with the *relative*
# names (``scan``, ``cmd_vel``, ``odom``), so a namespace (``-r __ns:=/tb3_0``) moves them all; the absolute
# names below are what they resolve to in the root namespace (what the recorder and feature specs name).
ROBOT_SCAN = "scan"
ROBOT_CMD_VEL = "cmd_vel"
ROBOT_ODOM = "odom"
TOPIC_ROBOT_SCAN = "/" + ROBOT_SCAN
TOPIC_ROBOT_CMD_VEL = "/" + ROBOT_CMD_VEL
TOPIC_ROBOT_ODOM = "/" + ROBOT_ODOM
#: Robot frames (REP 105): the lidar's frame stamps the scan, odometry is odom -> base_link.
FRAME_SCAN = "base_scan"
FRAME_ODOM = "odom"
#: The worlds a simulator can run (``world`` parameter of the simulator, expert and recorder nodes).
WORLDS: tuple[str, ...] = ("grid", "diffdrive")


#: Lock-step data: reliable, and deep enough (20 s at 500 steps/s) that a subscriber starved of CPU for a
#: while (a recorder on a busy machine) catches up instead of losing what the writer had to overwrite.
QOS_STREAM = QosSpec(depth=10000)
#: Latched state (map, dirt): late joiners get the recent values (the last one is the state); deep enough
#: that a reader never loses one to the writer's queue while it is busy.
QOS_LATCHED = QosSpec(durability="transient_local", depth=10)
#: Episode descriptions: latched, but deep enough that a recorder joining late sees every episode so far.
QOS_EPISODE = QosSpec(durability="transient_local", depth=100)
#: Visual / monitoring data.
QOS_MONITOR = QosSpec(depth=10)


@dataclass(frozen=True)
class Topic:
    """One topic of the contract."""

    name: str
    type: str  # ROS type string, "pkg/msg/Name"
    qos: QosSpec
    doc: str


TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        Topic(TOPIC_CLOCK, "rosgraph_msgs/msg/Clock", QOS_STREAM, "simulation time"),
        Topic(TOPIC_SCAN, "sensor_msgs/msg/LaserScan", QOS_STREAM, "perception of step t (4 beams)"),
        Topic(TOPIC_CMD_VEL, "geometry_msgs/msg/TwistStamped", QOS_STREAM, "action of step t"),
        Topic(TOPIC_POSE, "geometry_msgs/msg/PoseStamped", QOS_STREAM, "vacuum position (frame map)"),
        Topic(TOPIC_MAP, "nav_msgs/msg/OccupancyGrid", QOS_LATCHED, "static map"),
        Topic(TOPIC_DIRT, "visualization_msgs/msg/MarkerArray", QOS_LATCHED, "remaining dirt spots"),
        Topic(TOPIC_EPISODE, "std_msgs/msg/String", QOS_EPISODE, "JSON description of the episode that starts"),
        Topic(TOPIC_EXPERT_STATE, "std_msgs/msg/String", QOS_STREAM, "JSON: expert's true state (analysis only)"),
        Topic(TOPIC_PREDICTED_CMD_VEL, "geometry_msgs/msg/TwistStamped", QOS_STREAM, "learner's predicted action"),
        Topic(
            TOPIC_PREDICTED_ACTION_PROBS,
            "diagnostic_msgs/msg/DiagnosticStatus",
            QOS_STREAM,
            "learner's predicted action distribution (key = action name, value = probability)",
        ),
        Topic(
            TOPIC_PREDICTED_BELIEF,
            "diagnostic_msgs/msg/DiagnosticStatus",
            QOS_STREAM,
            "learner's belief over the hidden state C_t (key = c0, c1, ..., value = probability)",
        ),
        Topic(TOPIC_LEARNER_STATUS, "diagnostic_msgs/msg/DiagnosticArray", QOS_MONITOR, "learner status"),
        Topic(TOPIC_ROBOT_SCAN, "sensor_msgs/msg/LaserScan", QOS_STREAM,
              "robot world: 360-beam lidar scan (5 Hz, frame base_scan, stamp = acquisition time)"),
        Topic(TOPIC_ROBOT_CMD_VEL, "geometry_msgs/msg/Twist", QOS_STREAM,
              "robot world: velocity command (10 Hz, unstamped: one per control tick, in order)"),
        Topic(TOPIC_ROBOT_ODOM, "nav_msgs/msg/Odometry", QOS_STREAM,
              "robot world: odometry (20 Hz, frame odom, child base_link)"),
    )
}

#: Topics recorded by default (the demonstration: world + expert + analysis state).
RECORDED_TOPICS: tuple[str, ...] = (
    TOPIC_CLOCK,
    TOPIC_SCAN,
    TOPIC_CMD_VEL,
    TOPIC_POSE,
    TOPIC_MAP,
    TOPIC_DIRT,
    TOPIC_EPISODE,
    TOPIC_EXPERT_STATE,
)


#: Topics recorded by default in the robot world.
ROBOT_RECORDED_TOPICS: tuple[str, ...] = (
    TOPIC_CLOCK,
    TOPIC_ROBOT_SCAN,
    TOPIC_ROBOT_CMD_VEL,
    TOPIC_ROBOT_ODOM,
    TOPIC_EPISODE,
    TOPIC_EXPERT_STATE,
)


def recorded_topics(world: str) -> tuple[str, ...]:
    """The topics a recorder takes by default in ``world`` (``grid`` or ``diffdrive``)."""
    if world == "diffdrive":
        return ROBOT_RECORDED_TOPICS
    if world == "grid":
        return RECORDED_TOPICS
    raise ValueError(f"unknown world {world!r}; worlds: {', '.join(WORLDS)}")


def topic(name: str) -> Topic:
    """Look a contract topic up by name, with a clear error for names outside the contract."""
    try:
        return TOPICS[name]
    except KeyError:
        raise KeyError(f"{name!r} is not an /lfo contract topic; known: {', '.join(sorted(TOPICS))}") from None

"""Topic names, message types and QoS specifications of the /lfo contract.

No rclpy import here: the bag reader and other pure cores need the names and type strings too. QoS is
given as plain :class:`~lfo_msgs_py.qos.QosSpec` values; :mod:`lfo_msgs_py.qos` holds every conversion of them
(rclpy profiles, rosbag2's ``offered_qos_profiles``).

Names and namespaces (the one convention every node follows):

* The ``TOPIC_*`` constants are the names **as seen from the root namespace**: what a bag recorded there holds
  (``/lfo/scan``), what feature specs and ``lfo bag info`` name, what tests and the README use.
* A node never creates these absolute names. It creates :func:`node_topic` of them, the same name without the
  leading slash (``lfo/scan``, ``tf``), which ROS resolves in the node's namespace: in the root namespace that
  is ``/lfo/scan`` again; with ``--ros-args -r __ns:=/robot2`` it is ``/robot2/lfo/scan``. So a second world
  (simulator, expert, recorder, learner...) runs beside the first on one domain by giving every node of it
  the same namespace, and nothing else changes.
* Exception, :data:`ABSOLUTE_TOPICS`: ``/clock`` stays absolute, as ROS's time source requires (one sim
  clock per domain: two worlds side by side on one domain share ``/clock``, so nodes that need sim time
  of *their* world belong on separate domains). TF (``tf``, ``tf_static``) is relative like the rest, as
  Nav2 does for multi-robot setups (``/robot2/tf``): two worlds' ``map -> base_link`` must not mix.
* Recorders write the names with their own namespace taken off (:func:`root_name`), so a bag recorded in
  ``/robot2`` looks like one recorded in the root namespace, feature specs match it, and a player in any
  namespace publishes its topics under that namespace (:func:`node_topic` again).

The learner follows the same rule: it subscribes to ``node_topic(TOPIC_SCAN)`` / ``node_topic(TOPIC_CMD_VEL)``
and publishes ``node_topic(TOPIC_PREDICTED_*)`` / ``node_topic(TOPIC_LEARNER_STATUS)``.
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
TOPIC_EXPERT_LABEL = "/lfo/expert/label"
TOPIC_PREDICTED_CMD_VEL = "/lfo/predicted/cmd_vel"
TOPIC_PREDICTED_ACTION_PROBS = "/lfo/predicted/action_probs"
TOPIC_PREDICTED_BELIEF = "/lfo/predicted/belief"
TOPIC_LEARNER_STATUS = "/lfo/learner/status"
#: TF (REP 105): dynamic transforms every step / odometry tick, static ones latched.
TOPIC_TF = "/tf"
TOPIC_TF_STATIC = "/tf_static"

#: Frames.
FRAME_BASE = "base_link"
FRAME_MAP = "map"

# --- the differential-drive robot world (``world:=diffdrive``) ----------------------------------------------
# Why other names than /lfo/...: the robot world speaks as a real robot does (a TurtleBot3-like driver), so the
# same learner, recorder and feature spec work on a real robot's bag. Nodes create these with the *relative*
# names (``scan``, ``cmd_vel``, ``odom``, = node_topic of the absolute ones), so a namespace (``-r __ns:=/tb3_0``)
# moves them all; the absolute names below are what they resolve to in the root namespace.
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
#: Dynamic TF: a stream like the others (a recorder or viewer must not lose a step's transform).
QOS_TF = QosSpec(depth=10000)
#: Static TF, as tf2_ros's StaticTransformBroadcaster offers it: transient local, depth 1 would lose all but
#: the last message, so a little deeper (each episode re-sends its static frames).
QOS_TF_STATIC = QosSpec(durability="transient_local", depth=10)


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
        Topic(TOPIC_EXPERT_LABEL, "geometry_msgs/msg/TwistStamped", QOS_STREAM,
              "teacher mode: the action the expert would have taken at step t (stamped like the step's scan) "
              "while another node drives"),
        Topic(TOPIC_PREDICTED_CMD_VEL, "geometry_msgs/msg/TwistStamped", QOS_STREAM, "learner's predicted action"),
        Topic(
            TOPIC_PREDICTED_ACTION_PROBS,
            "lfo_interfaces/msg/ActionDistribution",
            QOS_STREAM,
            "learner's predicted action distribution p(Y_t | x_t, past), and the chosen action",
        ),
        Topic(
            TOPIC_PREDICTED_BELIEF,
            "lfo_interfaces/msg/Belief",
            QOS_STREAM,
            "learner's belief over the hidden state C_t (labels c0, c1, ...)",
        ),
        Topic(TOPIC_LEARNER_STATUS, "diagnostic_msgs/msg/DiagnosticArray", QOS_MONITOR, "learner status"),
        Topic(TOPIC_TF, "tf2_msgs/msg/TFMessage", QOS_TF,
              "dynamic transforms: grid map -> base_link each step; robot odom -> base_link per odometry tick"),
        Topic(TOPIC_TF_STATIC, "tf2_msgs/msg/TFMessage", QOS_TF_STATIC,
              "static transforms (robot base_link -> base_scan), re-sent at each episode start"),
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
    TOPIC_EXPERT_LABEL,
    TOPIC_TF,
    TOPIC_TF_STATIC,
)


#: Topics recorded by default in the robot world.
ROBOT_RECORDED_TOPICS: tuple[str, ...] = (
    TOPIC_CLOCK,
    TOPIC_ROBOT_SCAN,
    TOPIC_ROBOT_CMD_VEL,
    TOPIC_ROBOT_ODOM,
    TOPIC_EPISODE,
    TOPIC_EXPERT_STATE,
    TOPIC_TF,
    TOPIC_TF_STATIC,
)

#: The learner's outputs: what predict and control runs record too (the learned belief, inspectable offline).
PREDICTED_TOPICS: tuple[str, ...] = (
    TOPIC_PREDICTED_CMD_VEL,
    TOPIC_PREDICTED_ACTION_PROBS,
    TOPIC_PREDICTED_BELIEF,
)

#: Names that stay absolute in every namespace (ROS's time source subscribes to ``/clock`` itself).
ABSOLUTE_TOPICS: frozenset[str] = frozenset({TOPIC_CLOCK})


def node_topic(name: str) -> str:
    """The name a node creates for a topic: relative (resolved in the node's namespace), ``/clock`` absolute.

    ``/lfo/scan`` -> ``lfo/scan``; ``/tf`` -> ``tf``; ``/clock`` -> ``/clock``; a name already relative (or
    private, ``~/x``) is returned as it is. Works for any name, not only contract ones (a bag's topics).
    """
    if name in ABSOLUTE_TOPICS or not name.startswith("/"):
        return name
    return name.lstrip("/") or name


def resolve(name: str, namespace: str = "/") -> str:
    """The absolute name :func:`node_topic` of ``name`` resolves to in ``namespace`` (pure: no rclpy needed)."""
    rel = node_topic(name)
    if rel.startswith("/"):
        return rel
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{rel}"


def root_name(resolved: str, namespace: str = "/") -> str:
    """The inverse of :func:`resolve`: a resolved name with ``namespace`` taken off (what a recorder writes).

    ``root_name("/robot2/lfo/scan", "/robot2") == "/lfo/scan"``; a name outside the namespace (``/clock``, another
    world's topic seen with ``all_topics``) is returned unchanged.
    """
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    if ns and resolved.startswith(ns + "/"):
        return resolved[len(ns):]
    return resolved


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

"""The typed interfaces (``lfo_interfaces``, and ``tf2_msgs`` where the environment lacks it) as built into the venv
by ``scripts/build_interfaces.sh``: importable with nothing sourced, exchanged over Fast DDS between processes,
and readable by ``rosbags`` from the definitions our recorder would store.

Why a clean environment for the child processes: the test process already runs with the LD_LIBRARY_PATH that the
ROS wheels' bootstrapper set (and conftest's AMENT_PREFIX_PATH); a node started by a user has neither, so the
typesupport libraries must be found from the install layout alone.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
PKG = REPO / "src" / "lfo_interfaces"
TOPIC = "/lfo/test/action_distribution"
N_MESSAGES = 5

ACTION_DISTRIBUTION_FIELDS = {
    "header": "std_msgs/Header",
    "action_names": "sequence<string>",
    "probabilities": "sequence<double>",
    "chosen": "uint32",
    "chosen_name": "string",
}
BELIEF_FIELDS = {"header": "std_msgs/Header", "probabilities": "sequence<double>", "labels": "sequence<string>"}


def clean_env(**extra: str) -> dict[str, str]:
    """The test's environment minus everything a sourced ROS setup or the wheels' bootstrapper would have set."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("AMENT_PREFIX_PATH", "LD_LIBRARY_PATH", "PYTHONPATH", "CMAKE_PREFIX_PATH",
                        "_ROS_WHEELS_BOOTSTRAP_COMPLETE")}
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


# --- the package itself ----------------------------------------------------------------------------------------
def test_package_manifest_is_a_format3_rosidl_interface_package():
    from catkin_pkg.package import parse_package

    package = parse_package(str(PKG / "package.xml"))
    package.validate()
    assert package.name == "lfo_interfaces"
    assert package.package_format == 3
    assert package.get_build_type() == "ament_cmake"
    assert "rosidl_interface_packages" in {g.name for g in package.member_of_groups}
    assert {d.name for d in package.buildtool_depends} >= {"ament_cmake", "rosidl_default_generators"}
    assert "rosidl_default_runtime" in {d.name for d in package.exec_depends}
    assert "std_msgs" in {d.name for d in package.build_depends} & {d.name for d in package.exec_depends}
    cmake = (PKG / "CMakeLists.txt").read_text()
    for name in ("ActionDistribution", "Belief"):
        assert f'"msg/{name}.msg"' in cmake


@pytest.mark.parametrize("name", ["ActionDistribution", "Belief"])
def test_every_field_is_documented(name):
    """Each field line of the .msg is directly preceded by a comment saying what it holds."""
    lines = (PKG / "msg" / f"{name}.msg").read_text().splitlines()
    fields = [i for i, line in enumerate(lines) if line.strip() and not line.lstrip().startswith("#")]
    assert fields
    for i in fields:
        assert i > 0 and lines[i - 1].lstrip().startswith("#"), f"{name}.msg: undocumented field {lines[i]!r}"


def test_vendored_tf2_msgs_is_not_seen_by_a_workspace_build():
    """A colcon build of ``src/`` must never build (and so shadow) tf2_msgs."""
    assert (REPO / "src" / "third_party" / "COLCON_IGNORE").is_file()
    assert (REPO / "src" / "third_party" / "tf2_msgs" / "LICENSE").is_file()


# --- as built into the venv ---------------------------------------------------------------------------------------
def test_import_with_nothing_sourced():
    code = (
        "from lfo_interfaces.msg import ActionDistribution, Belief\n"
        "import tf2_msgs.msg\n"
        "print(ActionDistribution.get_fields_and_field_types())\n"
        "print(Belief.get_fields_and_field_types())\n"
        "print(tf2_msgs.msg.TFMessage.get_fields_and_field_types())\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], env=clean_env(), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr + "\n(run: bash scripts/build_interfaces.sh)"
    ad, belief, tf = (eval(line) for line in proc.stdout.splitlines())  # noqa: S307 - dict reprs printed above
    assert ad == ACTION_DISTRIBUTION_FIELDS
    assert belief == BELIEF_FIELDS
    assert tf == {"transforms": "sequence<geometry_msgs/TransformStamped>"}


def _action_distribution(i: int):
    from lfo_interfaces.msg import ActionDistribution

    msg = ActionDistribution(action_names=["up", "down", "left", "right", "stand"],
                             probabilities=[0.1, 0.2, 0.3, 0.15, 0.25], chosen=2, chosen_name="left")
    msg.header.stamp.sec = i
    msg.header.stamp.nanosec = 1000 * i
    return msg


def test_rosbags_decodes_the_recorded_definitions():
    """What the recorder stores (``message_definition``) lets rosbags decode rclpy's CDR; hashes agree."""
    from rclpy.serialization import serialize_message
    from tf2_msgs.msg import TFMessage

    from lfo_interfaces.msg import Belief
    from lfo_learner.bag.msgdefs import jazzy_typestore, message_definition, type_hash, typestore_for

    names = ["lfo_interfaces/msg/ActionDistribution", "lfo_interfaces/msg/Belief", "tf2_msgs/msg/TFMessage"]
    defs = {t: message_definition(t) for t in names}
    for t, (encoding, text) in defs.items():
        assert encoding == "ros2msg"
        if t.startswith("lfo_interfaces"):  # found in the installed share/, not synthesised
            assert text.startswith((PKG / "msg" / f"{t.rsplit('/', 1)[1]}.msg").read_text())
            assert "\nMSG: std_msgs/Header\n" in text and "\nMSG: builtin_interfaces/Time\n" in text
    store = typestore_for(defs)
    for t in names:
        assert store.hash_rihs01(t) == type_hash(t), t  # rosbags' hash of the text = rosidl's .json hash
    # The vendored TFMessage is the real one: same hash as rosbags' built-in Jazzy tf2_msgs.
    assert type_hash("tf2_msgs/msg/TFMessage") == jazzy_typestore().hash_rihs01("tf2_msgs/msg/TFMessage")

    ad = store.deserialize_cdr(serialize_message(_action_distribution(7)), names[0])
    assert (ad.header.stamp.sec, ad.header.stamp.nanosec) == (7, 7000)
    assert ad.action_names == ["up", "down", "left", "right", "stand"]
    assert list(ad.probabilities) == [0.1, 0.2, 0.3, 0.15, 0.25]
    assert (ad.chosen, ad.chosen_name) == (2, "left")
    b = store.deserialize_cdr(serialize_message(Belief(probabilities=[0.5, 0.5], labels=["c0", "c1"])), names[1])
    assert (list(b.probabilities), b.labels) == ([0.5, 0.5], ["c0", "c1"])
    assert store.deserialize_cdr(serialize_message(TFMessage()), names[2]).transforms == []


# --- over Fast DDS, two processes -------------------------------------------------------------------------------------
TALKER = f"""
import sys, time
import rclpy
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy
from geometry_msgs.msg import TransformStamped
from tf2_msgs.msg import TFMessage
from lfo_interfaces.msg import ActionDistribution

rclpy.init()
node = rclpy.create_node("lfo_interfaces_talker")
qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
pub = node.create_publisher(ActionDistribution, "{TOPIC}", qos)
tf_pub = node.create_publisher(TFMessage, "/tf", qos)
deadline = time.monotonic() + 60
while pub.get_subscription_count() < 1 or tf_pub.get_subscription_count() < 1:  # discovery, polled
    if time.monotonic() > deadline:
        sys.exit("talker: no subscriber matched within 60 s")
    time.sleep(0.02)
for i in range({N_MESSAGES}):
    msg = ActionDistribution(action_names=["up", "down", "left", "right", "stand"],
                             probabilities=[0.1, 0.2, 0.3, 0.15, 0.25], chosen=2, chosen_name="left")
    msg.header.stamp.sec = i
    msg.header.stamp.nanosec = 1000 * i
    pub.publish(msg)
t = TransformStamped(child_frame_id="base_link")
t.header.frame_id = "map"
t.transform.translation.x = 1.5
t.transform.rotation.w = 1.0
tf_pub.publish(TFMessage(transforms=[t]))
if not (pub.wait_for_all_acked(Duration(seconds=30)) and tf_pub.wait_for_all_acked(Duration(seconds=30))):
    sys.exit("talker: messages not acknowledged within 30 s")
node.destroy_node()
rclpy.shutdown()
"""


class _Listener:
    """A subscriber in the test process with its own context, spun in a thread, shut down cleanly."""

    def __init__(self) -> None:
        self.msgs: dict[str, list] = {TOPIC: [], "/tf": []}
        self.lock = threading.Lock()
        self._stop = threading.Event()

    def __enter__(self) -> _Listener:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from tf2_msgs.msg import TFMessage

        from lfo_interfaces.msg import ActionDistribution

        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node("lfo_interfaces_listener", context=self.context)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(ActionDistribution, TOPIC, self._cb(TOPIC), qos)
        self.node.create_subscription(TFMessage, "/tf", self._cb("/tf"), qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        return self

    def _cb(self, topic: str):
        def cb(msg) -> None:
            with self.lock:
                self.msgs[topic].append(msg)

        return cb

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def count(self, topic: str) -> int:
        with self.lock:
            return len(self.msgs[topic])

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self.thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        import rclpy

        rclpy.shutdown(context=self.context)


@pytest.mark.ros
def test_action_distribution_and_tf_across_processes(procs, ros_tmp):
    from lfo_learner.tools.processes import NodeProcess

    script = ros_tmp / "talker.py"
    script.write_text(TALKER)
    with _Listener() as listener:
        talker = procs(NodeProcess([sys.executable, str(script)], name="talker", log_path=ros_tmp / "talker.log",
                                   env=clean_env()))
        deadline = time.monotonic() + 90
        while listener.count(TOPIC) < N_MESSAGES or listener.count("/tf") < 1:
            assert talker.poll() in (None, 0), f"talker exited early:\n{talker.output()}"
            assert time.monotonic() < deadline, f"timed out waiting for messages:\n{talker.output()}"
            time.sleep(0.02)
        # The talker leaves first (as node tests stop their nodes inside the probe): it exits 0 once every
        # message was acknowledged, with its participant torn down.
        assert talker.wait(60) == 0, talker.output()
        got = listener.msgs[TOPIC]
        tf = listener.msgs["/tf"]
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in got] == [(i, 1000 * i) for i in range(N_MESSAGES)]
    for m in got:
        assert list(m.action_names) == ["up", "down", "left", "right", "stand"]
        assert list(m.probabilities) == [0.1, 0.2, 0.3, 0.15, 0.25]
        assert (m.chosen, m.chosen_name) == (2, "left")
    assert len(tf) == 1 and len(tf[0].transforms) == 1
    t = tf[0].transforms[0]
    assert (t.header.frame_id, t.child_frame_id, t.transform.translation.x) == ("map", "base_link", 1.5)

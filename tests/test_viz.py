"""``lfo viz`` tested as a Foxglove client would: WebSocket (``foxglove.sdk.v1``), subscribe, decode the CDR.

foxglove-sdk 0.30 speaks the ``foxglove.sdk.v1`` subprotocol only (a ``foxglove.websocket.v1`` handshake is
refused with HTTP 400; a test below pins that, so an SDK upgrade that changes it is noticed). Data frames are
binary: opcode 0x01, subscription id (u32 LE), log time (u64 LE), then the message bytes.
"""

from __future__ import annotations

import json
import socket
import struct
import sys
import time

import pytest
from rosutil import Probe

from lfo_learner.bag.msgdefs import jazzy_typestore, message_definition
from lfo_learner.tools.processes import NodeProcess, node_command, ros_env
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C

websockets_sync = pytest.importorskip("websockets.sync.client")
pytestmark = pytest.mark.ros

PROTOCOL = "foxglove.sdk.v1"
READY = "Foxglove WebSocket server on"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def viz_command(port: int) -> list[str]:
    return [sys.executable, "-m", "lfo_learner.nodes.viz", "--ros-args", "-p", f"port:={port}", "-p",
            "host:=127.0.0.1"]


class FoxgloveClient:
    """The client side of the protocol, just enough to subscribe and collect messages."""

    def __init__(self, ws) -> None:
        self.ws = ws
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.server_info: dict | None = None
        self.sub_topic: dict[int, str] = {}
        self.received: dict[str, list[bytes]] = {}

    def _handle(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "serverInfo":
                self.server_info = msg
            elif msg["op"] == "advertise":
                for ch in msg["channels"]:
                    self.channels[ch["topic"]] = ch
            elif msg["op"] == "unadvertise":
                for topic, ch in list(self.channels.items()):
                    if ch["id"] in msg["channelIds"]:
                        del self.channels[topic]
            return
        assert frame[0] == 0x01, f"unexpected binary opcode {frame[0]}"
        sub_id, _log_time = struct.unpack_from("<IQ", frame, 1)
        self.received.setdefault(self.sub_topic[sub_id], []).append(bytes(frame[13:]))

    def pump_until(self, cond, timeout: float, what: str) -> None:
        deadline = time.monotonic() + timeout
        while not cond():
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            try:
                self._handle(self.ws.recv(timeout=min(left, 0.5)))
            except TimeoutError:
                continue

    def subscribe(self, *topics: str) -> None:
        self.pump_until(lambda: all(t in self.channels for t in topics), 30, f"channels {topics}")
        subs = []
        for t in topics:
            sub_id = len(self.sub_topic) + 1
            self.sub_topic[sub_id] = t
            subs.append({"id": sub_id, "channelId": self.channels[t]["id"]})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def count(self, topic: str) -> int:
        return len(self.received.get(topic, []))


@pytest.fixture
def viz(ros_tmp, procs):
    """A viz node on a free port of 127.0.0.1, ready (its server is listening), with a connected client."""
    port = free_port()
    proc = procs(NodeProcess(viz_command(port), name="viz", env=ros_env(), log_path=ros_tmp / "viz.log"))
    assert proc.wait_for_output(READY, 60), proc.output()
    with websockets_sync.connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL], open_timeout=10,
                                 max_queue=None) as ws:  # max_queue None: never push back on the server
        yield proc, FoxgloveClient(ws), port


def test_scan_is_forwarded_as_cdr_with_its_ros2msg_schema_and_decodes(viz, ros_tmp, procs):
    proc, client, _port = viz
    store = jazzy_typestore()
    client.subscribe(C.TOPIC_SCAN, "/lfo/viz/tf", "/lfo/viz/belief")
    scan_ch = client.channels[C.TOPIC_SCAN]
    assert client.server_info is not None and client.server_info["name"] == "lfo viz"
    assert scan_ch["encoding"] == "cdr" and scan_ch["schemaEncoding"] == "ros2msg"
    assert scan_ch["schemaName"] == "sensor_msgs/msg/LaserScan"
    assert scan_ch["schema"] == message_definition("sensor_msgs/msg/LaserScan")[1]
    assert client.channels["/lfo/viz/tf"]["schemaName"] == "foxglove.FrameTransforms"

    env = ros_env()
    procs(NodeProcess(node_command("lfo_sim", "expert", {"expert": "zz"}), name="expert", env=env,
                      log_path=ros_tmp / "expert.log"))
    sim = procs(NodeProcess(node_command("lfo_sim", "simulator", {
        "map": "8x8", "episodes": 1, "steps": 300, "expert": "zz", "min_subscribers": 2,  # expert + viz
    }), name="simulator", env=env, log_path=ros_tmp / "sim.log"))
    assert sim.wait(120) == 0, sim.output()
    client.pump_until(lambda: client.count(C.TOPIC_SCAN) >= 300, 30, "all 300 scans")
    client.pump_until(lambda: client.count("/lfo/viz/tf") >= 1, 10, "a map -> base_link transform")

    scans = [store.deserialize_cdr(raw, "sensor_msgs/msg/LaserScan") for raw in client.received[C.TOPIC_SCAN]]
    assert len(scans) == 300
    first = scans[0]
    assert first.header.frame_id == C.FRAME_BASE and len(first.ranges) == 4 and len(first.intensities) == 4
    assert first.angle_increment == pytest.approx(1.5707963, rel=1e-6)
    stamps = [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in scans]
    assert stamps == sorted(stamps) and len(set(stamps)) == 300  # every step, in order, once

    # a latched topic subscribed to after the run: the client still gets the map (kept and replayed)
    client.subscribe(C.TOPIC_MAP)
    client.pump_until(lambda: client.count(C.TOPIC_MAP) >= 1, 10, "the latched map")
    grid = store.deserialize_cdr(client.received[C.TOPIC_MAP][0], "nav_msgs/msg/OccupancyGrid")
    assert grid.header.frame_id == C.FRAME_MAP and grid.info.width == grid.info.height == 8

    # the belief as numbers, decoded from the contract's lfo_interfaces/Belief
    with Probe() as probe:
        pub = probe.publisher(C.TOPIC_PREDICTED_BELIEF)
        probe.wait_for(lambda: pub.get_subscription_count() >= 1, 30, "viz subscribed to the belief")
        pub.publish(codecs.encode_belief([0.25, 0.7, 0.05], 123_000_000_042, ["c0", "c1", "c2"]))
        client.pump_until(lambda: client.count("/lfo/viz/belief") >= 1, 10, "the belief on /lfo/viz/belief")
    belief = json.loads(client.received["/lfo/viz/belief"][0])
    assert belief["probabilities"] == pytest.approx([0.25, 0.7, 0.05])
    assert belief["labels"] == ["c0", "c1", "c2"] and belief["argmax"] == 1
    assert belief["stamp_ns"] == 123_000_000_042 and belief["stamp"] == {"sec": 123, "nsec": 42}
    assert proc.stop() == 0, proc.output()


def test_a_second_viz_on_the_same_port_exits_2_with_a_one_line_error(viz, ros_tmp, procs):
    _proc, _client, port = viz
    second = procs(NodeProcess(viz_command(port), name="viz2", env=ros_env(), log_path=ros_tmp / "viz2.log"))
    assert second.wait(60) == 2, second.output()
    lines = [ln for ln in second.output().splitlines() if ln.strip()]
    assert len(lines) == 1, lines
    assert "port" in lines[0] and "already in use" in lines[0] and str(port) in lines[0]
    assert "Traceback" not in second.output()


def test_the_old_websocket_subprotocol_is_refused(viz):
    """foxglove-sdk 0.30 speaks foxglove.sdk.v1 only: a client must offer it (pinned, so an upgrade shows)."""
    _proc, _client, port = viz
    from websockets.exceptions import InvalidStatus

    with pytest.raises(InvalidStatus):
        with websockets_sync.connect(f"ws://127.0.0.1:{port}", subprotocols=["foxglove.websocket.v1"],
                                     open_timeout=10):
            pass


def test_help_lists_the_port_parameter():
    import subprocess

    res = subprocess.run(viz_command(8765)[:3] + ["--help"], capture_output=True, text=True, timeout=60,
                         env=ros_env())
    assert res.returncode == 0 and "port" in res.stdout and "8765" in res.stdout


# --- pure parts --------------------------------------------------------------------------------------------
def test_distributions_decode_from_either_message_form():
    from types import SimpleNamespace

    from lfo_learner.nodes.viz import distribution_json

    old = codecs.encode_distribution("action_probs", list(C.ACTIONS), [0.1, 0.2, 0.3, 0.35, 0.05], 5_000_000_007)
    typed = SimpleNamespace(header=SimpleNamespace(stamp=codecs.ns_to_stamp(5_000_000_007)),
                            action_names=list(C.ACTIONS), probabilities=[0.1, 0.2, 0.3, 0.35, 0.05], chosen=3)
    a, b = distribution_json(old), distribution_json(typed)
    assert a == b
    assert a["labels"] == list(C.ACTIONS) and a["argmax"] == 3 and a["stamp"] == {"sec": 5, "nsec": 7}
    belief = SimpleNamespace(header=SimpleNamespace(stamp=codecs.ns_to_stamp(1)), probabilities=[0.5, 0.5],
                             labels=["c0", "c1"])
    assert distribution_json(belief)["labels"] == ["c0", "c1"]


def test_status_becomes_numbers_and_actions_pair_by_stamp():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

    from lfo_learner.nodes.viz import ActionPairs, status_json

    st = DiagnosticStatus(values=[KeyValue(key="mode", value="predict"), KeyValue(key="accuracy_percent",
                                                                                  value="97.500")])
    assert status_json(DiagnosticArray(status=[st])) == {"mode": "predict", "accuracy_percent": 97.5}
    pairs = ActionPairs(window=3)
    assert pairs.add("predicted", 10, C.UP) is None
    out = pairs.add("actual", 10, C.DOWN)
    assert out["predicted_name"] == "up" and out["actual_name"] == "down" and out["correct"] == 0
    for s in range(20):  # unmatched steps do not pile up
        pairs.add("actual", 100 + s, C.STAND)
    assert len(pairs.pending) <= 3


def test_shipped_layout_is_the_generated_one_and_draws_the_viz_channels():
    from lfo_learner.viz_layout import LAYOUT_FILE, VIZ_ACCURACY, VIZ_BELIEF, layout_text

    assert LAYOUT_FILE.read_text() == layout_text(), "run: python -m lfo_learner.viz_layout"
    text = LAYOUT_FILE.read_text()
    for needle in (C.TOPIC_MAP, C.TOPIC_SCAN, C.TOPIC_DIRT, f"{VIZ_BELIEF}.probabilities[:]",
                   f"{VIZ_ACCURACY}.accuracy_percent", '"ThreeDee"', '"Plot"'):
        assert needle in text, needle


def test_viz_in_a_namespace_watches_that_world():
    """``lfo viz --namespace /robot2``: the node runs in /robot2 (its topics are relative), channels keep root names."""
    import argparse

    from lfo_learner.commands import viz as viz_cmd

    parser = argparse.ArgumentParser()
    viz_cmd.register(parser.add_subparsers())
    args = parser.parse_args(["viz", "--port", "0", "--namespace", "robot2"])
    argv = viz_cmd.node_args(args)
    assert argv[argv.index("-r") + 1] == "__ns:=/robot2" and argv.index("-r") > argv.index("--ros-args")
    assert "-r" not in viz_cmd.node_args(parser.parse_args(["viz"]))

"""The recorder node: serialized messages in, rosbag2-compatible MCAP files out.

Subscriptions are ``raw=True``: the CDR bytes go to the file untouched (no deserialize/serialize round
trip). All file logic — one file per episode, routing by stamp, latched topics repeated per file, counts —
lives in :class:`lfo_learner.bag.routing.RecordingSession`; this node only feeds it.

Stopping: SIGINT and SIGTERM always finish the file(s) (summary, index, statistics). Before closing, the
node keeps taking messages until the topics have been quiet for ``drain_time`` seconds, so that what was
already in flight when the stop came is written too. At the end it logs received and written counts per
topic: nothing is lost silently.

Names: the default (contract) topics are subscribed by their relative names, so a recorder started with
``-r __ns:=/robot2`` records the world of that namespace; the bag holds the names with the namespace taken off
(``/lfo/scan``), like a bag recorded in the root namespace (:func:`lfo_msgs_py.contract.root_name`).

Types are the graph's: a topic whose publishers offer another type than the contract's (the learner's outputs,
say, while their message types change) is re-subscribed with the discovered type, as ``ros2 bag record`` does.

Log time (``log_time``): ``sim`` (the default when /clock is recorded: ``auto``) writes sim time as each
message's log time, as ``ros2 bag record --use-sim-time`` does, so the bag lasts its sim time: with /clock
recorded, the /clock in force when the message was sent (by source times: the executor takes its subscriptions
round-robin, so a recorder that falls behind takes /clock late; the session holds a message until its clock is
known, see :mod:`lfo_learner.bag.routing`), else the newest /clock the node has seen. ``receive`` writes
wall-clock receive times. Housekeeping timers (graph polls, flushes) run on wall time in every case.
"""

from __future__ import annotations

import sys
import time
from typing import Sequence

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from lfo_learner.bag.routing import RecordingSession
from lfo_msgs_py import contract as C
from lfo_msgs_py.message_types import MessageTypeError, load_message_type
from lfo_msgs_py.node_support import (
    EXIT_OK,
    Param,
    ParameterError,
    StopFlag,
    declare_all,
    run_node,
    wall_timer,
)
from lfo_msgs_py.qos import QosSpec, compatible_subscription, qos_profile

PARAMS: tuple[Param, ...] = (
    Param("output_dir", "bags", "directory the bags are written to (created if missing)"),
    Param("world", "grid", "default topic set: grid (the /lfo vacuum topics) or diffdrive (/scan, /cmd_vel, /odom, "
          "/clock, /lfo/episode, /lfo/expert/state)", choices=C.WORLDS),
    Param("topics", [""], "topics to record; empty = the world's contract topics (see world)"),
    Param("all_topics", False, "record every topic discovered on the graph (polled like rosbag2 does)"),
    Param("split", "episode", "episode: one file per /lfo/episode; session: one file for the whole run",
          choices=("episode", "session")),
    Param("name_pattern", "{expert}-{map}-{seed}.mcap",
          "file name per episode ({expert} {map} {seed} {index} {id}); session files use 'session-{start}.mcap'"),
    Param("discovery_period", 0.5, "seconds between graph polls for topics to record", float_range=(0.05, 60.0)),
    Param("flush_period", 1.0, "seconds between forced chunk flushes (bounds the loss on SIGKILL)",
          float_range=(0.05, 3600.0)),
    Param("queue_depth", 20000, "reader queue per topic: a burst the recorder has not taken yet waits here "
          "(DDS drops beyond it; drops are detected by sequence gaps and logged)", int_range=(10, 10_000_000)),
    Param("drain_time", 0.5, "on stop, keep recording until the topics were quiet this long (s)",
          float_range=(0.0, 60.0)),
    Param("log_time", "auto", "log time of each message: sim (the /clock in force when it was sent, as ros2 bag "
          "record --use-sim-time: the bag lasts its sim time), receive (wall-clock receive time), auto (sim when "
          "/clock is recorded, else receive)", choices=("auto", "sim", "receive")),
)

SUMMARY = "Records /lfo topics (raw CDR) into rosbag2-compatible MCAP files, one per episode by default."


class RecorderNode(Node):
    """Thin rclpy shell over :class:`RecordingSession`."""

    def __init__(self, stop: StopFlag) -> None:
        super().__init__("recorder")
        self.stop = stop
        self.p = declare_all(self, PARAMS)
        given = [t for t in self.p["topics"] if t]
        self.all_topics = bool(self.p["all_topics"])
        names = given or [C.node_topic(t) for t in C.recorded_topics(self.p["world"])]
        try:  # resolved in this node's namespace (a given absolute name stays what it is)
            self.wanted: list[str] = [self.resolve_topic_name(t) for t in names]
        except Exception as exc:  # rclpy's InvalidTopicNameException and friends
            raise ParameterError(f"parameter 'topics': {exc}") from None
        self.namespace = self.get_namespace()
        records_clock = self.all_topics or C.TOPIC_CLOCK in self.wanted
        self.log_time = self.p["log_time"] if self.p["log_time"] != "auto" else "sim" if records_clock else "receive"
        try:
            self.session = RecordingSession(self.p["output_dir"], split=self.p["split"],
                                            name_pattern=self.p["name_pattern"], log_time=self.log_time,
                                            clock_recorded=records_clock)
        except (OSError, ValueError) as exc:
            raise ParameterError(f"parameter 'output_dir'/'name_pattern': {exc}") from None
        self.subs: dict[str, object] = {}
        self.sub_types: dict[str, str] = {}
        if self.log_time == "sim" and not records_clock:  # sim time wanted, /clock not recorded: follow it anyway
            from rosgraph_msgs.msg import Clock

            self.create_subscription(Clock, C.TOPIC_CLOCK, lambda m: self.session.on_clock(
                int(m.clock.sec) * 1_000_000_000 + int(m.clock.nanosec)), qos_profile(C.TOPIC_CLOCK))
        self.dds_gaps: dict[str, int] = {}  # messages lost before reaching us (sequence gaps, one publisher)
        self.last_msg = time.monotonic()
        self.received = 0
        self._subscribe_known()
        wall_timer(self, self.p["discovery_period"], self._discover)
        wall_timer(self, self.p["flush_period"], self.session.flush)
        self.get_logger().info(
            f"recording {'all topics' if self.all_topics else ', '.join(self.wanted)} to {self.p['output_dir']} "
            f"(log time: {self.log_time})"
        )

    def bag_name(self, resolved: str) -> str:
        """The name a topic gets in the bag: this node's namespace taken off (``/robot2/lfo/scan`` -> ``/lfo/scan``)."""
        return C.root_name(resolved, self.namespace)

    def _subscribe_known(self) -> None:
        # The scans last: a simulator starts once its scan readers matched, and endpoints are announced in the
        # order they are created, so by then this recorder's readers of /tf, pose and /clock are known too and
        # the simulator waits for them to match (no first step is lost on those topics).
        scans = {C.TOPIC_SCAN, C.TOPIC_ROBOT_SCAN}
        for name in sorted(self.wanted, key=lambda n: self.bag_name(n) in scans):
            spec = C.TOPICS.get(self.bag_name(name))
            if spec is not None:
                self._subscribe(name, spec.type, spec.qos.to_rosbag2())

    def _discover(self) -> None:
        """Poll the graph for wanted topics of unknown type (or every topic with ``all_topics``), and follow a
        topic whose publishers offer another type than the one subscribed."""
        for name, types in self.get_topic_names_and_types():
            if not types:
                continue
            if name in self.subs and self.subs[name] is None:
                continue
            if name not in self.subs:
                if not self.all_topics and name not in self.wanted:
                    continue
                if (name.startswith("/rosout") or name == "/parameter_events") and name not in self.wanted:
                    continue
            infos = self.get_publishers_info_by_topic(name)
            offered_types = [i.topic_type for i in infos]
            if not offered_types:
                continue  # nobody publishes it (yet): the type to record is the publishers'
            if name in self.subs:
                if self.sub_types.get(name) in offered_types:
                    continue
                self.get_logger().warning(f"{name}: publishers offer {offered_types[0]}, not "
                                          f"{self.sub_types.get(name)}; recording the offered type")
                self.destroy_subscription(self.subs.pop(name))
            offered = [QosSpec.from_rclpy(i.qos_profile).to_rosbag2() for i in infos
                       if i.topic_type == offered_types[0]]
            self._subscribe(name, offered_types[0], offered or None)

    def _subscribe(self, name: str, type_name: str, qos: object) -> None:
        """Subscribe (raw) to the resolved topic ``name``; its messages go to the bag as :meth:`bag_name`."""
        try:
            msg_type = load_message_type(type_name)
        except MessageTypeError as exc:
            self.get_logger().error(f"cannot record {name}: {exc}")
            self.subs[name] = None
            return
        bag_name = self.bag_name(name)
        contract = C.TOPICS.get(bag_name)
        if contract is not None and contract.type == type_name:
            spec = contract.qos
            profile = qos_profile(spec.with_depth(max(spec.depth, self.p["queue_depth"])))
        else:
            offered = [QosSpec.from_rosbag2(p) for p in (qos if isinstance(qos, list) else [])]
            profile = qos_profile(compatible_subscription(offered, self.p["queue_depth"]))
        last_seq = [0]

        def callback(data: bytes, info: dict, _name: str = bag_name, _type: str = type_name, _qos: object = qos,
                     _sub: str = name) -> None:
            self.received += 1
            self.last_msg = time.monotonic()
            seq = info.get("publication_sequence_number")
            if seq:
                sub = self.subs.get(_sub)
                if last_seq[0] and seq > last_seq[0] + 1 and sub is not None and sub.get_publisher_count() == 1:
                    self.dds_gaps[_name] = self.dds_gaps.get(_name, 0) + seq - last_seq[0] - 1
                last_seq[0] = seq
            self.session.on_message(_name, _type, _qos, data, int(info["received_timestamp"]),
                                    int(info["source_timestamp"]))

        self.subs[name] = self.create_subscription(msg_type, name, callback, profile, raw=True)
        self.sub_types[name] = type_name
        self.get_logger().info(f"subscribed to {name} [{type_name}]" + (f" as {bag_name}" if bag_name != name else ""))

    def drain(self, executor: SingleThreadedExecutor) -> None:
        """Keep taking in-flight messages until the topics were quiet for ``drain_time`` seconds."""
        quiet = self.p["drain_time"]
        deadline = time.monotonic() + max(10 * quiet, 5.0)
        while time.monotonic() - self.last_msg < quiet and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.02)

    def finish(self) -> None:
        self.session.close()
        for line in _stats_lines(self.session.stats()):
            self.get_logger().info(line)
        for topic_name, n in sorted(self.dds_gaps.items()):
            self.get_logger().error(f"{topic_name}: {n} message(s) lost before reaching the recorder "
                                    "(publication sequence gaps: raise queue_depth or lower the rate)")


def _stats_lines(stats: dict) -> list[str]:
    lines = []
    for topic_name, s in sorted(stats.get("topics", stats).items()):
        if isinstance(s, dict):
            lines.append(f"{topic_name}: received {s.get('received')}, written {s.get('written')}")
    if isinstance(stats, dict) and (stats.get("held_overflow") or stats.get("clock_late")):
        lines.append(f"sim log times: {stats.get('held_overflow', 0)} message(s) written before their /clock was "
                     f"taken (more than the session holds), {stats.get('clock_late', 0)} taken after a later /clock: "
                     "logged at the newest clock")
    files = stats.get("files") if isinstance(stats, dict) else None
    if files:
        lines.append(f"files: {', '.join(str(f) for f in files)}")
    return lines


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run lfo_learner recorder`` and of the venv's ``recorder`` script."""

    def body(node: RecorderNode, stop) -> int:
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
        node.drain(executor)
        node.get_logger().info(f"stopping ({stop.signal_name}), finishing the bag(s)")
        return EXIT_OK

    return run_node("recorder", SUMMARY, PARAMS, args, RecorderNode, body=body, cleanup=lambda node: node.finish())


if __name__ == "__main__":
    sys.exit(main())

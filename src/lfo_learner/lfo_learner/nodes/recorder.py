"""The recorder node: serialized messages in, rosbag2-compatible MCAP files out.

Subscriptions are ``raw=True``: the CDR bytes go to the file untouched (no deserialize/serialize round
trip). All file logic — one file per episode, routing by stamp, latched topics repeated per file, counts —
lives in :class:`lfo_learner.bag.routing.RecordingSession`; this node only feeds it.

Stopping: SIGINT and SIGTERM always finish the file(s) (summary, index, statistics). Before closing, the
node keeps taking messages until the topics have been quiet for ``drain_time`` seconds, so that what was
already in flight when the stop came is written too. At the end it logs received and written counts per
topic: nothing is lost silently.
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
)

SUMMARY = "Records /lfo topics (raw CDR) into rosbag2-compatible MCAP files, one per episode by default."


class RecorderNode(Node):
    """Thin rclpy shell over :class:`RecordingSession`."""

    def __init__(self, stop: StopFlag) -> None:
        super().__init__("recorder")
        self.stop = stop
        self.p = declare_all(self, PARAMS)
        wanted = [t for t in self.p["topics"] if t]
        self.all_topics = bool(self.p["all_topics"])
        self.wanted: list[str] = wanted or list(C.recorded_topics(self.p["world"]))
        try:
            self.session = RecordingSession(self.p["output_dir"], split=self.p["split"],
                                            name_pattern=self.p["name_pattern"])
        except (OSError, ValueError) as exc:
            raise ParameterError(f"parameter 'output_dir'/'name_pattern': {exc}") from None
        self.subs: dict[str, object] = {}
        self.dds_gaps: dict[str, int] = {}  # messages lost before reaching us (sequence gaps, one publisher)
        self.last_msg = time.monotonic()
        self.received = 0
        self._subscribe_known()
        self.create_timer(self.p["discovery_period"], self._discover)
        self.create_timer(self.p["flush_period"], self.session.flush)
        self.get_logger().info(
            f"recording {'all topics' if self.all_topics else ', '.join(self.wanted)} to {self.p['output_dir']}"
        )

    def _subscribe_known(self) -> None:
        for name in self.wanted:
            if name in C.TOPICS:
                spec = C.TOPICS[name]
                self._subscribe(name, spec.type, spec.qos.to_rosbag2())

    def _discover(self) -> None:
        """Poll the graph for wanted topics of unknown type (or every topic with ``all_topics``)."""
        for name, types in self.get_topic_names_and_types():
            if name in self.subs or not types:
                continue
            if not self.all_topics and name not in self.wanted:
                continue
            if name.startswith("/rosout") or name == "/parameter_events":
                if name not in self.wanted:
                    continue
            offered = [QosSpec.from_rclpy(i.qos_profile).to_rosbag2() for i in self.get_publishers_info_by_topic(name)]
            self._subscribe(name, types[0], offered or None)

    def _subscribe(self, name: str, type_name: str, qos: object) -> None:
        try:
            msg_type = load_message_type(type_name)
        except MessageTypeError as exc:
            self.get_logger().error(f"cannot record {name}: {exc}")
            self.subs[name] = None
            return
        if name in C.TOPICS:
            spec = C.TOPICS[name].qos
            profile = qos_profile(spec.with_depth(max(spec.depth, self.p["queue_depth"])))
        else:
            offered = [QosSpec.from_rosbag2(p) for p in (qos if isinstance(qos, list) else [])]
            profile = qos_profile(compatible_subscription(offered, self.p["queue_depth"]))
        last_seq = [0]

        def callback(data: bytes, info: dict, _name: str = name, _type: str = type_name, _qos: object = qos) -> None:
            self.received += 1
            self.last_msg = time.monotonic()
            seq = info.get("publication_sequence_number")
            if seq:
                if last_seq[0] and seq > last_seq[0] + 1 and self.subs[_name].get_publisher_count() == 1:
                    self.dds_gaps[_name] = self.dds_gaps.get(_name, 0) + seq - last_seq[0] - 1
                last_seq[0] = seq
            self.session.on_message(_name, _type, _qos, data, int(info["received_timestamp"]),
                                    int(info["source_timestamp"]))

        self.subs[name] = self.create_subscription(msg_type, name, callback, profile, raw=True)
        self.get_logger().info(f"subscribed to {name} [{type_name}]")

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

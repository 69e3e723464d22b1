"""The player node: publishes a bag's messages as they were recorded (``ros2 run lfo_learner player BAG...``).

Raw CDR bytes go out untouched, on publishers with the recorded QoS (``offered_qos_profiles``), in
log-time order, paced by the bag's own timeline divided by ``rate`` (``rate`` 0 = as fast as possible).
The bag's ``/clock`` is part of that timeline and is replayed with it; a bag without ``/clock`` gets one
synthesised from the log times when ``clock`` is ``synthesize``. ``start_paused`` waits for the
``~/resume`` service (std_srvs/Trigger); ``~/pause`` pauses again. ``wait_topics`` holds the start until
each of those topics has a matched subscriber, so a learner started at the same time misses nothing.
All reading is :class:`lfo_learner.bag.reader.BagReader`; this file only schedules and publishes.

Sim speed: bags recorded with the recorder's ``log_time:=sim`` (its default when /clock is recorded) have log
times on the sim timeline, so ``rate:=1`` replays them at sim speed (a 1000-step episode in 100 s), as
``ros2 bag play`` does; ``clock:=pace`` paces by the recorded /clock instead of the log times, which replays at
sim speed also a bag with wall-clock log times. Nodes that should follow the replayed time run with
``use_sim_time:=true``.

Names: the bag's topics are published under their relative names (:func:`lfo_msgs_py.contract.node_topic`), so a
player started with ``-r __ns:=/robot2`` publishes ``/robot2/lfo/scan``...; ``/clock`` stays absolute.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import Sequence

from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.utilities import remove_ros_args

from lfo_learner.bag.errors import BagError
from lfo_learner.bag.reader import BagReader
from lfo_learner.bag.routing import stamp_from_cdr
from lfo_msgs_py import contract as C
from lfo_msgs_py.codecs import ns_to_stamp
from lfo_msgs_py.message_types import MessageTypeError, load_message_type
from lfo_msgs_py.node_support import (
    EXIT_OK,
    Param,
    ParameterError,
    StopFlag,
    declare_all,
    run_node,
    wait_acked,
)
from lfo_msgs_py.qos import qos_profile, spec_of_profiles

PARAMS: tuple[Param, ...] = (
    Param("bags", [""], "bag files or rosbag2 directories (also accepted as arguments before --ros-args)"),
    Param("rate", 1.0, "playback speed factor (2 = twice as fast); 0 = as fast as possible",
          float_range=(0.0, 1e6)),
    Param("loop", False, "start again at the end, until stopped"),
    Param("start_paused", False, "wait for the ~/resume service before publishing"),
    Param("topics", [""], "topics to play; empty = all topics in the bag"),
    Param("clock", "bag", "bag: replay the recorded /clock with the log-time timeline (bags recorded with "
          "log_time:=sim: sim speed at rate 1); pace: replay it and pace by it (sim speed whatever the log times); "
          "synthesize: publish /clock from log times (for bags without one); none: no /clock",
          choices=("bag", "pace", "synthesize", "none")),
    Param("wait_topics", [""], "start only when each of these topics has a matched subscriber"),
    Param("wait_timeout", 60.0, "seconds to wait for wait_topics (then play anyway, with a warning)",
          float_range=(0.0, 86400.0)),
)

SUMMARY = "Plays MCAP / rosbag2 bags: raw messages, recorded QoS, the bag's /clock, rate, loop, start paused."


class PlayerNode(Node):
    """Thin rclpy shell: BagReader in, raw publishers out."""

    def __init__(self, stop: StopFlag, bag_args: list[str]) -> None:
        super().__init__("player")
        self.stop = stop
        self.p = declare_all(self, PARAMS)
        self.bags = [b for b in list(bag_args) + list(self.p["bags"]) if b]
        if not self.bags:
            raise ParameterError("no bag given: player BAG... (or -p bags:=[...])")
        only = {t for t in self.p["topics"] if t}
        self.readers: list[BagReader] = []
        self.pubs: dict[str, object] = {}
        try:
            for path in self.bags:
                reader = BagReader(path)
                _refuse_damaged(reader)
                self.readers.append(reader)
                for name, info in reader.topics.items():
                    if (only and name not in only) or name in self.pubs:
                        continue
                    self.pubs[name] = self._publisher(name, info.type, info.qos_profiles)
        except (BagError, OSError) as exc:
            raise ParameterError(str(exc)) from None
        if only - set(self.pubs):
            raise ParameterError(f"topics not in the bag(s): {', '.join(sorted(only - set(self.pubs)))}; "
                                 f"present: {', '.join(sorted(self.pubs))}")
        self.synth_clock = None
        if self.p["clock"] == "synthesize" and C.TOPIC_CLOCK not in self.pubs:
            from rosgraph_msgs.msg import Clock

            self.synth_clock = self.create_publisher(Clock, C.TOPIC_CLOCK, qos_profile(C.TOPIC_CLOCK))
        if self.p["clock"] == "none":
            self.pubs.pop(C.TOPIC_CLOCK, None)
        self.paused = bool(self.p["start_paused"])
        from std_srvs.srv import Trigger

        self.create_service(Trigger, "~/pause", self._on_pause)
        self.create_service(Trigger, "~/resume", self._on_resume)
        self.executor_ = SingleThreadedExecutor()
        self.executor_.add_node(self)
        self.published = 0

    def _publisher(self, name: str, type_name: str, qos_profiles: list[dict]):
        try:
            msg_type = load_message_type(type_name)
        except MessageTypeError as exc:
            raise ParameterError(f"topic {name}: {exc}") from None
        spec = spec_of_profiles(qos_profiles) or C.QOS_STREAM
        # keep-last and deep: a player must not lose what a slow subscriber has not taken yet
        profile = qos_profile(dataclasses.replace(spec, history="keep_last", depth=max(spec.depth, 1000)))
        return self.create_publisher(msg_type, C.node_topic(name), profile)

    def _on_pause(self, _req, resp):
        self.paused, resp.success, resp.message = True, True, "paused"
        return resp

    def _on_resume(self, _req, resp):
        self.paused, resp.success, resp.message = False, True, "playing"
        return resp

    def _wait_for_subscribers(self) -> None:
        topics = [t for t in self.p["wait_topics"] if t]
        deadline = time.monotonic() + self.p["wait_timeout"]
        while topics and not self.stop.is_set():
            missing = [t for t in topics if t not in self.pubs or self.pubs[t].get_subscription_count() < 1]
            if not missing:
                return
            if time.monotonic() > deadline:
                self.get_logger().warning(f"no subscriber on {', '.join(missing)}; playing anyway")
                return
            self.executor_.spin_once(timeout_sec=0.05)

    def _sleep_until(self, wall: float) -> None:
        while not self.stop.is_set():
            remaining = wall - time.monotonic()
            if remaining <= 0:
                return
            self.executor_.spin_once(timeout_sec=min(remaining, 0.05))

    def play(self) -> int:
        self._wait_for_subscribers()
        if self.paused:
            self.get_logger().info("paused: call ~/resume (std_srvs/srv/Trigger) to start")
        rate = float(self.p["rate"])
        pace = self.p["clock"] == "pace" and C.TOPIC_CLOCK in self.pubs
        while not self.stop.is_set():
            for reader in self.readers:
                first_log = None
                sim_now: int | None = None
                wall0 = time.monotonic()
                for msg in reader.messages(self.pubs.keys()):
                    if self.paused:
                        paused_at = time.monotonic()
                        while self.paused and not self.stop.is_set():
                            self.executor_.spin_once(timeout_sec=0.05)
                        wall0 += time.monotonic() - paused_at  # the timeline resumes where it stopped
                    if self.stop.is_set():
                        break
                    t_ns: int | None = msg.log_time_ns
                    if pace:  # the timeline is the recorded /clock: each message goes out after the clock before it
                        if msg.topic == C.TOPIC_CLOCK:
                            sim_now = stamp_from_cdr(msg.data) or sim_now
                        t_ns = sim_now  # None before the first /clock: no waiting
                    if first_log is None and t_ns is not None:
                        first_log, wall0 = t_ns, time.monotonic()
                    if rate > 0 and t_ns is not None and first_log is not None:
                        self._sleep_until(wall0 + (t_ns - first_log) / 1e9 / rate)
                    self.pubs[msg.topic].publish(msg.data)
                    if self.synth_clock is not None:
                        from rosgraph_msgs.msg import Clock

                        self.synth_clock.publish(Clock(clock=ns_to_stamp(msg.log_time_ns)))
                    self.published += 1
                    if rate == 0 and self.published % 200 == 0:
                        self.executor_.spin_once(timeout_sec=0)
            if not self.p["loop"]:
                break
        self.get_logger().info(f"played {self.published} message(s) from {len(self.readers)} bag(s)")
        return EXIT_OK

    def close(self) -> None:
        for r in self.readers:
            r.close()


def _refuse_damaged(reader: BagReader) -> None:
    """Refuse a bag with a damaged chunk at start-up, before anything is published (a half-played bag would
    look like a stream with a silent gap): every chunk is decoded once now, and the damage named."""
    from lfo_learner.bag.reader import McapFile

    for f in reader.mcap_files:
        check = McapFile(f.path, tolerant=True)
        try:
            if check.damage:
                d = check.damage[0]
                raise ParameterError(
                    f"{f.path}: {len(check.damage)} damaged span(s), first at byte {d.offset} ({d.reason}); "
                    f"the player refuses damaged bags: keep every intact chunk with "
                    f"lfo bag recover {f.path} -o repaired.mcap")
        finally:
            check.close()


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run lfo_learner player BAG...`` and of the venv's ``player`` script."""
    bag_args = remove_ros_args(list(sys.argv if args is None else ["player", *args]))[1:]

    def body(node: PlayerNode, _stop) -> int:
        code = node.play()
        wait_acked(list(node.pubs.values()))  # let reliable readers take the last messages
        return code

    return run_node("player BAG...", SUMMARY, PARAMS, args, lambda stop: PlayerNode(stop, bag_args), body=body,
                    cleanup=lambda node: node.close())


if __name__ == "__main__":
    sys.exit(main())

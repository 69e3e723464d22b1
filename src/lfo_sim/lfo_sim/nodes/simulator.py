"""The simulator node: publishes perception, waits for the action, steps the world (lock-step).

``world:=grid`` (default) is the vacuum world below; ``world:=diffdrive`` is the robot world (rooms, 360-beam
lidar, odometry, unstamped Twist commands), run by :class:`lfo_sim.nodes.robot_simulator.RobotSimulation`
(its module docstring has the protocol); both share ``episodes``, ``seed``, ``step_timeout``,
``timeout_policy``, ``max_timeouts``, ``wait_for_driver``, ``min_subscribers``, ``expert`` and ``realtime``.

Step t of an episode, in this order (the same order as :func:`lfo_sim.episode.run_episode`):

1. publish ``/clock`` (stamp of step t), ``/lfo/pose``, ``/tf`` (``map -> base_link``) and ``/lfo/scan`` with
   that stamp;
2. wait for a ``/lfo/cmd_vel`` carrying the same stamp (any node may send it: the expert, or the learner);
3. apply the action to the world (a blocked move leaves the vacuum in place), republish the dirt if it changed.

Missing reply policy: if no matching ``cmd_vel`` arrives within ``step_timeout`` seconds (wall clock), the
step is counted and logged as a timeout and ``timeout_policy`` decides: ``stand`` applies the stand action and
goes on, ``abort`` ends the session with exit code 1. ``max_timeouts`` consecutive timeouts always abort (the
driver is gone). A ``cmd_vel`` with another stamp (late, early, or a second one for the same step) is
ignored and counted; nothing is skipped silently. Counts are logged at the end of every episode.

Names are relative (:func:`lfo_msgs_py.contract.node_topic`: ``lfo/scan``, ``tf``...; ``/clock`` absolute), so
``--ros-args -r __ns:=/robot2`` runs a second world beside the first. A simulator never mixes with another
world: another publisher of its scan topic (a second simulator in the same namespace), or a ``cmd_vel``
whose stamp is not one of its own steps (an answer to another world's scan), ends the session with exit
code 1 and one line naming the other publisher(s). The simulator is the source of ``/clock``, so it runs
on wall time: ``use_sim_time:=true`` is refused (exit code 2).
"""

from __future__ import annotations

import json
import sys
import time
from typing import Sequence

from rclpy.node import Node

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.message_types import load_message_type
from lfo_msgs_py.node_support import (
    EXIT_ERROR,
    EXIT_OK,
    NodeFailure,
    Param,
    ParameterError,
    StopFlag,
    declare_all,
    describe_endpoints,
    has_flag,
    make_executor,
    run_node,
    uses_sim_time,
    wait_acked,
)
from lfo_msgs_py.qos import qos_profile
from lfo_sim.diffdrive.rooms import builtin_room_names, room_names
from lfo_sim.episode import summarize
from lfo_sim.maps import MapError, builtin_map_names, map_names
from lfo_sim.nodes.robot_simulator import RobotSimulation
from lfo_sim.session import EpisodePlan, parse_map_list, plan_session
from lfo_sim.world import World

PARAMS: tuple[Param, ...] = (
    Param("world", "grid", "which world: grid (the vacuum) or diffdrive (the robot; see robot_simulator.py)",
          choices=C.WORLDS),
    Param("room", "box-3x3", "diffdrive: room name or path; a comma-separated list cycles over episodes"),
    Param("seconds", 60.0, "diffdrive: sim-time seconds per episode", float_range=(0.05, 1e7)),
    Param("map", "8x8", "map name or path; a comma-separated list cycles over episodes (names: see --help)"),
    Param("episodes", 1, "number of episodes to run, then exit", int_range=(1, 1_000_000)),
    Param("steps", 1000, "grid: steps per episode", int_range=(1, 100_000_000)),
    Param("seed", 0, "session seed (episode ids; start cells with random_start)", int_range=(0, 2**31 - 1)),
    Param("step_period", 0.1, "grid: sim-time seconds per step (stamps on /clock and every message)",
          float_range=(1e-6, 3600.0)),
    Param("step_timeout", 5.0, "wall-clock seconds to wait for the cmd_vel of a step (diffdrive: control tick)",
          float_range=(0.001, 3600.0)),
    Param("timeout_policy", "stand", "what a timed-out step does: stand (apply stand, go on) or abort",
          choices=("stand", "abort")),
    Param("max_timeouts", 10, "consecutive timeouts that end the session (driver gone)", int_range=(1, 1_000_000)),
    Param("wait_for_driver", 60.0, "seconds to wait at start for a cmd_vel publisher and scan subscribers",
          float_range=(0.0, 86400.0)),
    Param("min_subscribers", 1, "scan subscribers (expert, recorder, learner...) to wait for before starting",
          int_range=(0, 100)),
    Param("expert", "unknown", "label of the driving expert, written into the episode description"),
    Param("random_start", False, "draw each episode's start cell (seeded) instead of the map's start"),
    Param("realtime", False, "pace steps at step_period (diffdrive: ticks at 1/tick_hz) of wall-clock time"),
)

SUMMARY = ("Lock-step simulator. world:=grid (default): the vacuum world, publishes /lfo/scan, waits for /lfo/cmd_vel. "
           "world:=diffdrive: the robot world, publishes scan (5 Hz), odom (20 Hz), /clock, waits for one cmd_vel "
           "Twist per control tick (10 Hz).")


class SimulatorNode(Node):
    """Thin rclpy shell over :class:`lfo_sim.world.World` and :func:`lfo_sim.session.plan_session`."""

    def __init__(self, stop: StopFlag) -> None:
        super().__init__("simulator")
        self.stop = stop
        self.p = declare_all(self, PARAMS)
        if uses_sim_time(self):
            raise ParameterError("parameter 'use_sim_time': the simulator is the source of /clock and runs on "
                                 "wall time; set use_sim_time only on the nodes that follow it")
        self.guard = WorldGuard(self)
        self.executor_ = make_executor(self.context)
        self.executor_.add_node(self)
        self.robot: RobotSimulation | None = None
        if self.p["world"] == "diffdrive":
            self.robot = RobotSimulation(self, stop, self.p)
            return
        try:
            self.plans: list[EpisodePlan] = plan_session(
                parse_map_list(self.p["map"]),
                episodes=self.p["episodes"],
                steps=self.p["steps"],
                seed=self.p["seed"],
                step_period=self.p["step_period"],
                expert=self.p["expert"].lower(),
                random_start=self.p["random_start"],
            )
        except (MapError, ValueError, OSError) as exc:
            raise ParameterError(f"parameter 'map': {exc}") from None
        self.pub_clock = self._pub(C.TOPIC_CLOCK)
        self.pub_scan = self._pub(C.TOPIC_SCAN)
        self.pub_pose = self._pub(C.TOPIC_POSE)
        self.pub_map = self._pub(C.TOPIC_MAP)
        self.pub_dirt = self._pub(C.TOPIC_DIRT)
        self.pub_episode = self._pub(C.TOPIC_EPISODE)
        self.pub_tf = self._pub(C.TOPIC_TF)
        from geometry_msgs.msg import TwistStamped

        self.sub_cmd = self.create_subscription(
            TwistStamped, C.node_topic(C.TOPIC_CMD_VEL), self._on_cmd, qos_profile(C.TOPIC_CMD_VEL)
        )
        self.guard.watch(self.pub_scan)
        self._published_step = 0  # session-wide number of the newest step whose scan went out
        self._foreign: int | None = None  # the first cmd_vel stamp that is none of our steps
        self._waiting_stamp: int | None = None
        self._action: int | None = None
        self.counts = {"steps": 0, "timeouts": 0, "stale": 0, "duplicates": 0}
        self.summaries: list[dict] = []

    def _pub(self, topic: str):
        """A publisher of a contract topic (relative name), with the contract's type and QoS."""
        return self.create_publisher(load_message_type(C.topic(topic).type), C.node_topic(topic), qos_profile(topic))

    # --- subscriptions -------------------------------------------------------------------------------------
    def _is_own_stamp(self, stamp: int) -> bool:
        """Whether ``stamp`` is one of the steps this simulator published (stamps are on one grid per session)."""
        period = self.plans[0].step_period
        g = round(stamp / (period * 1e9))
        return 1 <= g <= self._published_step and codecs.step_stamp_ns(g, period) == stamp

    def _on_cmd(self, msg) -> None:
        stamp, action = codecs.decode_action(msg)
        if not self._is_own_stamp(stamp):
            if self._foreign is None:
                self._foreign = stamp
            return
        if self._waiting_stamp is None or stamp != self._waiting_stamp:
            self.counts["stale"] += 1
            self.get_logger().debug(f"ignored cmd_vel with stamp {stamp} (waiting for {self._waiting_stamp})")
        elif self._action is not None:
            self.counts["duplicates"] += 1
        else:
            self._action = action

    # --- the lock-step loop --------------------------------------------------------------------------------
    def wait_for_driver(self) -> bool:
        """Wait until a cmd_vel publisher and ``min_subscribers`` scan subscribers are matched."""
        deadline = time.monotonic() + self.p["wait_for_driver"]
        need = self.p["min_subscribers"]
        logged = False
        while not self.stop.is_set():
            self.guard.check()
            self._refuse_foreign()  # nothing published yet: any cmd_vel answers another world
            if self.sub_cmd.get_publisher_count() >= 1 and self.pub_scan.get_subscription_count() >= need:
                self._settle_other_topics()
                self.guard.check(force=True)
                return True
            if self.p["wait_for_driver"] and time.monotonic() > deadline:
                self.get_logger().error(
                    f"no driver after {self.p['wait_for_driver']} s: {self.sub_cmd.get_publisher_count()} cmd_vel "
                    f"publishers, {self.pub_scan.get_subscription_count()}/{need} scan subscribers"
                )
                return False
            if not logged:
                self.get_logger().info(f"waiting for a cmd_vel publisher and {need} scan subscriber(s)")
                logged = True
            self.executor_.spin_once(timeout_sec=0.05)
        return False

    def _settle_other_topics(self, timeout: float = 2.0) -> None:
        """Give pose/clock/TF readers already on the graph a moment to match too (so step 0 reaches them)."""
        deadline = time.monotonic() + timeout
        pubs = ((self.pub_pose, self.pub_pose.topic_name), (self.pub_clock, C.TOPIC_CLOCK),
                (self.pub_tf, self.pub_tf.topic_name))
        while time.monotonic() < deadline and not self.stop.is_set():
            if all(p.get_subscription_count() >= self.count_subscribers(t) for p, t in pubs):
                return
            self.executor_.spin_once(timeout_sec=0.02)

    def _wait_action(self, stamp: int) -> int | None:
        self._waiting_stamp, self._action = stamp, None
        deadline = time.monotonic() + self.p["step_timeout"]
        while self._action is None and not self.stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            self.executor_.spin_once(timeout_sec=min(remaining, 0.1))
            self._refuse_foreign()
            self.guard.check()
        self._waiting_stamp = None
        self._refuse_foreign()
        self.guard.check()
        return self._action

    def _refuse_foreign(self) -> None:
        if self._foreign is not None:
            # Most often another simulator is publishing on our topics: say so if the graph shows it (give
            # discovery a moment to name the nodes: ~3 s, longer under load), else name who sends cmd_vel.
            deadline = time.monotonic() + 6.0
            while time.monotonic() < deadline:  # we are failing anyway: the better sentence is worth 6 s
                self.guard.check(force=True)
                time.sleep(0.05)
            others = describe_endpoints(self.get_publishers_info_by_topic(self.sub_cmd.topic_name))
            raise NodeFailure(f"refusing to mix worlds: a cmd_vel on {self.sub_cmd.topic_name} has stamp "
                              f"{self._foreign} ns, which is none of this simulator's steps (another world's "
                              f"answer?); cmd_vel publishers: {others}. Give each world its own namespace "
                              "(--ros-args -r __ns:=/robot2) or domain")

    def run(self) -> int:
        """Run every planned episode; the exit code (0 done or stopped by a signal, 1 aborted)."""
        if self.robot is not None:
            return self.robot.run()
        if not self.wait_for_driver():
            return EXIT_OK if self.stop.is_set() else EXIT_ERROR
        for plan in self.plans:
            code = self._run_episode(plan)
            if code is not None:
                return code
        self.get_logger().info(f"session done: {len(self.plans)} episode(s), {self.counts}")
        self.flush_reliable()
        return EXIT_OK

    def flush_reliable(self, timeout_s: float = 10.0) -> None:
        """Wait until every reliable reader acknowledged everything (a writer that exits cannot resend)."""
        pubs = (self.pub_scan, self.pub_pose, self.pub_clock, self.pub_dirt, self.pub_map, self.pub_episode,
                self.pub_tf)
        for topic_name in wait_acked(pubs, timeout_s):
            self.get_logger().warning(f"{topic_name}: not acknowledged by every reader within {timeout_s} s")

    def _run_episode(self, plan: EpisodePlan) -> int | None:
        world = World(plan.spec)
        world.reset()
        stamp0 = plan.stamp_ns(0)
        self.pub_map.publish(
            codecs.encode_occupancy(plan.spec.width, plan.spec.height, world.occupied_rows_bottom_up(), stamp0)
        )
        self.pub_dirt.publish(codecs.encode_dirt_markers(sorted(world.dirt), stamp0))
        self.pub_episode.publish(codecs.encode_episode(plan.description))
        self.get_logger().info(f"episode {plan.index}: {plan.description.id} ({plan.steps} steps)")
        consecutive = 0
        path = [world.position]
        half = plan.spec.vacuum_size / 2.0
        tick = started = first_answer = time.monotonic()
        for t in range(plan.steps):
            if self.stop.is_set():
                self.get_logger().info(f"stopped by {self.stop.signal_name or 'request'} at step {t}")
                return EXIT_OK
            stamp = plan.stamp_ns(t)
            per = world.perceive()
            x, y = world.position
            self.pub_clock.publish(_clock(stamp))
            self._published_step = plan.first_step + t
            self.pub_scan.publish(codecs.encode_scan(per.distances, per.dirt, stamp, world.range_max))
            self.pub_pose.publish(codecs.encode_pose(x + half, y + half, stamp))
            self.pub_tf.publish(codecs.encode_grid_tf(x + half, y + half, stamp))
            action = self._wait_action(stamp)
            if t == 0:
                first_answer = time.monotonic()
            if action is None:
                if self.stop.is_set():
                    continue
                self.counts["timeouts"] += 1
                consecutive += 1
                self.get_logger().warning(f"step {t}: no cmd_vel within {self.p['step_timeout']} s (timeout)")
                if self.p["timeout_policy"] == "abort" or consecutive >= self.p["max_timeouts"]:
                    self.get_logger().error(f"aborting: {consecutive} consecutive timeout(s)")
                    return EXIT_ERROR
                action = C.STAND
            else:
                consecutive = 0
            result = world.step(action)
            path.append(world.position)
            self.counts["steps"] += 1
            if result.cleaned:
                self.pub_dirt.publish(codecs.encode_dirt_markers(sorted(world.dirt), stamp))
            if self.p["realtime"]:
                tick += plan.step_period
                self.stop.wait(max(0.0, tick - time.monotonic()))
        # One last clock tick closes the episode's time span for recorders and players.
        self.pub_clock.publish(_clock(plan.stamp_ns(plan.steps)))
        # the rate of the lock-step itself, from the first step's answer on: the first step also waits for the
        # driver to be ready (its own readers matching), which is start-up, not throughput. With one more
        # participant on the graph it can take up to a participant announcement period: a reader our scan writer
        # counted had not matched the writer yet (its participant had not learnt of ours) and dropped the first
        # scan (~3 s with Fast DDS's stock timings, ~0.5 s with lfo's: lfo_msgs_py.dds)
        ended = time.monotonic()
        rate = ((plan.steps - 1) / max(ended - first_answer, 1e-9) if plan.steps > 1
                else plan.steps / max(ended - started, 1e-9))
        summary = {"episode": plan.description.id, "map": plan.spec.name,
                   **summarize(plan.spec, path).to_dict(),
                   "steps_per_s": round(rate, 1), "first_step_s": round(first_answer - started, 4)}
        self.summaries.append(summary)
        self.get_logger().info(f"episode {plan.index} done: {json.dumps(summary)} counts {json.dumps(self.counts)}")
        return None


class WorldGuard:
    """Refuses a second world on this simulator's topics: another publisher of its scan topic.

    Why: two simulators in one namespace both publish the scan its readers take, and an expert answering both
    mixes the worlds silently (measured: ``mismatch 24, missed 53``, and a simulator still exiting 0). The
    graph is asked at most every ``period`` s (cheap); the error names the other publisher(s). Before exiting
    it lingers ``linger`` s, so that the other simulator sees it too and both refuse (none exits 0).
    """

    def __init__(self, node: Node, period: float = 0.25, linger: float = 1.0) -> None:
        self.node, self.period, self.linger = node, period, linger
        self.publishers: list = []
        self._next = 0.0

    def watch(self, publisher) -> None:
        self.publishers.append(publisher)

    def check(self, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now < self._next:
            return
        self._next = now + self.period
        for pub in self.publishers:
            if self.node.count_publishers(pub.topic_name) > 1:
                time.sleep(self.linger)  # stay on the graph a moment, so the other world sees us and refuses too
                infos = self.node.get_publishers_info_by_topic(pub.topic_name)
                raise NodeFailure(
                    f"refusing to mix worlds: {len(infos)} publishers of {pub.topic_name} "
                    f"({describe_endpoints(infos)}): another simulator or player in namespace "
                    f"{self.node.get_namespace()}; give each world its own namespace (--ros-args -r __ns:=/robot2) "
                    "or domain")


def _clock(stamp_ns: int):
    from rosgraph_msgs.msg import Clock

    return Clock(clock=codecs.ns_to_stamp(stamp_ns))


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run lfo_sim simulator`` and of the venv's ``simulator`` script.

    ``simulator --list-maps`` prints the built-in (the paper's) map names, one a line (``--list-rooms`` the
    robot world's rooms): how tools outside this package (``lfo demo``, ``lfo dataset record``) learn them
    without importing the simulator.
    """
    if has_flag(args, "--list-maps"):
        print("\n".join(builtin_map_names()))
        return 0
    if has_flag(args, "--list-rooms"):
        print("\n".join(builtin_room_names()))
        return 0
    return run_node("simulator", SUMMARY + "\n\nmaps: " + ", ".join(map_names()) + "\nrooms: "
                    + ", ".join(room_names()), PARAMS, args, SimulatorNode, body=lambda node, _stop: node.run())


if __name__ == "__main__":
    sys.exit(main())

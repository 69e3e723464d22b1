"""The robot-world half of the simulator node (``world:=diffdrive``): sensors at their rates, lock-step commands.

Base tick k of an episode (stamp ``t_k``), in this order (that of :func:`lfo_sim.diffdrive.episode.
run_diffdrive_episode`, which a DDS run equals decision for decision):

1. publish ``/clock`` = t_k; on an odometry tick ``odom`` (frame ``odom``, child ``base_link``) and ``tf``
   (``odom -> base_link``, the same pose and stamp); on a scan tick ``scan`` (frame ``base_scan``,
   header.stamp = t_k, the acquisition time). ``tf_static`` (``base_link -> base_scan``, latched) goes out
   at each episode start;
2. on a control tick, wait for the *next* ``cmd_vel`` (an unstamped ``geometry_msgs/Twist``);
3. step the world with the command in force (stopped at contact: a bump).

The command protocol: the demonstrator (or any driver) answers **exactly one** Twist per control tick, after
that tick's ``/clock``; reliable DDS keeps a topic's order, so the n-th Twist of the session is the answer to the
n-th control tick of the session. A tick without an answer within ``step_timeout`` is counted as a timeout and
``timeout_policy`` decides (``stand``: the stop command, go on; ``abort``: exit 1); ``max_timeouts`` consecutive
ones always abort. A reply that comes after its tick timed out is skipped when it arrives (counted as
``late``), so the answers after it still pair with their own ticks. Topic names are relative (``scan``,
``cmd_vel``, ``odom``, ``tf``), as a robot driver's: a namespace moves them all. Another publisher of the scan
topic ends the session with exit code 1 (the simulator node's :class:`WorldGuard`).
"""

from __future__ import annotations

import json
import time
from typing import Any

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.message_types import load_message_type
from lfo_msgs_py.node_support import EXIT_ERROR, EXIT_OK, ParameterError, StopFlag, wait_acked
from lfo_msgs_py.qos import qos_profile
from lfo_sim.diffdrive.rooms import RoomError
from lfo_sim.diffdrive.session import RobotEpisodePlan, plan_robot_session
from lfo_sim.diffdrive.world import LIDAR_MOUNT, DiffDriveWorld
from lfo_sim.session import parse_map_list


class RobotSimulation:
    """The robot-world lock-step loop, run inside the ``simulator`` node (which holds the parameters)."""

    def __init__(self, node: Any, stop: StopFlag, p: dict[str, Any]) -> None:
        self.node, self.stop, self.p = node, stop, p
        self.pub_clock = self._pub(C.TOPIC_CLOCK, C.TOPIC_CLOCK)
        self.pub_scan = self._pub(C.ROBOT_SCAN, C.TOPIC_ROBOT_SCAN)
        self.pub_odom = self._pub(C.ROBOT_ODOM, C.TOPIC_ROBOT_ODOM)
        self.pub_episode = self._pub(C.node_topic(C.TOPIC_EPISODE), C.TOPIC_EPISODE)
        self.pub_tf = self._pub(C.node_topic(C.TOPIC_TF), C.TOPIC_TF)
        self.pub_tf_static = self._pub(C.node_topic(C.TOPIC_TF_STATIC), C.TOPIC_TF_STATIC)
        node.guard.watch(self.pub_scan)
        twist = load_message_type(C.topic(C.TOPIC_ROBOT_CMD_VEL).type)
        self.sub_cmd = node.create_subscription(twist, C.ROBOT_CMD_VEL, self._on_cmd,
                                                qos_profile(C.TOPIC_ROBOT_CMD_VEL))
        try:
            self.plans: list[RobotEpisodePlan] = plan_robot_session(
                parse_map_list(p["room"]), episodes=p["episodes"], seconds=p["seconds"], seed=p["seed"],
                demonstrator=p["expert"].lower(),
                cmd_topic=C.root_name(self.sub_cmd.topic_name, node.get_namespace()))
        except (RoomError, ValueError, OSError) as exc:
            raise ParameterError(f"parameter 'room': {exc}") from None
        self._twists: list[tuple[float, float]] = []
        self._timed_out: list[int] = []  # ordinals of the control ticks that got no answer in time
        self.counts = {"ticks": 0, "commands": 0, "timeouts": 0, "late": 0}
        self.summaries: list[dict] = []

    def _pub(self, name: str, contract_name: str):
        spec = C.topic(contract_name)
        return self.node.create_publisher(load_message_type(spec.type), name, qos_profile(contract_name))

    def _on_cmd(self, msg: Any) -> None:
        self._twists.append(codecs.decode_twist(msg))

    # --- start and end ---------------------------------------------------------------------------------
    def wait_for_driver(self) -> bool:
        """Wait until a cmd_vel publisher and ``min_subscribers`` scan subscribers are matched."""
        deadline = time.monotonic() + self.p["wait_for_driver"]
        need, log = self.p["min_subscribers"], self.node.get_logger()
        logged = False
        while not self.stop.is_set():
            self.node.guard.check()
            if self.sub_cmd.get_publisher_count() >= 1 and self.pub_scan.get_subscription_count() >= need:
                self._settle()
                self.node.guard.check(force=True)
                return True
            if self.p["wait_for_driver"] and time.monotonic() > deadline:
                log.error(f"no driver after {self.p['wait_for_driver']} s: {self.sub_cmd.get_publisher_count()} "
                          f"cmd_vel publishers, {self.pub_scan.get_subscription_count()}/{need} scan subscribers")
                return False
            if not logged:
                log.info(f"waiting for a cmd_vel publisher and {need} scan subscriber(s)")
                logged = True
            self.node.executor_.spin_once(timeout_sec=0.05)
        return False

    def _settle(self, timeout: float = 2.0) -> None:
        """Give clock/odometry/TF readers already on the graph a moment to match too (so tick 0 reaches them)."""
        deadline = time.monotonic() + timeout
        pubs = ((self.pub_odom, self.pub_odom.topic_name), (self.pub_clock, C.TOPIC_CLOCK),
                (self.pub_tf, self.pub_tf.topic_name))
        while time.monotonic() < deadline and not self.stop.is_set():
            if all(p.get_subscription_count() >= self.node.count_subscribers(t) for p, t in pubs):
                return
            self.node.executor_.spin_once(timeout_sec=0.02)

    def run(self) -> int:
        if not self.wait_for_driver():
            return EXIT_OK if self.stop.is_set() else EXIT_ERROR
        for plan in self.plans:
            code = self._run_episode(plan)
            if code is not None:
                return code
        self.node.get_logger().info(f"session done: {len(self.plans)} episode(s), {self.counts}")
        pubs = (self.pub_scan, self.pub_odom, self.pub_clock, self.pub_episode, self.pub_tf, self.pub_tf_static)
        for topic_name in wait_acked(pubs, 10.0):
            self.node.get_logger().warning(f"{topic_name}: not acknowledged by every reader within 10 s")
        return EXIT_OK

    # --- the loop --------------------------------------------------------------------------------------
    def _wait_twist(self, n: int) -> tuple[float, float] | None:
        """The n-th Twist of the session (0-based), waiting up to ``step_timeout``; None on timeout."""
        deadline = time.monotonic() + self.p["step_timeout"]
        while len(self._twists) <= n and not self.stop.is_set():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            self.node.executor_.spin_once(timeout_sec=min(remaining, 0.1))
            self.node.guard.check()
        return self._twists[n] if len(self._twists) > n else None

    def _run_episode(self, plan: RobotEpisodePlan) -> int | None:
        log = self.node.get_logger()
        world = DiffDriveWorld(plan.room, seed=self.p["seed"], episode_index=plan.index)
        rates, dt = plan.rates, plan.rates.dt
        lidar = world.lidar.config
        self.pub_episode.publish(codecs.encode_episode(plan.description))
        self.pub_tf_static.publish(codecs.encode_scan_mount_tf(plan.stamp_ns(0), *LIDAR_MOUNT))
        log.info(f"episode {plan.index}: {plan.description.id} ({plan.ticks} ticks, {plan.commands} commands)")
        command = (0.0, 0.0)
        consecutive = 0
        timeouts0 = self.counts["timeouts"]
        tick = started = time.monotonic()
        for k in range(plan.ticks):
            if self.stop.is_set():
                log.info(f"stopped by {self.stop.signal_name or 'request'} at tick {k}")
                return EXIT_OK
            stamp, t = plan.stamp_ns(k), k * dt
            self.pub_clock.publish(_clock(stamp))
            if k % rates.odom_every == 0:
                odom = world.odometry(t)
                self.pub_odom.publish(codecs.encode_odometry(odom.pose, odom.twist, stamp))
                self.pub_tf.publish(codecs.encode_odom_tf(odom.pose, stamp))
            if k % rates.scan_every == 0:
                scan = world.scan(t)
                self.pub_scan.publish(codecs.encode_laser_scan(
                    scan.ranges.tolist(), stamp, angle_min=lidar.angle_min, angle_increment=lidar.angle_increment,
                    range_min=lidar.range_min, range_max=lidar.range_max, scan_time=1.0 / rates.scan_hz))
            if k % rates.cmd_every == 0:
                n = self.counts["commands"]
                self.counts["commands"] += 1
                reply = self._wait_twist(n)
                if reply is None:
                    if self.stop.is_set():
                        continue
                    self.counts["timeouts"] += 1
                    self._timed_out.append(n)
                    consecutive += 1
                    log.warning(f"tick {k}: no cmd_vel within {self.p['step_timeout']} s (timeout)")
                    if self.p["timeout_policy"] == "abort" or consecutive >= self.p["max_timeouts"]:
                        log.error(f"aborting: {consecutive} consecutive timeout(s)")
                        return EXIT_ERROR
                    command = (0.0, 0.0)
                else:
                    consecutive = 0
                    command = reply
            world.step(command[0], command[1], dt)
            self.counts["ticks"] += 1
            if self.p["realtime"]:
                tick += dt
                self.stop.wait(max(0.0, tick - time.monotonic()))
        # One last clock tick closes the episode's time span for recorders and players.
        self.pub_clock.publish(_clock(plan.stamp_ns(plan.ticks)))
        self.counts["late"] = sum(1 for n in self._timed_out if n < len(self._twists))
        x, y, th = world.pose
        summary = {"episode": plan.description.id, "room": plan.room.name, "ticks": plan.ticks,
                   "commands": plan.commands, "bumps": world.bumps, "distance_m": round(world.distance, 6),
                   "final_pose": [round(x, 6), round(y, 6), round(th, 6)],
                   "timeouts": self.counts["timeouts"] - timeouts0,
                   "ticks_per_s": round(plan.ticks / max(time.monotonic() - started, 1e-9), 1)}
        self.summaries.append(summary)
        log.info(f"episode {plan.index} done: {json.dumps(summary)} counts {json.dumps(self.counts)}")
        return None


def _clock(stamp_ns: int):
    from rosgraph_msgs.msg import Clock

    return Clock(clock=codecs.ns_to_stamp(stamp_ns))

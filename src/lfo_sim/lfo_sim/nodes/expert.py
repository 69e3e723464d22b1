"""The expert node: answers every ``/lfo/scan`` with the expert's action on ``/lfo/cmd_vel``.

With ``world:=diffdrive`` it runs a robot demonstrator instead (``expert:=alternating|wall_follower|patrol|
reactive``), answering each control tick with one ``cmd_vel`` Twist: see
:mod:`lfo_sim.nodes.robot_demonstrator`.

The expert is an agent inside the world, so it may know more than the learner: it keeps a shadow
:class:`~lfo_sim.world.World` built from the episode description (``map_text`` and start) and advances it
with its own actions, which gives it its position (SmartExplorer needs it). Each received scan is checked
against the shadow's perception; a difference (another node drove the vacuum, a step was missed) is logged
and counted, and the received scan wins for what the expert perceives.

``mode:=teach`` (grid world): another node drives (the learner in control mode) and the expert *teaches*. For
each scan it draws the action it would have taken there (:meth:`~lfo_sim.experts.base.Expert.label`) and
publishes it on ``/lfo/expert/label`` (``TwistStamped``, stamped like the scan) instead of ``/lfo/cmd_vel``;
then it waits for the step's executed ``/lfo/cmd_vel`` and advances its state and shadow world with *that*
action (its update rule follows any action), so the next label is the expert's answer to where the driver
actually took it. A recorder keeps both topics: training uses the executed action for the transition and the
label as the emission target (see ``docs/teacher_mode.md``).

Before each ``cmd_vel`` (or label) it publishes ``/lfo/expert/state``: the step's stamp, its true internal state and
its full action distribution (for the Oracle and analysis; the learner never reads it).

Scans are matched to episodes by stamp, not by arrival order: a scan that arrives before its episode
description waits (bounded) until the description does. Topic names are relative (``lfo/scan``...), so the
expert drives the world of its own namespace; its retry timer runs on wall time whatever ``use_sim_time`` says.
"""

from __future__ import annotations

import dataclasses
import sys
from collections import deque
from typing import Sequence

from rclpy.node import Node

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.episode import Episode
from lfo_msgs_py.node_support import (
    EXIT_OK,
    Param,
    ParameterError,
    StopFlag,
    contract_publisher,
    contract_subscription,
    declare_all,
    run_node,
    spin_until_stopped,
    wait_acked,
    wall_timer,
)
from lfo_sim.experts.registry import expert_names, make_expert
from lfo_sim.maps import MapError, parse_map
from lfo_sim.nodes.robot_demonstrator import RobotDemonstrator
from lfo_sim.world import World

PARAMS: tuple[Param, ...] = (
    Param("world", "grid", "which world: grid (the vacuum experts) or diffdrive (the robot's demonstrators)",
          choices=C.WORLDS),
    Param("expert", "", "grid: rnd, str, zz, seq, exp (case-insensitive) or a registered plug-in (default zz); "
          "diffdrive: alternating, wall_follower, patrol, reactive (default alternating)"),
    Param("seed", 0, "seed of the expert's random choices (per episode: [seed, episode index])",
          int_range=(0, 2**31 - 1)),
    Param("sequence_length", 15, "SEQ: length of the fixed action sequence", int_range=(1, 10_000)),
    Param("start_direction", "right", "ZZ: first horizontal direction", choices=("right", "left")),
    Param("min_subscribers", 1, "matched cmd_vel subscribers (simulator, recorder, learner...; mode teach: "
          "/lfo/expert/label subscribers) to wait for before the first action, so that none of them misses a step",
          int_range=(0, 100)),
    Param("min_state_subscribers", 0, "matched /lfo/expert/state subscribers to wait for before the first action",
          int_range=(0, 100)),
    Param("mode", "drive", "drive: answer each scan on /lfo/cmd_vel; teach (grid world): another node drives, the "
          "expert publishes the action it would have taken on /lfo/expert/label and follows the executed cmd_vel",
          choices=("drive", "teach")),
    Param("max_pending", 10_000, "messages kept while waiting for their episode description", int_range=(1, 10**7)),
)

SUMMARY = ("Expert driver: answers each /lfo/scan with an action on /lfo/cmd_vel (world:=diffdrive: each control "
           "tick with one cmd_vel Twist), publishes /lfo/expert/state.")


class ExpertNode(Node):
    """Thin rclpy shell over an :class:`lfo_sim.experts.base.Expert` and a shadow world."""

    def __init__(self, stop: StopFlag) -> None:
        super().__init__("expert")
        self.stop = stop
        self.p = declare_all(self, PARAMS)
        self.robot: RobotDemonstrator | None = None
        self.teach = self.p["mode"] == "teach"
        if self.p["world"] == "diffdrive":
            if self.teach:
                raise ParameterError("mode:=teach is for the grid world's experts; the diffdrive demonstrators "
                                     "drive only (mode:=drive)")
            self.robot = RobotDemonstrator(self, self.p)
            self.pub_out, self.pub_state, self.counts = self.robot.pub_cmd, self.robot.pub_state, self.robot.counts
            return
        name = self.p["expert"].lower() or "zz"
        extra = {}
        if name == "seq":
            extra["sequence_length"] = self.p["sequence_length"]
        if name == "zz":
            extra["start_direction"] = self.p["start_direction"]
        try:
            self.expert = make_expert(name, seed=self.p["seed"], **extra)
        except (ValueError, TypeError) as exc:
            raise ParameterError(f"parameter 'expert': {exc}") from None
        # the per-step output: the command (drive) or the label (teach); min_subscribers counts its readers
        self.pub_out = contract_publisher(self, C.TOPIC_EXPERT_LABEL if self.teach else C.TOPIC_CMD_VEL)
        self.pub_state = contract_publisher(self, C.TOPIC_EXPERT_STATE)
        contract_subscription(self, C.TOPIC_EPISODE, self._on_episode)
        contract_subscription(self, C.TOPIC_SCAN, self._on_scan)
        # teach: the step labelled and waiting for its executed action (step, stamp, observation, label), and
        # executed actions that came before their scan was handled (stamp -> action)
        self._awaiting: tuple[int, int, object, int] | None = None
        self._executed: dict[int, int] = {}
        if self.teach:
            contract_subscription(self, C.TOPIC_CMD_VEL, self._on_executed)
        self.episodes: dict[int, Episode] = {}  # start stamp -> description
        self.current: Episode | None = None
        self.world: World | None = None
        self.next_t = 0
        self.pending: deque = deque()
        self.ready = False
        wall_timer(self, 0.02, self._retry_pending)
        self.counts = {"steps": 0, "mismatch": 0, "late": 0, "missed": 0, "orphan_dropped": 0, "bad_episode": 0}
        if self.teach:
            self.counts.update({"disagreed": 0, "stale_executed": 0})
        self.get_logger().info(f"expert {self.expert.name} (seed {self.p['seed']}) ready"
                               + (": teaching (labels on /lfo/expert/label)" if self.teach else ""))

    # --- episodes ------------------------------------------------------------------------------------------
    def _on_episode(self, msg) -> None:
        try:
            desc = codecs.decode_episode(msg)
            parse_map(desc.map_text, desc.map or "?")
        except (codecs.CodecError, MapError) as exc:
            self.counts["bad_episode"] += 1
            self.get_logger().error(f"ignoring a malformed episode description: {exc}")
            return
        self.episodes[desc.start_stamp_ns] = desc
        pending, self.pending = self.pending, deque()
        for scan in pending:
            self._on_scan(scan)

    def _subscribers_ready(self) -> bool:
        """True once the wanted subscribers are matched (then for good: a late leaver must not stall a run)."""
        if not self.ready:
            self.ready = (self.pub_out.get_subscription_count() >= self.p["min_subscribers"]
                          and self.pub_state.get_subscription_count() >= self.p["min_state_subscribers"])
        return self.ready

    def _retry_pending(self) -> None:
        if self.pending and self._subscribers_ready() and self._awaiting is None:
            pending, self.pending = self.pending, deque()
            for scan in pending:
                self._on_scan(scan)

    def _episode_of(self, stamp: int) -> Episode | None:
        return next((desc for desc in self.episodes.values() if desc.holds(stamp)), None)

    def _begin(self, desc: Episode) -> None:
        spec = parse_map(desc.map_text, desc.map or "?")
        if desc.start is not None:
            spec = dataclasses.replace(spec, start=(desc.start[0], desc.start[1]))
        self.world = World(spec)
        self.world.reset()
        self.expert.reset(spec, desc.index)
        self.current, self.next_t = desc, 0
        self._awaiting = None
        self.get_logger().info(f"episode {desc.id}: {self.expert.name} on {spec.name}")

    # --- steps ---------------------------------------------------------------------------------------------
    def _on_scan(self, msg) -> None:
        try:
            stamp, ranges, intens = codecs.decode_scan(msg)
        except codecs.CodecError as exc:
            self.get_logger().error(f"ignoring scan: {exc}")
            return
        if self._awaiting is not None:  # teach: the previous step's executed action has not come yet
            if stamp <= self._awaiting[1]:
                self.counts["late"] += 1
            else:
                self.pending.append(msg)  # taken again once the step is followed
                if len(self.pending) == 20:  # the world went on: the driver's command of that step never came
                    self.get_logger().error(
                        f"teach: no executed cmd_vel for step {self._awaiting[0]} while the world went on "
                        f"({len(self.pending)} scans wait); start the driver after this expert, or let it wait "
                        "for its command readers (learner: min_command_subscribers)")
            return
        desc = self._episode_of(stamp)
        if desc is None or not self._subscribers_ready():
            if len(self.pending) >= self.p["max_pending"]:
                self.pending.popleft()
                self.counts["orphan_dropped"] += 1
            self.pending.append(msg)
            return
        if desc is not self.current:
            self._begin(desc)
        t = desc.step_of(stamp)
        if t < self.next_t:
            self.counts["late"] += 1
            self.get_logger().warning(f"ignoring a repeated or late scan of step {t} (next is {self.next_t})")
            return
        if t > self.next_t:
            self.counts["missed"] += t - self.next_t
            self.get_logger().error(f"missed {t - self.next_t} scan(s) before step {t}: shadow world may drift")
            self.next_t = t
        assert self.world is not None
        obs = self.world.observation()
        per = obs.perception
        seen = (tuple(float(d) for d in per.distances), tuple(1.0 if d else 0.0 for d in per.dirt))
        if seen != (ranges, intens):
            self.counts["mismatch"] += 1
            if self.counts["mismatch"] <= 5:
                self.get_logger().warning(f"step {t}: scan differs from the shadow world {seen} vs {(ranges, intens)}")
        state = self.expert.state()  # the state the distribution is drawn from (before the update)
        action, probs = self.expert.label(obs) if self.teach else self.expert.act(obs)
        self.pub_out.publish(codecs.encode_action(action, stamp))
        self.pub_state.publish(codecs.encode_json({
            "stamp_ns": stamp, "step": t, "episode": desc.id, "expert": self.expert.name,
            "state": state, "probs": [float(p) for p in probs], "action": int(action),
            **({"mode": "teach"} if self.teach else {}),
        }))
        if self.teach:  # the driver's command of this step decides where the world (and the expert) go
            self._awaiting = (t, stamp, obs, int(action))
            executed = self._executed.pop(stamp, None)
            if executed is not None:
                self._follow(executed)
            return
        self.world.step(action)
        self.next_t = t + 1
        self.counts["steps"] += 1

    # --- teach mode ----------------------------------------------------------------------------------------
    def _on_executed(self, msg) -> None:
        """The driver's command: the step's executed action (teach mode)."""
        try:
            stamp, action = codecs.decode_action(msg)
        except codecs.CodecError as exc:
            self.get_logger().error(f"ignoring cmd_vel: {exc}")
            return
        if self._awaiting is not None and stamp == self._awaiting[1]:
            self._follow(action)
        elif self._awaiting is None or stamp > self._awaiting[1]:
            if len(self._executed) >= self.p["max_pending"]:
                self._executed.pop(min(self._executed))
            self._executed[stamp] = action  # before its scan was handled
        else:
            self.counts["stale_executed"] += 1

    def _follow(self, executed: int) -> None:
        """Advance the expert's state and shadow world with the executed action, then take waiting scans."""
        assert self._awaiting is not None and self.world is not None
        t, _stamp, obs, label = self._awaiting
        self.expert.update(obs, int(executed))
        self.world.step(int(executed))
        self._awaiting = None
        self.next_t = t + 1
        self.counts["steps"] += 1
        self.counts["disagreed"] += int(label != int(executed))
        pending, self.pending = self.pending, deque()
        for scan in pending:
            self._on_scan(scan)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``ros2 run lfo_sim expert`` and of the venv's ``expert`` script."""

    def body(node: ExpertNode, stop) -> int:
        spin_until_stopped(node, stop)
        node.get_logger().info(f"stopping ({stop.signal_name}): {node.counts}")
        wait_acked([node.pub_out, node.pub_state])
        return EXIT_OK

    from lfo_sim.diffdrive.registry import demonstrator_names

    return run_node("expert", SUMMARY + "\n\nexperts: " + ", ".join(expert_names()) + "\ndemonstrators: "
                    + ", ".join(demonstrator_names()), PARAMS, args, ExpertNode, body=body)


if __name__ == "__main__":
    sys.exit(main())

"""The robot-world half of the expert node (``world:=diffdrive``): a demonstrator answering each control tick.

Protocol (the simulator's side is in :mod:`lfo_sim.nodes.robot_simulator`): for control tick k of an episode
(every ``tick_hz / cmd_hz``-th base tick, from the announced :class:`~lfo_msgs_py.episode.Episode`'s rates), once
``/clock`` has reached t_k and the latest scan and odometry at or before tick k have arrived (each topic may
arrive in any order relative to the others), the demonstrator decides on them, publishes its true state and
distribution on ``/lfo/expert/state`` (``stamp_ns`` = t_k) and then exactly one ``cmd_vel`` Twist. Messages are
matched to episodes and ticks by stamp, never by arrival order; those of an episode not yet announced wait
(bounded by ``max_pending``).
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.episode import Episode
from lfo_msgs_py.message_types import load_message_type
from lfo_msgs_py.node_support import ParameterError, contract_publisher, contract_subscription, wall_timer
from lfo_msgs_py.qos import qos_profile
from lfo_sim.diffdrive.demonstrators import ACTIONS, COMMANDS, Demonstrator
from lfo_sim.diffdrive.perception import Observation, Odometry, Scan
from lfo_sim.diffdrive.registry import make_demonstrator
from lfo_sim.diffdrive.rooms import RoomError
from lfo_sim.diffdrive.session import episode_rates, episode_room, is_robot_episode
from lfo_sim.diffdrive.world import Rates


class _Current:
    """The episode being driven: its rates and the messages received for its ticks (tick -> payload)."""

    def __init__(self, desc: Episode, rates: Rates) -> None:
        self.desc, self.rates = desc, rates
        self.clock: set[int] = set()
        self.scans: dict[int, Scan] = {}
        self.odoms: dict[int, Odometry] = {}
        self.next_cmd = 0  # index of the next control tick to answer

    @property
    def commands(self) -> int:
        return -(-self.desc.steps // self.rates.cmd_every)


class RobotDemonstrator:
    """Runs inside the ``expert`` node (which holds the parameters): subscriptions, decisions, publications."""

    def __init__(self, node: Any, p: dict[str, Any]) -> None:
        self.node, self.p = node, p
        name = p["expert"] or "alternating"
        try:
            self.demo: Demonstrator = make_demonstrator(name, seed=p["seed"])
        except (ValueError, TypeError) as exc:
            raise ParameterError(f"parameter 'expert': {exc}") from None

        def typ(topic: str):
            return load_message_type(C.topic(topic).type)

        self.pub_cmd = node.create_publisher(typ(C.TOPIC_ROBOT_CMD_VEL), C.ROBOT_CMD_VEL,
                                             qos_profile(C.TOPIC_ROBOT_CMD_VEL))
        self.pub_state = contract_publisher(node, C.TOPIC_EXPERT_STATE)
        contract_subscription(node, C.TOPIC_EPISODE, self._on_episode)
        node.create_subscription(typ(C.TOPIC_CLOCK), C.TOPIC_CLOCK, lambda m: self._on("clock", m),
                                 qos_profile(C.TOPIC_CLOCK))
        node.create_subscription(typ(C.TOPIC_ROBOT_SCAN), C.ROBOT_SCAN, lambda m: self._on("scan", m),
                                 qos_profile(C.TOPIC_ROBOT_SCAN))
        node.create_subscription(typ(C.TOPIC_ROBOT_ODOM), C.ROBOT_ODOM, lambda m: self._on("odom", m),
                                 qos_profile(C.TOPIC_ROBOT_ODOM))
        self.episodes: dict[int, Episode] = {}
        self.done: set[int] = set()  # start stamps of finished episodes
        self.current: _Current | None = None
        self.pending: deque[tuple[str, int, Any]] = deque()
        self.ready = False
        wall_timer(node, 0.02, self._advance)
        self.counts = {"commands": 0, "episodes": 0, "orphan_dropped": 0, "bad_episode": 0, "bad_message": 0}
        node.get_logger().info(f"demonstrator {self.demo.name} (seed {p['seed']}) ready")

    # --- input -----------------------------------------------------------------------------------------
    def _on_episode(self, msg: Any) -> None:
        try:
            desc = codecs.decode_episode(msg)
            if not is_robot_episode(desc):
                raise codecs.CodecError(f"episode {desc.id!r} is not a diffdrive episode")
            episode_room(desc)
            episode_rates(desc)
        except (codecs.CodecError, RoomError, ValueError) as exc:
            self.counts["bad_episode"] += 1
            self.node.get_logger().error(f"ignoring an episode description: {exc}")
            return
        self.episodes[desc.start_stamp_ns] = desc
        self._advance()

    def _on(self, kind: str, msg: Any) -> None:
        try:
            if kind == "clock":
                stamp, payload = codecs.stamp_to_ns(msg.clock), None
            elif kind == "scan":
                stamp, f = codecs.decode_laser_scan(msg)
                payload = Scan(np.asarray(f["ranges"], dtype=np.float32), f["angle_min"], f["angle_increment"],
                               f["range_min"], f["range_max"])
            else:
                stamp, pose, twist = codecs.decode_odometry(msg)
                payload = Odometry(pose, twist)
        except (codecs.CodecError, AttributeError, TypeError, ValueError) as exc:
            self.counts["bad_message"] += 1
            self.node.get_logger().error(f"ignoring a {kind} message: {exc}")
            return
        self._file(kind, stamp, payload)
        self._advance()

    def _file(self, kind: str, stamp: int, payload: Any) -> None:
        cur = self.current
        if cur is not None and cur.desc.holds(stamp):
            k = cur.desc.step_of(stamp)
            if kind == "clock":
                cur.clock.add(k)
            elif kind == "scan":
                cur.scans[k] = payload
            else:
                cur.odoms[k] = payload
            return
        if cur is not None and stamp < cur.desc.start_stamp_ns:
            return  # an earlier episode's (e.g. its closing /clock): nothing to answer
        if len(self.pending) >= self.p["max_pending"]:
            self.pending.popleft()
            self.counts["orphan_dropped"] += 1
        self.pending.append((kind, stamp, payload))

    # --- decisions -------------------------------------------------------------------------------------
    def _subscribers_ready(self) -> bool:
        if not self.ready:
            self.ready = (self.pub_cmd.get_subscription_count() >= self.p["min_subscribers"]
                          and self.pub_state.get_subscription_count() >= self.p["min_state_subscribers"])
        return self.ready

    def _begin_next(self) -> bool:
        """Start the earliest announced episode not yet driven; False if none is known yet."""
        todo = sorted(s for s in self.episodes if s not in self.done
                      and (self.current is None or s > self.current.desc.start_stamp_ns))
        if not todo:
            return False
        desc = self.episodes[todo[0]]
        self.current = _Current(desc, episode_rates(desc))
        self.demo.reset(episode_room(desc), desc.index)
        self.counts["episodes"] += 1
        pending, self.pending = self.pending, deque()
        for item in pending:
            self._file(*item)
        self.node.get_logger().info(f"episode {desc.id}: {self.demo.name} in {desc.map}")
        return True

    def _advance(self) -> None:
        """Answer every control tick whose inputs are all in (see the module docstring)."""
        if not self._subscribers_ready():
            return
        while True:
            cur = self.current
            if cur is None or cur.next_cmd >= cur.commands:
                if cur is not None:
                    self.done.add(cur.desc.start_stamp_ns)
                if not self._begin_next():
                    return
                continue
            r = cur.rates
            k = cur.next_cmd * r.cmd_every
            ks, ko = k - k % r.scan_every, k - k % r.odom_every
            if k not in cur.clock or ks not in cur.scans or ko not in cur.odoms:
                return
            self._decide(cur, k, cur.scans[ks], cur.odoms[ko])
            cur.next_cmd += 1
            for d in (cur.scans, cur.odoms):  # keep only what a later tick may still use
                for old in [t for t in d if t < min(ks, ko)]:
                    del d[old]
            cur.clock.discard(k)

    def _decide(self, cur: _Current, k: int, scan: Scan, odom: Odometry) -> None:
        t = k * cur.rates.dt
        state = self.demo.state()  # the state the distribution is drawn from (before the update)
        action, probs = self.demo.act(Observation(scan, odom, t))
        self.pub_state.publish(codecs.encode_json({
            "stamp_ns": cur.desc.stamp_ns(k), "step": cur.next_cmd, "tick": k, "episode": cur.desc.id,
            "expert": self.demo.name, "state": state, "probs": [float(p) for p in probs], "action": int(action),
            "actions": list(ACTIONS),
        }))
        self.pub_cmd.publish(codecs.encode_twist(*COMMANDS[action]))
        self.counts["commands"] += 1

"""The robot world as a closed-loop environment (``lfo.worlds`` entry point ``diffdrive``), like
:class:`lfo_sim.closed_loop.GridEnv`: a controller outside lfo_sim drives, the demonstrator shadows it.

One *step* is one control tick (10 Hz by default): :meth:`DiffDriveEnv.observe` gives the messages the
demonstrator node would decide on, by topic (``/scan``: the latest LaserScan, ``/odom``: the latest Odometry;
absolute names of the root namespace), :meth:`step` takes a ``cmd_vel`` Twist and runs it until the next control
tick, the sensors firing at their rates in between, in the order of
:func:`lfo_sim.diffdrive.episode.run_diffdrive_episode` (so :meth:`expert_step` reproduces a demonstration).

Task metrics (:meth:`task_metrics`): ``bumps`` (base ticks in contact with an obstacle), ``distance_m``,
``waypoints_reached`` (visits, within 0.15 m, of the room's patrol waypoints in their order: the patrol task),
``area_m2`` (0.2 m cells the robot's centre passed through) and ``steps``. ``positions`` are (x, y) rounded to
0.1 m, one per control tick (the start included), for path comparisons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_msgs_py.codecs import step_stamp_ns
from lfo_sim.diffdrive.demonstrators import ACTIONS, COMMANDS
from lfo_sim.diffdrive.perception import Observation, Odometry, Scan, as_received
from lfo_sim.diffdrive.registry import make_demonstrator
from lfo_sim.diffdrive.rooms import RoomSpec, builtin_room_names, load_room
from lfo_sim.diffdrive.world import DiffDriveWorld, Rates

POSITION_GRID = 0.1  # metres: positions are rounded to this for path comparisons
COVER_CELL = 0.2  # metres: the cells of the area-covered metric
REACH = 0.15  # metres: a waypoint is reached within this distance


@dataclass(frozen=True)
class DiffDriveSummary:
    """Task figures of one closed-loop (or demonstration) run."""

    steps: int
    seconds: float
    bumps: int
    distance_m: float
    waypoints_reached: int
    area_m2: float


@dataclass
class DiffDriveRun:
    """A demonstrator's own run, in the shape the closed-loop experiment reads (as an EpisodeRecord)."""

    positions: np.ndarray  # (steps, 2): the position before each control tick
    final_position: tuple[float, float]
    actions: np.ndarray
    probs: np.ndarray
    states: list[dict]
    summary: DiffDriveSummary


def nearest_action(v: float, w: float) -> int:
    """The demonstrator action whose canonical command is nearest to (v, w) (angular scaled to m/s)."""
    return int(np.argmin([(v - cv) ** 2 + (0.1 * (w - cw)) ** 2 for cv, cw in COMMANDS]))


class DiffDriveEnv:
    """One closed-loop episode of the robot world (see the module docstring)."""

    world_name = "diffdrive"
    action_names: tuple[str, ...] = ACTIONS

    def __init__(self, map_name: str | RoomSpec, expert: str, *, seed: int = 0, episode_index: int = 0,
                 start: Any = None, expert_params: dict[str, Any] | None = None, rates: Rates | None = None) -> None:
        self.room = map_name if isinstance(map_name, RoomSpec) else load_room(map_name)
        if start is not None:
            raise ValueError("the robot world starts at the room's S (a start pose cannot be given)")
        self.expert_name, self.seed, self.episode_index = expert, int(seed), int(episode_index)
        self._expert_params = dict(expert_params or {})
        self.rates = rates or Rates()
        self.world = DiffDriveWorld(self.room, seed=self.seed, episode_index=self.episode_index)
        self.expert = make_demonstrator(expert, seed=self.seed, **self._expert_params)
        self.expert.reset(self.room, self.episode_index)
        self.k = 0  # base tick
        self.t = 0  # control ticks done
        self._scan: Scan | None = None
        self._odom: Odometry | None = None
        self._scan_k = self._odom_k = 0
        self.actions: list[int] = []
        self.states: list[dict] = []
        self._cells: set[tuple[int, int]] = set()
        self._next_wp = 0
        self._reached = 0
        self._sense()
        self._track()
        self.positions: list[tuple[float, float]] = [self._position()]

    @staticmethod
    def maps() -> list[str]:
        """The built-in rooms."""
        return builtin_room_names()

    # --- sensing ---------------------------------------------------------------------------------------
    def _sense(self) -> None:
        """The readings of base tick k, in the core's order (odometry, then scan)."""
        r, t = self.rates, self.k * self.rates.dt
        if self.k % r.odom_every == 0:
            self._odom, self._odom_k = self.world.odometry(t), self.k
        if self.k % r.scan_every == 0:
            self._scan, self._scan_k = self.world.scan(t), self.k

    def _obs(self) -> Observation:
        assert self._scan is not None and self._odom is not None
        return Observation(*as_received(self._scan, self._odom), self.k * self.rates.dt)

    def _position(self) -> tuple[float, float]:
        x, y, _ = self.world.pose
        g = POSITION_GRID
        return (round(round(x / g) * g, 6), round(round(y / g) * g, 6))

    def _track(self) -> None:
        x, y, _ = self.world.pose
        self._cells.add((math.floor(x / COVER_CELL), math.floor(y / COVER_CELL)))
        wps = self.room.waypoints
        if wps:
            wx, wy = wps[self._next_wp]
            if math.hypot(wx - x, wy - y) < REACH:
                self._reached += 1
                self._next_wp = (self._next_wp + 1) % len(wps)

    def episode(self, steps: int = 0) -> dict[str, Any]:
        """The episode's description as the simulator would announce it on /lfo/episode for a run of ``steps``
        control ticks (the JSON form): what a spec's episode features read."""
        from lfo_sim.diffdrive.session import robot_episode_description

        ticks = int(steps) * max(int(round(self.rates.tick_hz / self.rates.cmd_hz)), 1)
        return robot_episode_description(self.room, self.expert_name, self.seed, self.episode_index, ticks,
                                         self.rates).to_dict()

    # --- one control tick ------------------------------------------------------------------------------
    def observe(self) -> dict[str, Any]:
        """The messages the decision of this control tick sees, by topic (latest scan and odometry)."""
        assert self._scan is not None and self._odom is not None
        s, o = self._scan, self._odom
        lc = self.world.lidar.config
        stamp = self._stamp
        return {
            C.TOPIC_ROBOT_SCAN: codecs.encode_laser_scan(
                s.ranges.tolist(), stamp(self._scan_k), angle_min=lc.angle_min, angle_increment=lc.angle_increment,
                range_min=lc.range_min, range_max=lc.range_max, scan_time=1.0 / self.rates.scan_hz),
            C.TOPIC_ROBOT_ODOM: codecs.encode_odometry(o.pose, o.twist, stamp(self._odom_k)),
        }

    def _stamp(self, k: int) -> int:
        return step_stamp_ns(1 + k, self.rates.dt)

    def expert_probs(self) -> np.ndarray:
        """The demonstrator's distribution now (over :attr:`action_names`), its state following executed actions."""
        return np.asarray(self.expert.distribution(self._obs()), dtype=float)

    def expert_state(self) -> dict:
        return self.expert.state()

    def step(self, command: Any) -> None:
        """Execute a ``cmd_vel`` Twist message until the next control tick; the demonstrator's state follows
        the nearest of its actions."""
        v, w = codecs.decode_twist(command)
        obs = self._obs()
        self.states.append(self.expert.state())
        action = nearest_action(v, w)
        self.expert.update(obs, action)
        self._run(action, (v, w))

    def step_action(self, action: int) -> None:
        """Execute an action id (:attr:`action_names` order): the demonstrator's state follows it."""
        obs = self._obs()
        self.states.append(self.expert.state())
        self.expert.update(obs, int(action))
        self._run(int(action), COMMANDS[int(action)])

    def expert_step(self) -> tuple[int, np.ndarray]:
        """Let the demonstrator act (its own seeded draw); (action, its distribution)."""
        obs = self._obs()
        self.states.append(self.expert.state())
        action, probs = self.expert.act(obs)
        self._run(action, COMMANDS[action])
        return action, np.asarray(probs, dtype=float)

    def _run(self, action: int, command: tuple[float, float]) -> None:
        for _ in range(self.rates.cmd_every):
            self.world.step(command[0], command[1], self.rates.dt)
            self.k += 1
            self._track()
            self._sense()
        self.t += 1
        self.actions.append(action)
        self.positions.append(self._position())

    # --- results ---------------------------------------------------------------------------------------
    def summary(self) -> DiffDriveSummary:
        return DiffDriveSummary(steps=self.t, seconds=self.k * self.rates.dt, bumps=self.world.bumps,
                                distance_m=self.world.distance, waypoints_reached=self._reached,
                                area_m2=len(self._cells) * COVER_CELL ** 2)

    def expert_run(self, steps: int) -> DiffDriveRun:
        """The demonstrator's own run from the same start (same seeds and episode index), for comparison."""
        env = DiffDriveEnv(self.room, self.expert_name, seed=self.seed, episode_index=self.episode_index,
                           expert_params=self._expert_params, rates=self.rates)
        probs = [env.expert_step()[1] for _ in range(int(steps))]
        return DiffDriveRun(positions=np.asarray(env.positions[:-1], dtype=float).reshape(-1, 2),
                            final_position=env.positions[-1], actions=np.asarray(env.actions, dtype=np.int64),
                            probs=np.asarray(probs, dtype=float).reshape(-1, len(ACTIONS)), states=env.states,
                            summary=env.summary())

    @staticmethod
    def task_metrics(summary: DiffDriveSummary) -> dict[str, Any]:
        """The task metrics of the closed-loop report."""
        return {"bumps": summary.bumps, "distance_m": round(summary.distance_m, 4),
                "waypoints_reached": summary.waypoints_reached, "area_m2": round(summary.area_m2, 4),
                "steps": summary.steps}


__all__ = ["DiffDriveEnv", "DiffDriveRun", "DiffDriveSummary", "nearest_action"]

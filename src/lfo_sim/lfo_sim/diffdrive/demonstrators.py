"""Demonstrators of the differential-drive world: explicit stochastic policies over four named actions.

Why explicit, as the vacuum experts (:mod:`lfo_sim.experts.base`): each demonstrator is a pair
(``distribution``: state x observation -> P(action), ``update``: state x observation x action -> state), so the
Oracle's accuracy is exact, the true hidden state C_t is logged next to a learner's belief, and a demonstrator
can be driven by actions it did not choose without going out of sync.

Actions and their canonical commands (``geometry_msgs/Twist`` linear.x, angular.z)::

    0 forward     (0.2 m/s, 0)
    1 turn_left   (0, +1.5 rad/s)
    2 turn_right  (0, -1.5 rad/s)
    3 stop        (0, 0)

Per command tick (10 Hz), from the latest scan and odometry (:class:`~lfo_sim.diffdrive.perception.Observation`)::

    c_t = demo.state()            # true state before deciding
    y_t, p_t = demo.act(obs_t)    # p_t = distribution(obs_t); y_t ~ p_t (one rng.random()); update(obs_t, y_t)

Each policy has an intended action and a ``jitter``: with probability ``jitter`` it takes one of the three other
actions instead (uniformly). The built-ins: ``alternating``, ``wall_follower`` and ``patrol`` need memory;
``reactive`` has none (its state is always ``{}``).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from lfo_sim.diffdrive.kinematics import wrap
from lfo_sim.diffdrive.perception import (
    Observation,
    free_bearings,
    front_distance,
    sector_min,
    sector_openness,
)
from lfo_sim.diffdrive.rooms import RoomSpec
from lfo_sim.experts.base import sample

ACTIONS: tuple[str, ...] = ("forward", "turn_left", "turn_right", "stop")
FORWARD, TURN_LEFT, TURN_RIGHT, STOP = range(4)
N_ACTIONS = len(ACTIONS)
#: Canonical command (linear.x m/s, angular.z rad/s) of each action.
COMMANDS: tuple[tuple[float, float], ...] = ((0.2, 0.0), (0.0, 1.5), (0.0, -1.5), (0.0, 0.0))
SIDES = ("left", "right")
TURN_TOWARD = {"left": TURN_LEFT, "right": TURN_RIGHT}
TURN_AWAY = {"left": TURN_RIGHT, "right": TURN_LEFT}


def other_side(side: str) -> str:
    return "right" if side == "left" else "left"


def jittered(action: int, jitter: float) -> np.ndarray:
    """``action`` with probability 1 - jitter, each other action with jitter / 3 (read-only result)."""
    p = np.full(N_ACTIONS, jitter / (N_ACTIONS - 1))
    p[action] = 1.0 - jitter
    p.setflags(write=False)
    return p


def _check_number(name: str, value: Any, allow_zero: bool = False) -> None:
    """ValueError unless ``value`` is a finite number > 0 (>= 0 with ``allow_zero``)."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        raise ValueError(f"parameter {name} must be a {'non-negative' if allow_zero else 'positive'} number, "
                         f"got {value!r}")


class Demonstrator(ABC):
    """Base class (module docstring). Subclasses set ``name``, ``PARAMS`` (name -> default, the only keywords
    ``__init__`` accepts, merged into ``self.params``) and ``MEMORY``, and implement :meth:`_reset`,
    :meth:`intended`, :meth:`update` and :meth:`state`.
    """

    name: ClassVar[str] = ""
    PARAMS: ClassVar[dict[str, Any]] = {}
    #: Whether the behaviour depends on an internal state (False: the state is always ``{}``).
    MEMORY: ClassVar[bool] = True
    #: Float parameters that may be 0 (the others must be > 0).
    NON_NEGATIVE: ClassVar[tuple[str, ...]] = ("jitter",)

    def __init__(self, seed: int = 0, **params: Any):
        unknown = sorted(set(params) - set(self.PARAMS))
        if unknown:
            valid = ", ".join(f"{k}={v!r}" for k, v in self.PARAMS.items()) or "none"
            raise ValueError(f"demonstrator {self.name or type(self).__name__} has no parameter(s) "
                             f"{', '.join(unknown)}; its parameters: {valid}")
        self.seed = int(seed)
        self.params: dict[str, Any] = {**self.PARAMS, **params}
        self._check()
        self.jitter = float(self.params.get("jitter", 0.0))
        if not (0.0 <= self.jitter <= 1.0):
            raise ValueError(f"parameter jitter must be in [0, 1], got {self.params.get('jitter')!r}")
        self._probs = tuple(jittered(a, self.jitter) for a in range(N_ACTIONS))
        self.room: RoomSpec | None = None
        self.episode_index = 0
        self.rng = np.random.default_rng([self.seed, 0])

    def _check(self) -> None:
        """Validate ``self.params`` (ValueError naming the parameter); positive numbers by default."""
        for k, v in self.params.items():
            if isinstance(self.PARAMS[k], float):
                _check_number(k, v, allow_zero=k in self.NON_NEGATIVE)

    def reset(self, room: RoomSpec, episode_index: int = 0) -> None:
        """Start an episode in ``room``; reseeds ``rng`` with ``[seed, episode_index]``."""
        self.room = room
        self.episode_index = int(episode_index)
        self.rng = np.random.default_rng([self.seed, self.episode_index])
        self._reset(room)

    @abstractmethod
    def _reset(self, room: RoomSpec) -> None:
        """Reset the internal state for a new episode."""

    @abstractmethod
    def intended(self, obs: Observation) -> int:
        """The action the policy means to take in its current state (no side effect)."""

    @abstractmethod
    def update(self, obs: Observation, action: int) -> None:
        """Advance the state given the observation decided on and the action actually taken."""

    @abstractmethod
    def state(self) -> dict:
        """The true internal state as small JSON-able data."""

    def distribution(self, obs: Observation) -> np.ndarray:
        """P(action | state, obs), shape (4,) over :data:`ACTIONS`; do not write to the result."""
        return self._probs[self.intended(obs)]

    def act(self, obs: Observation) -> tuple[int, np.ndarray]:
        """Sample from :meth:`distribution` with one ``rng.random()``, then :meth:`update`; (action, probs)."""
        probs = self.distribution(obs)
        action = sample(probs, self.rng)
        self.update(obs, action)
        return action, probs

    def describe(self) -> dict:
        """JSON-able identity (for episode descriptions)."""
        return {"demonstrator": self.name, "seed": self.seed, "params": dict(self.params)}

    def __repr__(self) -> str:
        ps = "".join(f", {k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}(seed={self.seed}{ps})"


class AlternatingTurner(Demonstrator):
    """Drives forward; facing an obstacle it turns in place, alternately left and right, by a random angle.

    Memory: ``next_side`` (the side of the next turn), ``turning`` (the side of the turn under way, or None),
    ``turned`` (degrees turned since the onset, accumulated tick by tick from odometry), ``last_heading`` (the
    odometry heading ``turned`` was accumulated to, degrees), ``target`` (this turn's angle, degrees) and
    ``turns``. A turn starts when the corridor ahead is blocked closer than ``obstacle_distance``. At the onset
    it draws a *new heading*, uniformly among the scan's bearings between ``turn_min_deg`` and ``turn_max_deg``
    off the obstacle (either side) whose corridor is clear beyond ``clear_distance`` (+0.1 m margin), and turns
    toward ``next_side`` until it has turned the angle that takes it there (``target``) and the way is clear.

    Why a random new heading drawn the same way whatever the side: turning only until clear, or by a fixed or
    random *amount*, makes the heading after the turn depend on the side turned, so the geometry met at the
    next obstacle gives the next direction away (a memoryless "turn toward the more open side" rule guessed
    68-100 % of the onsets with a 150 degree minimum turn). Here the side only decides which way round the robot
    goes to the heading it drew; only the alternation (memory) decides the turn direction. Why the accumulated
    angle: the wrapped difference of two headings is at most 180 degrees, so a robot spinning in a tight corner
    could turn full circles without ever "having turned enough".

    The heading is drawn from a stream of its own (``[seed, episode_index, 1]``), so :meth:`act` still draws
    exactly one number from ``rng`` per decision.
    """

    name = "alternating"
    PARAMS = {"obstacle_distance": 0.4, "clear_distance": 0.6, "turn_min_deg": 90.0, "turn_max_deg": 180.0,
              "half_width": 0.135, "jitter": 0.05, "first_side": "left"}
    NON_NEGATIVE = ("jitter", "turn_min_deg", "turn_max_deg")
    TURN_STREAM = 1

    def _check(self) -> None:
        super()._check()
        p = self.params
        if p["first_side"] not in SIDES:
            raise ValueError(f"parameter first_side must be 'left' or 'right', got {p['first_side']!r}")
        if p["clear_distance"] < p["obstacle_distance"]:
            raise ValueError("parameter clear_distance must be >= obstacle_distance")
        if not p["turn_min_deg"] <= p["turn_max_deg"] <= 180.0:
            raise ValueError("parameters must satisfy turn_min_deg <= turn_max_deg <= 180")

    def _reset(self, room: RoomSpec) -> None:
        self.turn_rng = np.random.default_rng([self.seed, self.episode_index, self.TURN_STREAM])
        self.next_side: str = self.params["first_side"]
        self.turning: str | None = None
        self.turned = 0.0
        self.last_heading: float | None = None
        self.target = 0.0
        self.turns = 0

    def _progress(self, obs: Observation) -> tuple[float, bool]:
        """(degrees turned so far, this tick included; whether the turn under way may end now)."""
        heading = math.degrees(obs.odom.pose[2])
        last = heading if self.last_heading is None else self.last_heading
        turned = self.turned + abs(math.degrees(wrap(math.radians(heading - last))))
        clear = front_distance(obs.scan, self.params["half_width"]) >= self.params["clear_distance"]
        return turned, clear and turned >= self.target

    def _new_bearing(self, obs: Observation) -> float:
        """A new heading relative to the robot (degrees, in (-180, 180]), drawn with one ``turn_rng`` number."""
        p = self.params
        bearings = free_bearings(obs.scan, p["half_width"], p["clear_distance"] + 0.1)
        off = np.abs(bearings)
        pick = bearings[(off >= p["turn_min_deg"]) & (off <= p["turn_max_deg"])]
        u = float(self.turn_rng.random())
        if not len(pick):
            return 180.0
        return float(pick[min(int(u * len(pick)), len(pick) - 1)])

    def intended(self, obs: Observation) -> int:
        if self.turning is not None:
            return FORWARD if self._progress(obs)[1] else TURN_TOWARD[self.turning]
        blocked = front_distance(obs.scan, self.params["half_width"]) < self.params["obstacle_distance"]
        return TURN_TOWARD[self.next_side] if blocked else FORWARD

    def update(self, obs: Observation, action: int) -> None:
        if self.turning is not None:
            turned, done = self._progress(obs)
            if done:
                self.turning, self.last_heading, self.turned, self.target = None, None, 0.0, 0.0
            else:
                self.turned, self.last_heading = round(turned, 6), round(math.degrees(obs.odom.pose[2]), 6)
        elif front_distance(obs.scan, self.params["half_width"]) < self.params["obstacle_distance"]:
            self.turning, self.next_side = self.next_side, other_side(self.next_side)
            self.turned, self.last_heading = 0.0, round(math.degrees(obs.odom.pose[2]), 6)
            bearing = self._new_bearing(obs)
            self.target = round(bearing % 360.0 if self.turning == "left" else -bearing % 360.0, 6)
            self.turns += 1

    def state(self) -> dict:
        return {"next_side": self.next_side, "turning": self.turning, "turned": self.turned,
                "last_heading": self.last_heading, "target": self.target, "turns": self.turns}


class WallFollower(Demonstrator):
    """Keeps a wall on one side; after ``corners_per_side`` corners it changes side.

    Per command tick, with ``d`` the nearest return on the wall side (bearing 45..135 degrees) and the corridor
    ahead: a blocked corridor starts a *corner* (counted; turn away from the wall until clear); else too near
    (``d < near``) turns away, too far (``far < d < lost``) arcs toward the wall (alternately turning toward it
    and driving forward, so it wraps around outer corners instead of spinning), and lost (``d >= lost``) drives
    straight to find a wall. When the corner that brings the count to ``corners_per_side`` ends, the side flips.

    Memory: ``side``, ``corners`` (since the last switch), ``cornering`` (a corner turn under way), ``arc``
    (the phase of the arc toward the wall), ``switches``.
    """

    name = "wall_follower"
    PARAMS = {"side": "left", "corners_per_side": 3, "obstacle_distance": 0.4, "clear_distance": 0.5,
              "near": 0.25, "far": 0.45, "lost": 1.0, "half_width": 0.135, "jitter": 0.05}

    def _check(self) -> None:
        super()._check()
        p = self.params
        if p["side"] not in SIDES:
            raise ValueError(f"parameter side must be 'left' or 'right', got {p['side']!r}")
        n = p["corners_per_side"]
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"parameter corners_per_side must be an integer >= 1, got {n!r}")
        if not p["near"] < p["far"] < p["lost"]:
            raise ValueError("parameters must satisfy near < far < lost")
        if p["clear_distance"] < p["obstacle_distance"]:
            raise ValueError("parameter clear_distance must be >= obstacle_distance")

    def _reset(self, room: RoomSpec) -> None:
        self.side: str = self.params["side"]
        self.corners = 0
        self.cornering = False
        self.arc = False
        self.switches = 0

    def _readings(self, obs: Observation) -> tuple[float, float]:
        front = front_distance(obs.scan, self.params["half_width"])
        d = sector_min(obs.scan, 45.0, 135.0) if self.side == "left" else sector_min(obs.scan, -135.0, -45.0)
        return front, d

    def _band(self, d: float) -> str:
        p = self.params
        return "near" if d < p["near"] else "ok" if d <= p["far"] else "far" if d < p["lost"] else "lost"

    def intended(self, obs: Observation) -> int:
        p = self.params
        front, d = self._readings(obs)
        if self.cornering:
            return FORWARD if front >= p["clear_distance"] else TURN_AWAY[self.side]
        if front < p["obstacle_distance"]:
            return TURN_AWAY[self.side]
        band = self._band(d)
        if band == "near":
            return TURN_AWAY[self.side]
        if band == "far":
            return FORWARD if self.arc else TURN_TOWARD[self.side]
        return FORWARD

    def update(self, obs: Observation, action: int) -> None:
        p = self.params
        front, d = self._readings(obs)
        if self.cornering:
            if front >= p["clear_distance"]:
                self.cornering = False
                if self.corners >= p["corners_per_side"]:
                    self.side, self.corners = other_side(self.side), 0
                    self.switches += 1
            return
        if front < p["obstacle_distance"]:
            self.cornering = True
            self.corners += 1
            self.arc = False
            return
        self.arc = (not self.arc) if self._band(d) == "far" else False

    def state(self) -> dict:
        return {"side": self.side, "corners": self.corners, "cornering": self.cornering, "arc": self.arc,
                "switches": self.switches}


class Patrol(Demonstrator):
    """Visits the room's waypoints in their fixed order, forever, steering by odometry.

    Memory: ``next`` (the waypoint it heads for, 1-based as drawn in the room file) and ``laps``. Within
    ``reach`` of it, the next one becomes the target. It turns toward the target when the heading error exceeds
    ``heading_tol``; with the corridor ahead blocked closer than both ``obstacle_distance`` and the target, it
    turns toward the more open side; else it drives forward.
    """

    name = "patrol"
    PARAMS = {"reach": 0.15, "heading_tol": 0.25, "obstacle_distance": 0.25, "half_width": 0.135, "jitter": 0.05}

    def _reset(self, room: RoomSpec) -> None:
        if not room.waypoints:
            raise ValueError(f"room {room.name!r} has no patrol waypoints (draw '1'..'9' in its grid)")
        self.waypoints = room.waypoints
        self.next = 1
        self.laps = 0

    def _target(self, obs: Observation) -> int:
        """The 1-based waypoint to head for now (the next one if the current target is reached)."""
        x, y, _ = obs.odom.pose
        wx, wy = self.waypoints[self.next - 1]
        if math.hypot(wx - x, wy - y) < self.params["reach"]:
            return self.next % len(self.waypoints) + 1
        return self.next

    def intended(self, obs: Observation) -> int:
        p = self.params
        x, y, th = obs.odom.pose
        wx, wy = self.waypoints[self._target(obs) - 1]
        err = wrap(math.atan2(wy - y, wx - x) - th)
        if abs(err) > p["heading_tol"]:
            return TURN_LEFT if err > 0 else TURN_RIGHT
        front = front_distance(obs.scan, p["half_width"])
        if front < min(p["obstacle_distance"], math.hypot(wx - x, wy - y)):
            left, right = sector_openness(obs.scan, 30.0, 150.0), sector_openness(obs.scan, -150.0, -30.0)
            return TURN_LEFT if left >= right else TURN_RIGHT
        return FORWARD

    def update(self, obs: Observation, action: int) -> None:
        t = self._target(obs)
        if t != self.next:
            if t == 1:
                self.laps += 1
            self.next = t

    def state(self) -> dict:
        return {"next": self.next, "laps": self.laps}


class Reactive(Demonstrator):
    """No memory: forward while the corridor ahead is clear, else turn toward the more open side (left on ties)."""

    name = "reactive"
    MEMORY = False
    PARAMS = {"obstacle_distance": 0.4, "half_width": 0.135, "jitter": 0.05}

    def _reset(self, room: RoomSpec) -> None:
        pass

    def intended(self, obs: Observation) -> int:
        if front_distance(obs.scan, self.params["half_width"]) >= self.params["obstacle_distance"]:
            return FORWARD
        left, right = sector_openness(obs.scan, 30.0, 150.0), sector_openness(obs.scan, -150.0, -30.0)
        return TURN_LEFT if left >= right else TURN_RIGHT

    def update(self, obs: Observation, action: int) -> None:
        pass

    def state(self) -> dict:
        return {}

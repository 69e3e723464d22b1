"""The expert interface: an explicit stochastic policy with an explicit internal state.

Why explicit: the experts are the ground truth the learners are scored against. Making each one a pair
(``distribution``: state x observation -> P(action), ``update``: state x observation x action -> state) means the
Oracle's accuracy is computable exactly (the max of the distribution), the true hidden state C_t can be logged
(``state()``) and compared with a learner's belief, and the expert can be driven by actions it did not choose
(a learner in control) without going out of sync.

Per step t of an episode (this is also what the expert node does over DDS)::

    expert.reset(spec, episode_index)      # once per episode; rng = default_rng([seed, episode_index])
    c_t = expert.state()                   # true state before deciding (what generated y_t with x_t)
    y_t, p_t = expert.act(obs_t)           # p_t = distribution(obs_t); y_t ~ p_t via self.rng; update(obs_t, y_t)

Randomness: :meth:`Expert.act` draws exactly one ``rng.random()`` per step, even when the distribution is
one-hot, so the random stream stays aligned however the policy branches.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np

from lfo_msgs_py.contract import ACTIONS, BEAM_ACTION, N_ACTIONS
from lfo_sim.maps import MapSpec
from lfo_sim.world import Observation, Perception


def _frozen(a: list[float]) -> np.ndarray:
    arr = np.array(a, dtype=np.float64)
    arr.setflags(write=False)
    return arr


#: Read-only one-hot distributions, shared (distribution() results must not be written to).
ONE_HOT: tuple[np.ndarray, ...] = tuple(_frozen([1.0 if i == a else 0.0 for i in range(N_ACTIONS)])
                                        for a in range(N_ACTIONS))
UNIFORM: np.ndarray = _frozen([1.0 / N_ACTIONS] * N_ACTIONS)
MOVES: tuple[int, ...] = tuple(BEAM_ACTION)  # the four moving actions, in beam order (right, up, left, down)


def uniform_over(actions: list[int] | tuple[int, ...]) -> np.ndarray:
    """Uniform distribution over the given actions (must be non-empty)."""
    if len(actions) == 1:
        return ONE_HOT[actions[0]]
    p = [0.0] * N_ACTIONS
    w = 1.0 / len(actions)
    for a in actions:
        p[a] = w
    return _frozen(p)


def nearest_dirt_actions(perception: Perception) -> list[int]:
    """Moves toward the nearest visible dirt (several when tied); empty when no dirt is visible.

    Shared rule of RND, STR and EXP: "if it sees dirt in one of the four directions, it moves straight for it";
    with dirt in several directions the nearest wins and equally near ones are tied (uniform).
    """
    best = None
    out: list[int] = []
    for b, seen in enumerate(perception.dirt):
        if seen:
            d = perception.distances[b]
            if best is None or d < best:
                best, out = d, [BEAM_ACTION[b]]
            elif d == best:
                out.append(BEAM_ACTION[b])
    return out


def sample(probs: np.ndarray, rng: np.random.Generator) -> int:
    """One draw from ``probs`` using exactly one ``rng.random()``."""
    u = rng.random() * float(sum(probs.tolist()))
    acc = 0.0
    last = 0
    for i, p in enumerate(probs.tolist()):
        if p > 0.0:
            acc += p
            last = i
            if u < acc:
                return i
    return last


class Expert(ABC):
    """Base class of the demonstrators (see the module docstring).

    Subclasses set ``name`` and ``PARAMS`` (parameter name -> default; the only keywords ``__init__`` accepts,
    available merged in ``self.params``), and implement :meth:`_reset`, :meth:`distribution`, :meth:`update`
    and :meth:`state`.
    """

    name: ClassVar[str] = ""
    PARAMS: ClassVar[dict[str, Any]] = {}

    def __init__(self, seed: int = 0, **params: Any):
        unknown = sorted(set(params) - set(self.PARAMS))
        if unknown:
            valid = ", ".join(f"{k}={v!r}" for k, v in self.PARAMS.items()) or "none"
            raise ValueError(f"expert {self.name or type(self).__name__} has no parameter(s) {', '.join(unknown)}; "
                             f"its parameters: {valid}")
        self.seed = int(seed)
        self.params: dict[str, Any] = {**self.PARAMS, **params}
        self.spec: MapSpec | None = None
        self.episode_index = 0
        self.rng = np.random.default_rng([self.seed, 0])

    def reset(self, spec: MapSpec, episode_index: int = 0) -> None:
        """Start a new episode on ``spec``; reseeds ``rng`` with ``[seed, episode_index]``."""
        self.spec = spec
        self.episode_index = int(episode_index)
        self.rng = np.random.default_rng([self.seed, self.episode_index])
        self._reset(spec)

    @abstractmethod
    def _reset(self, spec: MapSpec) -> None:
        """Reset the internal state for a new episode."""

    @abstractmethod
    def distribution(self, obs: Observation) -> np.ndarray:
        """P(action | state, obs), shape (5,), summing to 1. No side effect; do not write to the result."""

    @abstractmethod
    def update(self, obs: Observation, action: int) -> None:
        """Advance the state given the observation the action was taken on and the action actually taken."""

    @abstractmethod
    def state(self) -> dict:
        """The true internal state as small JSON-able data."""

    def label(self, obs: Observation) -> tuple[int, np.ndarray]:
        """The action it would take now, drawn from :meth:`distribution` with ``self.rng``, without updating.

        Teacher mode: another agent drives; the expert labels the step with this draw, then :meth:`update`
        follows the action actually executed.
        """
        probs = self.distribution(obs)
        return sample(probs, self.rng), probs

    def act(self, obs: Observation) -> tuple[int, np.ndarray]:
        """Sample an action from :meth:`distribution` with ``self.rng``, then :meth:`update`; (action, probs)."""
        action, probs = self.label(obs)
        self.update(obs, action)
        return action, probs

    def describe(self) -> dict:
        """JSON-able identity of this expert (for episode descriptions)."""
        return {"expert": self.name, "seed": self.seed, "params": dict(self.params)}

    def __repr__(self) -> str:
        ps = "".join(f", {k}={v!r}" for k, v in self.params.items())
        return f"{type(self).__name__}(seed={self.seed}{ps})"


def action_name(action: int | None) -> str | None:
    """Name of an action id (None stays None), for state dicts."""
    return None if action is None else ACTIONS[action]

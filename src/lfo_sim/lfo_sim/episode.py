"""Run one expert on one map in pure Python, and summarise episodes.

The order of operations of a step t = 0..steps-1 is the contract of the whole system; the ROS simulator and expert
nodes reproduce exactly this loop over DDS, so a recorded bag and :func:`run_episode` agree step for step::

    world.reset(); expert.reset(spec, episode_index)    # reset also cleans under the start square
    for t in range(steps):
        position_t   = world.position                   # before the step        (/lfo/pose)
        perception_t = world.perceive()                 # x_t                    (/lfo/scan)
        state_t      = expert.state()                   # C_t, before deciding   (/lfo/expert/state "state")
        y_t, probs_t = expert.act(Observation(perception_t, position_t, view))
                                                        # y_t ~ probs_t          (/lfo/cmd_vel, "probs")
        world.step(y_t)                                 # move (or bump), then clean

The learning trace is [(features(perception_t), y_t)]; ``probs_t`` is what the Oracle predicts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from lfo_msgs_py.contract import N_ACTIONS
from lfo_sim.experts.base import Expert
from lfo_sim.maps import MapSpec
from lfo_sim.world import MapView, Observation, World


@dataclass(frozen=True)
class EpisodeSummary:
    """How well an episode cleaned.

    ``path_length`` counts successful moves; ``cells_covered`` the distinct cells the vacuum's square covered
    (start included); ``steps_to_clean`` the number of steps after which no dirt was left (0 for a map
    without dirt; None if some dirt remained at the end).
    """

    steps: int
    dirt_total: int
    dirt_cleaned: int
    path_length: int
    cells_covered: int
    steps_to_clean: int | None

    def to_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class OracleStats:
    """How predictable an episode's actions are for the Oracle (which knows the expert's distribution).

    ``expected_accuracy``: mean over steps of max_a p_t(a) (the Oracle's expected hit rate); ``argmax_match``:
    fraction of steps where argmax p_t (first one on ties) is the action actually taken.
    """

    expected_accuracy: float
    argmax_match: float


@dataclass
class EpisodeRecord:
    """Everything of one episode, per step t (arrays have length ``steps``)."""

    map_name: str
    expert: str
    seed: int
    episode_index: int
    params: dict[str, Any]
    distances: np.ndarray  # (T, 4) int, beams right, up, left, down
    dirt: np.ndarray  # (T, 4) bool
    actions: np.ndarray  # (T,) int
    probs: np.ndarray  # (T, 5) float
    states: list[dict]  # expert.state() before deciding step t
    positions: np.ndarray  # (T, 2) int, before step t
    moved: np.ndarray  # (T,) bool
    cleaned: np.ndarray  # (T,) int, dirt cells removed by step t
    final_position: tuple[int, int]
    summary: EpisodeSummary
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.actions)

    def features(self) -> np.ndarray:
        """The paper's 8 binary features per step, (T, 8): per beam sees-dirt, is-adjacent."""
        out = np.zeros((len(self), 8), dtype=np.int64)
        out[:, 0::2] = self.dirt
        out[:, 1::2] = self.distances <= 1
        return out

    def oracle(self) -> OracleStats:
        return oracle_stats(self.probs, self.actions)

    def to_dict(self) -> dict:
        """JSON-able form (lists), e.g. for golden files or comparing with a recorded bag."""
        return {
            "map": self.map_name, "expert": self.expert, "seed": self.seed, "episode_index": self.episode_index,
            "params": self.params, "distances": self.distances.tolist(), "dirt": self.dirt.tolist(),
            "actions": self.actions.tolist(), "probs": self.probs.tolist(), "states": self.states,
            "positions": self.positions.tolist(), "moved": self.moved.tolist(), "cleaned": self.cleaned.tolist(),
            "final_position": list(self.final_position), "summary": self.summary.to_dict(), "meta": self.meta,
        }


def oracle_stats(probs: np.ndarray, actions: np.ndarray) -> OracleStats:
    """:class:`OracleStats` of per-step distributions ``probs`` (T, A) and taken ``actions`` (T,)."""
    probs = np.asarray(probs, dtype=float)
    actions = np.asarray(actions, dtype=np.int64)
    if len(actions) == 0:
        return OracleStats(float("nan"), float("nan"))
    return OracleStats(float(probs.max(axis=1).mean()), float((probs.argmax(axis=1) == actions).mean()))


def run_episode(spec: MapSpec, expert: Expert, steps: int = 1000, episode_index: int = 0) -> EpisodeRecord:
    """Run ``expert`` on a fresh world of ``spec`` for ``steps`` steps (order in the module docstring)."""
    world = World(spec)
    view = world.view
    expert.reset(spec, episode_index)
    dist_l: list[tuple[int, ...]] = []
    dirt_l: list[tuple[bool, ...]] = []
    act_l: list[int] = []
    prob_l: list[np.ndarray] = []
    state_l: list[dict] = []
    pos_l: list[tuple[int, int]] = []
    moved_l: list[bool] = []
    clean_l: list[int] = []
    covered = set(spec.cells_at(spec.start))
    cells_at = spec.cells_at
    remaining = len(world.dirt)
    steps_to_clean: int | None = 0 if remaining == 0 else None
    for t in range(int(steps)):
        position = world.position
        perception = world.perceive()
        state = expert.state()
        action, probs = expert.act(Observation(perception, position, view))
        moved, cleaned = world.step(action)
        dist_l.append(perception.distances)
        dirt_l.append(perception.dirt)
        act_l.append(action)
        prob_l.append(probs)
        state_l.append(state)
        pos_l.append(position)
        moved_l.append(moved)
        clean_l.append(cleaned)
        if moved:
            covered.update(cells_at(world.position))
        if cleaned:
            remaining -= cleaned
            if remaining == 0 and steps_to_clean is None:
                steps_to_clean = t + 1
    n = len(act_l)
    summary = EpisodeSummary(steps=n, dirt_total=world.dirt_total, dirt_cleaned=world.dirt_total - len(world.dirt),
                             path_length=int(sum(moved_l)), cells_covered=len(covered), steps_to_clean=steps_to_clean)
    return EpisodeRecord(
        map_name=spec.name, expert=expert.name, seed=expert.seed, episode_index=int(episode_index),
        params=dict(expert.params),
        distances=np.array(dist_l, dtype=np.int64).reshape(n, 4), dirt=np.array(dirt_l, dtype=bool).reshape(n, 4),
        actions=np.array(act_l, dtype=np.int64), probs=np.array(prob_l, dtype=np.float64).reshape(n, N_ACTIONS),
        states=state_l, positions=np.array(pos_l, dtype=np.int64).reshape(n, 2),
        moved=np.array(moved_l, dtype=bool), cleaned=np.array(clean_l, dtype=np.int64),
        final_position=world.position, summary=summary,
    )


def summarize(
    spec: MapSpec, positions: Sequence[Sequence[int]], actions: Sequence[int] | None = None
) -> EpisodeSummary:
    """The :class:`EpisodeSummary` of an episode known only by its positions (and actions), e.g. from a bag.

    With ``actions`` (one per step), ``positions`` are the positions *before* each step (as ``/lfo/pose`` is
    published with the scan) and the position after the last step is replayed on the map. Without, ``positions``
    is the whole path including the final position (so ``steps = len(positions) - 1``). Dirt is counted as
    cleaned when the vacuum's square covers it, as in :class:`~lfo_sim.world.World`.
    """
    path = [(int(p[0]), int(p[1])) for p in positions]
    if actions is not None:
        acts = [int(a) for a in actions]
        if len(acts) != len(path):
            raise ValueError(f"{len(acts)} actions for {len(path)} positions: give one position before each step")
        steps = len(acts)
        if path:
            view = MapView.of(spec)
            if path[-1] not in view.free_positions:
                raise ValueError(f"position {path[-1]} is not a free position of map {spec.name!r}")
            path.append(view.move(path[-1], acts[-1]))
    else:
        steps = max(len(path) - 1, 0)
    dirt = set(spec.dirt)
    total = len(dirt)
    covered: set[tuple[int, int]] = set()
    path_length = 0
    steps_to_clean: int | None = 0 if total == 0 else None
    for t, p in enumerate(path):
        if t > 0 and p != path[t - 1]:
            path_length += 1
        cells = spec.cells_at(p)
        covered.update(cells)
        if dirt:
            dirt.difference_update(cells)
            if not dirt and steps_to_clean is None:
                steps_to_clean = t
    return EpisodeSummary(steps=steps, dirt_total=total, dirt_cleaned=total - len(dirt), path_length=path_length,
                          cells_covered=len(covered), steps_to_clean=steps_to_clean)

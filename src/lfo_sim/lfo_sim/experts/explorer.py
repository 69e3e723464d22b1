"""EXP, SmartExplorer: "remembers all the cells in which it has already been. With a high probability (0.75) it
selects the action that will lead him closer to an unexplored cell. Once all the cells in the map have been
explored, the agent stops. If it sees dirt in one of the four directions, it will move straight for the dirt."

Privileged knowledge: the static map and its own position (``obs.view``, ``obs.position``); never the dirt.
"Cells" are vacuum positions (for the 2x2 vacuum, the positions its square can take).

State: the set of visited positions, the current target and a ``stopped`` flag. Per step:

1. stopped -> stand, probability 1, forever;
2. dirt visible -> straight for the nearest (ties uniform), probability 1;
3. else with probability ``p_explore`` (0.75) the first move of a shortest path (BFS through free positions) to
   the target, and ``(1 - p_explore) / 4`` for each of the 4 other actions (stand and blocked moves included:
   "random" means any other action).

The target is the nearest unvisited reachable position (BFS order, ties by action order up, down, left, right);
it is kept until visited (by plan or by chance), then the next one is chosen from the new position. When no
unvisited reachable position is left, the expert stops. Update: the position the action leads to
(deterministic world, known map) joins the visited set; any action is accepted.

``state()`` is exact but compact: counts, target, stopped, and ``visited_bits``, the visited set as a hex
bitmask over ``MapView.position_list`` (bit i = position i, row-major from the bottom row).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from lfo_msgs_py.contract import N_ACTIONS, STAND
from lfo_sim.experts.base import ONE_HOT, Expert, nearest_dirt_actions, uniform_over
from lfo_sim.maps import MapSpec
from lfo_sim.world import MapView, Observation, Pos

_MOVE_ORDER = (0, 1, 2, 3)  # up, down, left, right: BFS expansion order (tie-break)


def nearest_unvisited(view: MapView, start: Pos, visited: set[Pos]) -> Pos | None:
    """The nearest position reachable from ``start`` that is not in ``visited`` (None if none is left)."""
    seen = {start}
    todo = deque([start])
    while todo:
        p = todo.popleft()
        moves = view.moves(p)
        for a in _MOVE_ORDER:
            q = moves[a]
            if q not in seen:
                if q not in visited:
                    return q
                seen.add(q)
                todo.append(q)
    return None


def first_step(view: MapView, start: Pos, target: Pos) -> int | None:
    """First move of a shortest path from ``start`` to ``target`` (ties by action order); None if unreachable."""
    if start == target:
        return STAND
    first: dict[Pos, int] = {start: -1}
    todo = deque([start])
    while todo:
        p = todo.popleft()
        moves = view.moves(p)
        fp = first[p]
        for a in _MOVE_ORDER:
            q = moves[a]
            if q not in first:
                fa = a if fp < 0 else fp
                if q == target:
                    return fa
                first[q] = fa
                todo.append(q)
    return None


class SmartExplorer(Expert):
    name = "EXP"
    PARAMS = {"p_explore": 0.75}

    def __init__(self, seed: int = 0, **params):
        super().__init__(seed, **params)
        pe = float(self.params["p_explore"])
        if not 0.0 <= pe <= 1.0:
            raise ValueError(f"EXP: p_explore must be in [0, 1], got {pe}")
        self.params["p_explore"] = pe
        self.visited: set[Pos] = set()
        self.target: Pos | None = None
        self.stopped = False
        self._bits = 0
        self._view: MapView | None = None
        self._dist_cache: dict[int, np.ndarray] = {}

    def _reset(self, spec: MapSpec) -> None:
        self._view = MapView.of(spec)
        self._reachable = len(self._view.reachable_positions)
        self.visited = set()
        self._bits = 0
        self.stopped = False
        self._visit(spec.start)
        self.target = nearest_unvisited(self._view, spec.start, self.visited)
        self.stopped = self.target is None

    def _visit(self, pos: Pos) -> None:
        if pos not in self.visited:
            self.visited.add(pos)
            self._bits |= 1 << self._view.position_index[pos]

    def _explore(self, action: int) -> np.ndarray:
        """p_explore on ``action``, the rest spread evenly over the other 4 actions (cached, read-only)."""
        p = self._dist_cache.get(action)
        if p is None:
            pe = self.params["p_explore"]
            p = np.full(N_ACTIONS, (1.0 - pe) / (N_ACTIONS - 1))
            p[action] = pe
            p.setflags(write=False)
            self._dist_cache[action] = p
        return p

    def distribution(self, obs: Observation) -> np.ndarray:
        if self.stopped:
            return ONE_HOT[STAND]
        seek = nearest_dirt_actions(obs.perception)
        if seek:
            return uniform_over(seek)
        pos, view = obs.position, obs.view
        target = self.target
        if target is None or target in self.visited or target == pos:
            known = self.visited | {pos}
            target = nearest_unvisited(view, pos, known)
            if target is None:
                return ONE_HOT[STAND]
        a = first_step(view, pos, target)
        return ONE_HOT[STAND] if a is None else self._explore(a)

    def update(self, obs: Observation, action: int) -> None:
        if self.stopped:
            return
        view = obs.view
        self._visit(obs.position)
        nxt = view.move(obs.position, int(action))
        self._visit(nxt)
        if self.target is None or self.target in self.visited:
            self.target = nearest_unvisited(view, nxt, self.visited)
            if self.target is None:
                self.stopped = True

    def state(self) -> dict:
        return {
            "visited": len(self.visited),
            "reachable": self._reachable if self._view is not None else 0,
            "target": list(self.target) if self.target is not None else None,
            "stopped": self.stopped,
            "visited_bits": format(self._bits, "x"),
        }

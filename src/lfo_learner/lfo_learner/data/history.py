"""History features: features of x_t computed from the episode so far, such as the cells already covered.

A history feature is a deterministic function of what the learner has already seen in the episode (the
message features of steps 1..t and the actions of steps 1..t-1). It adds no information to the stream; it
hands the model a memory its hidden states cannot hold. The one kind today is ``coverage``: dead reckoning
on a grid. Each move action has a displacement; a move the step's perception shows blocked leaves the cell
unchanged. The tracker keeps the set of cells occupied so far in the episode, and the moves it saw blocked
from each. Its ``output`` says what the features are, one per move action:

* ``covered`` (the default): whether the cell that move leads to (the current cell where the move is blocked)
  was occupied before;
* ``frontier``: whether the move is the first step of a shortest path to the nearest cell not yet occupied,
  the classic frontier of exploration. The path runs through occupied cells (whose every move the perception
  showed open or blocked when the vacuum stood there), ties broken by the moves' order; the target is kept
  until it is occupied, then the next nearest is taken from there. All zero once no such cell is left.

Why: the vacuum world's explorer (EXP) plans its moves on the map of the cells it has visited, and on a 32x32
map that set is far beyond what |C| hidden states can hold. Its neighbours' "visited" bits are what its next
move mostly depends on; the frontier is where its plan leads (its own rule, on the map the learner rebuilt;
with its order up, down, left, right it is the explorer's plan wherever that plan runs through visited cells).
Measured on development maps (``docs/feature_cpts.md``, "Covered cells" and "The frontier").

The same :class:`CoverageTracker` makes the offline columns (:meth:`FeatureSpec.with_history`, from the
trace's executed actions: what ``lfo eval`` and training read) and the online ones
(:class:`lfo_learner.learning.history.HistoryFilter`, which wraps the filter of the learner node's stepper and
of the closed loop), so both give the same x_t step for step. A step the loader or the stepper drops is seen
by neither, and is not dead-reckoned. Online, two cases start or keep a covered set that differs from the
offline one for the rest of the episode, and the dead reckoning never recovers from them: a node that joins
mid-episode (``late_join="adopt"``) starts with an empty set there, and a step closed on the model's own guess
(a missing command) moves the cell along the guess.

LfODBN's episode cache keys on x_t without them (``Trace.history_columns`` says how many there are).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lfo_learner.data.errors import FeatureSpecError

#: what a ``coverage`` history feature set says per move (the module docstring)
OUTPUTS = ("covered", "frontier")

# A cell (x, y) as one integer, x * _ROW + y offset to be non-negative: the frontier's search hashes integers
# several times faster than tuples. Dead reckoning stays within +-2**19 cells of the start in any episode.
_OFF, _ROW = 1 << 19, 1 << 20
#: cells the forward search for a far target may reach before the distances from the target take over
_FORWARD_CELLS = 48


def _cell_id(cell: tuple[int, int]) -> int:
    return (cell[0] + _OFF) * _ROW + cell[1] + _OFF


def _cell_of(cid: int) -> tuple[int, int]:
    return (cid // _ROW - _OFF, cid % _ROW - _OFF)


@dataclass(frozen=True)
class Coverage:
    """A ``coverage`` history feature set: one binary feature per move action (see the module docstring).

    ``moves`` maps an action name to its displacement (dx, dy) on the grid; ``blocked`` maps a move action to
    (when, unless): message-feature names whose values (non-zero = true) say the move is blocked at this step
    where ``when`` holds and ``unless`` (optional) does not. A move without a ``blocked`` entry is never blocked.
    """

    name: str
    moves: tuple[tuple[str, tuple[int, int]], ...]
    blocked: tuple[tuple[str, str, str | None], ...] = ()
    #: what the features say per move: ``covered`` or ``frontier`` (the module docstring)
    output: str = "covered"

    @property
    def feature_names(self) -> tuple[str, ...]:
        return tuple(f"{self.name}_{a}" for a, _ in self.moves)

    @property
    def cards(self) -> tuple[int, ...]:
        return (2,) * len(self.moves)

    @classmethod
    def from_dict(cls, d: Any) -> Coverage:
        if not isinstance(d, Mapping) or "name" not in d or "coverage" not in d:
            raise FeatureSpecError(f"a history feature needs 'name' and 'coverage': {d!r}")
        name, cov = str(d["name"]), d["coverage"]
        unknown = sorted(map(str, set(d) - {"name", "coverage"}))
        if unknown:
            raise FeatureSpecError(f"history feature {name!r}: unknown keys {', '.join(unknown)}")
        if not isinstance(cov, Mapping) or not isinstance(cov.get("moves"), Mapping) or not cov["moves"]:
            raise FeatureSpecError(f"history feature {name!r}: coverage needs moves: {{ACTION: [dx, dy], ...}}")
        unknown = sorted(map(str, set(cov) - {"moves", "blocked", "output"}))
        if unknown:
            raise FeatureSpecError(f"history feature {name!r}: unknown coverage keys {', '.join(unknown)} "
                                   "(use moves, blocked, output)")
        output = cov.get("output", "covered")
        if output not in OUTPUTS:
            raise FeatureSpecError(f"history feature {name!r}: output must be one of {', '.join(OUTPUTS)}, "
                                   f"got {output!r}")
        moves = []
        for a, delta in cov["moves"].items():
            if (not isinstance(delta, (list, tuple)) or len(delta) != 2
                    or not all(isinstance(v, int) and not isinstance(v, bool) for v in delta)):
                raise FeatureSpecError(f"history feature {name!r}: move {a!r} needs [dx, dy] integers, "
                                       f"got {delta!r}")
            dx, dy = (int(v) for v in delta)
            if (dx, dy) == (0, 0):
                raise FeatureSpecError(f"history feature {name!r}: move {a!r} does not move ([0, 0])")
            moves.append((str(a), (dx, dy)))
        blocked = []
        raw = cov.get("blocked")
        raw = {} if raw is None else raw
        if not isinstance(raw, Mapping):
            raise FeatureSpecError(f"history feature {name!r}: blocked needs {{ACTION: {{when: F, unless: G}}}}")
        names = [a for a, _ in moves]
        for a, rule in raw.items():
            if str(a) not in names:
                raise FeatureSpecError(f"history feature {name!r}: blocked names {a!r}, which is not a move "
                                       f"({', '.join(names)})")
            if not isinstance(rule, Mapping) or "when" not in rule or set(rule) - {"when", "unless"}:
                raise FeatureSpecError(f"history feature {name!r}: blocked {a!r} needs {{when: F, unless: G}}, "
                                       f"got {rule!r}")
            when, unless = str(rule["when"]), None if rule.get("unless") is None else str(rule["unless"])
            if when == unless:
                raise FeatureSpecError(f"history feature {name!r}: blocked {a!r} has when and unless both {when!r}")
            blocked.append((str(a), when, unless))
        return cls(name, tuple(moves), tuple(blocked), str(output))

    def to_dict(self) -> dict[str, Any]:
        cov: dict[str, Any] = {"moves": {a: list(d) for a, d in self.moves}}
        if self.blocked:
            cov["blocked"] = {a: ({"when": w, "unless": u} if u else {"when": w}) for a, w, u in self.blocked}
        if self.output != "covered":
            cov["output"] = self.output
        return {"name": self.name, "coverage": cov}

    def check(self, action_names: Sequence[str], message_features: Sequence[str],
              learned: Sequence[str] = (), learned_actions: bool = False, helpers: Sequence[str] = ()) -> None:
        """Refuse moves that are not actions or name learned actions (k-means clusters, whose names are given
        to clusters when the spec is fitted), and blocked rules naming no message feature of x_t (``helpers``
        are message features left out of x_t: named as such) or one whose bins are learned from the data (its
        values change when the bins are fitted or chosen, after the loader reckoned along them)."""
        if learned_actions:
            raise FeatureSpecError(f"history feature {self.name!r}: moves need actions of a fixed rule, not "
                                   "k-means clusters")
        bad = [a for a, _ in self.moves if a not in action_names]
        if bad:
            raise FeatureSpecError(f"history feature {self.name!r}: moves {bad} are not actions "
                                   f"({', '.join(action_names)})")
        for a, w, u in self.blocked:
            for f in (w, u):
                if f is not None and f in helpers:
                    raise FeatureSpecError(f"history feature {self.name!r}: blocked {a!r} names {f!r}, a helper "
                                           "(left out of x_t): name a feature of x_t, such as a derived one")
                if f is not None and f not in message_features:
                    raise FeatureSpecError(f"history feature {self.name!r}: blocked {a!r} names {f!r}, which is "
                                           "not a message feature")
                if f is not None and f in learned:
                    raise FeatureSpecError(f"history feature {self.name!r}: blocked {a!r} names {f!r}, whose bins "
                                           "are learned (use a threshold, values or fixed edges)")


class CoverageTracker:
    """The dead reckoning of one :class:`Coverage` over one episode (cells relative to the episode's start)."""

    def __init__(self, cov: Coverage, action_names: Sequence[str], message_features: Sequence[str]):
        self.cov = cov  # checked against these names when its spec was loaded (Coverage.check)
        idx = {n: i for i, n in enumerate(message_features)}
        rules = {a: (idx[w], -1 if u is None else idx[u]) for a, w, u in cov.blocked}
        #: per move feature: (dx, dy, when column, unless column); -1: no such rule
        self._moves = tuple((dx, dy, *rules.get(a, (-1, -1))) for a, (dx, dy) in cov.moves)
        #: action index -> position of its move in ``_moves`` (actions that are not moves stay put)
        self._of_action = {action_names.index(a): k for k, (a, _) in enumerate(cov.moves)}
        #: how far past the known cells the frontier's way may run: one move
        self._reach = max(max(abs(dx), abs(dy)) for _a, (dx, dy) in cov.moves)
        self._steps = tuple((k, dx * _ROW + dy) for k, (_a, (dx, dy)) in enumerate(cov.moves))
        self.reset()

    def reset(self) -> None:
        self.pos = (0, 0)
        # cells are integers (:func:`_cell_id`): the frontier's search hashes them at every step
        self._visited = {_cell_id(self.pos)}
        #: per occupied cell, which moves were blocked there (a bit per move), when the vacuum last stood there
        self._blocked: dict[int, int] = {}
        #: cells a move was seen blocked into: a blocked move on a grid means its cell cannot be entered
        self._walls: set[int] = set()
        #: the frontier's target, kept until occupied (None: choose one)
        self.goal: tuple[int, int] | None = None
        #: (min x, min y, max x, max y) of the cells occupied or known to be walls
        self.box = (0, 0, 0, 0)
        self._last: tuple[tuple, tuple[tuple[int, int] | None, int | None]] | None = None
        self._t = 0  # steps updated: what the frontier found at this step is kept for update()
        self._fence_box: tuple[int, int, int, int] | None = None
        self._dist: dict[int, int] = {}
        self._dist_key: tuple | None = None
        self._fence_cells: set[int] = set()

    @property
    def visited(self) -> set[tuple[int, int]]:
        """The cells occupied so far in the episode."""
        return {_cell_of(c) for c in self._visited}

    @property
    def walls(self) -> set[tuple[int, int]]:
        """The cells a move was seen blocked into (output ``frontier``)."""
        return {_cell_of(c) for c in self._walls}

    @property
    def blocked(self) -> dict[tuple[int, int], int]:
        """Per occupied cell, its blocked moves (a bit per move) when last stood there (output ``frontier``)."""
        return {_cell_of(c): bits for c, bits in self._blocked.items()}

    def _is_blocked(self, k: int, x: Sequence[int]) -> bool:
        _dx, _dy, when, unless = self._moves[k]
        return when >= 0 and bool(x[when]) and not (unless >= 0 and x[unless])

    def _target(self, k: int, x: Sequence[int]) -> tuple[int, int]:
        if self._is_blocked(k, x):
            return self.pos
        dx, dy = self._moves[k][:2]
        return (self.pos[0] + dx, self.pos[1] + dy)

    def row(self, x: Sequence[int]) -> tuple[int, ...]:
        """The features at a step with message features ``x``: per move, was its target cell occupied (output
        ``covered``), or is it the first step toward the frontier (output ``frontier``)?"""
        if self.cov.output == "frontier":
            first = self._frontier(x)[1]
            return tuple(int(k == first) for k in range(len(self._moves)))
        return tuple(int(_cell_id(self._target(k, x)) in self._visited) for k in range(len(self._moves)))

    def _blocked_here(self, x: Sequence[int]) -> int:
        return sum(1 << k for k in range(len(self._moves)) if self._is_blocked(k, x))

    def _frontier(self, x: Sequence[int]) -> tuple[tuple[int, int] | None, int | None]:
        """(target, first move toward it) at this step, by breadth-first search over the occupied cells, the
        current one's moves read from ``x``; (None, None) when no cell next to an occupied one is left."""
        key = (self._t, tuple(x))
        if self._last is not None and self._last[0] == key:  # row() then update() of one step: search once
            return self._last[1]
        self._last = (key, self._find(x))
        return self._last[1]

    def _find(self, x: Sequence[int]) -> tuple[tuple[int, int] | None, int | None]:
        here = self._blocked_here(x)
        goal = None if self.goal is None else _cell_id(self.goal)
        if goal is not None and goal not in self._visited and goal not in self._walls:
            found = self._search(here, self.goal)
            if found[0] is not None:
                return found
        return self._search(here, None)  # no target, or it is occupied or cut off now: the nearest cell

    def _search(self, here: int, goal: tuple[int, int] | None) -> tuple[tuple[int, int] | None, int | None]:
        """Breadth-first from the current cell (``here``: its blocked moves). Without ``goal``: through
        occupied cells to the first cell not occupied, the nearest target. With it: the shortest way there,
        through any cell not known to be a wall (a cell not yet occupied is taken to be open on every side,
        as a planner assumes of unknown space) within one move of the box of the cells known so far, which
        keeps the search finite; the first move of that way is the feature.

        Breadth-first with the moves in order finds, of all the shortest ways, the one whose moves come first
        in that order. Cells are integers here (:func:`_cell_id`): the search runs at every step."""
        start = _cell_id(self.pos)
        first = {start: -1}
        queue = [start]
        walls, blocked, steps, visited = self._walls, self._blocked, self._steps, self._visited
        target, fence = (None if goal is None else _cell_id(goal)), self._fence()  # the nearest: never the fence
        for p in queue:
            if target is not None and len(queue) > _FORWARD_CELLS:  # far: distances from the goal, kept
                return self._by_distances(here, goal)
            bits = here if p == start else blocked.get(p, 0)
            fp = first[p]
            for k, d in steps:
                if bits >> k & 1:
                    continue
                q = p + d
                if q in first or q in walls or q in fence:
                    continue
                f = k if fp < 0 else fp
                if target is None:
                    if q not in visited:
                        return _cell_of(q), f
                elif q == target:
                    return goal, f
                if target is not None or q in visited:
                    first[q] = f
                    queue.append(q)
        return None, None

    def _by_distances(self, here: int, goal: tuple[int, int]) -> tuple[tuple[int, int] | None, int | None]:
        """The same first move as the forward search, from every cell's distance to ``goal``.

        A blocked move means its cell cannot be entered (it is in ``walls`` once the step is over), so the way
        runs over cells, not moves: the cells of the box that are not walls, neighbours of each other. The
        forward search's first move is then the first move (in order) whose cell is nearest the goal. The
        distances hold until the goal, the walls or the box change; the current cell's blocked moves whose
        cells are not yet walls (a step not yet over) are walls for this search."""
        start = _cell_id(self.pos)
        new_walls = {start + d for k, d in self._steps if here >> k & 1} - self._walls
        key = (goal, len(self._walls), self.box)
        if new_walls or self._dist_key != key:
            dist = self._distances(_cell_id(goal), self._walls | new_walls)
            if not new_walls:
                self._dist, self._dist_key = dist, key
        else:
            dist = self._dist
        best, move = None, None
        for k, d in self._steps:
            if here >> k & 1:
                continue
            v = dist.get(start + d)
            if v is not None and (best is None or v < best):
                best, move = v, k
        return (goal, move) if move is not None else (None, None)

    def _distances(self, target: int, walls: set[int]) -> dict[int, int]:
        """Breadth-first distances to ``target`` over the box's cells that are not ``walls``."""
        fence = self._fence()
        dist = {target: 0}
        queue = [target]
        for p in queue:
            dp = dist[p] + 1
            for _k, d in self._steps:
                q = p - d
                if q in dist or q in walls or q in fence:
                    continue
                dist[q] = dp
                queue.append(q)
        return dist

    def _fence(self) -> set[int]:
        """The cells just outside the box the frontier's way may use (rebuilt when the box grows)."""
        if self._fence_box != self.box:
            r = self._reach
            x0, y0, x1, y1 = self.box
            x0, y0, x1, y1 = x0 - r, y0 - r, x1 + r, y1 + r
            ring = set()
            for t in range(1, r + 1):
                for xx in range(x0 - t, x1 + t + 1):
                    ring.add(_cell_id((xx, y0 - t)))
                    ring.add(_cell_id((xx, y1 + t)))
                for yy in range(y0 - t, y1 + t + 1):
                    ring.add(_cell_id((x0 - t, yy)))
                    ring.add(_cell_id((x1 + t, yy)))
            self._fence_cells, self._fence_box = ring, self.box
        return self._fence_cells

    def update(self, x: Sequence[int], action: int) -> None:
        """The step's executed ``action`` moves the tracked cell (unless ``x`` shows the move blocked)."""
        if self.cov.output == "frontier":
            self.goal = self._frontier(x)[0]
            bits = self._blocked[_cell_id(self.pos)] = self._blocked_here(x)
            for k, (dx, dy, _w, _u) in enumerate(self._moves):
                if bits >> k & 1:
                    wall = (self.pos[0] + dx, self.pos[1] + dy)
                    self._know(wall)
                    self._walls.add(_cell_id(wall))
        k = self._of_action.get(int(action))
        if k is not None:
            self.pos = self._target(k, x)
            self._visited.add(_cell_id(self.pos))
            self._know(self.pos)
        self._t += 1

    def _know(self, cell: tuple[int, int]) -> None:
        x0, y0, x1, y1 = self.box
        self.box = (min(x0, cell[0]), min(y0, cell[1]), max(x1, cell[0]), max(y1, cell[1]))


class History:
    """Every history feature of a spec over one episode: :meth:`row` for x_t, :meth:`update` with y_t."""

    def __init__(self, features: Sequence[Coverage], action_names: Sequence[str],
                 message_features: Sequence[str]):
        self.n_msg = len(message_features)
        self.trackers = [CoverageTracker(c, action_names, message_features) for c in features]

    def reset(self) -> None:
        for t in self.trackers:
            t.reset()

    def row(self, x: Sequence[int]) -> tuple[int, ...]:
        return tuple(v for t in self.trackers for v in t.row(x))

    def update(self, x: Sequence[int], action: int) -> None:
        for t in self.trackers:
            t.update(x, action)

    def columns(self, x: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(T, k) history columns of an episode's rows ``x`` (message features first) and executed actions."""
        self.reset()
        rows = []
        for xt, a in zip(np.asarray(x)[:, : self.n_msg].tolist(), np.asarray(actions).tolist()):
            rows.append(self.row(xt))
            self.update(xt, a)
        return np.asarray(rows, dtype=np.int64).reshape(len(rows), self.width)

    @property
    def width(self) -> int:
        """How many columns the history features add to x_t."""
        return sum(len(t.cov.cards) for t in self.trackers)


__all__ = ["Coverage", "CoverageTracker", "History"]

"""History features: features of x_t computed from the episode so far, such as the cells already covered.

A history feature is a deterministic function of what the learner has already seen in the episode (the
message features of steps 1..t and the actions of steps 1..t-1). It adds no information to the stream; it
hands the model a memory its hidden states cannot hold. The one kind today is ``coverage``: dead reckoning
on a grid. Each move action has a displacement; a move the step's perception shows blocked leaves the cell
unchanged. The tracker keeps the set of cells occupied so far in the episode. Per move action, its feature
says whether the cell that move leads to (the current cell where the move is blocked) was occupied before.

Why: the vacuum world's explorer (EXP) plans its moves on the map of the cells it has visited, and on a 32x32
map that set is far beyond what |C| hidden states can hold. Its neighbours' "visited" bits are what its next
move mostly depends on. Measured on development maps (``docs/feature_cpts.md``, "Covered cells").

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
        unknown = sorted(map(str, set(cov) - {"moves", "blocked"}))
        if unknown:
            raise FeatureSpecError(f"history feature {name!r}: unknown coverage keys {', '.join(unknown)} "
                                   "(use moves, blocked)")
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
        return cls(name, tuple(moves), tuple(blocked))

    def to_dict(self) -> dict[str, Any]:
        cov: dict[str, Any] = {"moves": {a: list(d) for a, d in self.moves}}
        if self.blocked:
            cov["blocked"] = {a: ({"when": w, "unless": u} if u else {"when": w}) for a, w, u in self.blocked}
        return {"name": self.name, "coverage": cov}

    def check(self, action_names: Sequence[str], message_features: Sequence[str],
              learned: Sequence[str] = (), learned_actions: bool = False) -> None:
        """Refuse moves that are not actions or name learned actions (k-means clusters, whose names are given
        to clusters when the spec is fitted), and blocked rules naming no message feature or one whose bins
        are learned from the data (its values change when the bins are fitted or chosen, after the loader
        reckoned along them)."""
        if learned_actions:
            raise FeatureSpecError(f"history feature {self.name!r}: moves need actions of a fixed rule, not "
                                   "k-means clusters")
        bad = [a for a, _ in self.moves if a not in action_names]
        if bad:
            raise FeatureSpecError(f"history feature {self.name!r}: moves {bad} are not actions "
                                   f"({', '.join(action_names)})")
        for a, w, u in self.blocked:
            for f in (w, u):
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
        self.reset()

    def reset(self) -> None:
        self.pos = (0, 0)
        self.visited = {self.pos}

    def _target(self, k: int, x: Sequence[int]) -> tuple[int, int]:
        dx, dy, when, unless = self._moves[k]
        if when >= 0 and x[when] and not (unless >= 0 and x[unless]):
            return self.pos
        return (self.pos[0] + dx, self.pos[1] + dy)

    def row(self, x: Sequence[int]) -> tuple[int, ...]:
        """The features at a step with message features ``x``: per move, was its target cell occupied?"""
        return tuple(int(self._target(k, x) in self.visited) for k in range(len(self._moves)))

    def update(self, x: Sequence[int], action: int) -> None:
        """The step's executed ``action`` moves the tracked cell (unless ``x`` shows the move blocked)."""
        k = self._of_action.get(int(action))
        if k is not None:
            self.pos = self._target(k, x)
            self.visited.add(self.pos)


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

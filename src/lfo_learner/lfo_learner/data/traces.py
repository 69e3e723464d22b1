"""The training data of every learner: a :class:`Trace` is one episode of (x_t, y_t) pairs.

Pure numpy. Traces come from bags (:mod:`lfo_learner.data.dataset`) or from synthetic generators in tests; the
learner never needs to know which, nor which robot produced them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np


@dataclass
class Trace:
    """One learning trace LT = [(x_1, y_1), ..., (x_n, y_n)].

    ``x`` holds the discrete perception features per step, shape (T, F), values in ``0..x_cards[f]-1``;
    ``y`` the action ids, shape (T,), values in ``0..n_actions-1``. ``oracle_probs`` (T, A) and
    ``expert_state`` (T dicts) are only present when the bag carried the expert's true state: they serve the
    Oracle and analysis, never training.

    ``executed`` (teacher mode) holds the action actually executed at each step when it is not ``y``: then
    ``y`` is the expert's *label* (what it would have done: the emission target) and ``executed`` what
    happened (the transition's previous action, the windows' and the GRU's action inputs). None: the expert
    drove, label and executed action are one (:meth:`executed_actions` gives ``y``).

    ``history_columns``: how many of x's last features are a spec's history features (computed from the
    episode so far, :mod:`lfo_learner.data.history`); LfODBN's episode cache leaves them out of its key.
    """

    x: np.ndarray
    y: np.ndarray
    x_cards: tuple[int, ...]
    n_actions: int
    stamps_ns: np.ndarray | None = None
    feature_names: tuple[str, ...] = ()
    action_names: tuple[str, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)
    oracle_probs: np.ndarray | None = None
    expert_state: list[dict] | None = None
    executed: np.ndarray | None = None
    history_columns: int = 0

    def __post_init__(self) -> None:
        self.x = np.asarray(self.x, dtype=np.int64)
        self.y = np.asarray(self.y, dtype=np.int64)
        if self.x.ndim == 1:
            self.x = self.x[:, None]
        if self.x.ndim != 2 or self.y.ndim != 1 or len(self.x) != len(self.y):
            raise ValueError(f"trace shapes do not match: x {self.x.shape}, y {self.y.shape}")
        self.x_cards = tuple(int(c) for c in self.x_cards)
        if self.x.shape[1] != len(self.x_cards):
            raise ValueError(f"x has {self.x.shape[1]} features but x_cards has {len(self.x_cards)}")
        self.history_columns = int(self.history_columns)
        if not 0 <= self.history_columns <= len(self.x_cards):
            raise ValueError(f"history_columns {self.history_columns} is not within 0..{len(self.x_cards)}")
        if len(self.x) and ((self.x < 0).any() or (self.x >= np.asarray(self.x_cards)).any()):
            raise ValueError("x holds values outside 0..x_cards-1")
        if len(self.y) and ((self.y < 0).any() or (self.y >= self.n_actions).any()):
            raise ValueError(f"y holds values outside 0..{self.n_actions - 1}")
        if self.stamps_ns is not None:
            self.stamps_ns = np.asarray(self.stamps_ns, dtype=np.int64)
        if self.executed is not None:
            self.executed = np.asarray(self.executed, dtype=np.int64)
            if self.executed.shape != self.y.shape:
                raise ValueError(f"executed actions {self.executed.shape} do not match the labels {self.y.shape}")
            if len(self.executed) and ((self.executed < 0).any() or (self.executed >= self.n_actions).any()):
                raise ValueError(f"executed holds values outside 0..{self.n_actions - 1}")

    def executed_actions(self) -> np.ndarray:
        """The actions that happened: ``executed`` in teacher-mode traces, else the labels ``y`` themselves."""
        return self.y if self.executed is None else self.executed

    def __len__(self) -> int:
        return len(self.y)

    @property
    def n_x(self) -> int:
        """Number of joint perception values (product of the feature cardinalities)."""
        return int(np.prod(self.x_cards)) if self.x_cards else 1

    def x_index(self) -> np.ndarray:
        """Joint perception value per step, mixed radix with feature 0 most significant, shape (T,)."""
        return encode_x(self.x, self.x_cards)


#: The largest joint perception space a 64-bit index holds with room for the models' context keys (the joint
#: value times up to 1024 previous-action groups, see LfODBN's transition keys).
MAX_JOINT_VALUES = 2**62 // 1024


def joint_size(x_cards: Sequence[int]) -> int:
    """How many joint perception values the features span (exact, a Python int)."""
    n = 1
    for card in x_cards:
        n *= int(card)
    return n


def encode_x(x: np.ndarray, x_cards: Sequence[int]) -> np.ndarray:
    """Mixed-radix index of feature rows (feature 0 most significant); works on (F,) or (T, F).

    Refuses (:class:`~lfo_learner.data.errors.JointIndexError`) feature spaces whose joint index would not fit
    a 64-bit integer, instead of an index that silently wraps around (a model that could never load again).
    """
    if joint_size(x_cards) > MAX_JOINT_VALUES:
        from lfo_learner.data.errors import JointIndexError

        raise JointIndexError(
            f"the perception's {len(x_cards)} features span {joint_size(x_cards):.3g} joint values, more than a "
            f"64-bit context index holds ({MAX_JOINT_VALUES:.3g}): use fewer or coarser features in the spec")
    x = np.asarray(x, dtype=np.int64)
    idx = np.zeros(x.shape[:-1], dtype=np.int64)
    for f, card in enumerate(x_cards):
        idx = idx * int(card) + x[..., f]
    return idx


def check_compatible(traces: Sequence[Trace]) -> tuple[tuple[int, ...], int]:
    """(x_cards, n_actions) shared by all traces; ValueError naming the first trace that differs."""
    if not traces:
        raise ValueError("no traces given")
    cards, n_act = traces[0].x_cards, traces[0].n_actions
    for i, tr in enumerate(traces):
        if tr.x_cards != cards or tr.n_actions != n_act:
            raise ValueError(
                f"trace {i} has features {tr.x_cards} / {tr.n_actions} actions, trace 0 has {cards} / {n_act}"
            )
    return cards, n_act

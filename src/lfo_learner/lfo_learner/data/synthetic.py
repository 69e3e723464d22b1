"""Traces sampled from a known LfODBN (or IOHMM): ground truth for the EM tests and for demos.

Why: on the vacuum world nobody knows the "true" CPTs, so whether EM finds the right parameters can only
be checked on data whose generating distribution is known. The perception X follows a simple sticky
Markov chain (it is exogenous to the model, which never predicts it), the hidden state and the action
follow the LfODBN factorisation exactly::

    C_1 ~ start;  C_t ~ trans[C_{t-1}, x_t, y_{t-1}];  Y_t ~ emit[C_t, x_t]

Dense parameter layout (the same as :meth:`lfo_learner.models.dbn.DBNModel.from_params`): ``trans`` is
(K, n_x, G, K) with G = n_actions (LfODBN) or 1 (IOHMM), ``emit`` is (K, n_x, A).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from lfo_learner.data.traces import Trace

__all__ = ["DBNParams", "random_dbn_params", "sample_traces"]


@dataclass
class DBNParams:
    """Known CPTs of an LfODBN / IOHMM."""

    start: np.ndarray  # (K,)
    trans: np.ndarray  # (K, n_x, G, K): p(C_t | C_{t-1}, x_t, y_{t-1}); G = 1 means no action feedback
    emit: np.ndarray  # (K, n_x, A): p(Y_t | C_t, x_t)

    @property
    def n_states(self) -> int:
        return int(self.start.shape[0])

    @property
    def n_x(self) -> int:
        return int(self.emit.shape[1])

    @property
    def n_actions(self) -> int:
        return int(self.emit.shape[2])

    @property
    def action_feedback(self) -> bool:
        return self.trans.shape[2] > 1

    def as_iohmm(self) -> DBNParams:
        """The IOHMM that :func:`sample_traces` with ``action_feedback=False`` draws from (y_{t-1} := 0)."""
        return DBNParams(self.start.copy(), self.trans[:, :, :1, :].copy(), self.emit.copy())

    def model(self, x_cards: Sequence[int] | None = None):
        """The true model as a fitted :class:`~lfo_learner.models.dbn.DBNModel` (or IOHMM)."""
        from lfo_learner.models.dbn import IOHMM, DBNModel

        cards = tuple(x_cards) if x_cards is not None else (self.n_x,)
        if self.action_feedback:
            return DBNModel.from_params(self.start, self.trans, self.emit, cards)
        return IOHMM.from_params(self.start, self.trans, self.emit, cards)


def _rows(rng: np.random.Generator, shape: tuple[int, ...], n: int, peaked: bool) -> np.ndarray:
    """Random distributions over the last axis (size n): peaked = 0.85 on one random value + 0.15 Dirichlet."""
    noise = rng.dirichlet(np.ones(n), size=shape)
    if not peaked:
        return noise
    hot = np.eye(n)[rng.integers(0, n, size=shape)]
    return 0.85 * hot + 0.15 * noise


def random_dbn_params(
    n_x: int,
    n_states: int,
    n_actions: int,
    rng: np.random.Generator,
    peaked: bool = True,
    action_feedback: bool = True,
) -> DBNParams:
    """Random CPTs; ``peaked`` rows put 85 %+ on one value, so the hidden state matters and is learnable."""
    G = n_actions if action_feedback else 1
    start = rng.dirichlet(np.ones(n_states))
    trans = _rows(rng, (n_states, n_x, G), n_states, peaked)
    emit = _rows(rng, (n_states, n_x), n_actions, peaked)
    return DBNParams(start=start, trans=trans, emit=emit)


def sample_traces(
    params: DBNParams,
    n_traces: int,
    T: int,
    rng: np.random.Generator,
    action_feedback: bool = True,
    x_stay: float = 0.7,
    x_cards: Sequence[int] | None = None,
) -> list[Trace]:
    """Draw ``n_traces`` episodes of ``T`` steps.

    x: x_1 uniform, then x_t = x_{t-1} with probability ``x_stay``, else uniform. With ``action_feedback``
    False the transition ignores y_{t-1} (uses group 0, see :meth:`DBNParams.as_iohmm`). ``x_cards``
    splits the joint perception into features (product must be n_x; default one feature). The hidden path
    is kept in ``meta["hidden_states"]`` (analysis only).
    """
    K, n_x, A = params.n_states, params.n_x, params.n_actions
    cards = tuple(int(c) for c in x_cards) if x_cards is not None else (n_x,)
    if int(np.prod(cards)) != n_x:
        raise ValueError(f"x_cards {cards} do not multiply to n_x = {n_x}")
    if action_feedback and not params.action_feedback:
        raise ValueError("these parameters have no action feedback (G = 1)")
    cum_start = np.cumsum(params.start)
    cum_trans = np.cumsum(params.trans, axis=-1)
    cum_emit = np.cumsum(params.emit, axis=-1)
    out = []
    for _ in range(n_traces):
        u = rng.random((T, 3))
        xs = np.empty(T, dtype=np.int64)
        cs = np.empty(T, dtype=np.int64)
        ys = np.empty(T, dtype=np.int64)
        x_jump = rng.integers(0, n_x, size=T)
        for t in range(T):
            xs[t] = x_jump[t] if t == 0 or u[t, 0] >= x_stay else xs[t - 1]
            if t == 0:
                row = cum_start
            else:
                g = ys[t - 1] if action_feedback else 0
                row = cum_trans[cs[t - 1], xs[t], g]
            cs[t] = min(int(np.searchsorted(row, u[t, 1] * row[-1], side="right")), K - 1)
            erow = cum_emit[cs[t], xs[t]]
            ys[t] = min(int(np.searchsorted(erow, u[t, 2] * erow[-1], side="right")), A - 1)
        x = np.stack(np.unravel_index(xs, cards), axis=1) if len(cards) > 1 else xs[:, None]
        out.append(Trace(x=x, y=ys, x_cards=cards, n_actions=A, meta={"hidden_states": cs.tolist()}))
    return out

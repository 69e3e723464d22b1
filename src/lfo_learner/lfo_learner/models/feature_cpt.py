"""Log-linear CPTs over the perception's features: the M-step and the rows of the feature-based DBN.

Why features: a table indexed by the *joint* perception value learns nothing about a perception it has not
seen (13 % of the steps on a held-out 32x32 map; nearly all of a robot's 6 561 scan values), and a row with
few counts is pulled to a back-off that ignores the perception altogether ("right is blocked" is forgotten
exactly where it matters). Here every row is a multinomial logistic function of the features::

    p(o | row r, context n) = softmax_o( W[g_n, r, o] . phi(x_n) + U[n, r, o] )

* emission:   rows r = hidden state c, outputs o = action, one group (g = 0), context n = the perception x;
* transition: rows r = previous state i, outputs o = next state j, group g = y_{t-1} (LfODBN; IOHMM: one
  group), context n = (x, y_{t-1}).

With ``shared``, every row also carries a part common to all rows of its group, ``S[g, o] . phi(x)``, added
to its own: ``W[g, r, o] + S[g, o]``. Why: a rule of the perception that holds whatever the hidden state ("dirt
ahead on the left: go left") is then learned from every state's steps, and applies in a state that never met
that perception in training, which is what a learner meets when *it* drives (its own slips lead it to
(state, perception) pairs the expert never visits). Both parts have the L2 penalty ``l2``; the rows are the
sum, so the stored weights (:meth:`LogLinearCPT.folded`) keep the file layout and the filter unchanged.
A row may also keep only its constant column (``m_step(row_features=False)``): a bias per state and output,
so every feature's effect is the shared one, ``softmax_o(b[r, o] + S[o] . phi(x) + U)``. Why: a rule such as
"a blocked move is never taken" is then learned once for every state, and a state's own evidence decides
only which open move it prefers, which is what a straight-line driver's memory is.

``phi(x)`` is a constant plus a one-hot column per feature value (and, with ``pairs``, one per value pair
of two features). ``U`` is an optional per-context residual for the contexts present in training (None =
pure features): with its own, stronger L2 penalty it lets a well-observed context keep its own row (as the
tabular CPT does) while an unseen one gets the feature row (U = 0), so "unseen" needs no nearest-neighbour
guess. The penalty is Gaussian (L2): ``l2 / 2 * |W|^2 + l2_context / 2 * |U|^2``.

M-step: the E-step's expected counts per observed context, ``cnt[n, r, o]``, are sufficient statistics, so
the M-step is a weighted multinomial logistic regression per row group,

    Q(W, U) = sum_{n, r, o} cnt[n, r, o] log p(o | r, n) - penalty,

fitted by L-BFGS warm-started at the current parameters. Q is concave, and the step is *accepted only if it
does not decrease Q* (:func:`m_step`), so EM is a generalised EM: the penalised log-likelihood
log p(y | x) - penalty never decreases (:mod:`lfo_learner.models.dbn` records it and the tests check it).
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from typing import Sequence

import numpy as np

__all__ = ["design", "LogLinearCPT", "m_step", "objective", "rows"]


def design(x: np.ndarray, x_cards: Sequence[int], pairs: bool = False) -> np.ndarray:
    """phi(x) for joint perception values ``x`` (n,): (n, D) with a constant, per-feature one-hots and, with
    ``pairs``, one-hots of every pair of features (D = 1 + sum cards [+ sum_{i<j} card_i card_j])."""
    cards = [int(c) for c in x_cards]
    x = np.asarray(x, dtype=np.int64).reshape(-1)
    f = np.array(np.unravel_index(x, cards)).T if len(x) else np.zeros((0, len(cards)), dtype=np.int64)
    cols = [np.ones((len(x), 1))]
    for i, c in enumerate(cards):
        cols.append(np.eye(c)[f[:, i]])
    if pairs:
        for i, j in combinations(range(len(cards)), 2):
            cols.append(np.eye(cards[i] * cards[j])[f[:, i] * cards[j] + f[:, j]])
    return np.ascontiguousarray(np.concatenate(cols, axis=1))


def design_width(x_cards: Sequence[int], pairs: bool = False) -> int:
    cards = [int(c) for c in x_cards]
    d = 1 + sum(cards)
    if pairs:
        d += sum(cards[i] * cards[j] for i, j in combinations(range(len(cards)), 2))
    return d


@dataclass
class LogLinearCPT:
    """Parameters of one family of log-linear rows: ``W`` (G, R, n_out, D), ``U`` (n_ctx, R, n_out) or None,
    and ``S`` (G, n_out, D), the part shared by the rows of a group, or None."""

    W: np.ndarray
    U: np.ndarray | None
    S: np.ndarray | None = None

    @classmethod
    def zeros(cls, G: int, R: int, n_out: int, D: int, n_ctx: int, residual: bool,
              shared: bool = False) -> LogLinearCPT:
        return cls(np.zeros((G, R, n_out, D)), np.zeros((n_ctx, R, n_out)) if residual else None,
                   np.zeros((G, n_out, D)) if shared else None)

    def copy(self) -> LogLinearCPT:
        return LogLinearCPT(self.W.copy(), None if self.U is None else self.U.copy(),
                            None if self.S is None else self.S.copy())

    def folded(self) -> np.ndarray:
        """Each row's feature weights, its own part plus the shared one: (G, R, n_out, D)."""
        return self.W.copy() if self.S is None else self.W + self.S[:, None]


def _logits(W: np.ndarray, U: np.ndarray | None, phi: np.ndarray, groups: list[np.ndarray]) -> np.ndarray:
    """Logits (n, R, n_out) of rows with feature weights ``W`` (the folded ones, :meth:`LogLinearCPT.folded`)."""
    G, R, n_out, D = W.shape
    out = np.empty((len(phi), R * n_out))
    for g, idx in enumerate(groups):
        if len(idx):
            out[idx] = phi[idx] @ W[g].reshape(R * n_out, D).T
    if U is not None:
        out += U.reshape(len(phi), R * n_out)
    return out.reshape(len(phi), R, n_out)


def _log_softmax(z: np.ndarray) -> np.ndarray:
    """log softmax over the last axis.

    Why the transposed copy: numpy reduces a short last axis (5 actions) several times slower than it
    combines whole slices, and the M-step's objective does this at every L-BFGS evaluation. With the outputs
    first, the maximum and the sum are element-wise over contiguous slices, in the same order: a maximum is
    exact, and numpy's pairwise summation adds fewer than 8 terms in a plain loop from the first, as the
    slice-wise sum does. So the result is bit for bit numpy's; longer rows (16 next states), where numpy's
    order differs, take the plain path. ``tests/test_feature_cpt.py`` holds both to the plain formula."""
    k = z.shape[-1]
    if not 0 < k < 8:
        z = z - z.max(axis=-1, keepdims=True)
        return z - np.log(np.exp(z).sum(axis=-1, keepdims=True))
    d = z.ndim
    zt = z.transpose((d - 1, *range(d - 1))).copy()
    zt -= zt.max(axis=0)
    zt -= np.log(np.exp(zt).sum(axis=0))
    return zt.transpose((*range(1, d), 0)).copy()


def _sum_rows(a: np.ndarray) -> np.ndarray:
    """``a.sum(axis=1)`` of an (n, R, n_out) array, bit for bit, over a copy with the rows first.

    numpy adds a middle axis slice by slice in order when the last axis is the inner loop, as it adds the
    first axis of the copy, which it does twice as fast. A single output makes the middle axis numpy's inner
    loop (pairwise, another order), so that case stays with numpy (``tests/test_feature_cpt.py``)."""
    if a.shape[2] < 2:
        return a.sum(axis=1)
    return a.transpose(1, 0, 2).copy().sum(axis=0)


def _group_index(group: np.ndarray, G: int) -> list[np.ndarray]:
    return [np.nonzero(group == g)[0] for g in range(G)]


def rows(cpt: LogLinearCPT, phi: np.ndarray, group: np.ndarray, with_residual: bool = True) -> np.ndarray:
    """p(o | r, n) for contexts with design ``phi`` (n, D) and groups ``group`` (n,): (n, R, n_out).

    ``with_residual=False`` gives the feature rows alone (what an unseen context gets)."""
    G = cpt.W.shape[0]
    U = cpt.U if with_residual else None
    return np.exp(_log_softmax(_logits(cpt.folded(), U, phi, _group_index(np.asarray(group), G))))


def penalty(cpt: LogLinearCPT, l2: float, l2_context: float) -> float:
    """The log prior: -(l2 / 2) (|W|^2 + |S|^2) - (l2_context / 2) |U|^2."""
    pen = -0.5 * float(l2) * float(np.sum(cpt.W**2))
    if cpt.S is not None:
        pen -= 0.5 * float(l2) * float(np.sum(cpt.S**2))
    if cpt.U is not None:
        pen -= 0.5 * float(l2_context) * float(np.sum(cpt.U**2))
    return pen


def objective(cpt: LogLinearCPT, cnt: np.ndarray, phi: np.ndarray, group: np.ndarray, l2: float,
              l2_context: float) -> float:
    """Q = sum cnt * log p + penalty (what the M-step maximises)."""
    G = cpt.W.shape[0]
    logp = _log_softmax(_logits(cpt.folded(), cpt.U, phi, _group_index(np.asarray(group), G)))
    return float(np.sum(cnt * logp)) + penalty(cpt, l2, l2_context)


def _expand(phi: np.ndarray, group: np.ndarray, G: int) -> np.ndarray:
    """(n, G * D) design with context n's phi in the block of its group: every group's logits in one matmul."""
    n, D = phi.shape
    out = np.zeros((n, G * D))
    cols = np.asarray(group, dtype=np.int64)[:, None] * D + np.arange(D)[None, :]
    np.put_along_axis(out, cols, phi, axis=1)
    return out


def _lbfgs(fun, x0: np.ndarray, maxiter: int, memory: int = 8, gtol: float = 1e-6) -> tuple[np.ndarray, float]:
    """Minimise a smooth convex ``fun(x) -> (f, grad)`` by L-BFGS with Armijo backtracking from ``x0``.

    Why our own: scipy's L-BFGS-B spends ~10 ms of bookkeeping per iteration on 40 000 variables, ten times
    the cost of our objective; the two-loop recursion in numpy costs microseconds. Every accepted step
    strictly decreases f, so the result is never worse than ``x0``."""
    x = x0
    f, g = fun(x)
    S: list[np.ndarray] = []
    Y: list[np.ndarray] = []
    for _k in range(int(maxiter)):
        gmax = float(np.abs(g).max()) if len(g) else 0.0
        if gmax < gtol:
            break
        q = g.copy()
        alphas = []
        for s_, y_ in zip(reversed(S), reversed(Y)):
            a = float(s_ @ q) / float(y_ @ s_)
            alphas.append(a)
            q -= a * y_
        if S:
            q *= float(S[-1] @ Y[-1]) / float(Y[-1] @ Y[-1])
        else:
            q /= max(gmax, 1.0)
        for (s_, y_), a in zip(zip(S, Y), reversed(alphas)):
            b = float(y_ @ q) / float(y_ @ s_)
            q += (a - b) * s_
        d = -q
        slope = float(g @ d)
        if not slope < 0:
            d, slope = -g / max(gmax, 1.0), -float(g @ g) / max(gmax, 1.0)
        step, accepted = 1.0, False
        for _ls in range(20):
            xn = x + step * d
            fn, gn = fun(xn)
            if np.isfinite(fn) and fn <= f + 1e-4 * step * slope:
                accepted = True
                break
            step *= 0.5
        if not accepted:
            break
        s_, y_ = xn - x, gn - g
        if float(s_ @ y_) > 1e-12:
            S.append(s_)
            Y.append(y_)
            if len(S) > memory:
                S.pop(0)
                Y.pop(0)
        x, f, g = xn, fn, gn
    return x, f


def m_step(cpt: LogLinearCPT, cnt: np.ndarray, phi: np.ndarray, group: np.ndarray, l2: float,
           l2_context: float, maxiter: int = 20, row_features: bool = True) -> tuple[LogLinearCPT, float]:
    """Weighted penalised multinomial logistic regression of every row on the expected counts.

    ``cnt`` (n_ctx, R, n_out) are expected counts per context, ``phi`` (n_ctx, D) the contexts' designs, ``group``
    (n_ctx,) their row groups. L-BFGS warm-started at ``cpt``; a step is taken only if it increases Q, so the
    result never has a lower Q than ``cpt`` (generalised EM). Returns (parameters, Q).

    ``row_features=False`` (needs the shared part): each row's own weights are its constant column alone, a
    bias per row and output; the features act through ``S`` (and the residual ``U``) only. Those columns of
    ``W`` must be zero on entry (every fit starts from :meth:`LogLinearCPT.zeros`) and their gradient is
    masked, so L-BFGS never moves them: the same concave Q over a subspace, still never decreased."""
    G, R, n_out, D = cpt.W.shape
    if not row_features:
        if cpt.S is None:
            raise ValueError("row_features=False needs the shared part (S): the rows would ignore the features")
        if np.any(cpt.W[..., 1:]):
            raise ValueError("row_features=False: the rows' feature weights must start at zero")
        keep = np.zeros((R * n_out, G, D))
        keep[:, :, 0] = 1.0
        keep = keep.reshape(R * n_out, G * D)
    n = len(phi)
    X = _expand(phi, group, G)  # (n, G D)
    cnt = np.asarray(cnt, dtype=np.float64)
    # Each row's total, repeated over its outputs: a contiguous factor multiplies faster than a broadcast one.
    tot = np.broadcast_to(cnt.sum(axis=-1, keepdims=True), cnt.shape).copy()
    nW = G * R * n_out * D
    has_s = cpt.S is not None
    nS = G * n_out * D if has_s else 0
    has_u = cpt.U is not None
    l2, l2c = float(l2), float(l2_context)

    def fun(v: np.ndarray) -> tuple[float, np.ndarray]:
        Wf = v[:nW].reshape(R * n_out, G * D)
        z = X @ Wf.T  # (n, R n_out)
        f = -0.5 * l2 * float(Wf.ravel() @ Wf.ravel())
        if has_s:
            Sf = v[nW:nW + nS].reshape(n_out, G * D)
            z = z + np.tile(X @ Sf.T, R)  # the shared part, in every row's block (tiled: not broadcast)
            f -= 0.5 * l2 * float(Sf.ravel() @ Sf.ravel())
        if has_u:
            U = v[nW + nS:].reshape(n, R * n_out)
            z = z + U
            f -= 0.5 * l2c * float(U.ravel() @ U.ravel())
        logp = _log_softmax(z.reshape(n, R, n_out))
        f += float(np.sum(cnt * logp))
        res = (cnt - tot * np.exp(logp)).reshape(n, R * n_out)  # d Q / d logits
        gW = res.T @ X - l2 * Wf
        grads = [(gW if row_features else gW * keep).reshape(-1)]
        if has_s:
            grads.append((_sum_rows(res.reshape(n, R, n_out)).T @ X - l2 * Sf).reshape(-1))
        if has_u:
            grads.append((res - l2c * U).reshape(-1))
        return -f, -np.concatenate(grads)

    parts = [cpt.W.transpose(1, 2, 0, 3).reshape(-1)]
    if has_s:
        parts.append(cpt.S.transpose(1, 0, 2).reshape(-1))
    if has_u:
        parts.append(cpt.U.reshape(-1))
    v, fv = _lbfgs(fun, np.concatenate(parts), maxiter)
    W = v[:nW].reshape(R, n_out, G, D).transpose(2, 0, 1, 3).copy()
    S = v[nW:nW + nS].reshape(n_out, G, D).transpose(1, 0, 2).copy() if has_s else None
    U = v[nW + nS:].reshape(n, R, n_out).copy() if has_u else None
    return LogLinearCPT(W, U, S), -float(fv)

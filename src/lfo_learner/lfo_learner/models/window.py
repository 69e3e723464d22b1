"""Assumptions 1 and 2 of the paper as tabular Bayesian networks: BN = p(Y_t | X_t), BNk = p(Y_t | X_t, O_<t).

Also home of the input encodings of a time window (:func:`feature_bits`, :func:`window_features`) that
NN/NNk and the GRU feed their networks, and of :class:`WindowFilter`, the online window BNk and NNk share.
(The estimator base, the trace bookkeeping and the validators every model uses are in
:mod:`lfo_learner.models.base`.)

Smoothing and back-off (why: a leave-one-map-out test trace shows perception/action combinations that
the six training traces never did, and a raw count table would predict 0/0 there). The context of BNk,
(X_t, O_{t-1}, ..., O_{t-k+1}) with O = (X, Y) and X as its joint value :meth:`Trace.x_index`, is read as a
sequence of elements e_1, ..., e_L (L = 2k - 1) in *back-off order*; level l conditions on e_1..e_l, so
level L is the paper's full context and the last elements are the first to be dropped. Each level is a
Dirichlet posterior whose prior mean is the level below (hierarchical Dirichlet / "interpolated" smoothing)::

    p_0(y)        = (n(y) + alpha / A) / (N + alpha)
    p_l(y | c_l)  = (n(c_l, y) + alpha * p_{l-1}(y | c_{l-1})) / (n(c_l) + alpha)

so a context seen often is trusted, a rare one is shrunk toward the shorter context, and an unseen one
(n(c_l) = 0) *is* the shorter context's estimate. BN (k = 1) is the single level x_t shrunk toward p(Y).
One alpha serves every level; by default (``alpha="auto"``) it is chosen from :data:`ALPHA_GRID` by
leave-one-trace-out log-likelihood on the training traces, since how far counts from other maps can be
trusted depends on the expert and the maps (leave-one-map-out on lfo_sim's explorer, BNk2 scores 42-81 %
over fixed alphas 0.1..100, and which alpha wins changes with the seed).

Back-off orders (``backoff``):

* ``"action_first"`` (default): y_{t-1}, x_t, x_{t-1}, y_{t-2}, x_{t-2}, ... The previous action is kept
  longest. Why: a test map shows perceptions in new combinations, while "what did the expert just do" carries
  over between maps; e.g. the explorer stands still for good once the room is explored, at a spot whose
  perception the training maps only show with moves, and p(y | y_{t-1} = stand) knows it.
* ``"perception_first"``: x_t, y_{t-1}, x_{t-1}, y_{t-2}, ... (BN -> BNk, the current perception kept
  longest).

Episode start: at step t (0-based) only t past observations exist, so the prediction uses the longest
prefix e_1..e_l whose elements exist (level l is trained on exactly the steps where it exists). When not even
e_1 exists (t = 0 with ``action_first``) the prediction is the BN one, p(y | x_t) shrunk toward p(Y), from a
table over all steps (``keys_0`` / ``counts_0``).
"""

from __future__ import annotations

import time
from collections import deque
from typing import Any, Sequence

import numpy as np
from sklearn.base import clone

from lfo_learner.data.traces import Trace, encode_x
from lfo_learner.errors import ModelConfigError, TraceMismatchError
from lfo_learner.models.base import (
    Filter,
    Model,
    Progress,
    TraceModelMixin,
    check_positive_float,
    check_positive_int,
)
from lfo_learner.models.tables import lookup

#: Context keys are int64 mixed-radix numbers; times n_actions they must stay below this.
_KEY_LIMIT = 2**62


# --- input encodings of the networks -----------------------------------------------------------------------
def feature_width(x_cards: Sequence[int]) -> int:
    """Width of :func:`feature_bits`: 1 per binary feature, ``card`` per other feature (one-hot)."""
    return int(sum(1 if c <= 2 else c for c in x_cards))


def feature_bits(x: np.ndarray, x_cards: Sequence[int]) -> np.ndarray:
    """Network input for perceptions x (T, F): binary features as 0/1, wider ones one-hot; (T, D) float64."""
    x = np.asarray(x, dtype=np.int64)
    if x.ndim == 1:
        x = x[None, :]
    cols = []
    for f, card in enumerate(x_cards):
        if card <= 2:
            cols.append(x[:, f : f + 1].astype(np.float64))
        else:
            cols.append(np.eye(card)[x[:, f]])
    return np.concatenate(cols, axis=1) if cols else np.zeros((len(x), 0))


def window_width(x_cards: Sequence[int], n_actions: int, k: int) -> int:
    """Width of :func:`window_features` for window length k."""
    return feature_width(x_cards) + (k - 1) * (feature_width(x_cards) + n_actions)


def window_features(x: np.ndarray, y: np.ndarray, x_cards: Sequence[int], n_actions: int, k: int) -> np.ndarray:
    """NNk input per step: bits of x_t, then for lag 1..k-1 the bits of x_{t-lag} and one-hot y_{t-lag}.

    Lags before the episode start are all zeros (the one-hot action block then reads "no action").
    """
    bits = feature_bits(x, x_cards)
    y = np.asarray(y, dtype=np.int64)
    T = len(bits)
    onehot = np.eye(n_actions)[y] if T else np.zeros((0, n_actions))
    blocks = [bits]
    for lag in range(1, k):
        bx = np.zeros_like(bits)
        by = np.zeros_like(onehot)
        if lag < T:
            bx[lag:] = bits[:-lag]
            by[lag:] = onehot[:-lag]
        blocks += [bx, by]
    return np.concatenate(blocks, axis=1)


# --- tabular BN / BNk --------------------------------------------------------------------------------------
BACKOFF_ORDERS: tuple[str, ...] = ("action_first", "perception_first")
#: Candidates of ``alpha="auto"``.
ALPHA_GRID: tuple[float, ...] = (0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0)


def context_elements(k: int, backoff: str = "action_first") -> list[tuple[bool, int]]:
    """(is_action, lag) of the context elements e_1..e_{2k-1} in back-off order (see the module docstring)."""
    if k == 1:
        return [(False, 0)]
    if backoff == "perception_first":
        out = [(False, 0)]
        for lag in range(1, k):
            out += [(True, lag), (False, lag)]
        return out
    out = [(True, 1), (False, 0), (False, 1)]
    for lag in range(2, k):
        out += [(True, lag), (False, lag)]
    return out


class WindowFilter(Filter):
    """Online filter of a time-window model (BNk, NNk): keeps the last k-1 observations of the episode.

    Subclasses implement :meth:`predict`, which sets ``_x`` (the current perception in the model's own
    form); :meth:`update` then pushes (``_x``, y) into the window.
    """

    def __init__(self, model: Any) -> None:
        self._m = model
        self._past: deque[tuple[Any, int]] = deque(maxlen=max(model.k - 1, 1))
        self._x: Any = None

    def reset(self) -> None:
        self._past.clear()
        self._x = None

    def update(self, y: int) -> None:
        if self._x is None:
            raise RuntimeError("update() called before predict() for this step")
        if not 0 <= int(y) < self._m.n_actions_:
            raise TraceMismatchError(f"action {y} outside 0..{self._m.n_actions_ - 1}")
        if self._m.k > 1:
            self._past.append((self._x, int(y)))
        self._x = None


class BNkFilter(WindowFilter):
    """Online BNk: the window holds joint perception indices."""

    def predict(self, x: np.ndarray) -> np.ndarray:
        m = self._m
        xi = int(encode_x(m._check_x(x), m.x_cards_))
        self._x = xi
        elems = []
        for is_action, lag in m._elements():
            if lag > len(self._past):
                break  # before the episode start: use the shorter context
            if lag == 0:
                elems.append(xi)
            else:
                px, py = self._past[-lag]
                elems.append(py if is_action else px)
        return m._chain_one(xi, elems)


class BNkModel(TraceModelMixin, Model):
    """p(Y_t | X_t, O_{t-1}, ..., O_{t-k+1}), tabular over the joint context, with Dirichlet back-off.

    Parameters
    ----------
    k:
        Window length (1 = BN). The paper's BNk2 is k = 2.
    alpha:
        Dirichlet concentration of every level (pseudo-counts given to the shorter context), > 0; or
        ``"auto"``: the value of :data:`ALPHA_GRID` with the best leave-one-trace-out log-likelihood on the
        training traces (each held-out trace plays the unseen map; needs >= 2 traces).
    backoff:
        Order in which context elements are dropped: ``"action_first"`` or ``"perception_first"``.

    Fitted: ``alpha_`` (the concentration used), ``alpha_scores_`` ({alpha: held-out mean log-likelihood},
    only for ``"auto"``), ``prior_counts_`` (A,); per level l = 1..2k-1 ``keys_[l-1]`` (sorted observed context
    keys) and ``counts_[l-1]`` (n_contexts, A) action counts; ``start_keys_`` / ``start_counts_`` (the x_t table used
    when e_1 does not exist yet; None when e_1 = x_t).
    """

    kind = "bnk"
    _fitted_attributes = ("x_cards_", "n_actions_", "counts_", "alpha_")

    def __init__(self, k: int = 2, alpha: float | str = "auto", backoff: str = "action_first") -> None:
        self.k = k
        self.alpha = alpha
        self.backoff = backoff

    # --- config --------------------------------------------------------------------------------------------
    def _validate(self) -> None:
        check_positive_int("k", self.k)
        if self.alpha != "auto":
            check_positive_float("alpha", self.alpha)
        if self.backoff not in BACKOFF_ORDERS:
            raise ModelConfigError(f"backoff must be one of {BACKOFF_ORDERS}, got {self.backoff!r}")

    @property
    def n_levels(self) -> int:
        """Number of back-off levels above the prior: 2k - 1."""
        return 2 * int(self.k) - 1

    def _elements(self) -> list[tuple[bool, int]]:
        return context_elements(int(self.k), self.backoff)

    def _needs_start_table(self) -> bool:
        return self._elements()[0][1] > 0

    def _n_x(self) -> int:
        return int(np.prod(self.x_cards_)) if self.x_cards_ else 1

    def _strides(self) -> list[int]:
        strides, s = [], 1
        for is_action, _ in self._elements():
            strides.append(s)
            s *= self.n_actions_ if is_action else self._n_x()
        if s * self.n_actions_ >= _KEY_LIMIT:
            raise ModelConfigError(
                f"k={self.k} is too long for {len(self.x_cards_)} features: the joint context has {s} values; "
                "use a smaller k (or lfodbn, which keeps memory in a hidden state)"
            )
        return strides

    # --- fit -----------------------------------------------------------------------------------------------
    def _trace_keys(self, trace: Trace) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per level: (step indices where the level's context exists, their context keys)."""
        xi = trace.x_index()
        T = len(trace)
        key = np.zeros(T, dtype=np.int64)
        out = []
        max_lag = 0
        for (is_action, lag), stride in zip(self._elements(), self._strides()):
            vals = trace.executed_actions() if is_action else xi  # past actions: what was executed
            shifted = np.zeros(T, dtype=np.int64)
            if lag < T:
                shifted[lag:] = vals[: T - lag]
            key = key + shifted * stride
            max_lag = max(max_lag, lag)
            steps = np.arange(min(max_lag, T), T)
            out.append((steps, key[steps]))
        return out

    @staticmethod
    def _count(keys: np.ndarray, ys: np.ndarray, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
        uk, inv = np.unique(keys, return_inverse=True)
        counts = np.zeros((len(uk), n_actions), dtype=np.int64)
        np.add.at(counts, (inv.reshape(-1), ys), 1)
        return uk, counts

    def fit(self, traces: Sequence[Trace], progress: Progress | None = None) -> BNkModel:
        t0 = time.perf_counter()
        self._validate()
        _, A = self._record_traces(traces)
        self._strides()  # fail early if the context does not fit int64
        self.alpha_scores_ = None
        if self.alpha == "auto":
            self.alpha_, self.alpha_scores_ = self._select_alpha(traces)
        else:
            self.alpha_ = float(self.alpha)
        self._fit_counts(traces, progress)
        self.fit_stats_ = {
            "n_traces": len(traces),
            "n_steps": int(self.prior_counts_.sum()),
            "alpha": self.alpha_,
            "contexts_per_level": [int(len(k)) for k in self.keys_],
            "fit_seconds": time.perf_counter() - t0,
        }
        if self.alpha_scores_ is not None:
            self.fit_stats_["alpha_scores"] = {str(a): v for a, v in self.alpha_scores_.items()}
        return self

    def _select_alpha(self, traces: Sequence[Trace]) -> tuple[float, dict[float, float]]:
        """Leave-one-trace-out choice of alpha (ties: the smaller alpha). One trace: the middle of the grid."""
        if len(traces) < 2:
            return 1.0, {}
        scores = {}
        for a in ALPHA_GRID:
            ll, n = 0.0, 0
            for i, held in enumerate(traces):
                sub = clone(self).set_params(alpha=a).fit([t for j, t in enumerate(traces) if j != i])
                p = sub.predict_proba_trace(held)
                ll += float(np.sum(np.log(p[np.arange(len(held)), held.y])))
                n += len(held)
            scores[a] = ll / max(n, 1)
        best = max(ALPHA_GRID, key=lambda a: (scores[a], -a))
        return best, scores

    def _fit_counts(self, traces: Sequence[Trace], progress: Progress | None) -> None:
        A = self.n_actions_
        self.prior_counts_ = np.zeros(A, dtype=np.int64)
        for tr in traces:
            self.prior_counts_ += np.bincount(tr.y, minlength=A)
        per_trace = [self._trace_keys(tr) for tr in traces]
        self.keys_, self.counts_ = [], []
        for lvl in range(self.n_levels):
            keys = np.concatenate([pt[lvl][1] for pt in per_trace])
            ys = np.concatenate([tr.y[pt[lvl][0]] for tr, pt in zip(traces, per_trace)])
            uk, counts = self._count(keys, ys, A)
            self.keys_.append(uk)
            self.counts_.append(counts)
            if progress is not None:
                progress(f"level {lvl + 1}/{self.n_levels}: {len(uk)} contexts", (lvl + 1) / self.n_levels)
        self.start_keys_ = self.start_counts_ = None
        if self._needs_start_table():
            self.start_keys_, self.start_counts_ = self._count(
                np.concatenate([tr.x_index() for tr in traces]), np.concatenate([tr.y for tr in traces]), A
            )

    # --- prediction ----------------------------------------------------------------------------------------
    def prior_proba(self) -> np.ndarray:
        """p_0(y) = (n(y) + alpha/A) / (N + alpha)."""
        self._check_fitted()
        A = self.n_actions_
        a = self.alpha_
        return (self.prior_counts_ + a / A) / (self.prior_counts_.sum() + a)

    def _chain_one(self, xi: int, elems: Sequence[int]) -> np.ndarray:
        """Back-off chain for one step given its existing context elements (a prefix of e_1..e_L)."""
        p = self.prior_proba()
        if not elems and self.start_keys_ is not None:
            found, j = lookup(self.start_keys_, np.array([xi]))
            if found[0]:
                n = self.start_counts_[j[0]]
                p = (n + self.alpha_ * p) / (n.sum() + self.alpha_)
            return p
        key = 0
        for lvl, (e, stride) in enumerate(zip(elems, self._strides())):
            key += int(e) * stride
            found, j = lookup(self.keys_[lvl], np.array([key]))
            if not found[0]:
                break  # unseen here => every longer context is unseen too
            n = self.counts_[lvl][j[0]]
            p = (n + self.alpha_ * p) / (n.sum() + self.alpha_)
        return p

    def predict_proba_trace(self, trace: Trace) -> np.ndarray:
        """Vectorised filter over a whole trace (same numbers as stepping :meth:`make_filter`)."""
        self._check_fitted()
        self._check_trace(trace)
        T = len(trace)
        p = np.tile(self.prior_proba(), (T, 1))

        def apply(rows: np.ndarray, key: np.ndarray, keys: np.ndarray, counts: np.ndarray) -> None:
            found, j = lookup(keys, key)
            rows, n = rows[found], counts[j[found]].astype(np.float64)
            p[rows] = (n + self.alpha_ * p[rows]) / (n.sum(axis=1, keepdims=True) + self.alpha_)

        if self.start_keys_ is not None:
            rows = np.arange(min(self._elements()[0][1], T))
            apply(rows, trace.x_index()[rows], self.start_keys_, self.start_counts_)
        for lvl, (steps, key) in enumerate(self._trace_keys(trace)):
            apply(steps, key, self.keys_[lvl], self.counts_[lvl])
        return p

    def make_filter(self) -> BNkFilter:
        self._check_fitted()
        return BNkFilter(self)

    # --- persistence ---------------------------------------------------------------------------------------
    def get_arrays(self) -> dict[str, np.ndarray]:
        self._check_fitted()
        arrays = {"prior_counts": self.prior_counts_, "alpha": np.asarray(self.alpha_, dtype=np.float64)}
        if self.start_keys_ is not None:
            arrays["keys_0"], arrays["counts_0"] = self.start_keys_, self.start_counts_
        for lvl in range(self.n_levels):
            arrays[f"keys_{lvl + 1}"] = self.keys_[lvl]
            arrays[f"counts_{lvl + 1}"] = self.counts_[lvl]
        return arrays

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore the tables; needs ``x_cards_`` / ``n_actions_`` set first (model_io does that)."""
        self._validate()
        A = int(self.n_actions_)
        first = 0 if self._needs_start_table() else 1
        levels = range(first, self.n_levels + 1)
        expected = {"prior_counts", "alpha"} | {f"{s}_{lvl}" for lvl in levels for s in ("keys", "counts")}
        missing, extra = expected - set(arrays), set(arrays) - expected
        if missing or extra:
            raise ValueError(
                f"arrays missing {sorted(missing)} / unexpected {sorted(extra)} for {self.kind} with "
                f"k={self.k}, backoff={self.backoff!r}"
            )
        prior = np.asarray(arrays["prior_counts"])
        if prior.shape != (A,) or prior.dtype.kind not in "iu" or (prior < 0).any():
            raise ValueError(f"prior_counts must be ({A},) non-negative integers, got {prior.shape} {prior.dtype}")
        alpha = np.asarray(arrays["alpha"])
        if alpha.shape != () or alpha.dtype.kind != "f" or not np.isfinite(alpha) or alpha <= 0:
            raise ValueError(f"'alpha' must be a positive float scalar, got {alpha!r}")
        if self.alpha != "auto" and float(alpha) != float(self.alpha):
            raise ValueError(f"'alpha' array {float(alpha)} differs from the config's alpha {self.alpha}")
        strides = self._strides()
        limits = [self._n_x()] + [
            int(s) * (A if is_action else self._n_x()) for s, (is_action, _) in zip(strides, self._elements())
        ]
        tables = []
        for lvl in levels:
            keys, counts = np.asarray(arrays[f"keys_{lvl}"]), np.asarray(arrays[f"counts_{lvl}"])
            if keys.ndim != 1 or counts.shape != (len(keys), A):
                raise ValueError(f"level {lvl}: keys {keys.shape} / counts {counts.shape} do not match ({A} actions)")
            if keys.dtype.kind not in "iu" or counts.dtype.kind not in "iu" or (counts < 0).any():
                raise ValueError(f"level {lvl}: keys and counts must be non-negative integers")
            if len(keys) and ((np.diff(keys) <= 0).any() or keys[0] < 0 or int(keys[-1]) >= limits[lvl]):
                raise ValueError(f"level {lvl}: context keys are not sorted, unique and in range")
            tables.append((keys.astype(np.int64), counts.astype(np.int64)))
        self.prior_counts_ = prior.astype(np.int64)
        self.alpha_ = float(alpha)
        if first == 0:
            (self.start_keys_, self.start_counts_), tables = tables[0], tables[1:]
        else:
            self.start_keys_ = self.start_counts_ = None
        self.keys_ = [k for k, _ in tables]
        self.counts_ = [c for _, c in tables]


class BNModel(BNkModel, fixed={"k": 1, "backoff": "action_first"}):
    """The paper's BN: p(Y_t | X_t) over the joint perception value, shrunk toward p(Y) (BNk with k = 1;
    its only parameter is ``alpha``)."""

    kind = "bn"

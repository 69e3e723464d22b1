"""The paper's neural-network baselines: NN = MLP(x_t) and NNk = MLP(x_t, o_{t-1}, ..., o_{t-k+1}).

One hidden layer of 10 units and 5 outputs as in the paper, trained as scikit-learn's MLPClassifier trains
(seeded): with Adam (the default) by :func:`lfo_learner.models.adam_mlp.fit_adam`, sklearn's loop reproduced bit
for bit without its per-batch overhead; with the other solvers by sklearn itself. After fitting, only the
weight arrays are kept: predictions always go through the numpy forward pass here (:func:`mlp_forward`), so a
model loaded from a file predicts exactly what the trained one did, without pickle and without scikit-learn
objects. Actions that never occur in training get probability 0.
"""

from __future__ import annotations

import time
import warnings
from typing import Any, Sequence

import numpy as np

from lfo_learner.data.traces import Trace
from lfo_learner.errors import ModelConfigError
from lfo_learner.models.adam_mlp import fit_adam
from lfo_learner.models.base import Model, Progress, TraceModelMixin, check_positive_float, check_positive_int
from lfo_learner.models.window import WindowFilter, feature_bits, window_features, window_width

_ACTIVATIONS = ("relu", "logistic", "tanh", "identity")
_SOLVERS = ("lbfgs", "adam", "sgd")


def _hidden_act(name: str, z: np.ndarray) -> np.ndarray:
    if name == "relu":
        return np.maximum(z, 0.0)
    if name == "logistic":
        return 1.0 / (1.0 + np.exp(-z))
    if name == "tanh":
        return np.tanh(z)
    return z


def mlp_forward(inputs: np.ndarray, coefs: Sequence[np.ndarray], intercepts: Sequence[np.ndarray], activation: str):
    """Class probabilities of an sklearn-style MLP (N, n_classes): hidden ``activation``, then softmax, or
    for 2 classes sklearn's single logistic output [1 - s, s]."""
    h = np.asarray(inputs, dtype=np.float64)
    for i, (w, b) in enumerate(zip(coefs, intercepts)):
        h = h @ w + b
        if i < len(coefs) - 1:
            h = _hidden_act(activation, h)
    if h.shape[1] == 1:
        s = 1.0 / (1.0 + np.exp(-h[:, 0]))
        return np.stack([1.0 - s, s], axis=1)
    h = h - h.max(axis=1, keepdims=True)
    e = np.exp(h)
    return e / e.sum(axis=1, keepdims=True)


class NNkFilter(WindowFilter):
    """Online NNk: builds the same window input as training from the last k-1 observations."""

    def predict(self, x: np.ndarray) -> np.ndarray:
        m = self._m
        self._x = m._check_x(x)
        xs = [self._x] + [px for px, _ in reversed(self._past)]
        ys = [py for _, py in reversed(self._past)]
        feats = [feature_bits(self._x, m.x_cards_)[0]]
        for lag in range(1, m.k):
            if lag <= len(ys):
                feats += [feature_bits(xs[lag], m.x_cards_)[0], np.eye(m.n_actions_)[ys[lag - 1]]]
            else:
                feats += [np.zeros(m._bits_width), np.zeros(m.n_actions_)]
        return m._proba(np.concatenate(feats)[None, :])[0]


class NNkModel(TraceModelMixin, Model):
    """MLP over the time window of the last k observations (k = 1 is the paper's NN).

    Parameters
    ----------
    k: window length (NNk2: k = 2).
    hidden_layer_sizes: hidden units per layer; the paper uses one layer of 10.
    activation, solver, alpha (L2), max_iter, learning_rate_init: passed to sklearn's MLPClassifier. The
    defaults (Adam, step 0.01, <= 200 epochs, sklearn's stop when the loss stalls) fit 6 x 1000 steps in about
    0.5 s with the accuracy of 500 L-BFGS iterations (which take 6x longer).
    seed: ``random_state`` of the initialisation (fits are reproducible).

    Fitted: ``classes_`` (actions seen in training), ``coefs_``, ``intercepts_`` (lists of arrays).
    ``estimator_`` holds the sklearn object right after a fit with ``solver`` lbfgs or sgd (None for Adam, which
    :func:`~lfo_learner.models.adam_mlp.fit_adam` trains, and after loading); it is never saved.
    """

    kind = "nnk"
    _fitted_attributes = ("x_cards_", "n_actions_", "classes_")

    def __init__(
        self,
        k: int = 2,
        hidden_layer_sizes: Sequence[int] = (10,),
        activation: str = "relu",
        solver: str = "adam",
        alpha: float = 1e-4,
        max_iter: int = 200,
        learning_rate_init: float = 0.01,
        seed: int = 0,
    ) -> None:
        self.k = k
        self.hidden_layer_sizes = hidden_layer_sizes
        self.activation = activation
        self.solver = solver
        self.alpha = alpha
        self.max_iter = max_iter
        self.learning_rate_init = learning_rate_init
        self.seed = seed

    def _validate(self) -> None:
        check_positive_int("k", self.k)
        sizes = self.hidden_layer_sizes
        if isinstance(sizes, (int, np.integer)) and not isinstance(sizes, bool):
            sizes = [sizes]
        if not isinstance(sizes, (list, tuple)) or not sizes:
            raise ModelConfigError(f"hidden_layer_sizes must be a non-empty list of ints, got {sizes!r}")
        for s in sizes:
            check_positive_int("hidden_layer_sizes[i]", s)
        if self.activation not in _ACTIVATIONS:
            raise ModelConfigError(f"activation must be one of {_ACTIVATIONS}, got {self.activation!r}")
        if self.solver not in _SOLVERS:
            raise ModelConfigError(f"solver must be one of {_SOLVERS}, got {self.solver!r}")
        check_positive_float("alpha", self.alpha, allow_zero=True)
        check_positive_int("max_iter", self.max_iter)
        check_positive_float("learning_rate_init", self.learning_rate_init)
        check_positive_int("seed", self.seed, minimum=0)

    def _sizes(self) -> list[int]:
        s = self.hidden_layer_sizes
        return [int(s)] if isinstance(s, (int, np.integer)) else [int(v) for v in s]

    @property
    def _bits_width(self) -> int:
        return feature_bits(np.zeros(len(self.x_cards_), dtype=np.int64), self.x_cards_).shape[1]

    def inputs(self, trace: Trace) -> np.ndarray:
        """Network inputs of every step of a trace (T, D)."""
        return window_features(trace.x, trace.executed_actions(), self.x_cards_, self.n_actions_, int(self.k))

    # --- fit -----------------------------------------------------------------------------------------------
    def fit(self, traces: Sequence[Trace], progress: Progress | None = None) -> NNkModel:
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.neural_network import MLPClassifier

        t0 = time.perf_counter()
        self._validate()
        self._record_traces(traces)
        X = np.concatenate([self.inputs(tr) for tr in traces])
        y = np.concatenate([tr.y for tr in traces])
        classes = np.unique(y)
        stats: dict[str, Any] = {"n_traces": len(traces), "n_steps": int(len(y)), "n_inputs": int(X.shape[1])}
        if progress is not None:
            progress(f"training MLP on {len(y)} steps, {X.shape[1]} inputs", 0.0)
        if len(classes) == 1:  # sklearn cannot fit one class; the answer is certain anyway
            self.estimator_ = None
            self.coefs_, self.intercepts_ = [], []
            stats["converged"] = True
        else:
            if self.solver == "adam":  # sklearn's loop, bit for bit, at a fraction of its per-batch overhead
                fitted = fit_adam(X, y, classes, self._sizes(), self.activation, float(self.alpha), int(self.max_iter),
                                  float(self.learning_rate_init), int(self.seed))
                self.estimator_ = None
                self.coefs_, self.intercepts_ = fitted.coefs, fitted.intercepts
                stats.update(n_iter=fitted.n_iter, loss=fitted.loss, converged=fitted.converged)
            else:
                est = MLPClassifier(
                    hidden_layer_sizes=tuple(self._sizes()),
                    activation=self.activation,
                    solver=self.solver,
                    alpha=float(self.alpha),
                    max_iter=int(self.max_iter),
                    learning_rate_init=float(self.learning_rate_init),
                    random_state=int(self.seed),
                )
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always", ConvergenceWarning)
                    est.fit(X, y)
                self.estimator_ = est
                self.coefs_ = [np.asarray(w, dtype=np.float64) for w in est.coefs_]
                self.intercepts_ = [np.asarray(b, dtype=np.float64) for b in est.intercepts_]
                stats.update(
                    n_iter=int(est.n_iter_),
                    loss=float(est.loss_),
                    converged=not any(issubclass(w.category, ConvergenceWarning) for w in caught),
                )
        self.classes_ = classes.astype(np.int64)
        stats["fit_seconds"] = time.perf_counter() - t0
        self.fit_stats_ = stats
        if progress is not None:
            progress("done", 1.0)
        return self

    # --- prediction ----------------------------------------------------------------------------------------
    def _proba(self, inputs: np.ndarray) -> np.ndarray:
        """Distribution over all n_actions_ for network inputs (N, D)."""
        out = np.zeros((len(inputs), self.n_actions_))
        if not self.coefs_:
            out[:, self.classes_[0]] = 1.0
        else:
            out[:, self.classes_] = mlp_forward(inputs, self.coefs_, self.intercepts_, self.activation)
        return out

    def predict_proba_trace(self, trace: Trace) -> np.ndarray:
        """Vectorised filter over a whole trace (same numbers as stepping :meth:`make_filter`)."""
        self._check_fitted()
        self._check_trace(trace)
        return self._proba(self.inputs(trace))

    def make_filter(self) -> NNkFilter:
        self._check_fitted()
        return NNkFilter(self)

    # --- persistence ---------------------------------------------------------------------------------------
    def get_arrays(self) -> dict[str, np.ndarray]:
        self._check_fitted()
        arrays = {"classes": self.classes_}
        for i, (w, b) in enumerate(zip(self.coefs_, self.intercepts_)):
            arrays[f"coef_{i}"] = w
            arrays[f"intercept_{i}"] = b
        return arrays

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore weights; checks every layer's shape against k, the features and hidden_layer_sizes."""
        self._validate()
        if "classes" not in arrays:
            raise ValueError("missing array 'classes'")
        classes = np.asarray(arrays["classes"])
        A = int(self.n_actions_)
        if classes.ndim != 1 or not len(classes) or (np.diff(classes) <= 0).any() or classes[0] < 0 or classes[-1] >= A:
            raise ValueError(f"'classes' must be sorted distinct action ids in 0..{A - 1}, got {classes.tolist()}")
        n_layers = 0 if len(classes) == 1 else len(self._sizes()) + 1
        names = {f"{s}_{i}" for i in range(n_layers) for s in ("coef", "intercept")}
        missing = names - set(arrays)
        if missing:
            raise ValueError(f"missing arrays {sorted(missing)}")
        n_out = 1 if len(classes) == 2 else len(classes)
        widths = [window_width(self.x_cards_, A, int(self.k)), *self._sizes(), n_out]
        coefs, intercepts = [], []
        for i in range(n_layers):
            w, b = np.asarray(arrays[f"coef_{i}"]), np.asarray(arrays[f"intercept_{i}"])
            if w.shape != (widths[i], widths[i + 1]) or b.shape != (widths[i + 1],):
                raise ValueError(
                    f"layer {i}: coef {w.shape} / intercept {b.shape}, expected ({widths[i]}, {widths[i + 1]}) / "
                    f"({widths[i + 1]},)"
                )
            coefs.append(w.astype(np.float64))
            intercepts.append(b.astype(np.float64))
        self.classes_ = classes.astype(np.int64)
        self.coefs_, self.intercepts_ = coefs, intercepts
        self.estimator_ = None


class NNModel(NNkModel, fixed={"k": 1}):
    """The paper's NN: MLP(x_t), one hidden layer of 10 units (NNk with k = 1; NNk's other parameters)."""

    kind = "nn"

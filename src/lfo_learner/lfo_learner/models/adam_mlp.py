"""scikit-learn's ``MLPClassifier(solver="adam")`` training loop, step for step, without its per-batch overhead.

Why: the NN and NNk2 columns are a third of ``lfo experiment table1``'s time, and most of that is not
arithmetic. sklearn indexes every mini-batch through ``_safe_indexing`` (about 65 us of dataframe checks for
a 200 x 40 slice that numpy takes in 5 us), and updates four parameter arrays by list comprehensions. Here
the same operations run in the same order on the same numpy arrays: the same Glorot initialisation from
``RandomState(seed)``, the same shuffle per epoch, forward and backward pass, L2 term, log-loss, Adam moments
and stopping rule (training loss not better by ``tol`` for ``n_iter_no_change`` epochs). The parameters live
in one flat vector so that Adam's element-wise update is one pass instead of one per array; element-wise
arithmetic does not depend on the layout, so the weights come out bit for bit what sklearn's are
(``tests/test_baselines.py`` checks it against sklearn itself, for every activation, binary and multiclass).
Only the defaults lfo uses are reproduced (no early stopping, ``batch_size="auto"``, no sample weights); the
other solvers stay with sklearn.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import expit, xlogy

__all__ = ["AdamFit", "fit_adam"]

#: sklearn's MLPClassifier defaults, which NNkModel does not expose.
_BETA_1, _BETA_2, _EPSILON = 0.9, 0.999, 1e-8
_TOL, _N_ITER_NO_CHANGE, _BATCH = 1e-4, 10, 200


@dataclass
class AdamFit:
    """The trained layers (``coefs[i]`` (fan_in, fan_out), ``intercepts[i]`` (fan_out,)) and how it ended."""

    coefs: list[np.ndarray]
    intercepts: list[np.ndarray]
    n_iter: int
    loss: float
    converged: bool


def _hidden(name: str, z: np.ndarray) -> None:
    if name == "relu":
        np.maximum(z, 0, out=z)
    elif name == "logistic":
        expit(z, out=z)
    elif name == "tanh":
        np.tanh(z, out=z)


def _derivative(name: str, z: np.ndarray, delta: np.ndarray) -> None:
    if name == "relu":
        delta[z == 0] = 0
    elif name == "logistic":
        delta *= z
        delta *= 1 - z
    elif name == "tanh":
        delta *= 1 - z**2


def fit_adam(X: np.ndarray, y: np.ndarray, classes: np.ndarray, hidden: list[int], activation: str, alpha: float,
             max_iter: int, learning_rate_init: float, seed: int) -> AdamFit:
    """Train as ``MLPClassifier(hidden_layer_sizes=hidden, activation=..., solver="adam", alpha=...,
    max_iter=..., learning_rate_init=..., random_state=seed).fit(X, y)`` does; ``classes`` are y's sorted
    distinct labels (at least two). Two classes get one logistic output, as in sklearn."""
    X = np.asarray(X, dtype=np.float64)
    n, n_in = X.shape
    if len(classes) == 2:
        Y = (np.asarray(y) == classes[1]).astype(np.int64).reshape(-1, 1)
    else:
        Y = (np.asarray(y)[:, None] == np.asarray(classes)[None, :]).astype(np.int64)
    units = [n_in, *hidden, Y.shape[1]]
    rs = np.random.RandomState(seed)
    factor = 2.0 if activation == "logistic" else 6.0
    shapes = list(zip(units[:-1], units[1:]))
    sizes = [a * b for a, b in shapes] + [b for _a, b in shapes]
    params = np.empty(sum(sizes))
    grads = np.empty_like(params)
    offsets = np.cumsum([0, *sizes])
    views = [params[offsets[i]:offsets[i + 1]] for i in range(len(sizes))]
    gviews = [grads[offsets[i]:offsets[i + 1]] for i in range(len(sizes))]
    L = len(shapes)
    coefs = [views[i].reshape(shapes[i]) for i in range(L)]
    intercepts = views[L:]
    coef_grads = [gviews[i].reshape(shapes[i]) for i in range(L)]
    intercept_grads = gviews[L:]
    for i, (fan_in, fan_out) in enumerate(shapes):
        bound = np.sqrt(factor / (fan_in + fan_out))
        coefs[i][...] = rs.uniform(-bound, bound, (fan_in, fan_out))
        intercepts[i][...] = rs.uniform(-bound, bound, fan_out)
    binary = Y.shape[1] == 1
    m = np.zeros_like(params)
    v = np.zeros_like(params)
    t = 0
    batch = min(_BATCH, n)
    slices = [slice(s, s + batch) for s in range(0, n - batch + 1, batch)]
    if n % batch:
        slices.append(slice(len(slices) * batch, n))
    sample_idx = np.arange(n, dtype=int)
    eps = np.finfo(np.float64).eps
    best_loss, no_improvement, loss = np.inf, 0, np.inf
    converged, n_iter = True, 0
    for _epoch in range(int(max_iter)):
        perm = np.arange(n)
        rs.shuffle(perm)
        sample_idx = sample_idx[perm]
        accumulated = 0.0
        for sl in slices:
            idx = sample_idx[sl]
            acts = [X[idx]]
            for i in range(L):
                z = acts[i] @ coefs[i]
                z += intercepts[i]
                if i != L - 1:
                    _hidden(activation, z)
                acts.append(z)
            out = acts[-1]
            yb = Y[idx]
            if binary:
                expit(out, out=out)
                p = np.clip(out, eps, 1 - eps)
                batch_loss = -(xlogy(yb, p) + xlogy(1 - yb, 1 - p)).mean(axis=0).sum()
            else:
                tmp = out - out.max(axis=1)[:, np.newaxis]
                np.exp(tmp, out=out)
                out /= out.sum(axis=1)[:, np.newaxis]
                p = np.clip(out, eps, 1 - eps)
                batch_loss = -xlogy(yb, p).mean(axis=0).sum()
            values = 0
            for c in coefs:
                s = c.ravel()
                values += np.dot(s, s)
            nb = idx.shape[0]
            batch_loss += (0.5 * alpha) * values / nb
            delta = out - yb
            for i in range(L - 1, -1, -1):
                coef_grads[i][...] = acts[i].T @ delta
                coef_grads[i] += alpha * coefs[i]
                coef_grads[i] /= nb
                intercept_grads[i][...] = np.sum(delta, axis=0) / nb
                if i:
                    delta = delta @ coefs[i].T
                    _derivative(activation, acts[i], delta)
            accumulated += batch_loss * (sl.stop - sl.start)
            t += 1
            m *= _BETA_1  # in place, the same roundings as sklearn's beta_1 * m + (1 - beta_1) * grad
            m += (1 - _BETA_1) * grads
            v *= _BETA_2
            v += (1 - _BETA_2) * np.square(grads)
            lr = learning_rate_init * np.sqrt(1 - _BETA_2**t) / (1 - _BETA_1**t)
            step = np.sqrt(v)
            step += _EPSILON
            np.divide(-lr * m, step, out=step)
            params += step
        n_iter += 1
        loss = accumulated / n
        if loss > best_loss - _TOL:
            no_improvement += 1
        else:
            no_improvement = 0
        if loss < best_loss:
            best_loss = loss
        if no_improvement > _N_ITER_NO_CHANGE:
            break
        if n_iter == max_iter:
            converged = False
    if not np.isfinite(params).all():
        raise ValueError("Solver produced non-finite parameter weights. The input data may contain large values "
                         "and need to be preprocessed.")
    return AdamFit([c.copy() for c in coefs], [b.copy() for b in intercepts], n_iter, float(loss), converged)

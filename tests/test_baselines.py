"""The baselines (BN, BNk, NN, NNk, GRU), the Oracle and the model registry, on small synthetic traces.

The tabular estimators are checked against an independent brute-force implementation of the documented
smoothing (dict of context tuples, Python loops); the learners against behaviours whose difficulty is
known: a pure state->action map (assumption 1 suffices) and "repeat the last action" (needs assumption 2).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lfo_learner.data.traces import Trace
from lfo_learner.errors import (
    ModelConfigError,
    ModelUnavailableError,
    NotFittedError,
    OracleDataError,
    TraceMismatchError,
    UnknownModelKindError,
)
from lfo_learner.models.base import EvalResult, evaluate
from lfo_learner.models.gru import GRUModel, gru_available
from lfo_learner.models.mlp import NNkModel, NNModel, mlp_forward
from lfo_learner.models.oracle import OracleFilter, OracleModel
from lfo_learner.models.registry import MODEL_KINDS, make_model, model_kinds, model_params
from lfo_learner.models.window import BNkModel, BNModel, window_features

A = 5
BITS8 = (2,) * 8
needs_torch = pytest.mark.skipif(not gru_available(), reason="PyTorch not installed (pip install torch==2.13.0)")
REPO = Path(__file__).resolve().parent.parent


# --- synthetic traces --------------------------------------------------------------------------------------
def make_trace(x, y, cards, oracle=None) -> Trace:
    return Trace(x=np.asarray(x), y=np.asarray(y), x_cards=cards, n_actions=A, oracle_probs=oracle)


def repeat_last_trace(seed: int, T: int = 400, p_switch: float = 0.1) -> Trace:
    """Perception is noise; the action repeats the previous one except for random switches (needs y_{t-1})."""
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 2, (T, 8))
    y = np.zeros(T, dtype=np.int64)
    oracle = np.zeros((T, A))
    for t in range(T):
        p = np.full(A, 1.0 / A) if t == 0 else np.full(A, p_switch / A)
        if t:
            p[y[t - 1]] += 1.0 - p_switch
        oracle[t] = p
        y[t] = rng.choice(A, p=p)
    return make_trace(x, y, BITS8, oracle)


def state_map_action(x: np.ndarray) -> np.ndarray:
    """A reactive rule on 8 bits: go toward the first beam that sees dirt (bits 0, 2, 4, 6), else stand."""
    beams_to_action = (3, 0, 2, 1)  # right, up, left, down
    y = np.full(len(x), 4)
    for b in reversed(range(4)):
        y = np.where(x[:, 2 * b] == 1, beams_to_action[b], y)
    return y


def state_map_trace(seed: int, T: int = 300) -> Trace:
    x = np.random.default_rng(seed).integers(0, 2, (T, 8))
    return make_trace(x, state_map_action(x), BITS8)


def tiny_traces() -> list[Trace]:
    """Hand-made: 2 features (cards 2 and 3), lengths 4 and 3."""
    t1 = make_trace([[0, 0], [1, 2], [0, 0], [1, 2]], [1, 2, 1, 1], (2, 3))
    t2 = make_trace([[0, 0], [0, 1], [1, 2]], [1, 4, 2], (2, 3))
    return [t1, t2]


# --- brute-force reference of the documented smoothing -----------------------------------------------------
def brute_force_bnk(train: list[Trace], test: Trace, k: int, alpha: float, backoff: str = "action_first"):
    """p_l(y|c_l) = (n(c_l,y) + alpha p_{l-1}) / (n(c_l) + alpha) over tuple contexts, longest existing prefix;
    BN's p(y | x_t) when no element exists yet (t = 0 with action_first)."""
    if k == 1:
        order = [("x", 0)]
    elif backoff == "perception_first":
        order = [("x", 0)] + [(w, lag) for lag in range(1, k) for w in ("y", "x")]
    else:
        order = [("y", 1), ("x", 0), ("x", 1)] + [(w, lag) for lag in range(2, k) for w in ("y", "x")]

    def elements(tr: Trace, t: int) -> list[tuple]:
        xi = tr.x_index()
        out = []
        for what, lag in order:
            if t - lag < 0:
                break
            out.append((what, lag, int(tr.y[t - lag]) if what == "y" else int(xi[t - lag])))
        return out

    counts: dict[tuple, np.ndarray] = {}
    prior = np.zeros(A)
    for tr in train:
        for t in range(len(tr)):
            prior[tr.y[t]] += 1
            counts.setdefault(("start", int(tr.x_index()[t])), np.zeros(A))[tr.y[t]] += 1
            e = elements(tr, t)
            for lvl in range(1, len(e) + 1):
                counts.setdefault(tuple(e[:lvl]), np.zeros(A))[tr.y[t]] += 1
    p0 = (prior + alpha / A) / (prior.sum() + alpha)
    out = np.empty((len(test), A))
    for t in range(len(test)):
        p = p0.copy()
        e = elements(test, t)
        contexts = [tuple(e[:lvl]) for lvl in range(1, len(e) + 1)] or [("start", int(test.x_index()[t]))]
        for c in contexts:
            n = counts.get(c)
            if n is not None:
                p = (n + alpha * p) / (n.sum() + alpha)
        out[t] = p
    return out


def filter_probs(model_or_filter, trace: Trace) -> np.ndarray:
    f = model_or_filter.make_filter() if hasattr(model_or_filter, "make_filter") else model_or_filter
    f.reset()
    out = []
    for t in range(len(trace)):
        out.append(f.predict(trace.x[t]))
        f.update(int(trace.y[t]))
    return np.array(out)


# --- BN / BNk ----------------------------------------------------------------------------------------------
def test_bn_exact_counts_with_dirichlet_shrinkage_to_prior():
    train = tiny_traces()
    m = BNModel(alpha=2.0).fit(train)
    # counts: N = 7, n(y) = [0, 3, 2, 0, 1] + ... -> y = [1,2,1,1,1,4,2]: n = [0, 4, 2, 0, 1]
    prior = (np.array([0, 4, 2, 0, 1]) + 2.0 / 5) / (7 + 2.0)
    np.testing.assert_allclose(m.prior_proba(), prior)
    # x = (0, 0) seen 3 times, always action 1
    x00 = (np.array([0, 3, 0, 0, 0]) + 2.0 * prior) / (3 + 2.0)
    # x = (1, 2) seen 3 times: actions 2, 1, 2
    x12 = (np.array([0, 1, 2, 0, 0]) + 2.0 * prior) / (3 + 2.0)
    test = make_trace([[0, 0], [1, 2], [1, 0]], [0, 0, 0], (2, 3))  # (1, 0) never seen -> the prior itself
    p = m.predict_proba_trace(test)
    np.testing.assert_allclose(p, np.stack([x00, x12, prior]))
    np.testing.assert_allclose(filter_probs(m, test), p)


@pytest.mark.parametrize("k", [1, 2, 3])
@pytest.mark.parametrize("alpha", [0.5, 3.0])
@pytest.mark.parametrize("backoff", ["action_first", "perception_first"])
def test_bnk_matches_brute_force_reference(k, alpha, backoff):
    train = [repeat_last_trace(s, T=60, p_switch=0.4) for s in range(3)]
    # restrict x to 2 bits so contexts repeat and every back-off level is exercised
    train = [make_trace(tr.x[:, :2], tr.y, (2, 2)) for tr in train]
    test = make_trace(repeat_last_trace(9, T=50).x[:, :2], repeat_last_trace(9, T=50).y, (2, 2))
    m = BNkModel(k=k, alpha=alpha, backoff=backoff).fit(train)
    expected = brute_force_bnk(train, test, k, alpha, backoff)
    np.testing.assert_allclose(m.predict_proba_trace(test), expected, rtol=1e-12)
    np.testing.assert_allclose(filter_probs(m, test), expected, rtol=1e-12)


def test_bnk_tiny_traces_brute_force_and_episode_start():
    train = tiny_traces()
    bn = BNModel(alpha=1.0).fit(train)
    for backoff in ("action_first", "perception_first"):
        for k in (2, 3):
            m = BNkModel(k=k, alpha=1.0, backoff=backoff).fit(train)
            for test in train:
                np.testing.assert_allclose(m.predict_proba_trace(test), brute_force_bnk(train, test, k, 1.0, backoff))
                np.testing.assert_allclose(filter_probs(m, test), m.predict_proba_trace(test))
                # at t = 0 only x_t is known: BNk's first prediction is BN's
                np.testing.assert_allclose(m.predict_proba_trace(test)[0], bn.predict_proba_trace(test)[0])


def test_bnk_unseen_contexts_back_off_to_finite_normalised_distributions():
    train = [repeat_last_trace(s, T=200) for s in range(2)]
    m = BNkModel(k=2).fit(train)
    # perception values and action sequences never seen: all x = 1 and a repeated action 3 -> 0 switch
    test = make_trace(np.ones((6, 8), dtype=int), [3, 0, 3, 0, 3, 0], BITS8)
    for p in (m.predict_proba_trace(test), filter_probs(m, test)):
        assert np.isfinite(p).all() and (p > 0).all()
        np.testing.assert_allclose(p.sum(axis=1), 1.0)
    # an x never seen at all backs off to p(Y) exactly
    seen = {int(v) for tr in train for v in tr.x_index()}
    unseen = next(v for v in range(256) if v not in seen)
    x = np.array([(unseen >> (7 - f)) & 1 for f in range(8)])
    p = m.make_filter().predict(x)
    np.testing.assert_allclose(p, m.prior_proba())


def test_bnk2_learns_repeat_last_action_where_bn_cannot():
    # the paper's data size (6 x 1000 steps): 8 noise bits x 5 previous actions need it to be covered
    train = [repeat_last_trace(s, T=1000) for s in range(6)]
    test = [repeat_last_trace(100 + s, T=1000) for s in range(2)]
    bn = evaluate(BNModel().fit(train), test).accuracy
    bnk2 = evaluate(make_model("bnk2").fit(train), test).accuracy
    oracle = evaluate(OracleModel(), test).accuracy
    assert bn < 35.0  # x is noise: BN can only guess the most frequent action
    assert bnk2 > 80.0 and bnk2 > bn + 40.0
    assert abs(bnk2 - oracle) < 6.0  # the behaviour is learned (up to the expert's own randomness)


def test_bn_rejects_bad_config_and_mismatched_traces():
    with pytest.raises(ModelConfigError, match="alpha"):
        BNModel(alpha=0.0).fit(tiny_traces())
    with pytest.raises(ModelConfigError, match="k must be"):
        BNkModel(k=0).fit(tiny_traces())
    with pytest.raises(NotFittedError):
        BNModel().make_filter()
    m = BNModel().fit(tiny_traces())
    with pytest.raises(TraceMismatchError):
        m.predict_proba_trace(state_map_trace(0, T=5))
    with pytest.raises(TraceMismatchError):
        m.make_filter().predict(np.array([0, 3]))  # feature 1 has cardinality 3
    with pytest.raises(ModelConfigError, match="too long"):
        BNkModel(k=9).fit([state_map_trace(0, T=20)])


# --- NN / NNk ----------------------------------------------------------------------------------------------
def _sklearn_mlp(m: NNkModel, X: np.ndarray, y: np.ndarray):
    """sklearn's own MLPClassifier, configured and fitted as NNkModel ``m`` says (the reference for fit_adam)."""
    import warnings

    from sklearn.exceptions import ConvergenceWarning
    from sklearn.neural_network import MLPClassifier

    est = MLPClassifier(hidden_layer_sizes=tuple(m._sizes()), activation=m.activation, solver=m.solver,
                        alpha=m.alpha, max_iter=m.max_iter, learning_rate_init=m.learning_rate_init,
                        random_state=m.seed)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        est.fit(X, y)
    return est, not any(issubclass(w.category, ConvergenceWarning) for w in caught)


@pytest.mark.parametrize("activation", ["relu", "logistic", "tanh", "identity"])
@pytest.mark.parametrize("n_classes", [2, 5])
@pytest.mark.parametrize("max_iter", [4, 150])
def test_nn_adam_fit_is_sklearns_bit_for_bit(activation, n_classes, max_iter):
    """NNkModel trains with its own copy of sklearn's Adam loop (fit_adam, for speed): the weights, epochs,
    loss and convergence flag must be exactly what sklearn's MLPClassifier gives, so every figure measured
    with sklearn still holds. Both a stop by the loss stalling and one at max_iter are covered."""
    rng = np.random.default_rng(n_classes * 10 + max_iter)
    x = rng.integers(0, 2, (700, 8))
    y = (x[:, 0] + 2 * x[:, 1] + rng.integers(0, 2, 700)) % n_classes
    tr = make_trace(x, y, BITS8)
    m = NNkModel(k=2, hidden_layer_sizes=(10, 4) if activation == "tanh" else (10,), activation=activation,
                 max_iter=max_iter, seed=3).fit([tr])
    est, converged = _sklearn_mlp(m, m.inputs(tr), y)
    for ours, theirs in zip(m.coefs_ + m.intercepts_, est.coefs_ + est.intercepts_):
        np.testing.assert_array_equal(ours, theirs)
    assert (m.fit_stats_["n_iter"], m.fit_stats_["loss"], m.fit_stats_["converged"]) == (
        est.n_iter_, est.loss_, converged)
    if max_iter == 4:
        assert not converged  # stopped at max_iter
    elif activation == "identity":
        assert converged and est.n_iter_ < max_iter  # stopped by the loss stalling
    X = m.inputs(tr)
    ref = est.predict_proba(X)
    np.testing.assert_allclose(mlp_forward(X, m.coefs_, m.intercepts_, activation)[:, -1], ref[:, -1],
                               rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(m.predict_proba_trace(tr)[:, m.classes_], ref, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(filter_probs(m, tr), m.predict_proba_trace(tr), atol=1e-12)


def test_nn_other_solvers_still_train_with_sklearn():
    train = [state_map_trace(s) for s in range(3)]
    m = NNkModel(k=2, solver="sgd", max_iter=30).fit(train)
    assert m.estimator_ is not None
    X = m.inputs(train[0])
    np.testing.assert_allclose(mlp_forward(X, m.coefs_, m.intercepts_, "relu"), m.estimator_.predict_proba(X),
                               rtol=1e-10, atol=1e-12)


def test_nn_maps_to_all_actions_when_some_never_occur():
    rng = np.random.default_rng(0)
    x = rng.integers(0, 2, (200, 8))
    for actions in ([1, 3, 4], [0, 2], [4]):  # multiclass, binary (logistic output), single class
        y = np.array(actions)[x[:, 0] * (len(actions) - 1) if len(actions) > 1 else np.zeros(200, dtype=int)]
        m = NNModel(max_iter=200).fit([make_trace(x, y, BITS8)])
        p = m.predict_proba_trace(make_trace(x, y, BITS8))
        assert p.shape == (200, A)
        np.testing.assert_allclose(p.sum(axis=1), 1.0)
        missing = [a for a in range(A) if a not in actions]
        assert (p[:, missing] == 0).all()
        if len(actions) > 1:
            est, _ = _sklearn_mlp(m, x.astype(float), y)
            np.testing.assert_allclose(p[:, m.classes_], est.predict_proba(x), rtol=1e-10, atol=1e-12)
        assert (np.argmax(p, axis=1) == y).mean() > 0.99


def test_window_features_zero_before_episode_start():
    tr = make_trace([[1, 0], [0, 1], [1, 1]], [2, 4, 0], (2, 2))
    f = window_features(tr.x, tr.y, tr.x_cards, A, 3)
    assert f.shape == (3, 2 + 2 * (2 + A))
    np.testing.assert_array_equal(f[0], [1, 0] + [0] * 14)
    np.testing.assert_array_equal(f[2], [1, 1, 0, 1, 0, 0, 0, 0, 1, 1, 0, 0, 0, 1, 0, 0])


def test_nn_and_bn_on_a_pure_state_action_map_nn_generalises_to_unseen_perceptions():
    rng = np.random.default_rng(3)
    all_x = np.array([[(v >> (7 - f)) & 1 for f in range(8)] for v in range(256)])
    perm = rng.permutation(256)
    seen, unseen = all_x[perm[:128]], all_x[perm[128:]]
    train = []
    for _ in range(3):
        xs = seen[rng.integers(0, 128, 400)]
        train.append(make_trace(xs, state_map_action(xs), BITS8))
    test_seen = make_trace(seen, state_map_action(seen), BITS8)
    test_unseen = make_trace(unseen, state_map_action(unseen), BITS8)
    nn, bn = NNModel(seed=1).fit(train), BNModel().fit(train)
    assert evaluate(nn, [test_seen]).accuracy == 100.0
    assert evaluate(bn, [test_seen]).accuracy == 100.0
    # on perceptions never seen BN only has p(Y); the network has learned the rule
    assert evaluate(nn, [test_unseen]).accuracy > 90.0
    assert evaluate(bn, [test_unseen]).accuracy < 60.0


def test_nnk2_learns_repeat_last_action_where_nn_cannot():
    train = [repeat_last_trace(s) for s in range(6)]
    test = [repeat_last_trace(100 + s) for s in range(2)]
    nn = evaluate(make_model("nn").fit(train), test).accuracy
    nnk2 = evaluate(make_model("nnk2").fit(train), test).accuracy
    assert nn < 35.0
    assert nnk2 > 80.0


def test_nn_fits_are_reproducible_and_seeded():
    train = [repeat_last_trace(s, T=200) for s in range(2)]
    a = NNkModel(seed=7, max_iter=50).fit(train)
    b = NNkModel(seed=7, max_iter=50).fit(train)
    c = NNkModel(seed=8, max_iter=50).fit(train)
    for wa, wb in zip(a.coefs_, b.coefs_):
        np.testing.assert_array_equal(wa, wb)
    assert not np.array_equal(a.coefs_[0], c.coefs_[0])
    assert set(a.fit_stats_) >= {"n_iter", "loss", "converged", "fit_seconds"}


# --- GRU ---------------------------------------------------------------------------------------------------
@needs_torch
def test_gru_numpy_filter_equals_torch_forward_and_is_reproducible():
    import torch

    train = [repeat_last_trace(s, T=300) for s in range(3)]
    m = GRUModel(hidden=8, epochs=3, seed=5).fit(train)
    m2 = GRUModel(hidden=8, epochs=3, seed=5).fit(train)
    for name, arr in m.get_arrays().items():
        np.testing.assert_array_equal(arr, m2.get_arrays()[name])
    gru = torch.nn.GRU(m.inputs(train[0]).shape[1], 8, batch_first=True).double()
    with torch.no_grad():
        gru.weight_ih_l0.copy_(torch.from_numpy(m.weight_ih_))
        gru.weight_hh_l0.copy_(torch.from_numpy(m.weight_hh_))
        gru.bias_ih_l0.copy_(torch.from_numpy(m.bias_ih_))
        gru.bias_hh_l0.copy_(torch.from_numpy(m.bias_hh_))
        out, _ = gru(torch.from_numpy(m.inputs(train[1]))[None])
        logits = out[0].numpy() @ m.out_weight_.T + m.out_bias_
    ref = np.exp(logits - logits.max(axis=1, keepdims=True))
    ref /= ref.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(m.predict_proba_trace(train[1]), ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(filter_probs(m, train[1]), ref, rtol=1e-9, atol=1e-12)


@needs_torch
def test_gru_learns_repeat_last_action():
    train = [repeat_last_trace(s) for s in range(6)]
    test = [repeat_last_trace(100 + s) for s in range(2)]
    assert evaluate(GRUModel(epochs=100).fit(train), test).accuracy > 80.0


#: Makes ``import torch`` fail as if PyTorch were not installed. (Not ``sys.modules["torch"] = None``: scipy, which
#: scikit-learn imports, reads ``sys.modules["torch"].Tensor`` whenever the key is present.)
_NO_TORCH = (
    "import sys\n"
    "class _NoTorch:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    "        if name.split('.')[0] == 'torch':\n"
    "            raise ModuleNotFoundError(\"No module named 'torch'\", name='torch')\n"
    "sys.meta_path.insert(0, _NoTorch())\n"
)


def test_gru_module_imports_without_torch_and_says_how_to_install_it():
    code = _NO_TORCH + (
        "from lfo_learner.models.gru import GRUModel, gru_available\n"
        "from lfo_learner.errors import ModelUnavailableError\n"
        "from lfo_learner.data.traces import Trace\n"
        "import numpy as np\n"
        "assert not gru_available()\n"
        "tr = Trace(x=np.zeros((3, 1)), y=np.zeros(3), x_cards=(2,), n_actions=5)\n"
        "try:\n"
        "    GRUModel().fit([tr])\n"
        "except ModelUnavailableError as e:\n"
        "    print(e)\n"
    )
    env_path = ":".join(str(REPO / "src" / p) for p in ("lfo_msgs_py", "lfo_sim", "lfo_learner"))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env={"PYTHONPATH": env_path}, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert "pip install torch==2.13.0" in out.stdout


# --- Oracle ------------------------------------------------------------------------------------------------
def test_oracle_predicts_the_recorded_distribution_and_evaluates():
    test = [repeat_last_trace(s, T=100) for s in range(2)]
    o = OracleModel()
    np.testing.assert_allclose(o.predict_proba_trace(test[0]), test[0].oracle_probs)
    res = evaluate(o, test)
    expected = np.mean(np.concatenate([np.argmax(t.oracle_probs, axis=1) == t.y for t in test])) * 100
    assert res.accuracy == pytest.approx(expected) and res.steps == 200
    np.testing.assert_allclose(filter_probs(o.filter_for_trace(test[0]), test[0]), test[0].oracle_probs)
    # live use: feed each step's recorded distribution
    f = o.make_filter()
    f.reset()
    f.set_step_probs([2.0, 0, 0, 0, 2.0])
    np.testing.assert_allclose(f.predict(np.zeros(8)), [0.5, 0, 0, 0, 0.5])
    f.update(0)
    with pytest.raises(OracleDataError, match="set_step_probs"):
        f.predict(np.zeros(8))


def test_oracle_rejects_traces_without_expert_probabilities():
    with pytest.raises(OracleDataError, match="expert/state"):
        evaluate(OracleModel(), [state_map_trace(0, T=10)])
    with pytest.raises(OracleDataError):
        OracleFilter(np.array([[0.0, 0, 0, 0, 0]]))
    with pytest.raises(OracleDataError, match="holds 1 recorded steps"):
        f = OracleFilter(np.full((1, A), 0.2))
        f.predict(np.zeros(8))
        f.update(0)
        f.predict(np.zeros(8))


# --- every kind --------------------------------------------------------------------------------------------
FAST_CONFIGS = {
    "bn": {},
    "bnk": {"k": 3},
    "bnk2": {},
    "nn": {"max_iter": 100},
    "nnk": {"k": 3, "max_iter": 100},
    "nnk2": {"max_iter": 100},
    "gru": {"epochs": 2, "hidden": 8},
    "oracle": {},
}


@pytest.mark.parametrize("kind", sorted(FAST_CONFIGS))
def test_every_kind_fits_filters_and_evaluates(kind):
    if kind == "gru" and not gru_available():
        pytest.skip("PyTorch not installed")
    train = [repeat_last_trace(s, T=150) for s in range(3)]
    test = [repeat_last_trace(50 + s, T=80) for s in range(2)]
    m = make_model(kind, **FAST_CONFIGS[kind]).fit(train)
    res = evaluate(m, test)
    assert isinstance(res, EvalResult) and res.steps == 160 and 0.0 <= res.accuracy <= 100.0
    assert np.isfinite(res.log_likelihood) and res.confusion.sum() == 160
    for tr in test:
        p = m.predict_proba_trace(tr)
        np.testing.assert_allclose(p.sum(axis=1), 1.0)
        f = m.filter_for_trace(tr) if kind == "oracle" else m.make_filter()
        # the filter is reusable across episodes: reset, then the same numbers as the whole-trace path
        for _ in range(2):
            f.reset()
            got = []
            for t in range(len(tr)):
                got.append(f.predict(tr.x[t]))
                f.update(int(tr.y[t]))
            np.testing.assert_allclose(np.array(got), p, atol=1e-12)


# --- registry ----------------------------------------------------------------------------------------------
def test_registry_kinds_aliases_and_errors():
    kinds = model_kinds()
    for k in ("bn", "bnk", "bnk2", "nn", "nnk", "nnk2", "gru", "oracle", "lfodbn", "iohmm"):
        assert k in kinds and k in MODEL_KINDS
    assert MODEL_KINDS["bnk2"] is BNkModel and MODEL_KINDS["nn"] is NNModel
    assert make_model("bnk2").k == 2 and make_model("nnk2").k == 2 and make_model("bnk", k=4).k == 4
    assert "k" not in model_params("bnk2") and "k" in model_params("bnk")
    with pytest.raises(UnknownModelKindError, match="known kinds: bn, bnk"):
        make_model("svm")
    with pytest.raises(ModelConfigError, match="takes no parameter hidden.*alpha"):
        make_model("bn", hidden=3)
    with pytest.raises(ModelConfigError, match="fixes k=2"):
        make_model("bnk2", k=3)
    with pytest.raises(ModelConfigError, match="activation"):
        make_model("nn", activation="softsign")
    with pytest.raises(ModelConfigError, match="alpha"):
        make_model("bnk", alpha=-1)


def test_registry_dbn_kinds_are_lazy():
    dbn = REPO / "src/lfo_learner/lfo_learner/models/dbn.py"
    for kind in ("lfodbn", "iohmm"):
        if dbn.exists():
            assert MODEL_KINDS[kind].kind == kind
        else:
            with pytest.raises(ModelUnavailableError, match="lfo_learner.models.dbn"):
                make_model(kind)

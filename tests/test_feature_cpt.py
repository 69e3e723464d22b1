"""Feature-based CPTs (lfo issue 10): the log-linear M-step, generalised EM, recovery, unseen rows, files."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lfo_learner.data.synthetic import DBNParams, sample_traces
from lfo_learner.data.traces import Trace
from lfo_learner.errors import ModelConfigError
from lfo_learner.models import feature_cpt as fc
from lfo_learner.models.base import evaluate
from lfo_learner.models.dbn import IOHMM, DBNModel, paper_config
from lfo_learner.models.io import load_model, save_model

X_CARDS = (2, 2, 2)


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=-1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=-1, keepdims=True)


def _feature_params(seed: int, K: int = 2, A: int = 3, scale: float = 2.5) -> DBNParams:
    """A known feature-CPT LfODBN: every row a softmax of random weights on phi(x) (no residual)."""
    rng = np.random.default_rng(seed)
    n_x = int(np.prod(X_CARDS))
    phi = fc.design(np.arange(n_x), X_CARDS)
    D = phi.shape[1]
    We = rng.normal(0, scale, (K, A, D))
    emit = _softmax(np.einsum("xd,cad->cxa", phi, We))  # (K, n_x, A)
    Wt = rng.normal(0, scale, (A, K, K, D))
    Wt[:, np.arange(K), np.arange(K), 0] += 3.0  # sticky states: memory worth learning
    trans = _softmax(np.einsum("xd,gijd->ixgj", phi, Wt))  # (K, n_x, A, K)
    return DBNParams(np.full(K, 1.0 / K), trans, emit)


def _traces(seed: int, n: int, T: int, params: DBNParams | None = None) -> list[Trace]:
    params = params if params is not None else _feature_params(seed)
    return sample_traces(params, n, T, np.random.default_rng(100 + seed), x_cards=X_CARDS)


# --- the M-step ------------------------------------------------------------------------------------------
def test_design_one_hots_and_pairs() -> None:
    phi = fc.design(np.array([0, 5]), (2, 3))
    assert phi.tolist() == [[1, 1, 0, 1, 0, 0], [1, 0, 1, 0, 0, 1]]
    pairs = fc.design(np.array([5]), (2, 3), pairs=True)
    assert pairs.shape == (1, fc.design_width((2, 3), pairs=True)) == (1, 12)
    assert pairs[0, 6:].tolist() == [0, 0, 0, 0, 0, 1]  # (f0, f1) = (1, 2) -> pair index 1 * 3 + 2


def test_m_step_equals_scikit_learn_weighted_logistic_regression() -> None:
    """One row group's M-step is a weighted multinomial logistic regression: the same optimum as sklearn's
    LogisticRegression on the contexts with the expected counts as sample weights (C = 1 / l2)."""
    sklearn_lm = pytest.importorskip("sklearn.linear_model")
    rng = np.random.default_rng(0)
    n_x, n_out, l2 = 8, 4, 0.7
    phi = fc.design(np.arange(n_x), X_CARDS)
    cnt = rng.gamma(1.0, 3.0, (n_x, 1, n_out))
    cpt = fc.LogLinearCPT.zeros(1, 1, n_out, phi.shape[1], n_x, residual=False)
    fitted, q = fc.m_step(cpt, cnt, phi, np.zeros(n_x, dtype=np.int64), l2, 0.0, maxiter=500)
    X = np.repeat(phi, n_out, axis=0)
    y = np.tile(np.arange(n_out), n_x)
    w = cnt[:, 0, :].reshape(-1)
    ref = sklearn_lm.LogisticRegression(C=1.0 / l2, fit_intercept=False, tol=1e-12, max_iter=10_000)
    ref.fit(X, y, sample_weight=w)
    ours = fc.rows(fitted, phi, np.zeros(n_x, dtype=np.int64))[:, 0, :]
    np.testing.assert_allclose(ours, ref.predict_proba(phi), atol=1e-5)
    # and Q is what objective() says at the optimum, and no other point nearby beats it
    assert q == pytest.approx(fc.objective(fitted, cnt, phi, np.zeros(n_x, dtype=np.int64), l2, 0.0))
    for _ in range(5):
        moved = fc.LogLinearCPT(fitted.W + rng.normal(0, 1e-3, fitted.W.shape), None)
        assert fc.objective(moved, cnt, phi, np.zeros(n_x, dtype=np.int64), l2, 0.0) <= q + 1e-9


L2, L2C = 0.5, 2.0


def _grouped_fit(seed: int, n_ctx: int, R: int, shared: bool):
    """An M-step over 2 row groups with per-context residuals (and, with ``shared``, a shared part), run to its
    optimum: (fitted, q, cnt, phi, group)."""
    rng = np.random.default_rng(seed)
    G, n_out = 2, 3
    x = rng.integers(0, 8, n_ctx)
    group = np.arange(n_ctx) % G
    phi = fc.design(x, X_CARDS)
    cnt = rng.gamma(1.0, 2.0, (n_ctx, R, n_out))
    cpt = fc.LogLinearCPT.zeros(G, R, n_out, phi.shape[1], n_ctx, residual=True, shared=shared)
    fitted, q = fc.m_step(cpt, cnt, phi, group, L2, L2C, maxiter=1000)
    return fitted, q, cnt, phi, group


def _assert_stationary(fitted, cnt, phi, group, coords) -> None:
    """The objective's central-difference derivative vanishes at ``fitted`` along each (array, index)."""
    h = 1e-5
    for arr_name, idx in coords:
        vals = []
        for sgn in (1, -1):
            moved = fitted.copy()
            getattr(moved, arr_name)[idx] += sgn * h
            vals.append(fc.objective(moved, cnt, phi, group, L2, L2C))
        assert abs(vals[0] - vals[1]) / (2 * h) < 1e-4


def test_m_step_with_groups_and_residual_is_the_numeric_optimum() -> None:
    """Several row groups and per-context residuals: the gradient vanishes at the result (brute-force check by
    central differences of the objective)."""
    fitted, _q, cnt, phi, group = _grouped_fit(1, n_ctx=10, R=2, shared=False)
    _assert_stationary(fitted, cnt, phi, group,
                       [("W", (1, 0, 2, 3)), ("W", (0, 1, 0, 0)), ("U", (4, 1, 1)), ("U", (0, 0, 2))])


def test_shared_weights_m_step_is_the_numeric_optimum_and_folds_into_the_rows() -> None:
    """Rows with a part shared by the rows of a group: the gradient vanishes at the result in W, S and U alike,
    and the folded weights (what a file stores) give the same rows without S."""
    fitted, q, cnt, phi, group = _grouped_fit(5, n_ctx=12, R=3, shared=True)
    assert q == pytest.approx(fc.objective(fitted, cnt, phi, group, L2, L2C))
    assert np.abs(fitted.S).max() > 0.05  # the shared part is used
    _assert_stationary(fitted, cnt, phi, group,
                       [("W", (1, 0, 2, 3)), ("S", (0, 1, 0)), ("S", (1, 2, 4)), ("U", (4, 1, 1))])
    folded = fc.LogLinearCPT(fitted.folded(), fitted.U)
    np.testing.assert_allclose(fc.rows(folded, phi, group), fc.rows(fitted, phi, group), atol=1e-12)


def test_shared_weights_carry_a_rule_to_a_state_that_never_met_its_perception() -> None:
    """Row 0 saw feature 0 = 1 always with output 1; row 1 never saw feature 0 = 1. With shared weights row 1's
    row for that perception leans to output 1 too; without, it stays at its own (uninformed) mix."""
    phi = fc.design(np.arange(8), X_CARDS)
    f0 = np.array(np.unravel_index(np.arange(8), X_CARDS))[0]
    cnt = np.zeros((8, 2, 2))
    cnt[f0 == 1, 0, 1] = 20.0  # row 0: f0 = 1 -> output 1
    cnt[f0 == 0, 0, 0] = 20.0  # row 0: f0 = 0 -> output 0
    cnt[f0 == 0, 1, :] = 10.0  # row 1: only f0 = 0, outputs even
    group = np.zeros(8, dtype=np.int64)
    p = {}
    for shared in (False, True):
        cpt = fc.LogLinearCPT.zeros(1, 2, 2, phi.shape[1], 8, residual=False, shared=shared)
        fitted, _ = fc.m_step(cpt, cnt, phi, group, 1.0, 0.0, maxiter=500)
        p[shared] = fc.rows(fitted, phi, group)[f0 == 1, 1, 1].mean()
    assert p[False] == pytest.approx(0.5, abs=0.05) and p[True] > 0.8


def test_bias_rows_m_step_equals_scikit_learn_on_state_one_hots_and_shared_features() -> None:
    """Rows that keep only their constant column (``row_features=False``): p(o | r, x) = softmax(b[r, o] +
    S[o] . phi(x)) is one multinomial logistic regression on [one-hot(r), phi(x)] with every weight under the
    same L2, so sklearn's optimum on the (context, row) pairs weighted by the counts is ours; the rows' feature
    columns stay exactly zero and Q never decreases."""
    sklearn_lm = pytest.importorskip("sklearn.linear_model")
    rng = np.random.default_rng(4)
    n_x, R, n_out, l2 = 8, 3, 4, 0.7
    phi = fc.design(np.arange(n_x), X_CARDS)
    group = np.zeros(n_x, dtype=np.int64)
    cnt = rng.gamma(1.0, 3.0, (n_x, R, n_out))
    cpt = fc.LogLinearCPT.zeros(1, R, n_out, phi.shape[1], n_x, residual=False, shared=True)
    q0 = fc.objective(cpt, cnt, phi, group, l2, 0.0)
    fitted, q = fc.m_step(cpt, cnt, phi, group, l2, 0.0, maxiter=500, row_features=False)
    assert q >= q0 and q == pytest.approx(fc.objective(fitted, cnt, phi, group, l2, 0.0))
    assert not np.any(fitted.W[..., 1:]) and np.abs(fitted.W[..., 0]).max() > 0.05
    Z = np.concatenate([np.repeat(np.eye(R)[None], n_x, axis=0), np.repeat(phi[:, None, :], R, axis=1)], axis=2)
    Z = Z.reshape(n_x * R, -1)  # one sample per (context, row)
    X = np.repeat(Z, n_out, axis=0)
    y = np.tile(np.arange(n_out), n_x * R)
    ref = sklearn_lm.LogisticRegression(C=1.0 / l2, fit_intercept=False, tol=1e-12, max_iter=10_000)
    ref.fit(X, y, sample_weight=cnt.reshape(-1))
    ours = fc.rows(fitted, phi, group).reshape(n_x * R, n_out)
    np.testing.assert_allclose(ours, ref.predict_proba(Z), atol=1e-5)
    with pytest.raises(ValueError, match="shared part"):
        fc.m_step(fc.LogLinearCPT.zeros(1, R, n_out, phi.shape[1], n_x, residual=False), cnt, phi, group, l2, 0.0,
                  row_features=False)
    moved = fitted.copy()
    moved.W[0, 0, 0, 2] = 0.3
    with pytest.raises(ValueError, match="start at zero"):
        fc.m_step(moved, cnt, phi, group, l2, 0.0, row_features=False)


def test_bias_rows_carry_every_rule_of_the_perception_to_every_state() -> None:
    """Row 0 saw feature 0 = 1 (say "right is blocked") many times and never took output 1 there; row 1 saw it
    on two steps, both with output 1, and otherwise always took output 1. With feature weights of its own row 1
    learns from those two steps that it keeps output 1 where feature 0 = 1 (0.9); with a bias alone the rule
    learned in row 0 holds in row 1 too, and pulls that output well down (0.7)."""
    phi = fc.design(np.arange(8), X_CARDS)
    f0 = np.array(np.unravel_index(np.arange(8), X_CARDS))[0]
    cnt = np.zeros((8, 2, 2))
    cnt[f0 == 1, 0, 0] = 30.0
    cnt[f0 == 0, 0, :] = 15.0
    cnt[f0 == 0, 1, 1] = 30.0
    cnt[np.nonzero(f0 == 1)[0][:2], 1, 1] = 1.0
    group = np.zeros(8, dtype=np.int64)
    p = {}
    for own in (True, False):
        cpt = fc.LogLinearCPT.zeros(1, 2, 2, phi.shape[1], 8, residual=False, shared=True)
        fitted, _ = fc.m_step(cpt, cnt, phi, group, 1.0, 0.0, maxiter=500, row_features=own)
        p[own] = fc.rows(fitted, phi, group)[f0 == 1, 1, 1].mean()
    assert p[True] > 0.85 and p[False] < p[True] - 0.15


def test_m_step_never_decreases_q_even_with_one_iteration() -> None:
    rng = np.random.default_rng(2)
    phi = fc.design(np.arange(8), X_CARDS)
    group = np.zeros(8, dtype=np.int64)
    cpt = fc.LogLinearCPT(rng.normal(0, 3, (1, 3, 4, phi.shape[1])), rng.normal(0, 1, (8, 3, 4)))
    for _ in range(5):
        cnt = rng.gamma(0.5, 5.0, (8, 3, 4))
        q0 = fc.objective(cpt, cnt, phi, group, 1.0, 1.0)
        new, q1 = fc.m_step(cpt, cnt, phi, group, 1.0, 1.0, maxiter=1)
        assert q1 >= q0 - 1e-9
        cpt = new


# --- EM --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("cpt", ["features", "emission"])
@pytest.mark.parametrize("init", ["history", "random"])
@pytest.mark.parametrize("residual", [1.0, None])
@pytest.mark.parametrize("shared", [False, True])
def test_generalised_em_never_decreases_the_penalised_loglik(cpt: str, init: str, residual: float | None,
                                                             shared: bool) -> None:
    traces = _traces(3, 6, 150)
    m = DBNModel(n_states=3, n_iter=25, tol=0.0, n_restarts=2, init=init, cpt=cpt, cpt_context_l2=residual,
                 combine="best", cpt_shared=shared).fit(traces)
    for hist in m.restart_histories_:
        assert np.all(np.diff(hist) >= -1e-7 * np.abs(hist[:-1])), np.diff(hist).min()
    # J = data log-likelihood + the L2 log prior: the recorded data part is what score() says
    assert m.data_loglik_history_[-1] == pytest.approx(m.score(traces), rel=1e-9)
    assert m.loglik_history_[-1] <= m.data_loglik_history_[-1] + 1e-9


@pytest.mark.parametrize("cpt", ["features", "emission"])
def test_generalised_em_with_a_bias_per_state_never_decreases_the_penalised_loglik(cpt: str) -> None:
    traces = _traces(3, 6, 150)
    m = DBNModel(n_states=3, n_iter=25, tol=0.0, n_restarts=2, cpt=cpt, combine="best", cpt_shared=True,
                 cpt_state_weights="bias").fit(traces)
    for hist in m.restart_histories_:
        assert np.all(np.diff(hist) >= -1e-7 * np.abs(hist[:-1])), np.diff(hist).min()
    assert m.data_loglik_history_[-1] == pytest.approx(m.score(traces), rel=1e-9)
    # the stored (folded) rows: every state's feature weights are the shared ones
    W = m.emit_weights_
    np.testing.assert_array_equal(W[:, 1:, :, 1:], np.broadcast_to(W[:, :1, :, 1:], W[:, 1:, :, 1:].shape))


def test_custom_estep_is_injectable_and_gives_the_same_fit() -> None:
    """The E-step is one call (issue 14 distributes it): summing two shards' counts equals the local batch."""
    from lfo_learner.models import inference as fb
    from lfo_learner.models.dbn import _flatten

    traces = _traces(4, 4, 100)
    ref = DBNModel(n_states=2, n_iter=8, n_restarts=1, cpt="features").fit(traces)
    m = DBNModel(n_states=2, n_iter=8, n_restarts=1, cpt="features")
    m._validate()
    m._record_traces(traces)
    data = _flatten(traces, m._n_fb)
    _, tctx, _, ectx = m._contexts(data)
    calls = []

    def sharded(params):
        calls.append(1)
        out = None
        for lo, hi in ((0, 2), (2, 4)):
            s, e = data.offsets[lo], data.offsets[hi]
            off = data.offsets[lo: hi + 1] - s
            ll, cs, ct, ce, _ = fb.batch_estep(params["start"], params["trans"], params["emit"], tctx[s:e],
                                               ectx[s:e], data.y[s:e], off)
            out = (ll, cs, ct, ce) if out is None else tuple(a + b for a, b in zip(out, (ll, cs, ct, ce)))
        return out

    m._fit_em(data, 2, None, estep=sharded)
    assert len(calls) >= 8
    np.testing.assert_allclose(m.loglik_history_, ref.loglik_history_, rtol=1e-9)
    np.testing.assert_allclose(m.emit_table_, ref.emit_table_, rtol=1e-8, atol=1e-12)


def test_em_recovers_a_feature_cpt_model() -> None:
    """Data from a known feature-CPT LfODBN: the fit predicts held-out traces as well as the truth (likelihood
    within 0.02 nats/step, accuracy within 1.5 points), and its emission rows match up to relabelling."""
    params = _feature_params(5)
    train = _traces(5, 30, 200, params)
    test = sample_traces(params, 10, 200, np.random.default_rng(999), x_cards=X_CARDS)
    m = DBNModel(n_states=2, n_iter=150, n_restarts=4, cpt="features", cpt_l2=0.1, cpt_context_l2=None,
                 combine="best").fit(train)
    truth = params.model(X_CARDS)
    n = sum(len(t) for t in test)
    assert m.score(test) / n >= truth.score(test) / n - 0.02
    assert evaluate(m, test).accuracy >= evaluate(truth, test).accuracy - 1.5
    E = m.dense_emit()
    w = np.zeros(E.shape[:2])
    for tr in train:
        np.add.at(w, (np.asarray(tr.meta["hidden_states"]), tr.x_index()), 1)
    tv = min(float((np.abs(E[list(p)] - params.emit).sum(-1) * w).sum() / w.sum() / 2)
             for p in itertools.permutations(range(2)))
    assert tv < 0.06


# --- unseen contexts, the filter, files --------------------------------------------------------------------
def _fit_without_feature0(cpt: str = "features", shared: bool = False) -> tuple[DBNModel, list[Trace], Trace]:
    traces = _traces(6, 6, 150)
    train = []
    for tr in traces[:-1]:
        keep = tr.x[:, 0] == 0
        train.append(Trace(tr.x[keep], tr.y[keep], tr.x_cards, tr.n_actions))
    m = DBNModel(n_states=2, n_iter=15, n_restarts=2, cpt=cpt, cpt_shared=shared).fit(train)
    return m, train, traces[-1]


@pytest.mark.parametrize("shared", [False, True])
def test_an_unseen_context_gets_the_row_of_its_features(shared: bool) -> None:
    m, _, _ = _fit_without_feature0(shared=shared)
    unseen = [x for x in range(8) if x not in set(m.emit_keys_.tolist())]
    assert unseen and all(np.unravel_index(x, X_CARDS)[0] == 1 for x in unseen)
    K, A = m.n_states_, m.n_actions_
    for x in unseen:
        phi = fc.design(np.array([x]), X_CARDS)[0]
        expect = _softmax(np.einsum("d,cad->ca", phi, m.emit_weights_[0]))  # (K, A)
        np.testing.assert_allclose(m.unseen_emit(x), expect.T, rtol=1e-12)
        assert m.unseen_emit(x).shape == (A, K)
        for yp in range(A):
            T = m.unseen_trans(x * A + yp)
            R = m.trans_weights_.shape[0]
            k = K // R
            for r in range(R):
                blk = _softmax(np.einsum("d,ijd->ij", phi, m.trans_weights_[r, yp]))
                np.testing.assert_allclose(T[r * k:(r + 1) * k, r * k:(r + 1) * k], blk, rtol=1e-12)
            np.testing.assert_allclose(T.sum(axis=1), 1.0)
    # and differs between two unseen perceptions (a back-off would give one row for both)
    assert not np.allclose(m.unseen_emit(unseen[0]), m.unseen_emit(unseen[-1]))


@pytest.mark.parametrize(("cpt", "shared"), [("features", False), ("emission", False), ("features", True)])
def test_filter_equals_brute_force_enumeration_with_unseen_contexts(cpt: str, shared: bool) -> None:
    m, _, test = _fit_without_feature0(cpt, shared)
    tr = Trace(test.x[:6], test.y[:6], test.x_cards, test.n_actions)
    assert (tr.x[:, 0] == 1).any()  # the trace holds contexts never seen in training
    K, A = m.n_states_, m.n_actions_
    xi = tr.x_index()
    E = m.dense_emit()  # (K, n_x, A), unseen rows from the features
    Tr = m.dense_trans()  # (K, n_x, A', K)
    f = m.make_filter()
    f.reset()
    for t in range(len(tr)):
        p = f.predict(tr.x[t])
        # brute force: sum over every hidden path c_1..c_t of p(c, y_<t, y_t = a | x)
        joint = np.zeros(A)
        for path in itertools.product(range(K), repeat=t + 1):
            w = m.start_[path[0]]
            for s in range(1, t + 1):
                w *= Tr[path[s - 1], xi[s], tr.y[s - 1] if m.action_feedback else 0, path[s]]
            for s in range(t):
                w *= E[path[s], xi[s], tr.y[s]]
            joint += w * E[path[t], xi[t]]
        np.testing.assert_allclose(p, joint / joint.sum(), rtol=1e-9, atol=1e-12)
        f.update(int(tr.y[t]))
    np.testing.assert_allclose(m.predict_proba_trace(tr)[-1], p, rtol=1e-10)


@pytest.mark.parametrize(("cpt", "shared"), [("features", False), ("emission", False), ("emission", True)])
def test_save_load_gives_identical_predictions(cpt: str, shared: bool, tmp_path) -> None:
    m, _, test = _fit_without_feature0(cpt, shared)
    path = save_model(m, tmp_path / "m.npz")
    loaded, meta = load_model(path)
    assert meta["config"]["cpt"] == cpt and loaded.cpt == cpt
    assert meta["config"]["cpt_shared"] == shared and loaded.cpt_shared == shared
    stored, back = m.get_arrays(), loaded.get_arrays()
    assert set(stored) == set(back)
    for name in stored:  # the file gives back every array bit for bit
        np.testing.assert_array_equal(back[name], stored[name], err_msg=name)
    # the predictions from them agree to rounding: an unseen context's row is a matrix product computed by each
    # model object, whose last bit can differ with the arrays' memory alignment (seen in 1 of 4 runs)
    np.testing.assert_allclose(loaded.predict_proba_trace(test), m.predict_proba_trace(test), rtol=1e-12, atol=0)
    f1, f2 = m.make_filter(), loaded.make_filter()
    for f in (f1, f2):
        f.reset()
    for t in range(len(test)):
        np.testing.assert_allclose(f1.predict(test.x[t]), f2.predict(test.x[t]), rtol=1e-12, atol=0)
        f1.update(int(test.y[t]))
        f2.update(int(test.y[t]))


def test_damaged_feature_weights_are_refused(tmp_path) -> None:
    from lfo_learner.errors import ModelArraysError

    m, _, _ = _fit_without_feature0()
    arrays = m.get_arrays()
    arrays["emit_weights"] = arrays["emit_weights"][..., :-1]
    fresh = DBNModel(**m.get_params())
    fresh.x_cards_, fresh.n_actions_ = m.x_cards_, m.n_actions_
    with pytest.raises(ValueError, match="emit_weights"):
        fresh.set_arrays(arrays)
    del arrays["emit_weights"]
    with pytest.raises(ValueError, match="emit_weights"):
        fresh.set_arrays(arrays)
    assert issubclass(ModelArraysError, Exception)


def test_config_validation_auto_states_and_the_paper_setting() -> None:
    with pytest.raises(ModelConfigError):
        DBNModel(cpt="neural")._validate()
    with pytest.raises(ModelConfigError):
        DBNModel(cpt="features", cpt_l2=0.0)._validate()
    for bad in (dict(cpt_state_weights="none", cpt="emission", cpt_shared=True),
                dict(cpt_state_weights="bias", cpt="tabular", cpt_shared=True),
                dict(cpt_state_weights="bias", cpt="emission", cpt_shared=False)):
        with pytest.raises(ModelConfigError, match="cpt_state_weights"):
            DBNModel(**bad)._validate()
    assert paper_config()["cpt"] == "tabular" and paper_config()["n_states"] == 4
    traces = _traces(7, 4, 120)
    m = DBNModel(n_states="auto", state_candidates=(1, 2), n_iter=10, n_restarts=1, cpt="features").fit(traces)
    assert m.n_states_ in (1, 2) and set(m.state_scores_) == {1, 2}
    io = IOHMM(n_states=2, n_iter=5, n_restarts=1, cpt="features").fit(traces)
    assert io.trans_weights_.shape[1] == 1  # one transition group without action feedback


# --- the command ------------------------------------------------------------------------------------------
def _lfo(*args: str):
    import subprocess
    import sys
    from pathlib import Path

    from lfo_learner.tools.processes import ros_env

    exe = str(Path(sys.prefix) / "bin" / "lfo")
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=300, env=ros_env())


def test_lfo_train_cpt_option(tmp_path) -> None:
    import json
    from pathlib import Path

    bag = str(Path(__file__).resolve().parent.parent / "bags" / "zz-8x8-0.mcap")
    out = tmp_path / "m.npz"
    res = _lfo("train", bag, "-o", str(out), "--cpt", "features", "--states", "auto", "--iterations", "3",
               "--restarts", "1", "--json")
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["config"]["cpt"] == "features"
    model, meta = load_model(out)
    assert model.cpt == "features" and meta["config"]["cpt"] == "features"
    from lfo_learner.learning.training import DEFAULTS, model_config

    assert model_config("lfodbn")["cpt"] == DEFAULTS["lfodbn"]["cpt"]  # no --cpt: the best setting's
    assert model_config("lfodbn", setting="paper")["cpt"] == "tabular"
    res = _lfo("train", bag, "-o", str(out), "--cpt-state-weights", "bias", "--iterations", "3", "--restarts", "1",
               "--json")
    assert res.returncode == 0, res.stderr
    assert load_model(out)[0].cpt_state_weights == "bias"
    for bad in (["--cpt", "neural"], ["--model", "bn", "--cpt", "features"], ["--states", "many"],
                ["--setting", "paper", "--cpt", "features"], ["--cpt", "tabular", "--cpt-state-weights", "bias"],
                ["--model", "bn", "--cpt-state-weights", "bias"], ["--cpt-state-weights", "own"],
                ["--model", "iohmm", "--cpt-state-weights", "bias"], ["--setting", "paper", "--cpt-state-weights",
                                                                       "bias"]):
        res = _lfo("train", bag, "-o", str(tmp_path / "x.npz"), *bad)
        assert res.returncode == 2, (bad, res.stderr)
        assert "Traceback" not in res.stderr and res.stderr.strip()


def test_files_from_before_the_cpt_parameter_load_as_tabular(tmp_path) -> None:
    """A model file written before ``cpt`` existed has no such key in its config: it must load as the tabular
    model it is, whatever the class default (the format version did not change)."""
    import json

    traces = _traces(8, 3, 80)
    m = DBNModel(n_states=2, n_iter=3, n_restarts=1).fit(traces)
    path = save_model(m, tmp_path / "old.npz")
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(arrays["__meta__"].tobytes().decode())
    for key in ("cpt", "cpt_l2", "cpt_context_l2", "cpt_pairs", "cpt_state_weights"):
        del meta["config"][key]
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    old = tmp_path / "old-format.npz"
    np.savez_compressed(old, **arrays)
    loaded, _ = load_model(old)
    assert loaded.cpt == "tabular" and loaded.cpt_state_weights == "features"
    assert DBNModel._legacy_params["cpt_state_weights"] == "features"  # what a file without the key meant
    np.testing.assert_allclose(loaded.predict_proba_trace(traces[0]), m.predict_proba_trace(traces[0]), rtol=1e-12,
                               atol=0)  # to rounding (memory alignment)


@pytest.mark.parametrize("k", [1, 2, 3, 5, 7, 8, 16])
def test_log_softmax_is_bit_for_bit_the_plain_formula(k: int) -> None:
    """The M-step's log softmax reduces over a transposed copy for speed; its numbers must be numpy's own
    (the README's figures were measured with the plain formula), for every row length, 8 and over included."""
    rng = np.random.default_rng(k)
    for shape in [(k,), (3, k), (93, 16, k), (2, 1, k)]:
        z = rng.standard_normal(shape) * 4.0
        z0 = z - z.max(axis=-1, keepdims=True)
        plain = z0 - np.log(np.exp(z0).sum(axis=-1, keepdims=True))
        got = fc._log_softmax(z)
        assert got.shape == z.shape and got.flags.c_contiguous
        np.testing.assert_array_equal(got, plain)


def test_sum_rows_is_bit_for_bit_numpys_sum_over_the_rows() -> None:
    """The shared part's gradient sums over the rows through a transposed copy, for speed: the same bits as
    numpy's ``sum(axis=1)`` for every shape the M-step meets, a single output (numpy's other order) included."""
    rng = np.random.default_rng(0)
    for n, R, n_out in itertools.product([1, 7, 93], [1, 2, 8, 16, 17, 32], [1, 2, 5, 16]):
        a = rng.standard_normal((n, R, n_out)) * 3.0
        np.testing.assert_array_equal(fc._sum_rows(a), a.sum(axis=1))

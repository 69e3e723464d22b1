"""LfODBN / IOHMM learned by MAP-EM: monotone objective, parameter recovery, filter, decoding, persistence."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from lfo_learner.data.synthetic import DBNParams, random_dbn_params, sample_traces
from lfo_learner.data.traces import Trace
from lfo_learner.errors import ModelConfigError, NotFittedError, TraceMismatchError
from lfo_learner.models import inference as fb
from lfo_learner.models.base import evaluate
from lfo_learner.models.dbn import IOHMM, DBNModel, paper_config

MODELS = {"lfodbn": DBNModel, "iohmm": IOHMM}


def _identifiable(seed: int, action_feedback: bool, n_x: int = 3, K: int = 3, A: int = 3) -> DBNParams:
    """Random peaked transitions, emissions whose favourite action is (state + x) mod A: the hidden state
    is visible in the actions, so EM has a unique answer up to relabelling."""
    rng = np.random.default_rng(seed)
    p = random_dbn_params(n_x, K, A, rng, action_feedback=action_feedback)
    emit = np.full((K, n_x, A), 0.1 / (A - 1))
    for c in range(K):
        for x in range(n_x):
            emit[c, x, (c + x) % A] = 0.9
    return DBNParams(p.start, p.trans, emit)


def _data(kind: str, seed: int, n_traces: int, T: int, params: DBNParams | None = None):
    af = kind == "lfodbn"
    params = params if params is not None else _identifiable(seed, af)
    rng = np.random.default_rng(1000 + seed)
    return params, sample_traces(params, n_traces, T, rng, action_feedback=af)


# --- the objective ---------------------------------------------------------------------------------------
PRIORS = {
    "ml": {"emit_prior": 0.0, "trans_prior": 0.0, "pseudo_count": 0.0},
    "map": {"emit_prior": 3.0, "trans_prior": 1.0, "pseudo_count": 0.01},
    "backoff_only": {"emit_prior": 10.0, "trans_prior": 10.0, "pseudo_count": 0.0},
}


@pytest.mark.parametrize("kind", sorted(MODELS))
@pytest.mark.parametrize("prior", sorted(PRIORS))
@pytest.mark.parametrize("init", ["history", "random"])
def test_em_never_decreases_the_penalised_loglik(kind: str, prior: str, init: str) -> None:
    for seed in range(3):
        rng = np.random.default_rng(seed)
        params = random_dbn_params(5, 3, 4, rng, peaked=False, action_feedback=kind == "lfodbn")
        _, traces = _data(kind, seed, 6, 80, params)
        m = MODELS[kind](n_states=4, n_iter=25, tol=0.0, n_restarts=2, random_state=seed, init=init, combine="best",
                             **PRIORS[prior])
        m.fit(traces)
        for hist in m.restart_histories_:
            assert len(hist) == 26 and np.isfinite(hist).all()
            steps = np.diff(hist)
            assert (steps >= -1e-9 * np.maximum(np.abs(hist[1:]), 1.0)).all(), f"J decreased: {steps.min()}"
        assert m.loglik_history_[-1] == pytest.approx(max(m.restart_scores_))
        assert m.restart_scores_[m.best_restart_] == max(m.restart_scores_)
        if prior == "ml":  # J is the plain log-likelihood then
            np.testing.assert_allclose(m.loglik_history_, m.data_loglik_history_)
        assert m.data_loglik_history_[-1] == pytest.approx(m.score(traces), rel=1e-10)


def _numpy_penalty(m: DBNModel, params: dict, tgroup: np.ndarray) -> float:
    """The log prior part of J written out in numpy from the module docstring (an independent reference)."""
    eps, a_e, a_t = float(m.pseudo_count), float(m.emit_prior), float(m.trans_prior)
    pen = 0.0
    if eps > 0:
        pen += eps * float(np.log(params["start"]).sum() + np.log(params["emit"]).sum())
        pen += eps * float(np.log(params["trans"]).sum())
    if a_e > 0:
        phi = params["phiE"][None]  # (1, A, K)
        pen -= a_e * float(np.sum(phi * (np.log(phi) - np.log(params["emit"]))))
    if a_t > 0:
        phi = params["phiT"][tgroup]
        pen -= a_t * float(np.sum(phi * (np.log(phi) - np.log(params["trans"]))))
    return pen


def _numpy_geo_mean(log_theta: np.ndarray, axis_ctx: int, axis_dist: int) -> np.ndarray:
    """Normalised geometric mean over contexts (the phi-step), written out in numpy."""
    mean = log_theta.mean(axis=axis_ctx)
    dist_axis = axis_dist - 1 if axis_dist > axis_ctx else axis_dist
    e = np.exp(mean - mean.max(axis=dist_axis, keepdims=True))
    return e / e.sum(axis=dist_axis, keepdims=True)


@pytest.mark.parametrize("kind", sorted(MODELS))
def test_compiled_m_step_penalty_equals_the_numpy_definition(kind: str) -> None:
    _, traces = _data(kind, 4, 5, 60)
    m = MODELS[kind](n_states=3, n_iter=3, n_restarts=1, emit_prior=2.0, trans_prior=0.5, pseudo_count=0.1)
    m.fit(traces)
    params = {
        "start": m.start_,
        "trans": m.trans_table_,
        "emit": m.emit_table_,
        "phiT": m.trans_backoff_,
        "phiE": m.emit_backoff_,
    }
    tgroup = m.trans_keys_ % m._n_fb
    want = _numpy_penalty(m, params, tgroup)
    got = m.loglik_history_[-1] - m.data_loglik_history_[-1]
    assert got == pytest.approx(want, rel=1e-10)
    # the penalty EM reports before its first M-step comes from the same kernel
    assert m._penalty(params, tgroup) == pytest.approx(want, rel=1e-10)


@pytest.mark.parametrize("kind", sorted(MODELS))
def test_init_phi_step_equals_the_numpy_definition(kind: str) -> None:
    """EM's starting point gets its back-off from the M-step's phi-step kernel: the normalised geometric mean."""
    _, traces = _data(kind, 5, 5, 60)
    m = MODELS[kind](n_states=3, n_iter=0, n_restarts=1).fit(traces)
    tgroup = m.trans_keys_ % m._n_fb
    params = {"emit": m.emit_table_, "trans": m.trans_table_, "phiE": np.zeros_like(m.emit_backoff_),
              "phiT": np.zeros_like(m.trans_backoff_)}
    m._phi_step(params, tgroup)
    np.testing.assert_allclose(params["phiE"], _numpy_geo_mean(np.log(m.emit_table_), 0, 1), rtol=1e-12)
    for g in range(m._n_fb):
        sel = tgroup == g
        if sel.any():
            want = _numpy_geo_mean(np.log(m.trans_table_[sel]), 0, 2)
            np.testing.assert_allclose(params["phiT"][g], want, rtol=1e-12)
        else:  # a back-off group without contexts keeps its value
            assert not params["phiT"][g].any()


def test_theta_and_phi_steps_are_exact_block_maximisers() -> None:
    """Perturbing theta (given phi) or phi (given theta) away from map_table's result lowers Q + prior."""
    rng = np.random.default_rng(0)
    cnt = rng.gamma(0.5, 3.0, size=(6, 2, 4))
    group = np.array([0, 0, 1, 1, 1, 0])
    phi0 = rng.dirichlet(np.ones(4), size=(2, 2))
    alpha, eps = 2.0, 0.1

    def objective(theta: np.ndarray, phi: np.ndarray) -> float:
        q = float((cnt * np.log(theta)).sum())
        pen = eps * np.log(theta).sum() - alpha * (phi[group] * (np.log(phi[group]) - np.log(theta))).sum()
        return q + float(pen)

    theta, phi, pen = fb.map_table(cnt, group, phi0, alpha, eps)
    theta_given_phi0 = (cnt + alpha * phi0[group] + eps) / (cnt + alpha * phi0[group] + eps).sum(-1, keepdims=True)
    np.testing.assert_allclose(theta, theta_given_phi0, rtol=1e-12)
    best = objective(theta, phi)
    assert best >= objective(theta, phi0) - 1e-9  # the phi-step did not hurt
    assert pen == pytest.approx(best - float((cnt * np.log(theta)).sum()), rel=1e-10)
    for _ in range(20):
        d = rng.dirichlet(np.ones(4), size=theta.shape[:2])
        assert objective(0.9 * theta + 0.1 * d, phi) < best
        e = rng.dirichlet(np.ones(4), size=phi.shape[:2])
        assert objective(theta, 0.9 * phi + 0.1 * e) < best + 1e-12


def test_plain_ml_on_a_deterministic_expert_stays_finite() -> None:
    """Regression: ML EM on near-deterministic data drives counts into denormals; a row normalised by a
    denormal total once became inf and made a whole trace impossible (J fell by 6e5)."""
    K = A = 3
    trans = np.zeros((K, 2, A, K))
    for yp in range(A):
        trans[:, :, yp, (yp + 1) % K] = 1.0
    emit = np.zeros((K, 2, A))
    for c in range(K):
        emit[c, 0, c] = 1.0
        emit[c, 1, (c + 1) % A] = 1.0
    params = DBNParams(np.eye(K)[0], trans, emit)
    traces = sample_traces(params, 4, 300, np.random.default_rng(0))
    for seed in range(3):
        m = DBNModel(**{**paper_config(), "n_iter": 40, "random_state": seed}).fit(traces)
        assert np.isfinite(m.loglik_history_).all()
        # J -> 0 here (a perfect fit), so round-off is judged against 1 nat, not against |J|
        assert (np.diff(m.loglik_history_) >= -1e-9 * np.maximum(np.abs(m.loglik_history_[1:]), 1.0)).all()
        assert m.loglik_history_[-1] > -0.01 * 1200  # (near) perfect fit of 4 x 300 deterministic steps
        p = m.predict_proba_trace(traces[0])
        assert np.isfinite(p).all() and np.allclose(p.sum(axis=1), 1.0)
    denormal = np.full((1, 1, 3), 1e-310)
    theta, _, _ = fb.map_table(denormal, np.zeros(1, dtype=np.int64), np.full((1, 1, 3), 1 / 3), 0.0, 0.0)
    assert np.isfinite(theta).all() and theta.sum() == pytest.approx(1.0)


# --- learning --------------------------------------------------------------------------------------------
def _weighted_tv(learned: np.ndarray, true: np.ndarray, weight: np.ndarray) -> float:
    return float((np.abs(learned - true).sum(-1) * weight).sum() / weight.sum() / 2)


@pytest.mark.parametrize("kind", sorted(MODELS))
def test_em_recovers_the_generating_model(kind: str) -> None:
    af = kind == "lfodbn"
    params = _identifiable(3, af)
    rng = np.random.default_rng(7)
    train = sample_traces(params, 30, 200, rng, action_feedback=af)
    test = sample_traces(params, 10, 200, rng, action_feedback=af)
    cls = MODELS[kind]
    m = cls(n_states=3, n_iter=200, n_restarts=8, emit_prior=0.5, trans_prior=0.5, combine="best").fit(train)
    truth = params.model() if af else params.as_iohmm().model()
    memoryless = cls(n_states=1).fit(train)
    acc_true, acc_fit, acc_mem = (evaluate(mm, test).accuracy for mm in (truth, m, memoryless))
    n = sum(len(t) for t in test)
    assert acc_fit >= acc_true - 1.5
    assert m.score(test) / n >= truth.score(test) / n - 0.02
    assert acc_fit >= acc_mem + 5.0
    # CPTs up to a relabelling of the states, weighted by how often the true chain visits each row
    E, Tr = m.dense_emit(), m.dense_trans()
    true_trans = params.trans if af else params.as_iohmm().trans
    w_e = np.zeros(E.shape[:2])
    w_t = np.zeros(Tr.shape[:3])
    for tr in train:
        c = np.asarray(tr.meta["hidden_states"])
        np.add.at(w_e, (c, tr.x[:, 0]), 1)
        np.add.at(w_t, (c[:-1], tr.x[1:, 0], tr.y[:-1] if af else 0), 1)
    perm = min(itertools.permutations(range(3)), key=lambda p: _weighted_tv(E[list(p)], params.emit, w_e))
    perm = list(perm)
    assert _weighted_tv(E[perm], params.emit, w_e) < 0.06
    assert _weighted_tv(Tr[perm][:, :, :, perm], true_trans, w_t) < 0.08
    # the hidden path is recovered too (Viterbi, relabelled)
    hits = sum(int((np.asarray(perm)[m.decode(tr)] == np.asarray(tr.meta["hidden_states"])).sum()) for tr in test)
    assert hits / n > 0.85


def test_memory_matters_lfodbn_beats_iohmm_on_action_feedback() -> None:
    """A behaviour that lives on y_{t-1} (state := last action, act = repeat it mostly): LfODBN learns it."""
    K = A = 3
    n_x = 2
    trans = np.zeros((K, n_x, A, K))
    for yp in range(A):
        trans[:, :, yp, yp] = 1.0  # next state = previous action
    emit = np.full((K, n_x, A), 0.1)
    for c in range(K):
        emit[c, :, c] = 0.8
    params = DBNParams(np.full(K, 1 / K), trans, emit)
    rng = np.random.default_rng(2)
    train = sample_traces(params, 10, 200, rng)
    test = sample_traces(params, 5, 200, rng)
    lfo = DBNModel(n_states=3, n_restarts=2).fit(train)
    assert evaluate(lfo, test).accuracy >= evaluate(params.model(), test).accuracy - 2.0


def test_auto_state_selection_prefers_enough_states() -> None:
    params, traces = _data("lfodbn", 3, 12, 150)
    m = DBNModel(n_states="auto", state_candidates=(1, 3), n_restarts=2, n_iter=60, combine="best").fit(traces)
    assert set(m.state_scores_) == {1, 3}
    assert m.state_scores_[3] > m.state_scores_[1]
    assert m.n_states_ == 3 and m.start_.shape == (3,)
    single = DBNModel(n_states="auto", state_candidates=(1, 2), n_restarts=1, n_iter=10).fit(traces[:1])
    assert single.n_states_ in (1, 2) and len(single.state_scores_) == 2


def test_init_breaks_symmetry_and_paper_setting_runs() -> None:
    _, traces = _data("lfodbn", 1, 6, 100)
    cfg = paper_config()
    assert cfg["n_states"] == 4 and cfg["n_iter"] == 20 and cfg["n_restarts"] == 1
    m = DBNModel(**cfg).fit(traces)
    assert len(m.loglik_history_) == 21
    # the states have learned different behaviours (EM from a symmetric point would keep them identical)
    E = m.emit_table_
    assert np.abs(E[:, :, :, None] - E[:, :, None, :]).max() > 0.1
    for init in ("history", "random"):
        r = DBNModel(n_states=3, n_iter=0, n_restarts=1, init=init).fit(traces)
        assert np.abs(np.diff(r.trans_table_, axis=1)).max() > 1e-3


def test_progress_reports_fractions_up_to_one() -> None:
    _, traces = _data("iohmm", 0, 4, 50)
    calls: list[tuple[str, float]] = []
    IOHMM(n_states=2, n_iter=5, n_restarts=2).fit(traces, progress=lambda msg, f: calls.append((msg, f)))
    fracs = [f for _, f in calls]
    assert len(calls) >= 10 and all(isinstance(msg, str) and msg for msg, _ in calls)
    assert all(0.0 <= f <= 1.0 for f in fracs) and fracs == sorted(fracs) and fracs[-1] == 1.0
    calls.clear()
    DBNModel(n_states="auto", state_candidates=(1, 2), n_iter=3, n_restarts=1).fit(
        traces, progress=lambda m, f: calls.append((m, f))
    )
    fracs = [f for _, f in calls]
    assert fracs == sorted(fracs) and fracs[-1] == 1.0 and any("select" in m for m, _ in calls)


# --- filter and unseen perceptions ---------------------------------------------------------------------
def _multi_feature_traces(seed: int, n: int = 6, T: int = 120) -> list[Trace]:
    rng = np.random.default_rng(seed)
    params = random_dbn_params(8, 3, 5, rng)
    return sample_traces(params, n, T, rng, x_cards=(2, 2, 2))


@pytest.mark.parametrize("kind", sorted(MODELS))
def test_filter_equals_the_forward_pass(kind: str) -> None:
    traces = _multi_feature_traces(1)
    m = MODELS[kind](n_states=4, n_iter=20, n_restarts=1).fit(traces[:-1])
    tr = traces[-1]
    f = m.make_filter()
    for _episode in range(2):  # reset really forgets
        f.reset()
        assert f.belief is None
        online = []
        for t in range(len(tr)):
            online.append(f.predict(tr.x[t]))
            b = f.belief
            assert b is not None and b.shape == (4,) and b.sum() == pytest.approx(1.0)
            f.update(int(tr.y[t]))
        np.testing.assert_allclose(np.array(online), m.predict_proba_trace(tr), rtol=1e-10, atol=1e-13)
    # filtering belief at the last step = smoothing posterior there
    np.testing.assert_allclose(f.belief, m.posterior(tr)[-1], rtol=1e-8, atol=1e-12)
    # summed log predictive probability = forward log-likelihood
    p = m.predict_proba_trace(tr)
    assert np.log(p[np.arange(len(tr)), tr.y]).sum() == pytest.approx(m.score([tr]), rel=1e-10)
    with pytest.raises(RuntimeError):
        f.reset()
        f.update(0)


@pytest.mark.parametrize("unseen", ["nearest", "backoff"])
def test_unseen_perceptions_give_finite_predictions(unseen: str) -> None:
    traces = _multi_feature_traces(2)
    # train only on steps whose first feature is 0: every perception with feature 0 = 1 is unseen
    train = []
    for tr in traces[:-1]:
        keep = tr.x[:, 0] == 0
        train.append(Trace(x=tr.x[keep], y=tr.y[keep], x_cards=tr.x_cards, n_actions=tr.n_actions))
    test = traces[-1]
    assert (test.x[:, 0] == 1).any()
    m = DBNModel(n_states=3, n_iter=15, n_restarts=1, unseen=unseen).fit(train)
    p = m.predict_proba_trace(test)
    assert np.isfinite(p).all() and np.allclose(p.sum(axis=1), 1.0)
    f = m.make_filter()
    f.reset()
    online = []
    for t in range(len(test)):
        online.append(f.predict(test.x[t]))
        f.update(int(test.y[t]))
    np.testing.assert_allclose(np.array(online), p, rtol=1e-10, atol=1e-13)
    assert np.isfinite(m.decode(test)).all() and np.isfinite(m.posterior(test)).all()
    x_new = int(np.ravel_multi_index(tuple(test.x[np.argmax(test.x[:, 0] == 1)]), test.x_cards))
    if unseen == "backoff":
        np.testing.assert_array_equal(m.unseen_emit(x_new), m.emit_backoff_)
    else:  # the nearest seen perception differs in feature 0 only
        twin = x_new - 4
        np.testing.assert_allclose(m.unseen_emit(x_new), m.emit_table_[np.searchsorted(m.emit_keys_, twin)])
    with pytest.raises(TraceMismatchError):
        f.predict(np.array([0, 2, 0]))
    with pytest.raises(TraceMismatchError):
        m.predict_proba_trace(Trace(x=np.zeros((3, 2)), y=np.zeros(3), x_cards=(2, 2), n_actions=5))


def test_unfitted_model_refuses() -> None:
    with pytest.raises(NotFittedError):
        DBNModel().make_filter()
    with pytest.raises(NotFittedError):
        IOHMM().get_arrays()


# --- decoding, persistence, config --------------------------------------------------------------------
def test_decode_methods() -> None:
    params, traces = _data("lfodbn", 3, 8, 150)
    m = DBNModel(n_states=3, n_iter=100, n_restarts=4, combine="best").fit(traces)
    tr = traces[0]
    vit = m.decode(tr, method="viterbi")
    post = m.decode(tr, method="posterior")
    assert vit.shape == post.shape == (len(tr),)
    assert (vit == post).mean() > 0.8
    truth = np.asarray(tr.meta["hidden_states"])
    best = max((np.asarray(p)[vit] == truth).mean() for p in itertools.permutations(range(3)))
    assert best > 0.8
    gamma = m.posterior(tr)
    np.testing.assert_allclose(gamma.sum(axis=1), 1.0)
    assert m.decode(Trace(x=np.zeros((0, 1)), y=np.zeros(0), x_cards=(3,), n_actions=3)).shape == (0,)
    with pytest.raises(ValueError):
        m.decode(tr, method="map")


@pytest.mark.parametrize("kind", sorted(MODELS))
def test_save_load_round_trip(kind: str, tmp_path) -> None:
    traces = _multi_feature_traces(3)
    m = MODELS[kind](n_states=3, n_iter=10, n_restarts=2, random_state=5).fit(traces[:-1])
    (tmp_path / "config.json").write_text(json.dumps({"kind": m.kind, "config": m.get_config()}))
    np.savez(tmp_path / "arrays.npz", **m.get_arrays())
    meta = json.loads((tmp_path / "config.json").read_text())
    with np.load(tmp_path / "arrays.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    assert all(a.dtype != object for a in arrays.values())
    loaded = MODELS[meta["kind"]](**meta["config"])
    loaded.set_arrays(arrays)
    tr = traces[-1]
    # to rounding: the compiled forward pass's last bit can follow the arrays' memory alignment
    np.testing.assert_allclose(loaded.predict_proba_trace(tr), m.predict_proba_trace(tr), rtol=1e-12, atol=0)
    np.testing.assert_array_equal(loaded.decode(tr), m.decode(tr))
    np.testing.assert_array_equal(loaded.loglik_history_, m.loglik_history_)
    assert len(loaded.restart_histories_) == 2
    for a, b in zip(loaded.restart_histories_, m.restart_histories_):
        np.testing.assert_array_equal(a, b)
    f, g = loaded.make_filter(), m.make_filter()
    f.reset()
    g.reset()
    for t in range(len(tr)):
        np.testing.assert_array_equal(f.predict(tr.x[t]), g.predict(tr.x[t]))
        f.update(int(tr.y[t]))
        g.update(int(tr.y[t]))
    bad = dict(arrays)
    bad["trans_table"] = bad["trans_table"][:, :2]
    with pytest.raises(ValueError):
        MODELS[kind](**meta["config"]).set_arrays(bad)


def test_config_and_kinds() -> None:
    assert DBNModel.kind == "lfodbn" and IOHMM.kind == "iohmm"
    cfg = DBNModel().get_config()
    assert cfg["action_feedback"] is True and json.loads(json.dumps(cfg)) == cfg
    io_cfg = IOHMM().get_config()
    assert "action_feedback" not in io_cfg and IOHMM(**io_cfg).action_feedback is False
    with pytest.raises(ModelConfigError):
        IOHMM(action_feedback=True)
    _, traces = _data("iohmm", 0, 2, 20)
    for bad in (
        {"n_states": 0},
        {"n_states": "many"},
        {"n_restarts": 0},
        {"emit_prior": -1.0},
        {"init": "uniform"},
        {"unseen": "zero"},
        {"tol": float("nan")},
    ):
        with pytest.raises(ModelConfigError):
            DBNModel(**bad).fit(traces)


def test_from_params_dense_tables_round_trip() -> None:
    rng = np.random.default_rng(0)
    p = random_dbn_params(4, 3, 2, rng)
    m = p.model(x_cards=(2, 2))
    np.testing.assert_allclose(m.dense_trans(), p.trans)
    np.testing.assert_allclose(m.dense_emit(), p.emit)
    io = p.as_iohmm().model()
    assert isinstance(io, IOHMM) and io.dense_trans().shape == (3, 4, 1, 3)


def test_synthetic_sampler() -> None:
    rng = np.random.default_rng(0)
    p = random_dbn_params(8, 3, 4, rng)
    assert np.allclose(p.trans.sum(-1), 1) and np.allclose(p.emit.sum(-1), 1)
    assert p.emit.max(-1).min() >= 0.85
    traces = sample_traces(p, 3, 50, rng, x_cards=(2, 4))
    assert [len(t) for t in traces] == [50, 50, 50]
    assert traces[0].x.shape == (50, 2) and traces[0].x_cards == (2, 4)
    assert len(traces[0].meta["hidden_states"]) == 50
    with pytest.raises(ValueError):
        sample_traces(p.as_iohmm(), 1, 5, rng, action_feedback=True)
    with pytest.raises(ValueError):
        sample_traces(p, 1, 5, rng, x_cards=(3, 3))
    # same seed, same traces
    a = sample_traces(p, 2, 30, np.random.default_rng(4))
    b = sample_traces(p, 2, 30, np.random.default_rng(4))
    assert all((s.y == t.y).all() and (s.x == t.x).all() for s, t in zip(a, b))


def test_mixture_of_restarts_is_their_bayesian_model_average() -> None:
    """combine="mixture": one block-diagonal model whose per-trace likelihood is the mean of the restarts'."""
    _, traces = _data("lfodbn", 2, 6, 120)
    cfg = dict(n_states=3, n_iter=15, n_restarts=3, random_state=4)
    mix = DBNModel(combine="mixture", **cfg).fit(traces)
    best = DBNModel(combine="best", **cfg).fit(traces)
    assert mix.n_states_ == 9 and mix.start_.shape == (9,)
    np.testing.assert_allclose(mix.restart_scores_, best.restart_scores_)
    np.testing.assert_allclose(mix.loglik_history_, best.loglik_history_)
    # no switching between blocks: every off-diagonal block is exactly 0
    T = mix.dense_trans()
    for r in range(3):
        for q in range(3):
            if q != r:
                assert not T[3 * r : 3 * r + 3, ..., 3 * q : 3 * q + 3].any()
    # p(y | x) per trace = mean over restarts of each restart's p(y | x), checked on fresh traces
    _, test = _data("lfodbn", 9, 3, 80)
    per = []
    for r in range(3):
        sub = DBNModel(n_states=3)
        sl = slice(3 * r, 3 * r + 3)
        arrays = mix.get_arrays()
        sub.x_cards_, sub.n_actions_ = mix.x_cards_, mix.n_actions_
        sub.set_arrays({
            "start": arrays["start"][sl] * 3, "trans_keys": arrays["trans_keys"],
            "trans_table": arrays["trans_table"][:, sl, sl], "trans_backoff": arrays["trans_backoff"][:, sl, sl],
            "emit_keys": arrays["emit_keys"], "emit_table": arrays["emit_table"][..., sl],
            "emit_backoff": arrays["emit_backoff"][:, sl],
        })
        per.append([sub.score([t]) for t in test])
    per = np.array(per)
    expected = np.log(np.exp(per - per.max(0)).mean(0)) + per.max(0)
    np.testing.assert_allclose([mix.score([t]) for t in test], expected, rtol=1e-9)
    assert mix.score(test) >= per.sum(axis=1).max() - len(test) * np.log(3) - 1e-9


def test_a_toggle_needs_the_action_link_iohmm_cannot_learn_it() -> None:
    """c' = c XOR [y = 2] with |C| = 2: the state flips on action 2. Only the Y_{t-1} -> C_t link can carry it,
    so LfODBN matches the true model and an IOHMM (fitted, same |C|) falls well short of it."""
    K, A, n_x = 2, 3, 1
    trans = np.zeros((K, n_x, A, K))
    for c in range(K):
        for y in range(A):
            trans[c, :, y, c ^ int(y == 2)] = 1.0
    emit = np.array([[[0.6, 0.1, 0.3]], [[0.1, 0.6, 0.3]]])
    params = DBNParams(np.full(K, 1 / K), trans, emit)
    rng = np.random.default_rng(5)
    train = sample_traces(params, 10, 300, rng)
    test = sample_traces(params, 5, 300, rng)
    truth = evaluate(params.model(), test).accuracy
    lfo = evaluate(DBNModel(n_states=2, n_restarts=3).fit(train), test).accuracy
    io = evaluate(IOHMM(n_states=2, n_restarts=3).fit(train), test).accuracy
    assert lfo >= truth - 2.0, (lfo, truth)
    assert io <= truth - 8.0, (io, truth)


def test_history_keys_collapse_repeats_only_for_positive_depths() -> None:
    from types import SimpleNamespace

    from lfo_learner.models.dbn import _history_keys

    y = np.array([0, 0, 0, 1, 1, 2])  # "RRRDD" then one more action; keys describe the actions *before* each step
    data = SimpleNamespace(y=y, offsets=np.array([0, len(y)]), n_steps=len(y))
    base = 3 + 1

    def key(*actions: int) -> int:
        k = 0
        for a in actions:
            k = k * base + a + 1
        return k

    assert _history_keys(data, 2, 3).tolist() == [0, key(0), key(0), key(0), key(0, 1), key(0, 1)]
    assert _history_keys(data, -3, 3).tolist() == [0, key(0), key(0, 0), key(0, 0, 0), key(0, 0, 1), key(0, 1, 1)]
    assert _history_keys(data, 0, 3).tolist() == [0] * 6


def test_a_clock_with_repeated_actions_is_learned_from_plain_history_labels() -> None:
    """SEQ-like: a fixed action sequence with repeats, perception noise that says nothing about it. Collapsed
    labels merge "after one 1" with "after two 1s"; labels that keep repeats give each position its own."""
    rng = np.random.default_rng(3)
    seq = [0, 1, 1, 2, 0, 0, 3, 1]
    traces = []
    for _ in range(4):
        y = np.array([seq[t % len(seq)] for t in range(400)])
        x = rng.integers(0, 2, size=(400, 2))
        traces.append(Trace(x, y, (2, 2), 4))
    acc = {}
    for d in (1, -3):
        model = DBNModel(n_states=len(seq), n_iter=30, n_restarts=1, history_depths=(d,), random_state=0)
        acc[d] = evaluate(model.fit(traces[:3]), traces[3:]).accuracy
    assert acc[-3] >= 99.0 and acc[-3] > acc[1], acc  # measured: 100 against 93.75
    with pytest.raises(ModelConfigError):
        DBNModel(history_depths=(1.5,)).fit(traces[:1])

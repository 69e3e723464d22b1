"""LfODBN's trace-cluster components (``trace_clusters``): what the clusters find, that the merged model is
the Bayesian average of its parts, and its files and configuration."""

from __future__ import annotations

import numpy as np
import pytest

from lfo_learner.data.synthetic import DBNParams, sample_traces
from lfo_learner.data.traces import Trace
from lfo_learner.errors import ModelConfigError
from lfo_learner.models.dbn import DBNModel, _kmeans
from lfo_learner.models.io import load_model, save_model

X_CARDS = (2, 2)
CONFIG = {"n_states": 2, "n_iter": 15, "n_restarts": 2, "random_state": 0}


def _mode(flip: bool) -> DBNParams:
    """A two-state behaviour over 4 perceptions and 3 actions: state 0 acts by x, state 1 does action 2;
    ``flip`` reverses what state 0 does with x (the two "modes" cannot share one emission)."""
    K, n_x, A = 2, 4, 3
    emit = np.full((K, n_x, A), 0.02)
    for x in range(n_x):
        emit[0, x, (x % 2) ^ int(flip)] = 0.96
    emit[1, :, 2] = 0.96
    emit /= emit.sum(axis=-1, keepdims=True)
    trans = np.zeros((K, n_x, A, K))
    trans[0, :, :, 0], trans[0, :, :, 1] = 0.9, 0.1
    trans[1, :, :, 1], trans[1, :, :, 0] = 0.8, 0.2
    return DBNParams(np.array([0.5, 0.5]), trans, emit)


def _traces(seed: int, n_per_mode: int = 4, T: int = 200) -> tuple[list[Trace], np.ndarray]:
    rng = np.random.default_rng(seed)
    a = sample_traces(_mode(False), n_per_mode, T, rng, x_cards=X_CARDS)
    b = sample_traces(_mode(True), n_per_mode, T, rng, x_cards=X_CARDS)
    order = rng.permutation(2 * n_per_mode)
    traces = [(a + b)[i] for i in order]
    return traces, (order >= n_per_mode).astype(int)


def assert_bayesian_average(got: np.ndarray, outs: list[np.ndarray], y: np.ndarray, steps: int | None = None) -> None:
    """``got[t]`` = sum_m w_m(t) outs[m][t] for the first ``steps`` steps, with w_m(t) proportional to
    p_m(y_<t) and equal at the start: a merged mixture is the Bayesian average of its parts."""
    logw = np.full(len(outs), -np.log(len(outs)))
    for t in range(len(y) if steps is None else steps):
        w = np.exp(logw - logw.max())
        w /= w.sum()
        np.testing.assert_allclose(got[t], sum(w[k] * outs[k][t] for k in range(len(outs))), rtol=1e-7, atol=1e-10)
        logw += np.log([o[t, y[t]] for o in outs])


def test_kmeans_is_seeded_and_finds_separated_groups() -> None:
    rng = np.random.default_rng(0)
    X = np.concatenate([rng.normal(0, 0.1, (6, 3)), rng.normal(3, 0.1, (5, 3))])
    a = _kmeans(X, 2, np.random.default_rng(1))
    b = _kmeans(X, 2, np.random.default_rng(1))
    np.testing.assert_array_equal(a, b)
    assert len(set(a[:6])) == 1 and len(set(a[6:])) == 1 and a[0] != a[6]


def test_clusters_separate_two_behaviour_modes_and_the_mixture_predicts_each() -> None:
    traces, mode = _traces(1)
    plain = DBNModel(**CONFIG).fit(traces)
    m = DBNModel(**CONFIG, trace_clusters=2).fit(traces)
    lab = m.trace_cluster_labels_
    assert len(lab) == len(traces)
    assert len(set(lab[mode == 0])) == 1 and len(set(lab[mode == 1])) == 1 and lab[mode == 0][0] != lab[mode == 1][0]
    # |C| = (1 + 2 components) x 2 restarts x 2 states; the start weights one third per model
    assert m.n_states_ == 3 * plain.n_states_
    np.testing.assert_allclose(m.start_.reshape(3, -1).sum(axis=1), 1 / 3)
    test, test_mode = _traces(2, 2)
    acc_plain = np.mean([(plain.predict_proba_trace(t).argmax(1) == t.y).mean() for t in test])
    acc = np.mean([(m.predict_proba_trace(t).argmax(1) == t.y).mean() for t in test])
    assert acc > acc_plain + 0.05, (acc, acc_plain)
    # the online filter is the same forward pass
    f = m.make_filter()
    f.reset()
    ps = []
    for t in range(len(test[0])):
        ps.append(f.predict(test[0].x[t]))
        f.update(int(test[0].y[t]))
    np.testing.assert_allclose(np.array(ps), m.predict_proba_trace(test[0]), rtol=1e-9, atol=1e-12)


def test_split_init_gives_a_minority_mode_its_own_cluster() -> None:
    """One trace of a mode among five of another (the 2x2 vacuum's trace among the 1x1 ones): the pooled fit
    explains it worst, so ``trace_cluster_init="split"`` seeds a cluster with it, and it keeps that cluster."""
    rng = np.random.default_rng(7)
    major = sample_traces(_mode(False), 5, 200, rng, x_cards=X_CARDS)
    minor = sample_traces(_mode(True), 1, 200, rng, x_cards=X_CARDS)
    traces = major[:2] + minor + major[2:]
    m = DBNModel(**CONFIG, trace_clusters=2, trace_cluster_init="split").fit(traces)
    lab = m.trace_cluster_labels_
    assert lab[2] not in set(np.delete(lab, 2)), lab
    # a held-out trace of the minor mode is predicted better than by the model without clusters
    plain = DBNModel(**CONFIG).fit(traces)
    (test,) = sample_traces(_mode(True), 1, 300, np.random.default_rng(8), x_cards=X_CARDS)
    acc = (m.predict_proba_trace(test).argmax(1) == test.y).mean()
    acc_plain = (plain.predict_proba_trace(test).argmax(1) == test.y).mean()
    assert acc > acc_plain + 0.05, (acc, acc_plain)


@pytest.mark.parametrize("cpt", ["tabular", "emission", "features"])
def test_the_control_filter_drives_with_the_model_alone(cpt: str, tmp_path) -> None:
    """A controller's filter (closed loop, control mode) leaves the components out: step by step it equals the
    filter of the same configuration fitted without clusters, also after save and load; prediction keeps them."""
    traces, _ = _traces(4)
    plain = DBNModel(**CONFIG, cpt=cpt).fit(traces)
    m = DBNModel(**CONFIG, cpt=cpt, trace_clusters=2).fit(traces)
    assert m.control_states_ == plain.n_states_ < m.n_states_
    save_model(m, tmp_path / "m.npz")
    loaded, _info = load_model(tmp_path / "m.npz")
    assert loaded.control_states_ == m.control_states_
    test = _traces(5, 1, 150)[0][0]
    filters = [plain.make_filter(), m.control_filter(), loaded.control_filter(), m.make_filter()]
    out: list[list[np.ndarray]] = [[] for _ in filters]
    for f in filters:
        f.reset()
    for t in range(len(test)):
        for f, o in zip(filters, out):
            o.append(f.predict(test.x[t]))
            f.update(int(test.y[t]))
    ref, ctrl, ctrl_loaded, full = (np.array(o) for o in out)
    np.testing.assert_allclose(ctrl, ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(ctrl_loaded, ref, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(full, m.predict_proba_trace(test), rtol=1e-9, atol=1e-12)
    assert np.abs(full - ref).max() > 1e-3  # the prediction filter does use the components
    # a model without components: the control filter is the prediction filter, at every step
    f1, f2 = plain.control_filter(), plain.make_filter()
    f1.reset(), f2.reset()
    for t in range(len(test)):
        np.testing.assert_array_equal(f1.predict(test.x[t]), f2.predict(test.x[t]))
        f1.update(int(test.y[t])), f2.update(int(test.y[t]))
    # a file written before control_states was stored: the model's block is |C| x restarts (mixture)
    old = DBNModel(**CONFIG, cpt=cpt, trace_clusters=2)
    old.set_arrays({k: v for k, v in m.get_arrays().items() if k != "control_states"})
    assert old.control_states_ == CONFIG["n_states"] * CONFIG["n_restarts"] == m.control_states_
    bad = dict(m.get_arrays(), control_states=np.asarray(m.n_states_ + 1))
    with pytest.raises(ValueError, match="control_states"):
        DBNModel(**CONFIG, cpt=cpt, trace_clusters=2).set_arrays(bad)


def test_the_merged_model_is_the_bayesian_average_of_the_model_and_its_components() -> None:
    """p(y_t | past) of the merged model = sum_m w_m(t) p_m(y_t | past), w_m(t) proportional to
    (1 / 3) x p_m(past), with each part fitted on its own: the model without clusters and one model per cluster
    of the labels it found (contexts of the test trace all seen in training: the rows are each part's own)."""
    traces, _ = _traces(3)
    m = DBNModel(**CONFIG, trace_clusters=2).fit(traces)
    parts = [DBNModel(**CONFIG).fit(traces)]
    for c in range(2):
        parts.append(DBNModel(**CONFIG).fit([t for t, lab in zip(traces, m.trace_cluster_labels_) if lab == c]))
    test = _traces(4, 1)[0][0]
    assert_bayesian_average(m.predict_proba_trace(test), [p.predict_proba_trace(test) for p in parts], test.y, 42)


@pytest.mark.parametrize("cpt", ["emission", "features"])
def test_save_load_and_feature_rows_of_a_clustered_model(cpt: str, tmp_path) -> None:
    traces, _ = _traces(5, 3, 120)
    m = DBNModel(**CONFIG, cpt=cpt, trace_clusters=2).fit(traces)
    assert m.emit_weights_.shape[1] == m.n_states_
    if cpt == "features":
        assert m.trans_weights_.shape[0] * m.trans_weights_.shape[2] == m.n_states_
    x = int(m.emit_keys_[0])
    assert m.unseen_emit(x).shape == (m.n_actions_, m.n_states_)
    loaded, meta = load_model(save_model(m, tmp_path / "m.npz"))
    assert meta["config"]["trace_clusters"] == 2 and loaded.trace_clusters == 2
    # to rounding: the compiled forward pass's last bit can follow the arrays' memory alignment
    np.testing.assert_allclose(loaded.predict_proba_trace(traces[0]), m.predict_proba_trace(traces[0]), rtol=1e-12,
                               atol=0)


def test_trace_clusters_configuration() -> None:
    for bad in (1, -1, True, 2.5, "2"):
        with pytest.raises(ModelConfigError, match="trace_clusters"):
            DBNModel(trace_clusters=bad)._validate()
    with pytest.raises(ModelConfigError, match="trace_cluster_init"):
        DBNModel(trace_clusters=2, trace_cluster_init="random")._validate()
    for bad in (0, -3, True, 2.5, "25"):
        with pytest.raises(ModelConfigError, match="trace_cluster_iter"):
            DBNModel(trace_clusters=2, trace_cluster_iter=bad)._validate()
    traces, _ = _traces(6, 1, 80)  # 2 traces, 3 clusters: one component per trace
    m = DBNModel(**CONFIG, trace_clusters=3).fit(traces)
    assert m.n_states_ == 3 * 4 and m.trace_cluster_labels_.tolist() == [0, 1]
    m = DBNModel(**CONFIG, trace_clusters=3).fit(traces[:1])  # one trace: nothing to tell apart
    assert m.n_states_ == 4 and len(m.trace_cluster_labels_) == 0


def test_one_component_per_trace_when_there_are_no_more_traces_than_clusters() -> None:
    """k >= the number of traces: each trace gets a component of its own (no k-means, no reassignment), so a
    mode that a single trace shows (the 2x2 vacuum's trace among 1x1 ones) keeps one even where k-means with
    k = 2 puts it with the others; the merged model is the Bayesian average of the model fitted on every
    trace and one model fitted on each trace alone."""
    rng = np.random.default_rng(7)
    major = sample_traces(_mode(False), 4, 200, rng, x_cards=X_CARDS)
    (minor,) = sample_traces(_mode(True), 1, 200, rng, x_cards=X_CARDS)
    traces = major[:2] + [minor] + major[2:]
    m = DBNModel(**CONFIG, trace_clusters=len(traces)).fit(traces)
    assert m.trace_cluster_labels_.tolist() == list(range(len(traces)))
    parts = [DBNModel(**CONFIG).fit(traces)] + [DBNModel(**CONFIG).fit([t]) for t in traces]
    assert m.n_states_ == sum(p.n_states_ for p in parts)
    (test,) = sample_traces(_mode(True), 1, 300, np.random.default_rng(8), x_cards=X_CARDS)
    outs = [p.predict_proba_trace(test) for p in parts]
    got = m.predict_proba_trace(test)
    assert_bayesian_average(got, outs, test.y, 60)
    # the minor mode's held-out trace: better than the model without components
    acc = (got.argmax(1) == test.y).mean()
    acc_plain = (outs[0].argmax(1) == test.y).mean()
    assert acc > acc_plain + 0.05, (acc, acc_plain)


def test_trace_cluster_iter_sets_the_components_em_iterations() -> None:
    """The components' iterations, not the model's own: as many as ``n_iter`` gives the same model as None;
    one iteration changes only the components' blocks (the model's own block, which drives, is the same)."""
    traces, _ = _traces(9, 2, 120)
    ref = DBNModel(**CONFIG, trace_clusters=2).fit(traces)
    same = DBNModel(**CONFIG, trace_clusters=2, trace_cluster_iter=CONFIG["n_iter"]).fit(traces)
    short = DBNModel(**CONFIG, trace_clusters=2, trace_cluster_iter=1).fit(traces)
    test = _traces(10, 1, 100)[0][0]
    np.testing.assert_allclose(same.predict_proba_trace(test), ref.predict_proba_trace(test), rtol=1e-12, atol=0)
    assert np.abs(short.predict_proba_trace(test) - ref.predict_proba_trace(test)).max() > 1e-3
    n = ref.control_states_
    np.testing.assert_array_equal(short.emit_table_[..., :n], ref.emit_table_[..., :n])
    assert np.abs(short.emit_table_[..., n:] - ref.emit_table_[..., n:]).max() > 1e-3


def test_max_table_mb_caps_the_components_by_the_merged_tables_size() -> None:
    """The merged transition tables are dense (contexts x |C|^2): the clusters are reduced until they fit, and
    the fit says how many it fitted; a cap below two components leaves the model without any."""
    traces, _ = _traces(11, 4, 120)  # 8 traces
    plain = DBNModel(**CONFIG).fit(traces)
    ctx, Kb = len(plain.trans_keys_), plain.n_states_

    def mb(c: int) -> float:
        return ctx * float(Kb * (1 + c)) ** 2 * 8 / 1e6

    full = DBNModel(**CONFIG, trace_clusters=8).fit(traces)
    assert full.fit_stats_["trace_clusters"] == 8 and full.n_states_ == 9 * Kb
    assert full.trans_table_.nbytes / 1e6 == pytest.approx(mb(8))
    capped = DBNModel(**CONFIG, trace_clusters=8, max_table_mb=mb(3) * 1.001).fit(traces)
    assert 2 <= capped.fit_stats_["trace_clusters"] <= 3
    assert capped.trans_table_.nbytes / 1e6 <= mb(3) * 1.001
    none = DBNModel(**CONFIG, trace_clusters=8, max_table_mb=mb(2) * 0.99).fit(traces)
    assert none.fit_stats_["trace_clusters"] == 0 and none.n_states_ == Kb
    np.testing.assert_array_equal(none.predict_proba_trace(traces[0]), plain.predict_proba_trace(traces[0]))
    for bad in (0, -1.0, True, "1"):
        with pytest.raises(ModelConfigError, match="max_table_mb"):
            DBNModel(max_table_mb=bad)._validate()


def test_the_filter_moves_the_belief_block_by_block_as_the_dense_product_does() -> None:
    """The mixture's transitions are block-diagonal (restarts, components); the filter multiplies per block,
    and every step equals the dense K x K product (a filter told there are no blocks)."""
    traces, _ = _traces(12)
    m = DBNModel(**CONFIG, trace_clusters=2).fit(traces)
    blocked, dense = m.make_filter(), m.make_filter()
    assert 0 < blocked._block < m.n_states_ and m.n_states_ % blocked._block == 0
    dense._block = 0
    test = _traces(13, 1, 150)[0][0]
    for f in (blocked, dense):
        f.reset()
    for t in range(len(test)):
        np.testing.assert_allclose(blocked.predict(test.x[t]), dense.predict(test.x[t]), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(blocked.belief, dense.belief, rtol=1e-12, atol=1e-15)
        blocked.update(int(test.y[t]))
        dense.update(int(test.y[t]))
    assert any(v is not None for v in blocked._tblocks.values()) and all(v is None for v in dense._tblocks.values())

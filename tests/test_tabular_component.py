"""LfODBN's tabular component (``tabular_component``): a tabular-CPT model of the same configuration joins the
online mixture. The merged model is the Bayesian average of its parts (unseen perceptions included), the
controller drives without it, and files and configuration keep it."""

from __future__ import annotations

import numpy as np
import pytest
from test_trace_clusters import X_CARDS, _mode, assert_bayesian_average

from lfo_learner.data.synthetic import sample_traces
from lfo_learner.data.traces import Trace
from lfo_learner.errors import ModelConfigError
from lfo_learner.models.dbn import DBNModel
from lfo_learner.models.io import load_model, save_model

CONFIG = {"n_states": 2, "n_iter": 15, "n_restarts": 2, "random_state": 0, "cpt": "emission", "unseen": "backoff"}


def _traces(seed: int, n: int, T: int, hide_x: bool) -> list[Trace]:
    """Sampled traces; with ``hide_x`` the first feature is always 0 (half the perceptions never occur)."""
    out = sample_traces(_mode(False), n, T, np.random.default_rng(seed), x_cards=X_CARDS)
    if hide_x:
        for tr in out:
            tr.x[:, 0] = 0
    return out


def test_the_merged_model_is_the_bayesian_average_of_the_feature_and_tabular_models() -> None:
    """p(y_t | past) = sum_m w_m(t) p_m(y_t | past), w_m proportional to (1/2) p_m(past), each part fitted on
    its own; the test trace has perceptions training never saw, so the tabular block's unseen rows (its back-off
    rows, carried as log weights) and the feature block's (computed from the features) are both checked."""
    train = _traces(1, 4, 200, hide_x=True)
    m = DBNModel(**CONFIG, tabular_component=True).fit(train)
    parts = [DBNModel(**CONFIG).fit(train), DBNModel(**{**CONFIG, "cpt": "tabular"}).fit(train)]
    assert m.n_states_ == 2 * parts[0].n_states_ == parts[0].n_states_ + parts[1].n_states_
    test = _traces(2, 1, 120, hide_x=False)[0]
    assert (test.x[:, 0] == 1).any()
    outs = [p.predict_proba_trace(test) for p in parts]
    got = m.predict_proba_trace(test)
    assert_bayesian_average(got, outs, test.y)
    assert np.abs(outs[0] - outs[1]).max() > 1e-2  # the parts differ: the average is not trivially either


def test_the_controller_drives_without_it_and_files_keep_it(tmp_path) -> None:
    train = _traces(3, 4, 150, hide_x=False)
    plain = DBNModel(**CONFIG).fit(train)
    m = DBNModel(**CONFIG, tabular_component=True, trace_clusters=2).fit(train)
    assert m.n_states_ == 4 * plain.n_states_ and m.control_states_ == plain.n_states_
    loaded, meta = load_model(save_model(m, tmp_path / "m.npz"))
    assert meta["config"]["tabular_component"] is True and loaded.tabular_component is True
    test = _traces(4, 1, 100, hide_x=False)[0]
    # to rounding: the compiled forward pass's last bit can follow the arrays' memory alignment
    np.testing.assert_allclose(loaded.predict_proba_trace(test), m.predict_proba_trace(test), rtol=1e-12, atol=0)
    f_ctrl, f_plain = loaded.control_filter(), plain.make_filter()
    for t in range(len(test)):
        np.testing.assert_allclose(f_ctrl.predict(test.x[t]), f_plain.predict(test.x[t]), rtol=1e-9, atol=1e-12)
        f_ctrl.update(int(test.y[t]))
        f_plain.update(int(test.y[t]))
    # a file written before the option existed loads as without it
    old = dict(meta["config"])
    old.pop("tabular_component")
    from lfo_learner.models.io import _with_legacy_params

    assert _with_legacy_params("lfodbn", old)["tabular_component"] is False


def test_tabular_component_configuration() -> None:
    for bad in (1, "yes", None):
        with pytest.raises(ModelConfigError, match="tabular_component must be a bool"):
            DBNModel(cpt="emission", tabular_component=bad)._validate()
    # other CPT kinds ignore it (as `lfo train --cpt tabular` does with the recommended setting)
    train = _traces(5, 2, 80, hide_x=False)
    for cpt in ("tabular", "features"):
        cfg = {**CONFIG, "cpt": cpt}
        m = DBNModel(**cfg, tabular_component=True).fit(train)
        assert m.n_states_ == DBNModel(**cfg).fit(train).n_states_ == m.control_states_

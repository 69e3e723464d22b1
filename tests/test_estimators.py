"""Every model kind is a scikit-learn estimator: get_params / set_params, clone, check_is_fitted, the __init__ rules.

Why these checks: model files, ``lfo train`` options, the table1 settings and the DBN's |C| search all go
through these hooks (``get_config`` is ``get_params``, the |C| search and BNk's alpha search fit clones), so a
kind that broke scikit-learn's conventions would save a config it cannot be rebuilt from, or clone its fitted
state into the next fit.
"""

from __future__ import annotations

import inspect
import json

import numpy as np
import pytest
from sklearn.base import BaseEstimator, clone
from sklearn.exceptions import NotFittedError as SklearnNotFittedError
from sklearn.utils.validation import check_is_fitted

from lfo_learner.data.synthetic import random_dbn_params, sample_traces
from lfo_learner.errors import ModelConfigError, NotFittedError
from lfo_learner.learning.training import model_config
from lfo_learner.models.base import Model
from lfo_learner.models.dbn import IOHMM, DBNModel, paper_config
from lfo_learner.models.gru import gru_available
from lfo_learner.models.io import save_model
from lfo_learner.models.mlp import NNkModel, NNModel
from lfo_learner.models.registry import MODEL_KINDS, make_model, model_kinds, model_params, resolve_kind
from lfo_learner.models.window import BNkModel, BNModel

#: Small, quick, non-default configurations per kind (every value differs from the default where it can).
CONFIGS = {
    "bn": {"alpha": 0.5},
    "bnk": {"k": 3, "alpha": 2.0, "backoff": "perception_first"},
    "nn": {"hidden_layer_sizes": (4,), "max_iter": 30, "seed": 3},
    "nnk": {"k": 3, "hidden_layer_sizes": (5, 3), "activation": "tanh", "max_iter": 30},
    "gru": {"hidden": 4, "epochs": 2, "chunk": 7, "seed": 2},
    "oracle": {},
    "lfodbn": {"n_states": 2, "n_iter": 3, "n_restarts": 2, "history_depths": (2, 1), "combine": "best"},
    "iohmm": {"n_states": 3, "n_iter": 2, "n_restarts": 1, "state_candidates": (1, 2), "init": "history"},
    "bnk2": {"alpha": 1.0},
    "nnk2": {"max_iter": 25},
}
KINDS = model_kinds()
#: Kinds that learn something (the Oracle only reads the trace's recorded expert distribution).
LEARNERS = tuple(k for k in KINDS if k != "oracle")


def _traces():
    rng = np.random.default_rng(0)
    params = random_dbn_params(8, 2, 5, rng)
    return sample_traces(params, 3, 60, rng, x_cards=(2, 2, 2))


TRAIN = _traces()


def _fittable(kind: str) -> bool:
    return kind != "gru" or gru_available()


def test_every_kind_is_a_base_estimator_with_a_scikit_learn_init() -> None:
    assert set(CONFIGS) == set(KINDS)
    for kind in KINDS:
        cls = MODEL_KINDS[kind]
        assert issubclass(cls, Model) and issubclass(cls, BaseEstimator)
        params = inspect.signature(cls).parameters
        assert all(p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD) for p in params.values()), kind
        assert all(p.default is not p.empty for p in params.values()), kind
        assert sorted(params) == sorted(cls().get_params())


@pytest.mark.parametrize("kind", KINDS)
def test_init_stores_the_hyper_parameters_unchanged_and_fit_validates_them(kind: str) -> None:
    base, fixed = resolve_kind(kind)
    cfg = {**CONFIGS[kind], **fixed}
    m = MODEL_KINDS[base](**cfg)
    for name, value in cfg.items():
        assert getattr(m, name) is value, name  # stored as given: no int()/list() in __init__
    assert m.get_params() == {**MODEL_KINDS[base]().get_params(), **cfg}


@pytest.mark.parametrize(
    ("cls", "bad"),
    [
        (BNkModel, {"k": 0}),
        (BNModel, {"alpha": -1.0}),
        (NNkModel, {"activation": "softsign"}),
        (NNModel, {"max_iter": 0}),
        (DBNModel, {"n_states": "many"}),
        (IOHMM, {"unseen": "zero"}),
    ],
)
def test_bad_values_are_accepted_by_init_and_refused_by_fit(cls: type, bad: dict) -> None:
    m = cls(**bad)  # scikit-learn: __init__ never validates
    with pytest.raises(ModelConfigError):
        m.fit(TRAIN)


@pytest.mark.parametrize("kind", KINDS)
def test_get_params_set_params_round_trip(kind: str) -> None:
    base, fixed = resolve_kind(kind)
    cls = MODEL_KINDS[base]
    m = make_model(kind, **CONFIGS[kind])
    params = m.get_params()
    other = cls()
    assert other.set_params(**params) is other
    assert other.get_params() == params
    # through JSON as a model file stores it (get_config), and back
    cfg = json.loads(json.dumps(m.get_config()))
    assert cfg == m.get_config() and cls(**cfg).get_config() == cfg
    assert set(cfg) == set(params)
    with pytest.raises(ValueError):
        other.set_params(no_such_parameter=1)
    # model_params is get_params of a default instance, without what an alias fixes
    assert model_params(kind) == {k: v for k, v in cls().get_params().items() if k not in fixed}


@pytest.mark.parametrize("kind", KINDS)
def test_clone_gives_an_unfitted_estimator_with_equal_params(kind: str) -> None:
    m = make_model(kind, **CONFIGS[kind])
    if _fittable(kind):
        m.fit(TRAIN)
    c = clone(m)
    assert type(c) is type(m) and c is not m
    assert c.get_params() == m.get_params() and c.get_config() == m.get_config()
    assert not any(name.endswith("_") for name in vars(c)), sorted(vars(c))
    if kind != "oracle":
        with pytest.raises(NotFittedError):
            c.make_filter()


@pytest.mark.parametrize("kind", LEARNERS)
def test_check_is_fitted_before_and_after_fit(kind: str, tmp_path) -> None:
    m = make_model(kind, **CONFIGS[kind])
    with pytest.raises(SklearnNotFittedError):
        check_is_fitted(m)
    # lfo's own check is check_is_fitted with lfo's error and message (what the CLI prints)
    with pytest.raises(NotFittedError, match=r"not fitted: call fit\(traces\) or load_model\(path\)"):
        m.make_filter()
    with pytest.raises(NotFittedError, match="fit"):
        m.get_arrays()
    with pytest.raises(NotFittedError, match="fit"):
        save_model(m, tmp_path / "never.npz")
    assert not (tmp_path / "never.npz").exists()
    if not _fittable(kind):
        pytest.skip("PyTorch not installed")
    assert m.fit(TRAIN) is m
    check_is_fitted(m)
    m._check_fitted()
    assert m.make_filter() is not None


def test_the_oracle_needs_no_fit() -> None:
    oracle = make_model("oracle")
    check_is_fitted(oracle)  # requires_fit is off: its predictions come with each trace
    assert oracle.make_filter() is not None and oracle.get_params() == {} and oracle.get_config() == {}


def test_iohmm_is_dbnmodel_with_action_feedback_fixed_and_four_other_defaults() -> None:
    dbn, io = DBNModel().get_params(), IOHMM().get_params()
    assert "action_feedback" not in io and dbn["action_feedback"] is True and IOHMM.action_feedback is False
    assert set(io) == set(dbn) - {"action_feedback"}
    changed = {k for k in io if io[k] != dbn[k]}
    assert changed == {"emit_prior", "trans_prior", "init", "combine"}
    assert (io["emit_prior"], io["trans_prior"], io["init"], io["combine"]) == (10.0, 10.0, "random", "best")
    assert IOHMM(action_feedback=False).action_feedback is False  # its fixed value is accepted
    with pytest.raises(ModelConfigError, match="action_feedback"):
        IOHMM(action_feedback=True)
    with pytest.raises(ValueError):
        IOHMM().set_params(action_feedback=True)
    with pytest.raises(TypeError):
        IOHMM(no_such_parameter=1)
    assert repr(IOHMM(n_states=3)) == "IOHMM(n_states=3)"
    # the fixed window length of BN / NN works the same way
    assert BNModel.k == 1 and NNModel.k == 1 and "k" not in BNModel().get_params()
    assert set(NNModel().get_params()) == set(NNkModel().get_params()) - {"k"}
    with pytest.raises(ModelConfigError):
        BNModel(k=2)


def test_the_paper_setting_has_one_definition() -> None:
    """``lfo train --setting paper`` / table1's paper setting read the dbn module's paper_config."""
    for kind in ("lfodbn", "iohmm"):
        assert model_config(kind, setting="paper") == paper_config()
    assert "combine" not in paper_config()  # one restart: each class keeps its own default
    assert model_config("bnk", setting="paper") == model_config("bnk") == {"k": 2}
    with pytest.raises(ValueError, match="setting"):
        model_config("lfodbn", setting="fast")


def test_dbn_state_search_fits_clones() -> None:
    """n_states="auto" fits clones of the model: the searched model's own parameters stay as given."""
    m = DBNModel(n_states="auto", state_candidates=(1, 2), n_iter=2, n_restarts=1).fit(TRAIN)
    assert m.n_states == "auto" and m.n_states_ in (1, 2) and set(m.state_scores_) == {1, 2}
    b = BNkModel(alpha="auto").fit(TRAIN)
    assert b.alpha == "auto" and b.alpha_ in b.alpha_scores_

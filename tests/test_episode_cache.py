"""LfODBN's episode cache: the run's own record of the expert's actions corrects the model's prediction, the same
way in the filter (the node) and in the forward pass (``lfo eval``), and never in a controller's filter."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lfo_learner.data.dataset import load_traces
from lfo_learner.data.traces import Trace
from lfo_learner.errors import ModelConfigError
from lfo_learner.learning.training import train
from lfo_learner.models.io import load_model, save_model

BAGS = Path(__file__).resolve().parent.parent / "bags"
FAST = {"n_states": 6, "n_iter": 5, "n_restarts": 1, "trace_clusters": 0}
BETA, ORDER = 5.0, 3


@pytest.fixture(scope="module")
def zz():
    traces = load_traces([BAGS / f"zz-{m}-0.mcap" for m in ("8x8", "8x8-2", "32x32", "8x8-4")])
    model = train(traces[:3], "lfodbn", {**FAST, "episode_cache": BETA, "episode_cache_order": ORDER})
    return model, traces[3]


def _without_cache(model):
    model.set_params(episode_cache=None)
    return model


def _brute_force(p_model: np.ndarray, trace: Trace, beta: float, order: int) -> np.ndarray:
    """The cache written out per step: earlier steps of the run with the same perception and last actions."""
    xi, y, done = trace.x_index(), trace.y, trace.executed_actions()
    out = p_model.copy()
    for t in range(len(y)):
        hist = tuple(done[max(0, t - order):t]) if order else ()
        same = [s for s in range(t) if xi[s] == xi[t] and (tuple(done[max(0, s - order):s]) if order else ()) == hist]
        if same:
            n = np.bincount(y[same], minlength=p_model.shape[1]).astype(float)
            out[t] = (n + beta * p_model[t]) / (n.sum() + beta)
    return out


def test_the_cache_is_the_dirichlet_posterior_of_the_runs_own_counts(zz):
    model, test = zz
    cached = model.predict_proba_trace(test)
    plain = _without_cache(model).predict_proba_trace(test)
    model.set_params(episode_cache=BETA)
    np.testing.assert_allclose(cached, _brute_force(plain, test, BETA, ORDER), atol=1e-12)
    assert np.abs(cached - plain).max() > 0.1  # it changes predictions on this run (ZZ repeats its decisions)
    np.testing.assert_allclose(cached[0], plain[0])  # nothing to go by at the first step
    np.testing.assert_allclose(cached.sum(axis=1), 1.0)


def test_the_filter_steps_give_the_forward_pass_and_the_belief_is_unchanged(zz):
    model, test = zz
    offline = model.predict_proba_trace(test)
    f = model.make_filter()
    f.reset()
    g = _without_cache(model).make_filter()
    model.set_params(episode_cache=BETA)
    g.reset()
    for t, (x, y) in enumerate(zip(test.x, test.y)):
        np.testing.assert_allclose(f.predict(x), offline[t], atol=1e-12)
        g.predict(x)
        np.testing.assert_allclose(f.belief, g.belief, atol=1e-12)  # a correction of the prediction only
        f.update(int(y))
        g.update(int(y))


def test_teacher_mode_keys_by_the_executed_action_and_counts_the_label(zz):
    model, test = zz
    rng = np.random.default_rng(3)
    executed = np.where(rng.random(len(test)) < 0.3, rng.integers(0, 5, len(test)), test.y)
    taught = Trace(test.x, test.y, test.x_cards, test.n_actions, executed=executed)
    offline = model.predict_proba_trace(taught)
    plain = _without_cache(model).predict_proba_trace(taught)
    model.set_params(episode_cache=BETA)
    np.testing.assert_allclose(offline, _brute_force(plain, taught, BETA, ORDER), atol=1e-12)
    f = model.make_filter()
    f.reset()
    for t, (x, y, e) in enumerate(zip(taught.x, taught.y, executed)):
        np.testing.assert_allclose(f.predict(x), offline[t], atol=1e-12)
        f.update(int(y), executed=int(e))


def test_a_controller_never_learns_from_its_own_actions(zz):
    model, test = zz
    c = model.control_filter()
    d = _without_cache(model).control_filter()
    model.set_params(episode_cache=BETA)
    c.reset()
    d.reset()
    for x, y in zip(test.x[:200], test.y[:200]):
        np.testing.assert_allclose(c.predict(x), d.predict(x), atol=1e-12)
        c.update(int(y))
        d.update(int(y))


def test_the_cache_is_saved_with_the_model_and_reset_per_episode(zz, tmp_path):
    model, test = zz
    path = save_model(model, tmp_path / "m.npz")
    again, _meta = load_model(path)
    assert again.episode_cache == BETA and again.episode_cache_order == ORDER
    np.testing.assert_allclose(again.predict_proba_trace(test), model.predict_proba_trace(test), atol=1e-12)
    f = again.make_filter()
    for _ in range(2):  # a reset forgets the run: the second pass repeats the first
        f.reset()
        first = []
        for x, y in zip(test.x[:100], test.y[:100]):
            first.append(f.predict(x))
            f.update(int(y))
        np.testing.assert_allclose(np.array(first), model.predict_proba_trace(test)[:100], atol=1e-12)


@pytest.mark.parametrize("bad", [{"episode_cache": 0.0}, {"episode_cache": -1.0}, {"episode_cache_order": -1},
                                 {"episode_cache": "5"}])
def test_bad_cache_settings_are_refused(bad, zz):
    _, test = zz
    with pytest.raises(ModelConfigError):
        train([test], "lfodbn", {**FAST, **bad})


def test_the_online_steppers_stand_in_for_a_missing_command_is_not_counted(zz):
    """A step closed on the model's own guess (no command came) must not teach the cache the guess."""
    from lfo_learner.data.spec import default_spec
    from lfo_learner.learning.online import OnlineStepper

    model, test = zz
    s = OnlineStepper(model.make_filter(), default_spec(), max_queue=None)
    for t in range(40):
        s.scan(t * 10, test.x[t])
        if t == 30:
            s.flush_missing()  # step 30's command never comes: its prediction stands in
        else:
            s.action(t * 10, int(test.y[t]))
    cache = s.filter._cache
    assert s.counts["missing_actions"] == 1
    assert sum(n.sum() for n in cache.counts.values()) == 39  # every real command, not the stand-in
    assert len(cache._hist) == ORDER  # the run's history moved on past the stand-in

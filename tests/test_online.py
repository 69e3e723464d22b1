"""The online stepper keeps the filter's contract whatever order scans and actions arrive in."""

from __future__ import annotations

import numpy as np
import pytest

from lfo_learner.data.spec import default_spec
from lfo_learner.learning.online import OnlineStepper
from lfo_learner.models.base import Filter
from lfo_msgs_py.episode import Episode

SPEC = default_spec()


def _ep(start: int, end: int, name: str) -> Episode:
    """An episode of 10-ns steps from ``start`` to ``end`` (the stamps these tests use)."""
    return Episode(start_stamp_ns=start, steps=(end - start) // 10, step_period=1e-8, id=name)


class RecordingFilter(Filter):
    """A real (trivial) filter that predicts 'repeat the last action' and logs every call."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.last = 4

    def reset(self) -> None:
        self.calls.append(("reset",))
        self.last = 4

    def predict(self, x):
        self.calls.append(("predict", int(np.asarray(x)[0])))
        p = np.full(5, 0.05)
        p[self.last] = 0.8
        return p

    def update(self, y: int) -> None:
        self.calls.append(("update", int(y)))
        self.last = int(y)


def _run(events):
    f = RecordingFilter()
    s = OnlineStepper(f, SPEC)
    s.episode(_ep(100, 100 + 10 * 10, "ep"))
    preds = []
    for ev in events:
        p, _ = s.scan(ev[1], np.array([ev[1]])) if ev[0] == "scan" else s.action(ev[1], ev[2])
        preds += p
    return f, s, preds


IN_ORDER = [("scan", 100), ("act", 100, 1), ("scan", 110), ("act", 110, 1), ("scan", 120), ("act", 120, 2)]
EXPECTED = [("reset",), ("predict", 100), ("update", 1), ("predict", 110), ("update", 1), ("predict", 120),
            ("update", 2)]


def test_in_order_stream():
    f, s, preds = _run(IN_ORDER)
    assert f.calls == EXPECTED
    assert [p.stamp_ns for p in preds] == [100, 110, 120]
    assert s.counts["steps"] == 3 and s.counts["correct"] == 1  # predicted stand, 1, 1 vs 1, 1, 2
    assert s.accuracy == pytest.approx(100 / 3)


def test_actions_before_scans_and_scans_before_actions_give_the_same_calls():
    # topics are not ordered with each other, but each topic is in order (reliable DDS keeps a writer's order;
    # a message older than its topic's previous one is ignored: see the next test)
    shuffled = [("act", 100, 1), ("scan", 100), ("scan", 110), ("scan", 120), ("act", 110, 1), ("act", 120, 2)]
    f, s, _ = _run(shuffled)
    assert f.calls == EXPECTED
    assert s.counts["steps"] == 3


def test_duplicates_and_stale_messages_are_counted_and_ignored():
    events = IN_ORDER[:2] + [("scan", 100), ("act", 100, 3)] + IN_ORDER[2:] + [("scan", 110), ("act", 110, 0)]
    f, s, _ = _run(events)
    assert f.calls == EXPECTED
    assert s.counts["out_of_order"] == 4  # two repeated scans, two repeated actions


def test_missing_action_is_guessed_and_counted():
    f = RecordingFilter()
    s = OnlineStepper(f, SPEC, max_queue=2)
    s.scan(100, np.array([100]))
    s.scan(110, np.array([110]))
    s.scan(120, np.array([120]))  # queue over max: step 100 is closed with its own prediction
    assert s.counts["missing_actions"] == 1
    assert f.calls[:4] == [("reset",), ("predict", 100), ("update", 4), ("predict", 110)]
    assert s.waiting_for == 110


def test_new_episode_resets_even_if_announced_late():
    f = RecordingFilter()
    s = OnlineStepper(f, SPEC)
    s.episode(_ep(100, 120, "a"))
    for stamp in (100, 110):
        s.scan(stamp, np.array([stamp]))
        s.action(stamp, 1)
    s.scan(120, np.array([120]))  # past the end of "a", "b" not announced yet: reset anyway
    s.episode(_ep(120, 140, "b"))  # announced late: adopted, no second reset
    s.action(120, 2)
    s.scan(130, np.array([130]))
    assert [c for c in f.calls if c[0] == "reset"] == [("reset",), ("reset",)]
    assert s.counts["episodes"] == 2 and s.counts["unannounced_episodes"] == 0


def test_first_episode_announced_after_its_first_scan_does_not_reset_twice():
    f = RecordingFilter()
    s = OnlineStepper(f, SPEC)
    s.scan(100, np.array([100]))
    s.action(100, 1)
    s.episode(_ep(100, 200, "a"))  # the latched description arrives after the first scan (other topic)
    s.scan(110, np.array([110]))
    assert [c for c in f.calls if c[0] == "reset"] == [("reset",)]
    assert s.counts["episodes"] == 1


def test_accuracy_is_none_until_a_step_closes_with_a_real_action():
    s = OnlineStepper(RecordingFilter(), SPEC)
    assert s.accuracy is None
    s.scan(100, np.array([100]))
    assert s.accuracy is None
    s.action(100, 4)
    assert s.accuracy == 100.0


def test_an_unpaired_scan_is_dropped_without_touching_the_filter():
    """A scan whose action never comes (a later action shows it cannot): not an update, as offline."""
    f = RecordingFilter()
    s = OnlineStepper(f, SPEC)
    s.scan(100, np.array([100]))
    s.scan(110, np.array([110]))
    s.action(110, 2)  # 100's action can no longer come: 100 is dropped, 110 is predicted and closed
    assert f.calls == [("reset",), ("predict", 100), ("predict", 110), ("update", 2)]
    assert s.counts["dropped_unpaired_perception"] == 1 and s.counts["steps"] == 1


def test_late_join_wait_skips_to_the_next_episode():
    f = RecordingFilter()
    s = OnlineStepper(f, SPEC, late_join="wait")
    s.episode(_ep(100, 140, "a"))  # latched: already under way when the node joined at 120
    for stamp in (120, 130):
        s.scan(stamp, np.array([stamp]))
        s.action(stamp, 1)
    s.episode(_ep(140, 180, "b"))
    s.scan(140, np.array([140]))
    s.action(140, 3)
    assert f.calls == [("reset",), ("predict", 140), ("update", 3)]
    assert s.counts["late_join_skipped"] == 2 and s.counts["steps"] == 1


def test_late_join_adopt_starts_at_the_first_step_seen():
    f = RecordingFilter()
    s = OnlineStepper(f, SPEC)  # adopt
    s.episode(_ep(100, 140, "a"))
    s.scan(120, np.array([120]))
    s.action(120, 1)
    assert f.calls == [("reset",), ("predict", 120), ("update", 1)] and s.counts["episodes"] == 1


def test_beliefs_only_where_asked_and_the_predictions_unchanged():
    """``beliefs=False`` (the node's setting while nobody reads its belief topic) leaves the belief out, and only
    that: the same stream gives the same distributions, actions and filter state as with beliefs."""
    from lfo_learner.data.synthetic import random_dbn_params, sample_traces
    from lfo_learner.models.registry import make_model

    rng = np.random.default_rng(3)
    params = random_dbn_params(4, 3, 5, rng)
    traces = sample_traces(params, 3, 60, rng)
    spec = default_spec()
    model = make_model("lfodbn", n_states=3, n_iter=3, n_restarts=1, random_state=0).fit(traces)
    runs = {}
    at_prediction = []  # each belief as it was when its prediction came out
    for beliefs in (True, False):
        s = OnlineStepper(model.make_filter(), spec, beliefs=beliefs)
        s.episode(_ep(100, 100 + 10 * 60, "ep"))
        preds = []
        for t, (x, y) in enumerate(zip(traces[0].x[:, 0], traces[0].y)):
            p, _ = s.scan(100 + 10 * t, np.array([x]))  # the model's one perception feature
            preds += p
            if beliefs:
                at_prediction += [q.belief.copy() for q in p]
            s.action(100 + 10 * t, int(y))
        runs[beliefs] = (preds, s.filter.belief)
    with_b, without_b = runs[True][0], runs[False][0]
    assert len(with_b) == len(without_b) == 60
    assert all(p.belief is not None and p.belief.shape == (model.n_states_,) for p in with_b)
    assert all(p.belief is None for p in without_b)
    for a, b in zip(with_b, without_b):
        assert a.action == b.action and np.array_equal(a.probs, b.probs)
    np.testing.assert_array_equal(runs[True][1], runs[False][1])
    # the belief handed out is the prediction's own copy: the filter going on (60 more updates) does not change it
    assert all(np.array_equal(p.belief, b) for p, b in zip(with_b, at_prediction)) and len(at_prediction) == 60
    assert not np.array_equal(with_b[0].belief, with_b[5].belief)

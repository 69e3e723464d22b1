"""The online stepper keeps the filter's contract whatever order scans and actions arrive in."""

from __future__ import annotations

import numpy as np
import pytest

from lfo_learner.learning.online import OnlineStepper
from lfo_learner.models.base import Filter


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
    s = OnlineStepper(f)
    s.episode(100, 100 + 10 * 10, "ep")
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
    shuffled = [("act", 100, 1), ("scan", 100), ("scan", 110), ("scan", 120), ("act", 120, 2), ("act", 110, 1)]
    f, s, _ = _run(shuffled)
    assert f.calls == EXPECTED
    assert s.counts["steps"] == 3


def test_duplicates_and_stale_messages_are_counted_and_ignored():
    events = IN_ORDER[:2] + [("scan", 100), ("act", 100, 3)] + IN_ORDER[2:] + [("scan", 110), ("act", 110, 0)]
    f, s, _ = _run(events)
    assert f.calls == EXPECTED
    assert s.counts["stale_scans"] == 2 and s.counts["stale_actions"] == 2


def test_missing_action_is_guessed_and_counted():
    f = RecordingFilter()
    s = OnlineStepper(f, max_queue=2)
    s.scan(100, np.array([100]))
    s.scan(110, np.array([110]))
    s.scan(120, np.array([120]))  # queue over max: step 100 is closed with its own prediction
    assert s.counts["missing_actions"] == 1
    assert f.calls[:4] == [("reset",), ("predict", 100), ("update", 4), ("predict", 110)]
    assert s.waiting_for == 110


def test_new_episode_resets_even_if_announced_late():
    f = RecordingFilter()
    s = OnlineStepper(f)
    s.episode(100, 120, "a")
    for stamp in (100, 110):
        s.scan(stamp, np.array([stamp]))
        s.action(stamp, 1)
    s.scan(120, np.array([120]))  # past the end of "a", "b" not announced yet: reset anyway
    s.episode(120, 140, "b")  # announced late: adopted, no second reset
    s.action(120, 2)
    s.scan(130, np.array([130]))
    assert [c for c in f.calls if c[0] == "reset"] == [("reset",), ("reset",)]
    assert s.counts["episodes"] == 2 and s.counts["unannounced_episodes"] == 0


def test_first_episode_announced_after_its_first_scan_does_not_reset_twice():
    f = RecordingFilter()
    s = OnlineStepper(f)
    s.scan(100, np.array([100]))
    s.action(100, 1)
    s.episode(100, 200, "a")  # the latched description arrives after the first scan (other topic)
    s.scan(110, np.array([110]))
    assert [c for c in f.calls if c[0] == "reset"] == [("reset",)]
    assert s.counts["episodes"] == 1

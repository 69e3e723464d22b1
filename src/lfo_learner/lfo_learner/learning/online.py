"""Online prediction over a message stream: pairing scans and actions by stamp, episodes, counters.

Pure Python (no rclpy): the learner node feeds it events and publishes what it returns, and tests drive it
with any order of events. It wraps a :class:`~lfo_learner.models.base.Filter`, the very object offline
evaluation uses, and keeps the filter's contract — predict(x_t), then update(y_t), in stamp order — whatever
order the messages arrive in.

Policy for imperfect streams (every case is counted in :attr:`OnlineStepper.counts`, none raises):

* **action before its scan** (topics are not ordered with each other): kept, applied right after the scan.
* **scan before the previous step's action**: queued; steps are processed strictly in stamp order.
* **duplicate** scan or action (same stamp again): ignored (``duplicate_scans`` / ``duplicate_actions``).
* **out of order** (older than the last processed step): ignored (``stale_scans`` / ``stale_actions``).
* **missing action**: when ``max_queue`` later scans are waiting, or :meth:`flush_missing` is called (the
  node calls it after ``action_timeout``), the step is closed with the model's own most likely action as a
  stand-in (``missing_actions``): the belief stays a proper distribution, and the count says it was guessed.
* **episodes**: :meth:`episode` registers a start stamp; the first scan at or after it resets the filter. A
  scan past the end of the current episode with no next episode announced resets it too
  (``unannounced_episodes``), so one episode's memory never leaks into another.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field

import numpy as np

from lfo_learner.models.base import Filter


@dataclass
class Prediction:
    """What the node publishes for one step."""

    stamp_ns: int
    probs: np.ndarray  # predicted distribution over actions at this step
    action: int  # argmax
    belief: np.ndarray | None  # belief over C_t given x_t and the past (before seeing y_t)
    episode: str | None


@dataclass
class Outcome:
    """A closed step: the prediction against what the expert did."""

    stamp_ns: int
    predicted: int
    actual: int
    guessed: bool  # the actual action was missing and the prediction stood in for it


@dataclass
class _Episode:
    start_ns: int
    end_ns: int | None
    name: str


@dataclass
class OnlineStepper:
    """Feeds a Filter from out-of-order scan / action events (see the module docstring)."""

    filter: Filter
    max_queue: int = 50
    counts: dict[str, int] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for k in ("steps", "correct", "duplicate_scans", "duplicate_actions", "stale_scans", "stale_actions",
                  "missing_actions", "unannounced_episodes", "episodes"):
            self.counts.setdefault(k, 0)
        self._scans: dict[int, np.ndarray] = {}  # queued scans by stamp
        self._actions: dict[int, int] = {}  # actions that arrived before (or with) their scan
        self._open: Prediction | None = None  # predicted, waiting for its action
        self._last_closed: int | None = None
        self._episodes: list[_Episode] = []
        self._current: _Episode | None = None
        self._segment_start: int | None = None  # stamp of the scan at which the filter was last reset
        self.started = False

    # --- events --------------------------------------------------------------------------------------------
    def episode(self, start_ns: int, end_ns: int | None = None, name: str = "") -> None:
        """Announce an episode starting at ``start_ns`` (its scans reset the filter)."""
        if any(e.start_ns == start_ns for e in self._episodes):
            return
        ep = _Episode(start_ns, end_ns, name)
        bisect.insort(self._episodes, ep, key=lambda e: e.start_ns)
        if self._segment_start == start_ns and self._current is not ep:
            # Announced after its first scan, which already reset the filter (as the first scan of the stream,
            # or as an unannounced episode): adopt the description, do not reset again.
            if self._current is not None and self._current not in self._episodes:
                self.counts["unannounced_episodes"] -= 1
            self._current = ep
            self.counts["episodes"] += 1

    def scan(self, stamp_ns: int, x: np.ndarray) -> tuple[list[Prediction], list[Outcome]]:
        """A perception arrived; returns the predictions and closed steps this made possible."""
        if self._is_stale(stamp_ns) or (self._open is not None and stamp_ns == self._open.stamp_ns):
            self.counts["stale_scans" if self._is_stale(stamp_ns) else "duplicate_scans"] += 1
            return [], []
        if stamp_ns in self._scans:
            self.counts["duplicate_scans"] += 1
            return [], []
        self._scans[stamp_ns] = np.asarray(x)
        preds, outs = self._advance()
        if len(self._scans) >= self.max_queue and self._open is not None:
            p2, o2 = self.flush_missing()
            preds += p2
            outs += o2
        return preds, outs

    def action(self, stamp_ns: int, y: int) -> tuple[list[Prediction], list[Outcome]]:
        """The expert's action arrived; returns what it unblocked."""
        if self._is_stale(stamp_ns):
            self.counts["stale_actions"] += 1
            return [], []
        if stamp_ns in self._actions:
            self.counts["duplicate_actions"] += 1
            return [], []
        self._actions[stamp_ns] = int(y)
        return self._advance()

    def flush_missing(self) -> tuple[list[Prediction], list[Outcome]]:
        """Close the open step with its predicted action standing in for the missing one."""
        if self._open is None:
            return [], []
        self.counts["missing_actions"] += 1
        outs = [self._close(self._open.action, guessed=True)]
        preds, more = self._advance()
        return preds, outs + more

    @property
    def waiting_for(self) -> int | None:
        """Stamp of the step whose action is awaited, if any."""
        return None if self._open is None else self._open.stamp_ns

    @property
    def accuracy(self) -> float:
        """Running accuracy in percent over steps closed with a real action."""
        real = self.counts["steps"] - self.counts["missing_actions"]
        return 100.0 * self.counts["correct"] / real if real > 0 else float("nan")

    # --- internals -----------------------------------------------------------------------------------------
    def _is_stale(self, stamp_ns: int) -> bool:
        return self._last_closed is not None and stamp_ns <= self._last_closed

    def _advance(self) -> tuple[list[Prediction], list[Outcome]]:
        preds: list[Prediction] = []
        outs: list[Outcome] = []
        while True:
            if self._open is not None:
                y = self._actions.pop(self._open.stamp_ns, None)
                if y is None:
                    return preds, outs
                outs.append(self._close(y, guessed=False))
            if not self._scans:
                return preds, outs
            stamp = min(self._scans)
            x = self._scans.pop(stamp)
            self._enter_episode(stamp)
            probs = np.asarray(self.filter.predict(x), dtype=float)
            belief = self.filter.belief
            self._open = Prediction(stamp, probs, int(np.argmax(probs)),
                                    None if belief is None else np.array(belief, dtype=float),
                                    self._current.name if self._current else None)
            preds.append(self._open)

    def _close(self, y: int, guessed: bool) -> Outcome:
        assert self._open is not None
        p = self._open
        self.filter.update(int(y))
        self._open = None
        self._last_closed = p.stamp_ns
        self.counts["steps"] += 1
        if not guessed and p.action == y:
            self.counts["correct"] += 1
        # Actions for steps already closed can never be used: drop them.
        for s in [s for s in self._actions if s <= p.stamp_ns]:
            del self._actions[s]
        return Outcome(p.stamp_ns, p.action, int(y), guessed)

    def _enter_episode(self, stamp: int) -> None:
        idx = bisect.bisect_right([e.start_ns for e in self._episodes], stamp) - 1
        ep = self._episodes[idx] if idx >= 0 else None
        if ep is not None and ep is not self._current:
            self._current = ep
            self._reset(stamp)
            self.counts["episodes"] += 1
            return
        if not self.started:
            self._reset(stamp)
            return
        cur = self._current
        if cur is not None and cur.end_ns is not None and stamp >= cur.end_ns:
            self.counts["unannounced_episodes"] += 1
            self._reset(stamp)
            self._current = _Episode(stamp, None, "")

    def _reset(self, stamp: int) -> None:
        self.filter.reset()
        self.started = True
        self._segment_start = stamp

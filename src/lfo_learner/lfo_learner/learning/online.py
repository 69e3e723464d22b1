"""Online prediction over a message stream: the offline steps, predicted as soon as they begin.

Pure Python (no rclpy): the learner node feeds it messages and publishes what it returns, and tests drive it
with any order of events. Steps are cut by the very :class:`~lfo_learner.data.align.StepAligner` that
``lfo eval`` loads bags with, and predicted by the very :class:`~lfo_learner.models.base.Filter` offline
evaluation uses, in the filter's contract — predict(x_t), then update(y_t), in step order — so replaying a
bag through the node gives ``lfo eval``'s predictions step for step.

A step is *predicted* when it begins (its perception arrived, or its tick came) and every earlier step has
been resolved; it is *resolved* when the aligner emits it: complete (the filter is updated with y_t, an
:class:`Outcome` is returned) or dropped (no update: offline, the step is not in the trace either).

Policy for imperfect streams (every case is counted in :attr:`OnlineStepper.counts`, none raises):

* **action before its perception** (topics are not ordered with each other): held by the aligner.
* **perception before the previous step's action**: the step waits; steps are predicted in order.
* **duplicate or out-of-order** message (time not after its topic's previous one): ignored, counted as
  ``out_of_order``.
* **unpaired / stale / unaligned steps**: dropped as the aligner says (``dropped_<reason>`` counts).
* **missing action**: when ``max_queue`` later steps are waiting, or :meth:`flush_missing` is called (the
  node calls it after ``action_timeout``), the open step is closed with the model's own most likely action
  as a stand-in (``missing_actions``): the belief stays a proper distribution, and the count says it was
  guessed. The aligner's own verdict on that step, when it comes, is then ignored.
* **episodes**: the filter resets at the first step at or after the start of a newer episode than the
  current one (the offline loader splits traces at episode starts the same way). A step past the end of
  the current episode with no newer one announced resets it too (``unannounced_episodes``).
* **late join** (the node started mid-episode): ``late_join="adopt"`` (default) adopts the current episode
  from its latched description and starts at the first step that begins after joining, from the model's
  start belief; ``"wait"`` predicts nothing until the next episode starts (``late_join_skipped`` counts
  the steps passed over). Accuracy is None until a step with a real action has closed ("no steps yet").
* **episode features** (the spec reads x_t's last features from the episode description, e.g. the vacuum's
  size): each step gets its episode's values, as offline. A step with no known episode whose features have
  no ``default`` waits for its description; ``no_episode`` counts the steps waiting and those passed over
  for good (their action came first). Offline, a bag without the description is refused.
* **history features** (the spec computes x_t's very last features from the episode so far, e.g. the cells
  covered): the stepper's filter is wrapped to append them (:func:`~lfo_learner.learning.history.history_filter`),
  dead-reckoned along the steps it closes, a stand-in included; a dropped step is skipped, as offline. A late
  join (``adopt``) starts them from an empty covered set mid-episode, and a stand-in moves the cell along the
  guess: from there to the episode's end they can differ from the offline ones.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lfo_learner.data.align import REASONS, Step, StepAligner
from lfo_learner.data.spec import FeatureSpec
from lfo_learner.learning.history import history_filter
from lfo_learner.models.base import Filter
from lfo_msgs_py.episode import Episode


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
class OnlineStepper:
    """Feeds a Filter from a message stream through a StepAligner (see the module docstring)."""

    filter: Filter
    spec: FeatureSpec
    store: Any = None
    max_queue: int | None = 50  # None: guess only on flush_missing (the node's timeout decides)
    late_join: str = "adopt"
    counts: dict[str, int] = field(default_factory=dict)
    #: Whether predictions carry the belief (False: ``Prediction.belief`` is None). The node sets it per scan
    #: from its belief topic's readers: a copy per step costs where nobody reads it.
    beliefs: bool = True

    def __post_init__(self) -> None:
        if self.late_join not in ("adopt", "wait"):
            raise ValueError(f"late_join must be 'adopt' or 'wait', not {self.late_join!r}")
        for k in ("steps", "correct", "missing_actions", "unannounced_episodes", "episodes", "out_of_order",
                  "late_join_skipped", "no_episode", *(f"dropped_{r}" for r in REASONS)):
            self.counts.setdefault(k, 0)
        # the spec's history features (e.g. the cells covered) are appended by the filter, as offline
        self.filter = history_filter(self.spec, self.filter)
        self.aligner = StepAligner(self.spec, self.store, max_pending=max(self.max_queue or 50, 1) * 4)
        self._perception_topic = self.spec.perception_topic
        self._action_topic = self.spec.action.topic
        # x_t's message part from the features as read (derived features, no helpers); None: they are the same
        self._derive = self.spec.derive_row if self.spec.derives else None
        self._open: Prediction | None = None  # predicted, waiting to be resolved
        self._guessed: set[int] = set()  # steps closed by flush_missing: the aligner's verdict is ignored
        self._resolved_upto: int | None = None  # time of the last resolved step
        self._episodes: list[Episode] = []
        self._current: Episode | None = None
        self._started = False
        self._waiting = self.late_join == "wait"
        self._join_t: int | None = None  # time of the first step seen
        self._segment: tuple[int, str] | None = None
        self._open_x: tuple[int, ...] | None = None  # the x the open step was predicted from
        self._episode_row: tuple[Episode | None, tuple[int, ...] | None] = (None, None)  # cache per episode
        self._no_episode: set[int] = set()  # steps not predicted for want of their episode's description

    # --- input -------------------------------------------------------------------------------------------
    def message(self, topic: str, time_ns: int, msg: Any) -> tuple[list[Prediction], list[Outcome]]:
        """A message of a spec topic (decoded or raw CDR) received at ``time_ns`` (log/receive time)."""
        before = self.aligner.counts["out_of_order"]
        steps = self.aligner.push(topic, time_ns, msg)
        self.counts["out_of_order"] += self.aligner.counts["out_of_order"] - before
        return self._after(steps)

    def scan(self, stamp_ns: int, x: Any) -> tuple[list[Prediction], list[Outcome]]:
        """An already discretised perception stamped ``stamp_ns`` (single perception topic): the message
        features as :meth:`FeatureSpec.message_reader` gives them, helpers included; the stepper derives x_t's
        message part itself (:meth:`FeatureSpec.derive_row`), as it does for :meth:`message`."""
        return self._part(self._perception_topic, stamp_ns, tuple(int(v) for v in np.asarray(x).ravel()))

    def action(self, stamp_ns: int, y: int) -> tuple[list[Prediction], list[Outcome]]:
        """An already mapped action y_t at ``stamp_ns`` (the expert's, or the node's own in control mode)."""
        return self._part(self._action_topic, stamp_ns, int(y))

    def episode(self, ep: Episode) -> tuple[list[Prediction], list[Outcome]]:
        """Announce an episode (its steps reset the filter; see the module docstring)."""
        if any(e.start_stamp_ns == ep.start_stamp_ns for e in self._episodes):
            return [], []
        bisect.insort(self._episodes, ep, key=lambda e: e.start_stamp_ns)
        return self._advance()

    def flush_missing(self) -> tuple[list[Prediction], list[Outcome]]:
        """Close the open step with its predicted action standing in for the missing one."""
        if self._open is None:
            return [], []
        self.counts["missing_actions"] += 1
        p = self._open
        self._guessed.add(p.stamp_ns)
        outs = [self._close(p, p.action, guessed=True)]
        preds, more = self._advance()
        return preds, outs + more

    def finish(self) -> tuple[list[Prediction], list[Outcome]]:
        """End of the stream: every pending step is resolved (the last one is ``trailing`` if incomplete)."""
        return self._after(self.aligner.flush())

    # --- state ---------------------------------------------------------------------------------------------
    @property
    def waiting_for(self) -> int | None:
        """Stamp of the step whose action is awaited, if any."""
        return None if self._open is None else self._open.stamp_ns

    @property
    def accuracy(self) -> float | None:
        """Running accuracy in percent over steps closed with a real action; None while there is none."""
        real = self.counts["steps"] - self.counts["missing_actions"]
        return 100.0 * self.counts["correct"] / real if real > 0 else None

    # --- internals -----------------------------------------------------------------------------------------
    def _part(self, topic: str, t: int, part: Any) -> tuple[list[Prediction], list[Outcome]]:
        before = self.aligner.counts["out_of_order"]
        steps = self.aligner.push_part(topic, int(t), part)
        self.counts["out_of_order"] += self.aligner.counts["out_of_order"] - before
        return self._after(steps)

    def _after(self, steps: list[Step]) -> tuple[list[Prediction], list[Outcome]]:
        preds: list[Prediction] = []
        outs: list[Outcome] = []
        for step in steps:
            outs += self._resolve(step, preds)
        p2, o2 = self._advance()
        return preds + p2, outs + o2

    def _resolve(self, step: Step, preds: list[Prediction]) -> list[Outcome]:
        t = step.time_ns
        if t in self._guessed:
            self._guessed.discard(t)
            return []
        if self._resolved_upto is not None and t <= self._resolved_upto:
            return []  # closed already (by a timeout, before the aligner's verdict on a later step)
        if not step.ok:
            self.counts[f"dropped_{step.dropped}"] += 1
            if self._open is not None and self._open.stamp_ns == t:
                self._open = None
            self._resolved_upto = t
            return []
        if self._open is None or self._open.stamp_ns != t:
            # resolved before it could be predicted (e.g. both its messages came in one go): predict it now
            p = self._predict(t, step.x)
            if p is None:
                self._resolved_upto = t
                self._no_episode.discard(t)  # passed over for good (still counted)
                return []
            preds.append(p)
        elif self._open_x != tuple(step.x):
            # the aligner's x is what offline sees (a perception of this step came after it was predicted);
            # predict() is idempotent before update(), so predicting again keeps the filter on offline's track
            self._open = self._predict(t, step.x) or self._open
        assert self._open is not None
        return [self._close(self._open, int(step.y), guessed=False)]

    def _advance(self) -> tuple[list[Prediction], list[Outcome]]:
        """Predict the oldest open step once every earlier one is resolved; guess when too many wait."""
        preds: list[Prediction] = []
        outs: list[Outcome] = []
        while True:
            if self._open is not None:
                if self.max_queue is None or len([1 for s, _ in self.aligner.open_ticks()
                                                  if s > self._open.stamp_ns]) < self.max_queue:
                    return preds, outs
                self.counts["missing_actions"] += 1
                p = self._open
                self._guessed.add(p.stamp_ns)
                outs.append(self._close(p, p.action, guessed=True))
                continue
            nxt = next(((s, x) for s, x in self.aligner.open_ticks()
                        if s not in self._guessed and (self._resolved_upto is None or s > self._resolved_upto)),
                       None)
            if nxt is None or nxt[1] is None:
                return preds, outs
            p = self._predict(*nxt)
            if p is None:
                return preds, outs
            preds.append(p)

    def _predict(self, t: int, x: Any) -> Prediction | None:
        if not self._enter_episode(t):
            return None
        # the per-step path does as few numpy calls as it can: live, each costs several times what it costs in a
        # warm loop (the CPU idles between messages), and this path is the learner's added latency
        x_msg = x if type(x) is tuple else tuple(int(v) for v in np.asarray(x).ravel())
        x_part = x_msg if self._derive is None else self._derive(x_msg)
        if self.spec.episode_features:
            row = self._episode_values()
            if row is None:
                if t not in self._no_episode:  # counted once: it is asked again when its episode comes
                    self._no_episode.add(t)
                    self.counts["no_episode"] += 1
                return None
            if t in self._no_episode:  # it waited, and is predicted after all
                self._no_episode.discard(t)
                self.counts["no_episode"] -= 1
            x_model = (*x_part, *row)
        else:
            x_model = x_part
        self._open_x = x_msg
        probs = np.asarray(self.filter.predict(np.asarray(x_model, dtype=np.int64)), dtype=float)
        # Filter.belief is a copy already (or None); only taken where someone reads it (``beliefs``)
        p = Prediction(t, probs, int(probs.argmax()), self.filter.belief if self.beliefs else None,
                       self._current.id if self._current else None)
        self._open = p
        return p

    def _episode_values(self) -> tuple[int, ...] | None:
        """The episode features of the current episode (None: unknown and without defaults), cached per episode."""
        cur = self._current
        if self._episode_row[0] is not cur or self._episode_row[1] is None:
            from lfo_learner.data.errors import FeatureSpecError

            try:
                row = self.spec.episode_row(cur.to_dict() if cur is not None else None)
            except FeatureSpecError:
                row = None
            self._episode_row = (cur, row)
        return self._episode_row[1]

    def _close(self, p: Prediction, y: int, guessed: bool) -> Outcome:
        # a guess stands in for a missing command: it is not the expert's action (Filter.update_stand_in)
        (self.filter.update_stand_in if guessed else self.filter.update)(int(y))
        self._open = None
        self._resolved_upto = p.stamp_ns
        self.counts["steps"] += 1
        if not guessed and p.action == y:
            self.counts["correct"] += 1
        return Outcome(p.stamp_ns, p.action, int(y), guessed)

    def _enter_episode(self, t: int) -> bool:
        """Reset the filter where an episode begins; False if the step is skipped (late join: wait)."""
        idx = bisect.bisect_right([e.start_stamp_ns for e in self._episodes], t) - 1
        ep = self._episodes[idx] if idx >= 0 else None
        if self._join_t is None:
            self._join_t = t
        if self._waiting:
            # wait for an episode that starts after we joined (or exactly where we joined: its first step)
            if ep is not None and (ep.start_stamp_ns > self._join_t or ep.step_of(t) == 0):
                self._waiting = False
            else:
                self.counts["late_join_skipped"] += 1
                self._resolved_upto = t
                return False
        if ep is not None and ep is not self._current:
            if self._segment is not None and self._segment[0] >= ep.start_stamp_ns and (
                    self._current is None or self._current.start_stamp_ns < ep.start_stamp_ns):
                # announced after its first step, which already reset the filter (as the first step of the
                # stream, or as an unannounced episode): adopt the description, do not reset again
                if self._segment[1] == "unannounced":
                    self.counts["unannounced_episodes"] -= 1
                self._current = ep
                self._segment = (self._segment[0], "episode")
                self.counts["episodes"] += 1
                return True
            self._current = ep
            self._reset(t, "episode")
            self.counts["episodes"] += 1
            return True
        if not self._started:
            self._reset(t, "start")
            return True
        cur = self._current
        if cur is not None and not cur.holds(t) and t >= cur.end_stamp_ns:
            self.counts["unannounced_episodes"] += 1
            self._reset(t, "unannounced")
            self._current = None
        return True

    def _reset(self, t: int, why: str) -> None:
        self.filter.reset()
        self._started = True
        self._segment = (t, why)  # where and why the filter was last reset


__all__ = ["Outcome", "OnlineStepper", "Prediction"]

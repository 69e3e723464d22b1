"""Steps from message streams: one pure object, fed messages in arrival (log-time) order, that emits steps.

Why one object: ``lfo eval`` (offline, :func:`lfo_learner.data.dataset.load_traces`) and the learner node
(online) must cut a stream into the same steps, so both feed a :class:`StepAligner` the same
``(topic, time_ns, message)`` triples — ``time_ns`` being the log (receive) time, the message decoded or
raw CDR — and get :class:`Step` objects back from :meth:`StepAligner.push` and :meth:`StepAligner.flush`.
The aligner never raises on imperfect data (except a stamp going backwards when ``strict``): every step it
cannot complete comes out with a drop reason, and :attr:`StepAligner.counts` counts them.

Pairing by stamp (version 1): a perception and an action with the same stamp are a step. A perception is
declared unpaired once an action stamped later has arrived (stamps increase per topic, so its partner can
no longer come), and vice versa. Steps come out in stamp order.

Pairing by time (version 2, :mod:`lfo_learner.data.pairing`): the step clock ticks on each message of the
clock topic (or every ``period``); a tick at ``t`` is complete once the step's window ``[t, t_next)`` is
closed — an action at or after ``t_next`` arrived, or (action on the log time) any message did — or when
more than ``max_pending`` ticks wait (a command topic gone quiet). Then x_t takes per perception topic the
latest message at or before ``t`` (``max_age``: stale), y_t the command in the window.

Drop reasons (``Step.dropped``): ``unpaired_perception``, ``unpaired_action`` (by stamp); ``no_action`` (no
command in the window and no held one); ``no_perception`` (a topic not heard yet); ``stale`` (a perception
older than its ``max_age``, policy ``drop`` or ``error``); ``all_stale`` (every perception stale);
``action_out_of_bins`` (a ``bins`` command in no action); ``before_first_action`` (a step whose window
ends before the first command of the stream: the robot was not commanded yet); ``trailing`` (the last
step at :meth:`flush` has no action: what a recorder crash leaves). Counted without dropping:
``stale_held``, ``action_held``, ``out_of_order`` (a message whose time is not after its topic's previous
one: ignored).

Time sources: per topic, a stamp field or the log time (``time: log``). Replaying a bag through the node
gives the offline steps exactly when the node is fed the same times: header stamps always are; for
``time: log`` topics the node must pass the bag's log time (live, its receive time stands in).
"""

from __future__ import annotations

import bisect
import heapq
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lfo_learner.bag.msgdefs import jazzy_typestore
from lfo_learner.data.errors import StampOrderError
from lfo_learner.data.fieldpath import stamp_value_ns
from lfo_learner.data.spec import FeatureSpec

REASONS = ("unpaired_perception", "unpaired_action", "no_action", "before_first_action", "no_perception", "stale",
           "all_stale", "action_out_of_bins", "trailing")


@dataclass(frozen=True)
class Step:
    """One step: time, x_t (feature values), y_t (action index); ``dropped`` names why it is not usable."""

    time_ns: int
    x: tuple[int, ...] | None
    y: int | None
    dropped: str | None = None
    index: int = -1  # by stamp: index of the unpaired message within its topic

    @property
    def ok(self) -> bool:
        return self.dropped is None


class _Series:
    """Times and values of one topic, append-only in time order, with a moving start (old entries pruned)."""

    __slots__ = ("times", "vals", "lo", "n")

    def __init__(self) -> None:
        self.times: list[int] = []
        self.vals: list[Any] = []
        self.lo = 0
        self.n = 0  # messages accepted so far (for error messages)

    @property
    def last(self) -> int | None:
        return self.times[-1] if self.times else None

    def add(self, t: int, v: Any) -> None:
        self.times.append(t)
        self.vals.append(v)
        self.n += 1

    def at_or_before(self, t: int) -> int:
        """Index of the latest entry with time <= t, or -1."""
        return bisect.bisect_right(self.times, t, self.lo) - 1

    def prune_before(self, t: int) -> None:
        """Forget entries older than the latest one at or before ``t`` (it may still be held)."""
        i = self.at_or_before(t)
        if i > self.lo:
            self.lo = i
        if self.lo > 4096:
            del self.times[: self.lo], self.vals[: self.lo]
            self.lo = 0

    def clear(self) -> None:
        self.times.clear()
        self.vals.clear()
        self.lo = 0


class StepAligner:
    """Cuts a message stream into steps under a :class:`FeatureSpec` (see the module docstring).

    ``store`` decodes raw CDR (a typestore for the bag's definitions; Jazzy's by default). ``strict``
    raises :class:`StampOrderError` when a topic's time goes backwards instead of counting it.
    """

    def __init__(self, spec: FeatureSpec, store: Any = None, *, strict: bool = False, max_pending: int = 50) -> None:
        self.spec = spec
        self.store = store if store is not None else jazzy_typestore()
        self.strict = strict
        self.max_pending = max_pending
        self.by_stamp = spec.pairing.by == "stamp"
        self.counts: dict[str, int] = {"steps": 0, "stale_held": 0, "action_held": 0, "out_of_order": 0}
        for r in REASONS:
            self.counts[r] = 0
        self._action = spec.action.topic
        self._sources = {s.topic: s for s in spec.sources}
        self._feat_idx = {s.topic: spec.features_of(s.topic) for s in spec.sources}
        self._stamp_get = {s.topic: s.stamp.getter() for s in spec.sources if s.stamp is not None}
        if spec.action.stamp is not None:
            self._stamp_get[self._action] = spec.action.stamp.getter()
        # per-message decoders compiled once (a message at a time is the online path's unit)
        self._readers = {t: spec.message_reader(t) for t in self._sources}
        self._readers[self._action] = spec.message_action_reader()
        self._reset()

    def _reset(self) -> None:
        self._series = {t: _Series() for t in (*self._sources, self._action)}
        # by stamp
        self._p: dict[int, tuple[tuple[int, ...], int]] = {}
        self._a: dict[int, tuple[int, int]] = {}
        self._heap: list[int] = []
        # by time
        self._ticks: list[int] = []  # pending tick times (oldest first)
        self._tick_lo = 0
        self._t0: int | None = None
        self._next_tick: int | None = None
        self._horizon: int | None = None  # latest log time seen
        self._first_action: int | None = None

    # --- feeding --------------------------------------------------------------------------------------
    @property
    def topics(self) -> tuple[str, ...]:
        return self.spec.topics

    @property
    def uses_log_time(self) -> bool:
        """False when every topic is stamped and steps pair by stamp: then no message's log (receive) time is
        read, and a live caller need not read its clock per message."""
        return not self.by_stamp or any(t not in self._stamp_get for t in self.spec.topics)

    def decode(self, topic: str, log_time_ns: int, msg: Any) -> tuple[int, Any]:
        """(step-clock time, part) of one message: part is x's values of that topic, or the action index."""
        if isinstance(msg, bytes | bytearray | memoryview):
            msg = self.store.deserialize_cdr(bytes(msg), self.spec.topic_type(topic))
        get = self._stamp_get.get(topic)
        t = stamp_value_ns(get(msg)) if get is not None else int(log_time_ns)
        return t, self._readers[topic](msg)

    def push(self, topic: str, log_time_ns: int, msg: Any) -> list[Step]:
        """Feed one message (decoded, or raw CDR bytes); returns the steps it completed, in time order."""
        if topic not in self._series:
            return []
        t, part = self.decode(topic, log_time_ns, msg)
        return self.push_part(topic, t, part, log_time_ns)

    def push_part(self, topic: str, time_ns: int, part: Any, log_time_ns: int | None = None) -> list[Step]:
        """Feed an already decoded message (:meth:`decode`'s result): the offline fast path's entry."""
        s = self._series.get(topic)
        if s is None:
            return []
        last = s.last
        # a stamp must increase; a log time may repeat (two messages received at one sim-clock time)
        if last is not None and (time_ns < last or (time_ns == last and topic in self._stamp_get)):
            if self.strict:
                raise StampOrderError(
                    f"{topic} message {s.n} has stamp {time_ns} ns, not after the previous stamp {last} ns "
                    f"(message {s.n - 1}); stamps must strictly increase per topic"
                )
            self.counts["out_of_order"] += 1
            s.n += 1
            return []
        index = s.n
        s.add(time_ns, part)
        if topic == self._action and self._first_action is None:
            self._first_action = time_ns
        lt = time_ns if log_time_ns is None else int(log_time_ns)
        if self._horizon is None or lt > self._horizon:
            self._horizon = lt
        if self.by_stamp:
            return self._stamp_push(topic, time_ns, part, index)
        return self._time_push(topic, time_ns)

    def flush(self) -> list[Step]:
        """End of a stream or episode: every pending step comes out (the last one ``trailing`` if it has no
        action), then the state is reset (no perception or command is held into what comes next)."""
        out = self._stamp_flush() if self.by_stamp else self._time_flush()
        self._reset()
        return out

    def open_ticks(self) -> list[tuple[int, tuple[int, ...] | None]]:
        """Steps begun but not yet emitted, oldest first, with x_t as known now (None: not observable yet).

        What an online predictor needs: it can predict step t as soon as t is the oldest open step (every
        earlier one has come out of :meth:`push`), from the perception the aligner holds for it. By stamp a step
        begins with its perception; by time, with its tick.
        """
        if self.by_stamp:
            return [(s, self._p[s][0]) for s in sorted(self._p)]
        return [(t, self.observe(t, count=False)[0]) for t in self._ticks[self._tick_lo:]]

    # --- by stamp -------------------------------------------------------------------------------------
    def _stamp_push(self, topic: str, stamp: int, part: Any, index: int) -> list[Step]:
        if topic == self._action:
            self._a[stamp] = (part, index)
            if stamp not in self._p:
                heapq.heappush(self._heap, stamp)
        else:
            self._p[stamp] = (part, index)
            if stamp not in self._a:
                heapq.heappush(self._heap, stamp)
        return self._stamp_emit(final=False)

    def _stamp_emit(self, final: bool) -> list[Step]:
        out: list[Step] = []
        p_last = self._series[self.spec.perception_topic].last
        a_last = self._series[self._action].last
        heap = self._heap
        while heap:
            s = heap[0]
            p, a = self._p.get(s), self._a.get(s)
            if p is not None and a is not None:
                step = self._complete(s, p[0], a[0])
            elif p is not None:
                if not final and (a_last is None or a_last <= s):
                    break
                reason = "trailing" if final and len(heap) == 1 else "unpaired_perception"
                step = self._drop(Step(s, p[0], None, reason, p[1]))
            else:
                assert a is not None
                if not final and (p_last is None or p_last <= s):
                    break
                step = self._drop(Step(s, None, a[0], "unpaired_action", a[1]))
            heapq.heappop(heap)
            self._p.pop(s, None)
            self._a.pop(s, None)
            out.append(step)
        return out

    def _stamp_flush(self) -> list[Step]:
        return self._stamp_emit(final=True)

    # --- by time --------------------------------------------------------------------------------------
    def _time_push(self, topic: str, t: int) -> list[Step]:
        pr = self.spec.pairing
        if pr.clock_topic is not None:
            if topic == pr.clock_topic:
                self._ticks.append(t)
        elif topic in self._sources:  # ticks up to the latest perception (no steps past the sensors)
            if self._t0 is None:
                self._t0 = self._next_tick = t
            assert self._next_tick is not None and pr.period_ns is not None
            while self._next_tick <= t:
                self._ticks.append(self._next_tick)
                self._next_tick += pr.period_ns
        return self._time_emit(final=False)

    def _window_end(self, i: int) -> int | None:
        pr = self.spec.pairing
        t = self._ticks[i]
        nxt = self._ticks[i + 1] if i + 1 < len(self._ticks) else None
        if pr.clock_topic is None:
            return t + pr.period_ns if pr.period_ns is not None else nxt
        if pr.period_ns is not None:
            return t + pr.period_ns if nxt is None else min(nxt, t + pr.period_ns)
        return nxt

    def _time_emit(self, final: bool) -> list[Step]:
        out: list[Step] = []
        acts = self._series[self._action]
        log_action = self.spec.action.stamp is None
        while self._tick_lo < len(self._ticks):
            i = self._tick_lo
            end = self._window_end(i)
            if not final:
                pending = len(self._ticks) - i
                closed = end is not None and (
                    (acts.last is not None and acts.last >= end)
                    or (log_action and self._horizon is not None and self._horizon >= end)
                )
                if not closed and pending <= self.max_pending:
                    break
            last = final and i == len(self._ticks) - 1
            out.append(self._finish_tick(self._ticks[i], end, last))
            self._tick_lo += 1
            if self._tick_lo < len(self._ticks):
                nt = self._ticks[self._tick_lo]
                for s in self._series.values():
                    s.prune_before(nt)
        if self._tick_lo > 1024:
            del self._ticks[: self._tick_lo]
            self._tick_lo = 0
        return out

    def _time_flush(self) -> list[Step]:
        return self._time_emit(final=True)

    def observe(self, t: int, *, count: bool = True) -> tuple[tuple[int, ...] | None, str | None]:
        """x at time ``t`` from the latest perceptions received (control mode: before any action), and the
        drop reason if there is none to give (``no_perception``, ``stale``, ``all_stale``)."""
        x = [0] * len(self.spec.features)
        stale, missing = [], []
        for topic, src in self._sources.items():
            s = self._series[topic]
            j = s.at_or_before(t)
            if j < 0:
                missing.append(topic)
                continue
            if src.max_age_ns is not None and t - s.times[j] > src.max_age_ns:
                stale.append(topic)
            for k, v in zip(self._feat_idx[topic], s.vals[j]):
                x[k] = v
        n = len(self._sources)
        if len(stale) + len(missing) == n:
            return None, "all_stale"
        if missing:
            return None, "no_perception"
        if stale:
            if self.spec.pairing.stale != "hold":
                return None, "stale"
            if count:
                self.counts["stale_held"] += 1
        return tuple(x), None

    def _finish_tick(self, t: int, end: int | None, last: bool) -> Step:
        x, why = self.observe(t)
        acts = self._series[self._action]
        lo = bisect.bisect_left(acts.times, t, acts.lo)
        hi = len(acts.times) if end is None else bisect.bisect_left(acts.times, end, lo)
        y: int | None = None
        if hi > lo:
            y = acts.vals[hi - 1] if self.spec.pairing.select == "last" else acts.vals[lo]
        elif self.spec.pairing.fallback == "hold" and lo - 1 >= acts.lo and lo - 1 >= 0:
            age = self.spec.pairing.action_max_age_ns
            if age is None or t - acts.times[lo - 1] <= age:
                y = acts.vals[lo - 1]
                if why is None:
                    self.counts["action_held"] += 1
        if why is not None:
            return self._drop(Step(t, x, y, why))
        if y is None:
            if self._first_action is None or (end is not None and self._first_action >= end):
                return self._drop(Step(t, x, None, "before_first_action"))
            return self._drop(Step(t, x, None, "trailing" if last else "no_action"))
        return self._complete(t, x, y)

    # --- results --------------------------------------------------------------------------------------
    def _complete(self, t: int, x: Any, y: int) -> Step:
        if y < 0:
            return self._drop(Step(t, tuple(x), None, "action_out_of_bins"))
        self.counts["steps"] += 1
        return Step(t, tuple(x), int(y))

    def _drop(self, step: Step) -> Step:
        assert step.dropped is not None
        self.counts[step.dropped] += 1
        return step


def steps_to_arrays(steps: Sequence[Step], n_features: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times (T,), x (T, F), y (T,)) of the complete steps."""
    ok = [s for s in steps if s.dropped is None]
    times = np.fromiter((s.time_ns for s in ok), dtype=np.int64, count=len(ok))
    x = np.array([s.x for s in ok], dtype=np.int64).reshape(len(ok), n_features)
    y = np.fromiter((s.y for s in ok), dtype=np.int64, count=len(ok))  # type: ignore[misc]
    return times, x, y


__all__ = ["REASONS", "Step", "StepAligner", "steps_to_arrays"]

"""Live monitoring of predictions: predicted vs actual action, running accuracy, belief, latency.

:class:`MonitorState` (pure) joins what arrives by stamp; :class:`MonitorNode` subscribes like any node and
feeds it; :func:`render` draws a ``rich`` view. ``lfo monitor`` and ``lfo demo`` both use them.
Latency here is what a subscriber sees: receive time of the prediction minus receive time of its scan.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field

import numpy as np

from lfo_learner.tools.plots import shown_states  # matplotlib itself is imported only to draw
from lfo_msgs_py import contract as C
from lfo_msgs_py.episode import Episode

#: Belief rows the terminal view shows at most (the most probable states).
BELIEF_ROWS = 16


@dataclass
class StepRecord:
    stamp_ns: int
    scan_rx: float | None = None
    pred_rx: float | None = None
    predicted: int | None = None
    actual: int | None = None
    probs: list[float] | None = None
    belief: list[float] | None = None
    oracle: list[float] | None = None


@dataclass
class MonitorState:
    """Per-stamp join of scans, predictions, actual actions, beliefs and the expert's recorded distribution."""

    steps: dict[int, StepRecord] = field(default_factory=dict)
    episodes: list[Episode] = field(default_factory=list)
    status: dict[str, str] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def _rec(self, stamp: int) -> StepRecord:
        rec = self.steps.get(stamp)
        if rec is None:
            rec = self.steps[stamp] = StepRecord(stamp)
        return rec

    def on_scan(self, stamp: int) -> None:
        with self.lock:
            self._rec(stamp).scan_rx = time.perf_counter()

    def on_predicted(self, stamp: int, action: int) -> None:
        with self.lock:
            rec = self._rec(stamp)
            rec.pred_rx, rec.predicted = time.perf_counter(), action

    def on_actual(self, stamp: int, action: int) -> None:
        with self.lock:
            self._rec(stamp).actual = action

    def on_probs(self, stamp: int, probs: list[float]) -> None:
        with self.lock:
            self._rec(stamp).probs = probs

    def on_belief(self, stamp: int, belief: list[float]) -> None:
        with self.lock:
            self._rec(stamp).belief = belief

    def on_oracle(self, stamp: int, probs: list[float]) -> None:
        with self.lock:
            self._rec(stamp).oracle = probs

    def ordered(self, episode_start: int | None = None) -> list[StepRecord]:
        with self.lock:
            recs = sorted(self.steps.values(), key=lambda r: r.stamp_ns)
        if episode_start is not None:
            recs = [r for r in recs if r.stamp_ns >= episode_start]
        return recs

    def stats(self) -> dict:
        """Accuracy of the predictions and of the Oracle (expert's argmax) over steps with an actual action."""
        recs = self.ordered()
        judged = [r for r in recs if r.actual is not None and r.predicted is not None]
        oracle = [r for r in recs if r.actual is not None and r.oracle is not None]
        lat = [1e6 * (r.pred_rx - r.scan_rx) for r in recs if r.pred_rx is not None and r.scan_rx is not None]
        return {
            "steps": len(judged),
            "accuracy": 100.0 * sum(r.predicted == r.actual for r in judged) / len(judged) if judged else float("nan"),
            "oracle_accuracy": (100.0 * sum(int(np.argmax(r.oracle)) == r.actual for r in oracle) / len(oracle)
                                if oracle else float("nan")),
            "latency_p50_us": float(np.percentile(lat, 50)) if lat else float("nan"),
            "latency_p99_us": float(np.percentile(lat, 99)) if lat else float("nan"),
        }

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(belief (T, C), actual (T,), predicted (T,)) over steps that have a belief."""
        recs = [r for r in self.ordered() if r.belief is not None]
        if not recs:
            return np.zeros((0, 0)), np.zeros(0, int), np.zeros(0, int)
        belief = np.array([r.belief for r in recs])
        actual = np.array([-1 if r.actual is None else r.actual for r in recs])
        predicted = np.array([-1 if r.predicted is None else r.predicted for r in recs])
        return belief, actual, predicted


def render(state: MonitorState, title: str = "lfo monitor"):
    """A rich renderable: last steps (actual vs predicted), running accuracy, belief bars, latency."""
    from rich.console import Group
    from rich.panel import Panel
    from rich.table import Table

    names = C.ACTIONS
    st = state.stats()
    recs = state.ordered()[-12:]
    steps = Table(title="last steps", expand=True)
    for col in ("stamp (s)", "expert", "predicted", "p(pred)", "oracle"):
        steps.add_column(col)
    for r in recs:
        ok = r.actual is not None and r.predicted == r.actual
        pp = f"{r.probs[r.predicted]:.2f}" if r.probs and r.predicted is not None else ""
        steps.add_row(f"{r.stamp_ns / 1e9:.1f}", names[r.actual] if r.actual is not None else "…",
                      f"[{'green' if ok else 'red'}]{names[r.predicted] if r.predicted is not None else '…'}[/]", pp,
                      names[int(np.argmax(r.oracle))] if r.oracle else "")
    belief_tbl = Table(title="belief over C_t", expand=True, show_header=False)
    last_belief = next((r.belief for r in reversed(recs) if r.belief), None)
    if last_belief:
        # a model with many states (restarts x trace-cluster components): the most probable ones, in index order
        shown = shown_states(np.asarray([last_belief]), BELIEF_ROWS).tolist()
        for i in shown:
            p = last_belief[i]
            belief_tbl.add_row(f"c{i}", "█" * int(round(30 * p)) + f" {p:.2f}")
        if len(shown) < len(last_belief):
            belief_tbl.add_row(f"({len(shown)} of {len(last_belief)} states: the most probable)", "")
    else:
        belief_tbl.add_row("(no hidden state)", "")
    ep = state.episodes[-1].id if state.episodes else ""
    head = (f"episode {ep}   steps {st['steps']}   accuracy [bold]{st['accuracy']:.1f}%[/]   "
            f"oracle {st['oracle_accuracy']:.1f}%   latency p50 {st['latency_p50_us']:.0f} µs "
            f"p99 {st['latency_p99_us']:.0f} µs")
    return Panel(Group(head, steps, belief_tbl), title=title)

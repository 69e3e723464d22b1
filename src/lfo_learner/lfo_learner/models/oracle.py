"""The Oracle: not a learner but the ceiling every learner is measured against.

It "predicts" the distribution the expert itself sampled its action from at each step, as recorded on
/lfo/expert/state (``Trace.oracle_probs``). Its argmax accuracy is the best any model of that expert can
expect, since the rest of the expert's choices is a coin flip (SmartRandom: about 31 %).

The Oracle needs the trace's recorded distributions, which a perception-only filter never sees, so its
filter is fed them: ``OracleFilter(probs)`` walks a recorded sequence, or ``set_step_probs(p)`` before
each ``predict`` (what the learner node does with the live expert-state topic).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

from lfo_learner.data.traces import Trace
from lfo_learner.errors import OracleDataError, TraceMismatchError
from lfo_learner.models.base import Filter, Model, Progress, TraceModelMixin


def _normalise(p: np.ndarray, n_actions: int | None, where: str) -> np.ndarray:
    p = np.asarray(p, dtype=np.float64)
    if p.ndim < 1 or (n_actions is not None and p.shape[-1] != n_actions):
        raise OracleDataError(f"{where}: expert probabilities of shape {p.shape}, expected {n_actions} actions")
    s = p.sum(axis=-1, keepdims=True)
    if not np.isfinite(p).all() or (p < 0).any() or (s <= 0).any():
        raise OracleDataError(f"{where}: expert probabilities must be finite, >= 0 and not all zero")
    return p / s


class OracleFilter(Filter):
    """Returns the recorded expert distribution of the current step.

    Either give the whole episode's distributions (T, A) up front (the step advances on :meth:`update`),
    or call :meth:`set_step_probs` before each :meth:`predict`.
    """

    def __init__(self, probs: np.ndarray | None = None, n_actions: int | None = None) -> None:
        self._n_actions = n_actions
        self._seq = None if probs is None else _normalise(np.atleast_2d(probs), n_actions, "oracle filter")
        self.reset()

    def reset(self) -> None:
        self._t = 0
        self._step: np.ndarray | None = None
        self._predicted = False

    def set_step_probs(self, p: np.ndarray) -> None:
        """The expert's distribution for the step about to be predicted."""
        self._step = _normalise(p, self._n_actions, "set_step_probs")

    def predict(self, x: np.ndarray) -> np.ndarray:
        if self._step is not None:
            p = self._step
        elif self._seq is not None and self._t < len(self._seq):
            p = self._seq[self._t]
        elif self._seq is not None:
            raise OracleDataError(f"the oracle filter holds {len(self._seq)} recorded steps; step {self._t} asked")
        else:
            raise OracleDataError("the oracle needs the expert's probabilities: call set_step_probs(p) first")
        self._predicted = True
        return p.copy()

    def update(self, y: int) -> None:
        if not self._predicted:
            raise RuntimeError("update() called before predict() for this step")
        if self._n_actions is not None and not 0 <= int(y) < self._n_actions:
            raise TraceMismatchError(f"action {y} outside 0..{self._n_actions - 1}")
        self._t += 1
        self._step = None
        self._predicted = False


class OracleModel(TraceModelMixin, Model):
    """Predicts ``Trace.oracle_probs``; ``fit`` only records the feature/action description (optional).

    No hyper-parameters, and no fit required (scikit-learn's ``requires_fit`` tag is off, so
    ``check_is_fitted`` accepts an unfitted Oracle): what it predicts comes with each trace.
    """

    kind = "oracle"

    def __sklearn_tags__(self) -> Any:
        tags = super().__sklearn_tags__()
        tags.requires_fit = False
        return tags

    def fit(self, traces: Sequence[Trace], progress: Progress | None = None) -> OracleModel:
        self._record_traces(traces)
        self.fit_stats_ = {"n_traces": len(traces), "n_steps": int(sum(len(t) for t in traces))}
        return self

    def _n_actions(self) -> int | None:
        return getattr(self, "n_actions_", None)

    def predict_proba_trace(self, trace: Trace) -> np.ndarray:
        """The recorded expert distributions of every step (T, A), normalised."""
        if getattr(self, "x_cards_", None) is not None:
            self._check_trace(trace)
        if trace.oracle_probs is None:
            raise OracleDataError(
                "this trace has no expert probabilities (oracle_probs): the Oracle needs bags recorded with "
                "/lfo/expert/state"
            )
        p = _normalise(trace.oracle_probs, trace.n_actions, "trace.oracle_probs")
        if p.shape != (len(trace), trace.n_actions):
            raise OracleDataError(f"trace.oracle_probs has shape {p.shape}, expected {(len(trace), trace.n_actions)}")
        return p

    def make_filter(self, probs: np.ndarray | None = None) -> OracleFilter:
        """A filter over recorded ``probs`` (T, A), or one to feed with ``set_step_probs``."""
        return OracleFilter(probs, self._n_actions())

    def filter_for_trace(self, trace: Trace) -> OracleFilter:
        """A filter that walks this trace's recorded expert distributions."""
        return OracleFilter(self.predict_proba_trace(trace), trace.n_actions)

    def get_arrays(self) -> dict[str, np.ndarray]:
        return {}

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        if arrays:
            raise ValueError(f"the oracle has no fitted arrays, got {sorted(arrays)}")

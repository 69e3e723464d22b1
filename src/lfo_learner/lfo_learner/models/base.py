"""The one estimator interface every lfo learner follows (scikit-learn shape, plus an online filter).

``fit(traces)`` learns and returns ``self``; fitted attributes end in ``_``. ``make_filter()`` returns a
:class:`Filter`, the object that turns a trace seen so far into a predicted action distribution: the
offline evaluation (:func:`evaluate`) and the ROS learner node use the very same object, so replaying a
bag gives the same predictions as ``lfo eval``.

Filter protocol, per step t of an episode::

    f.reset()                   # new episode
    p = f.predict(x_t)          # distribution over Y_t given x_t and o_1..o_{t-1}; shape (n_actions,)
    f.update(y_t)               # condition on the action the expert actually took

Saving: ``get_config()`` / ``get_arrays()`` / ``set_arrays()`` expose the fitted state as plain numpy arrays + JSON
(see :mod:`lfo_learner.models.io`), never pickle.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar, Sequence

import numpy as np

from lfo_learner.data.traces import Trace


class Filter(ABC):
    """Online predictor for one episode at a time (see the module docstring)."""

    @abstractmethod
    def reset(self) -> None:
        """Forget the episode so far."""

    @abstractmethod
    def predict(self, x: np.ndarray) -> np.ndarray:
        """Predicted distribution over the action at this step given perception ``x`` (shape (F,))."""

    @abstractmethod
    def update(self, y: int) -> None:
        """Condition on the action actually taken at this step (call after :meth:`predict`)."""

    @property
    def belief(self) -> np.ndarray | None:
        """Belief over the hidden state C_t after the last call (None for models without hidden state)."""
        return None


class Model(ABC):
    """Base class of all learners. Subclasses set ``kind`` (the name used by ``lfo train --model``)."""

    kind: ClassVar[str] = ""

    @abstractmethod
    def fit(self, traces: Sequence[Trace], progress: Any = None) -> Model:
        """Learn from traces; returns self. ``progress`` is an optional callable(str, float in 0..1)."""

    @abstractmethod
    def make_filter(self) -> Filter:
        """A fresh online filter over this fitted model."""

    # --- persistence (plain data only) ---------------------------------------------------------------------
    @abstractmethod
    def get_config(self) -> dict:
        """Hyper-parameters as JSON-able data (what ``__init__`` takes)."""

    @abstractmethod
    def get_arrays(self) -> dict[str, np.ndarray]:
        """Fitted state as numpy arrays (numeric dtypes only)."""

    @abstractmethod
    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore fitted state written by :meth:`get_arrays`."""

    # --- conveniences --------------------------------------------------------------------------------------
    def predict_proba_trace(self, trace: Trace) -> np.ndarray:
        """Predicted action distribution for every step of a trace, (T, n_actions), by filtering."""
        f = self.make_filter()
        f.reset()
        out = np.empty((len(trace), trace.n_actions))
        for t in range(len(trace)):
            out[t] = f.predict(trace.x[t])
            f.update(int(trace.y[t]))
        return out


@dataclass
class EvalResult:
    """Prediction quality on a set of traces (the paper's Acc(M, LT), pooled over steps)."""

    accuracy: float  # percent
    steps: int
    log_likelihood: float  # sum over steps of log p(y_t | x_t, o_<t)
    confusion: np.ndarray  # (A, A): rows = true action, columns = predicted

    def to_dict(self) -> dict:
        return {
            "accuracy": self.accuracy,
            "steps": self.steps,
            "log_likelihood": self.log_likelihood,
            "mean_log_likelihood": self.log_likelihood / max(self.steps, 1),
            "confusion": self.confusion.tolist(),
        }


def evaluate(model: Model, traces: Sequence[Trace]) -> EvalResult:
    """Accuracy of the argmax prediction (ties: lowest action id), log-likelihood and confusion matrix."""
    n_act = traces[0].n_actions
    conf = np.zeros((n_act, n_act), dtype=np.int64)
    ll = 0.0
    for tr in traces:
        p = model.predict_proba_trace(tr)
        pred = np.argmax(p, axis=1)
        np.add.at(conf, (tr.y, pred), 1)
        ll += float(np.sum(np.log(np.maximum(p[np.arange(len(tr)), tr.y], 1e-300))))
    steps = int(conf.sum())
    acc = 100.0 * float(np.trace(conf)) / max(steps, 1)
    return EvalResult(accuracy=acc, steps=steps, log_likelihood=ll, confusion=conf)

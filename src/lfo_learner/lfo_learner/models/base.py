"""The base of every lfo model: the estimator class, its online filter, and what all learners share.

Every learner is a scikit-learn estimator (:class:`sklearn.base.BaseEstimator`, as in hmmlearn):
hyper-parameters are ``__init__`` keyword arguments stored unchanged and validated in ``fit``;
``get_params`` / ``set_params`` / :func:`sklearn.base.clone` work on every kind; ``fit(traces)`` learns and
returns ``self``; fitted attributes end in ``_``; :meth:`Model._check_fitted` is
:func:`sklearn.utils.validation.check_is_fitted`, raising lfo's :class:`~lfo_learner.errors.NotFittedError`.
On top of scikit-learn's shape, ``make_filter()`` returns a :class:`Filter`, the object that turns a trace
seen so far into a predicted action distribution: the offline evaluation (:func:`evaluate`) and the ROS
learner node use the very same object, so replaying a bag gives the same predictions as ``lfo eval``.

Filter protocol, per step t of an episode::

    f.reset()                   # new episode
    p = f.predict(x_t)          # distribution over Y_t given x_t and o_1..o_{t-1}; shape (n_actions,)
    f.update(y_t)               # condition on the action the expert actually took

Saving: ``get_config()`` (``get_params`` as JSON data) / ``get_arrays()`` / ``set_arrays()`` expose the fitted
state as plain numpy arrays + JSON (see :mod:`lfo_learner.models.io`), never pickle.

Also here, shared by all models: :class:`TraceModelMixin` (what a model records about its training traces),
the hyper-parameter validators :func:`check_positive_int` / :func:`check_positive_float`, the
:data:`Progress` callback type, and the class keywords ``fixed=`` / ``defaults=`` with which a kind that is
another kind with some parameters fixed or defaulted differently (BN, NN, IOHMM) says only that.
"""

from __future__ import annotations

import inspect
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar, Mapping, Sequence

import numpy as np
from sklearn.base import BaseEstimator
from sklearn.exceptions import NotFittedError as _SklearnNotFittedError
from sklearn.utils.validation import check_is_fitted

from lfo_learner.data.traces import Trace, check_compatible
from lfo_learner.errors import ModelConfigError, NotFittedError, TraceMismatchError

#: Progress callback of long work: ``progress(message, fraction in 0..1)``; where optional, ``Progress | None``.
Progress = Callable[[str, float], None]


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

    def update_stand_in(self, y: int) -> None:
        """Condition on a stand-in for an action that was never observed (the online stepper's guess for a
        missing command). As :meth:`update` unless the filter learns from the run's observed actions."""
        self.update(y)

    @property
    def belief(self) -> np.ndarray | None:
        """Belief over the hidden state C_t after the last call (None for models without hidden state)."""
        return None


def to_json_value(value: Any) -> Any:
    """Parameters / metadata as plain JSON values: tuples to lists, numpy scalars and arrays to Python."""
    if isinstance(value, dict):
        return {str(k): to_json_value(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_json_value(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value


def _derived_init(cls: type, fixed: dict[str, Any], defaults: dict[str, Any]) -> Callable[..., None]:
    """``__init__`` of ``cls``: its parent's parameters minus ``fixed``, with some ``defaults`` changed.

    Why a generated function: scikit-learn reads the hyper-parameters from the ``__init__`` signature (and
    forbids ``*args`` there), so a subclass that changes three defaults would have to re-declare all 15
    parameters and keep both lists in step by hand. The function stores its arguments unchanged (as every
    lfo ``__init__`` does) and carries the explicit ``__signature__`` scikit-learn reads. A fixed parameter
    becomes a class attribute; passing it with its fixed value is accepted, with another value refused.
    """
    parent = cls.__mro__[1].__name__
    parent_sig = inspect.signature(super(cls, cls).__init__)
    unknown = (set(fixed) | set(defaults)) - (set(parent_sig.parameters) - {"self"})
    if unknown:
        raise TypeError(f"{cls.__name__}: {sorted(unknown)} are not parameters of its parent's __init__")
    signature = parent_sig.replace(
        parameters=[
            p.replace(default=defaults.get(p.name, p.default))
            for p in parent_sig.parameters.values()
            if p.name not in fixed
        ]
    )

    def __init__(self, *args: Any, **params: Any) -> None:
        for name in sorted(fixed.keys() & params.keys()):
            value = params.pop(name)
            if value != fixed[name]:
                raise ModelConfigError(
                    f"{type(self).__name__} fixes {name}={fixed[name]!r} (got {value!r}); use {parent} for that"
                )
        bound = signature.bind(self, *args, **params)
        bound.apply_defaults()
        for name, value in list(bound.arguments.items())[1:]:
            setattr(self, name, value)

    __init__.__signature__ = signature  # type: ignore[attr-defined]
    __init__.__qualname__ = f"{cls.__qualname__}.__init__"
    __init__.__doc__ = f"Parameters of {parent}" + (
        f" with {', '.join(f'{k}={v!r}' for k, v in fixed.items())} fixed" if fixed else ""
    ) + (f", defaults {', '.join(f'{k}={v!r}' for k, v in defaults.items())}" if defaults else "") + "."
    return __init__


class Model(BaseEstimator, ABC):
    """Base class of all learners. Subclasses set ``kind`` (the name used by ``lfo train --model``) and list the
    attributes ``fit`` / ``set_arrays`` set in ``_fitted_attributes`` (what :meth:`_check_fitted` looks for).

    A kind that is another one with parameters fixed or other defaults declares just that, e.g.
    ``class IOHMM(DBNModel, fixed={"action_feedback": False}, defaults={"init": "random"})``: its ``__init__``
    is the parent's signature minus the fixed parameters (which become class attributes), with the new defaults.
    """

    kind: ClassVar[str] = ""
    _fitted_attributes: ClassVar[tuple[str, ...]] = ("x_cards_", "n_actions_")

    def __init_subclass__(
        cls, *, fixed: Mapping[str, Any] | None = None, defaults: Mapping[str, Any] | None = None, **kwargs: Any
    ) -> None:
        super().__init_subclass__(**kwargs)
        if fixed or defaults:
            cls.__init__ = _derived_init(cls, dict(fixed or {}), dict(defaults or {}))  # type: ignore[method-assign]
            for name, value in (fixed or {}).items():
                setattr(cls, name, value)

    @abstractmethod
    def fit(self, traces: Sequence[Trace], progress: Progress | None = None) -> Model:
        """Learn from traces; returns self. ``progress`` is an optional callable(str, float in 0..1)."""

    @abstractmethod
    def make_filter(self) -> Filter:
        """A fresh online filter over this fitted model."""

    def control_filter(self) -> Filter:
        """The filter a controller drives with (closed loop, the learner node's control mode): by default the
        same as :meth:`make_filter`; a model may leave out parts that only serve prediction."""
        return self.make_filter()

    def _validate(self) -> None:
        """Check the hyper-parameters (``fit``, ``set_arrays`` and the registry call it): ModelConfigError."""

    # --- fitted state ---------------------------------------------------------------------------------------
    def __sklearn_is_fitted__(self) -> bool:
        return all(hasattr(self, name) for name in self._fitted_attributes)

    def _check_fitted(self) -> None:
        """:func:`check_is_fitted`, with lfo's error type and message (what the CLI prints)."""
        try:
            check_is_fitted(self)
        except _SklearnNotFittedError as exc:
            raise NotFittedError(
                f"this {type(self).__name__} is not fitted: call fit(traces) or load_model(path)"
            ) from exc

    # --- persistence (plain data only) ---------------------------------------------------------------------
    def get_config(self) -> dict:
        """Hyper-parameters as JSON-able data: ``get_params()`` with tuples as lists (what ``__init__`` takes)."""
        return to_json_value(self.get_params(deep=False))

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


class TraceModelMixin:
    """What every lfo learner records about its training data (and :mod:`lfo_learner.models.io` saves).

    ``x_cards_``, ``n_actions_``, ``feature_names_``, ``action_names_`` describe the traces the model was
    fitted on; a filter refuses perceptions that do not fit them instead of silently mis-indexing a table.
    ``history_columns_``: how many of those features are history features (:attr:`Trace.history_columns`).
    """

    x_cards_: tuple[int, ...]
    n_actions_: int
    feature_names_: tuple[str, ...]
    action_names_: tuple[str, ...]
    history_columns_: int = 0  # files and models from before history features have none
    fit_stats_: dict

    def _record_traces(self, traces: Sequence[Trace]) -> tuple[tuple[int, ...], int]:
        cards, n_act = check_compatible(traces)
        self.x_cards_ = tuple(cards)
        self.n_actions_ = int(n_act)
        self.feature_names_ = tuple(traces[0].feature_names)
        self.action_names_ = tuple(traces[0].action_names)
        hist = {int(t.history_columns) for t in traces}
        if len(hist) > 1:
            raise TraceMismatchError(f"traces disagree on their history features: {sorted(hist)} columns")
        self.history_columns_ = hist.pop()
        return self.x_cards_, self.n_actions_

    def _check_trace(self, trace: Trace) -> None:
        if tuple(trace.x_cards) != tuple(self.x_cards_) or trace.n_actions != self.n_actions_:
            raise TraceMismatchError(
                f"trace has features {trace.x_cards} / {trace.n_actions} actions, the model was trained on "
                f"{self.x_cards_} / {self.n_actions_}: use traces extracted with the model's feature spec"
            )

    def _check_x(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.int64).reshape(-1)
        cards = np.asarray(self.x_cards_)
        if x.shape != cards.shape or (x < 0).any() or (x >= cards).any():
            raise TraceMismatchError(f"perception {x.tolist()} does not fit the model's features {self.x_cards_}")
        return x


# --- hyper-parameter validators (called from _validate, i.e. in fit) ---------------------------------------
def check_positive_int(name: str, value: Any, minimum: int = 1) -> int:
    """Validate an integer hyper-parameter (bool is not an int here)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ModelConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def check_positive_float(name: str, value: Any, allow_zero: bool = False) -> float:
    """Validate a real hyper-parameter."""
    ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool) and np.isfinite(value)
    if not ok or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ModelConfigError(f"{name} must be a finite number {bound}, got {value!r}")
    return float(value)


# --- evaluation ------------------------------------------------------------------------------------------
@dataclass
class EvalResult:
    """Prediction quality on a set of traces (the paper's Acc(M, LT), pooled over steps)."""

    accuracy: float  # percent
    steps: int
    log_likelihood: float  # sum over steps of log p(y_t | x_t, o_<t)
    confusion: np.ndarray  # (A, A): rows = true action, columns = predicted
    #: per step (traces concatenated): whether the argmax prediction was right (for per-step breakdowns)
    correct_mask: np.ndarray | None = None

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
    masks = []
    for tr in traces:
        p = model.predict_proba_trace(tr)
        pred = np.argmax(p, axis=1)
        masks.append(pred == tr.y)
        np.add.at(conf, (tr.y, pred), 1)
        ll += float(np.sum(np.log(np.maximum(p[np.arange(len(tr)), tr.y], 1e-300))))
    steps = int(conf.sum())
    acc = 100.0 * float(np.trace(conf)) / max(steps, 1)
    mask = np.concatenate(masks) if masks else np.zeros(0, dtype=bool)
    return EvalResult(accuracy=acc, steps=steps, log_likelihood=ll, confusion=conf, correct_mask=mask)

"""The filter that adds a spec's history features online (:mod:`lfo_learner.data.history`)."""

from __future__ import annotations

import numpy as np

from lfo_learner.data.history import History
from lfo_learner.data.spec import FeatureSpec
from lfo_learner.models.base import Filter


class HistoryFilter(Filter):
    """A filter that appends the history features to the x it is given (message and episode features)."""

    def __init__(self, inner: Filter, history: History):
        self.inner = inner
        self.history = history
        self._x: list[int] | None = None

    def reset(self) -> None:
        self.inner.reset()
        self.history.reset()
        self._x = None

    def predict(self, x: np.ndarray) -> np.ndarray:
        xs = np.asarray(x).ravel().tolist()
        self._x = xs
        return self.inner.predict(np.asarray((*xs, *self.history.row(xs)), dtype=np.int64))

    def _advance(self, y: int) -> None:
        if self._x is None:
            raise RuntimeError("update() called before predict() for this step")
        self.history.update(self._x, y)
        self._x = None

    def update(self, y: int, executed: int | None = None) -> None:
        """As the inner filter's; the cell moves along ``executed`` where given (teacher mode), else ``y``."""
        if executed is None:
            self.inner.update(y)
            self._advance(y)
        else:
            self.inner.update(y, executed)
            self._advance(executed)

    def update_stand_in(self, y: int) -> None:
        # the guess is the best stand-in the dead reckoning has too
        self.inner.update_stand_in(y)
        self._advance(y)

    @property
    def belief(self) -> np.ndarray | None:
        return self.inner.belief


def history_filter(spec: FeatureSpec, filt: Filter) -> Filter:
    """``filt`` fed x_t with the spec's history features appended (``filt`` itself if the spec has none)."""
    if not spec.history_features or isinstance(filt, HistoryFilter):
        return filt
    return HistoryFilter(filt, spec.history())


__all__ = ["HistoryFilter", "history_filter"]

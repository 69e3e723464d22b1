"""Typed errors of the data layer: feature specs that are wrong, and streams that do not make steps.

Bags themselves fail with :mod:`lfo_learner.bag.errors`; these are about what a (readable) bag means under
a feature spec. All derive from :class:`DataError`, a :class:`~lfo_learner.errors.LfoLearnerError`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from lfo_learner.bag.errors import MissingTopicError, SchemaMismatchError
from lfo_learner.errors import LfoLearnerError


class DataError(LfoLearnerError):
    """Base class of every feature-spec and dataset error."""


class JointIndexError(DataError, ValueError):
    """Features whose joint value space does not fit the models' 64-bit context index."""


class FeatureSpecError(DataError):
    """A feature spec file that is malformed (missing keys, unknown rule)."""


class UnknownFeatureError(FeatureSpecError):
    """A feature spec names a field the message type does not have."""


class UnpairedStepsError(DataError):
    """Perception and action messages that do not pair up by stamp."""

    def __init__(
        self,
        n_perception: int,
        n_action: int,
        perception_stamps: Sequence[int] = (),
        action_stamps: Sequence[int] = (),
        perception_indices: Sequence[int] = (),
        action_indices: Sequence[int] = (),
        path: str = "",
    ) -> None:
        self.n_perception = n_perception
        self.n_action = n_action
        self.perception_stamps = list(perception_stamps)
        self.action_stamps = list(action_stamps)
        self.perception_indices = list(perception_indices)
        self.action_indices = list(action_indices)
        where = f" in {path}" if path else ""
        parts = []
        if n_perception:
            parts.append(
                f"{n_perception} perception message(s) without an action of the same stamp "
                f"(indices {_head(perception_indices)}, stamps_ns {_head(perception_stamps)})"
            )
        if n_action:
            parts.append(
                f"{n_action} action message(s) without a perception of the same stamp "
                f"(indices {_head(action_indices)}, stamps_ns {_head(action_stamps)})"
            )
        super().__init__(f"unpaired steps{where}: " + "; ".join(parts) + " (strict=False drops them)")


class SpecVersionError(FeatureSpecError):
    """A feature spec of a version this lfo does not read, or using keys its declared version lacks."""


class UnfittedSpecError(FeatureSpecError):
    """A spec with bins or clusters learned from data, used before they were learned (``fit_spec``)."""


class StampOrderError(DataError):
    """Stamps of a topic that do not strictly increase in arrival order (a step repeated or reordered)."""


class SpecTopicMissingError(DataError, MissingTopicError):
    """A topic the feature spec needs (perception, command) is not in the bag; ``role`` says which."""

    def __init__(self, topic: str, present: Iterable[str], path: str = "", role: str = "") -> None:
        MissingTopicError.__init__(self, topic, present, path)
        if role:
            self.args = (f"{self.args[0]} (it is the feature spec's {role})",)


class SpecTypeMismatchError(DataError, SchemaMismatchError):
    """A topic of the bag has another type than the feature spec says."""


class StaleStepError(DataError):
    """Steps whose perceptions are older than their ``max_age`` (policy ``stale: error``, or all stale)."""

    def __init__(self, n: int, times_ns: Sequence[int], detail: str, path: str = "") -> None:
        self.n, self.times_ns = n, list(times_ns)
        where = f" in {path}" if path else ""
        super().__init__(f"{n} stale step(s){where} at times_ns {_head(times_ns)}: {detail} (lenient drops them)")


class CommandOutOfBinsError(DataError):
    """Command values that fall in no action of a ``bins`` action rule (or are NaN)."""

    def __init__(self, n: int, times_ns: Sequence[int], example: object, path: str = "") -> None:
        self.n, self.times_ns = n, list(times_ns)
        where = f" in {path}" if path else ""
        super().__init__(
            f"{n} command(s){where} outside every action's bins (times_ns {_head(times_ns)}, e.g. {example}); "
            "widen the bins or add an action (lenient drops them)"
        )


class NoCommandsError(DataError):
    """The bag has the spec's command topic but not one message on it: there is nothing to learn from."""


class NoActionStepsError(DataError):
    """Steps of a time-aligned spec with no command in their window (and no held command to fall back on)."""

    def __init__(self, n: int, times_ns: Sequence[int], path: str = "") -> None:
        self.n, self.times_ns = n, list(times_ns)
        where = f" in {path}" if path else ""
        super().__init__(
            f"unpaired steps{where}: {n} step(s) with no command in their window (times_ns {_head(times_ns)}); "
            "set pairing.action.fallback: hold, or lenient drops them"
        )


def _head(values: Sequence[int], n: int = 5) -> str:
    vals = list(values)
    shown = ", ".join(str(v) for v in vals[:n])
    return f"[{shown}{', ...' if len(vals) > n else ''}]"


__all__ = [
    "CommandOutOfBinsError",
    "DataError",
    "FeatureSpecError",
    "JointIndexError",
    "NoActionStepsError",
    "NoCommandsError",
    "SpecTopicMissingError",
    "SpecTypeMismatchError",
    "SpecVersionError",
    "StaleStepError",
    "StampOrderError",
    "UnfittedSpecError",
    "UnknownFeatureError",
    "UnpairedStepsError",
]

"""Typed errors of the data layer: feature specs that are wrong, and streams that do not make steps.

Bags themselves fail with :mod:`lfo_learner.bag.errors`; these are about what a (readable) bag means under
a feature spec. All derive from :class:`DataError`, a :class:`~lfo_learner.errors.LfoLearnerError`.
"""

from __future__ import annotations

from collections.abc import Sequence

from lfo_learner.errors import LfoLearnerError


class DataError(LfoLearnerError):
    """Base class of every feature-spec and dataset error."""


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


class StampOrderError(DataError):
    """Stamps of a topic that do not strictly increase in arrival order (a step repeated or reordered)."""


def _head(values: Sequence[int], n: int = 5) -> str:
    vals = list(values)
    shown = ", ".join(str(v) for v in vals[:n])
    return f"[{shown}{', ...' if len(vals) > n else ''}]"


__all__ = ["DataError", "FeatureSpecError", "StampOrderError", "UnknownFeatureError", "UnpairedStepsError"]

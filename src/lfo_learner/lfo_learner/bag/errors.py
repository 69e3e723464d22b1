"""Typed errors of the bag layer: every way a bag (or a feature spec applied to it) can be wrong.

Reading a damaged or unexpected bag must end in one of these, never in a bare ``struct.error`` or a hang,
so the CLI can print one clear sentence and the nodes can decide what to do. All derive from
:class:`BagError`.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from lfo_learner.errors import LfoLearnerError


class BagError(LfoLearnerError):
    """Base class of every bag and dataset error (a :class:`~lfo_learner.errors.LfoLearnerError`)."""


class BagFormatError(BagError):
    """Not an MCAP file, bad magic, or a corrupt record (CRC mismatch, impossible length, bad field)."""


class TruncatedBagError(BagFormatError):
    """The file ends before its footer: the recorder died (SIGKILL, power loss) before finishing it."""

    def __init__(self, path: str, detail: str = "") -> None:
        self.path = str(path)
        self.detail = detail
        extra = f" ({detail})" if detail else ""
        super().__init__(
            f"{self.path} is truncated{extra}: it has no complete summary/footer, probably because the recorder "
            f"was killed. Rebuild it with: lfo bag recover {self.path}"
        )


class WrongProfileError(BagFormatError):
    """An MCAP file whose profile is not ``ros2`` (so its messages are not ROS 2 CDR)."""


class MissingSchemaError(BagError):
    """A channel refers to a schema that is not in the file, or a type has no known message definition."""


class UnknownTypeError(MissingSchemaError):
    """A ROS type name for which no .msg definition (share dir or rosbags typestore) can be found."""


class MissingTopicError(BagError):
    """A topic the caller needs is not in the bag; the message lists the topics that are."""

    def __init__(self, topic: str, present: Iterable[str], path: str = "") -> None:
        self.topic = topic
        self.present = sorted(present)
        where = f" in {path}" if path else ""
        listed = ", ".join(self.present) if self.present else "(none)"
        super().__init__(f"topic {topic!r} not found{where}; topics present: {listed}")


class UnpairedStepsError(BagError):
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


class StampOrderError(BagError):
    """Stamps of a topic that do not strictly increase in arrival order (a step repeated or reordered)."""


class FeatureSpecError(BagError):
    """A feature spec file that is malformed (missing keys, unknown rule)."""


class UnknownFeatureError(FeatureSpecError):
    """A feature spec names a field the message type does not have."""


class SchemaMismatchError(BagError):
    """A topic in the bag has another type than the feature spec expects."""


def _head(values: Sequence[int], n: int = 5) -> str:
    vals = list(values)
    shown = ", ".join(str(v) for v in vals[:n])
    return f"[{shown}{', ...' if len(vals) > n else ''}]"


__all__ = [
    "BagError",
    "BagFormatError",
    "FeatureSpecError",
    "MissingSchemaError",
    "MissingTopicError",
    "SchemaMismatchError",
    "StampOrderError",
    "TruncatedBagError",
    "UnknownFeatureError",
    "UnknownTypeError",
    "UnpairedStepsError",
    "WrongProfileError",
]

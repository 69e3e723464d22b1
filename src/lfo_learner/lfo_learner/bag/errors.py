"""Typed errors of the bag layer: every way a bag can be wrong (what a spec makes of one: data.errors).

Reading a damaged or unexpected bag must end in one of these, never in a bare ``struct.error`` or a hang,
so the CLI can print one clear sentence and the nodes can decide what to do. All derive from
:class:`BagError`.
"""

from __future__ import annotations

from collections.abc import Iterable

from lfo_learner.errors import LfoLearnerError


class BagError(LfoLearnerError):
    """Base class of every bag error (a :class:`~lfo_learner.errors.LfoLearnerError`)."""

    #: The MCAP file the error is about, when the reader knows it (a rosbag2 directory holds several), so a
    #: command can name the file to repair instead of the directory.
    file: str | None = None


class BagFormatError(BagError):
    """Not an MCAP file, bad magic, or a corrupt record (CRC mismatch, impossible length, bad field)."""


class TruncatedBagError(BagFormatError):
    """The file ends before its footer: the recorder died (SIGKILL, power loss) before finishing it.

    ``recoverable=False`` for an empty file: nothing was written, so suggesting ``lfo bag recover`` (which
    refuses it) would send the user in a circle.
    """

    def __init__(self, path: str, detail: str = "", *, recoverable: bool = True) -> None:
        self.path = self.file = str(path)
        self.detail = detail
        self.recoverable = recoverable
        extra = f" ({detail})" if detail else ""
        if recoverable:
            msg = (
                f"{self.path} is truncated{extra}: it has no complete summary/footer, probably because the recorder "
                f"was killed. Rebuild it with: lfo bag recover {self.path}"
            )
        else:
            msg = f"{self.path} is truncated{extra}: nothing was recorded in it, so there is nothing to recover"
        super().__init__(msg)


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


class SchemaMismatchError(BagError):
    """A topic in the bag has another type than the feature spec expects."""



__all__ = [
    "BagError",
    "BagFormatError",
    "MissingSchemaError",
    "MissingTopicError",
    "SchemaMismatchError",
    "TruncatedBagError",
    "UnknownTypeError",
    "WrongProfileError",
]

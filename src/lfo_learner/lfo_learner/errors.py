"""Typed errors of the learner side: what went wrong, in words that tell the user what to do next.

Every error derives from :class:`LfoLearnerError`, so a command-line front end can catch that one class,
print the message and exit non-zero instead of dumping a traceback. Where a standard exception type fits
too (``ValueError`` for bad values, ``ImportError`` for a missing optional package) the error also derives
from it, so generic callers that catch those keep working.
"""

from __future__ import annotations

from pathlib import Path


class LfoLearnerError(Exception):
    """Base class of every learner-side error."""


# --- models ------------------------------------------------------------------------------------------------
class UnknownModelKindError(LfoLearnerError, ValueError):
    """A model kind that the registry does not know."""


class ModelConfigError(LfoLearnerError, ValueError):
    """A hyper-parameter that a model kind does not take, or a value out of its range."""


class ModelUnavailableError(LfoLearnerError, ImportError):
    """A known model kind whose implementation (or optional dependency) cannot be imported here."""


class NotFittedError(LfoLearnerError, RuntimeError):
    """A model used for prediction or saving before ``fit`` (or ``load_model``)."""


class TraceMismatchError(LfoLearnerError, ValueError):
    """Traces whose features / actions differ from what the model was trained on."""


class OracleDataError(LfoLearnerError, ValueError):
    """The Oracle was asked about a trace without the expert's recorded action distribution."""


# --- model files -------------------------------------------------------------------------------------------
class ModelFileError(LfoLearnerError):
    """A model file that cannot be read. ``path`` names the file."""

    def __init__(self, path: str | Path, problem: str) -> None:
        self.path = Path(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


class ModelFileNotFoundError(ModelFileError, FileNotFoundError):
    """The path does not exist or is not a regular file."""


class ModelFileCorruptError(ModelFileError):
    """Not an npz archive, truncated, or failing its checksums."""


class UnsafeModelFileError(ModelFileError):
    """An archive holding pickled (object) data: lfo model files never do, and loading it could run code."""


class NotAModelFileError(ModelFileError):
    """A valid npz archive that was not written by :func:`lfo_learner.models.io.save_model`."""


class ModelFormatVersionError(ModelFileError):
    """A model file from another (newer or older) format version than this lfo reads."""


class ModelFileKindError(ModelFileError, UnknownModelKindError):
    """A model file whose kind is unknown, or whose config the kind rejects."""


class ModelArraysError(ModelFileError):
    """Arrays missing, unexpected, of a non-numeric dtype or of a shape that does not fit the model."""


# --- benchmarks --------------------------------------------------------------------------------------------
class BenchmarkError(LfoLearnerError, RuntimeError):
    """A benchmark that could not measure: a process that did not start, a node that never answered."""

"""Small runtime helpers shared by every lfo node: parameters with descriptions, deliberate signal handling.

Why this exists: rclpy's default SIGTERM handling only shuts the context down, and a node whose work loop is
not ``rclpy.spin`` (the lock-step simulator, the recorder's flush loop) would never notice. Every lfo node
therefore turns SIGINT and SIGTERM into one :class:`StopFlag` and polls it in its own loop.
"""

from __future__ import annotations

import signal
import threading
from dataclasses import dataclass
from typing import Any, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

#: Exit codes of lfo nodes and commands.
EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2


class ParameterError(ValueError):
    """A parameter value that cannot be used (out of range, unknown name...). The node exits with code 2."""


class StopFlag:
    """Set by SIGINT/SIGTERM (or by code); loops poll :meth:`is_set` and :meth:`wait`."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.signal_name: str | None = None

    def set(self, signal_name: str | None = None) -> None:
        if signal_name and self.signal_name is None:
            self.signal_name = signal_name
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float) -> bool:
        return self._event.wait(timeout)

    def install(self) -> StopFlag:
        """Route SIGINT and SIGTERM here (call after ``rclpy.init(signal_handler_options=NO)``)."""

        def handler(signum: int, _frame: Any) -> None:
            self.set(signal.Signals(signum).name)

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)
        return self


def init_rclpy(args: Sequence[str] | None) -> StopFlag:
    """``rclpy.init`` without rclpy's own signal handlers, plus our :class:`StopFlag` on SIGINT/SIGTERM."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    return StopFlag().install()


@dataclass(frozen=True)
class Param:
    """One node parameter: the single source of its declaration, its range check and its ``--help`` line."""

    name: str
    default: Any
    description: str
    int_range: tuple[int, int] | None = None
    float_range: tuple[float, float] | None = None
    choices: Sequence[str] | None = None

    def constraints(self) -> str:
        if self.int_range is not None:
            return f"{self.int_range[0]} <= {self.name} <= {self.int_range[1]}"
        if self.float_range is not None:
            return f"{self.float_range[0]} <= {self.name} <= {self.float_range[1]}"
        if self.choices is not None:
            return "one of: " + ", ".join(self.choices)
        return ""

    def descriptor(self) -> ParameterDescriptor:
        desc = ParameterDescriptor(name=self.name, description=self.description, read_only=True)
        desc.additional_constraints = self.constraints()
        if self.int_range is not None:
            lo, hi = self.int_range
            desc.integer_range = [IntegerRange(from_value=int(lo), to_value=int(hi), step=0)]
        if self.float_range is not None:
            lo, hi = self.float_range
            desc.floating_point_range = [FloatingPointRange(from_value=float(lo), to_value=float(hi), step=0.0)]
        return desc

    def check(self, value: Any) -> Any:
        """The value if it is acceptable, else :class:`ParameterError` naming the parameter and its range."""
        if self.int_range is not None and not self.int_range[0] <= int(value) <= self.int_range[1]:
            raise ParameterError(f"parameter '{self.name}' = {value} is out of range {list(self.int_range)}")
        if self.float_range is not None and not self.float_range[0] <= float(value) <= self.float_range[1]:
            raise ParameterError(f"parameter '{self.name}' = {value} is out of range {list(self.float_range)}")
        if self.choices is not None and str(value).lower() not in [c.lower() for c in self.choices]:
            raise ParameterError(f"parameter '{self.name}' = {value!r} is not one of: {', '.join(self.choices)}")
        return value


def declare_all(node: Any, params: Sequence[Param]) -> dict[str, Any]:
    """Declare every parameter (with description and range) and return their checked values by name.

    Ranges are enforced by rclpy for later ``ros2 param set`` calls and checked here for the start-up value,
    so a bad ``-p name:=value`` stops the node with a message that names the parameter and its range.
    """
    values: dict[str, Any] = {}
    for p in params:
        try:
            value = node.declare_parameter(p.name, p.default, p.descriptor()).value
        except Exception as exc:  # rclpy raises several types (InvalidParameterValue, type mismatch...)
            extra = f" ({p.constraints()})" if p.constraints() else ""
            raise ParameterError(f"parameter '{p.name}'{extra}: {exc}") from None
        values[p.name] = p.check(value)
    return values


def wants_help(args: Sequence[str] | None) -> bool:
    """True if the command line asks for ``--help``/``-h`` outside the ``--ros-args`` section."""
    import sys

    argv = list(sys.argv[1:] if args is None else args)
    if "--ros-args" in argv:
        argv = argv[: argv.index("--ros-args")]
    return any(a in ("-h", "--help") for a in argv)


def print_help(executable: str, summary: str, params: Sequence[Param]) -> None:
    """Print a node's ``--help``: what it does and its parameters (name, default, range, description)."""
    print(f"usage: {executable} [--ros-args -p NAME:=VALUE ...]\n\n{summary}\n\nparameters:")
    for p in params:
        extra = f"; {p.constraints()}" if p.constraints() else ""
        print(f"  {p.name:<18} default {p.default!r}{extra}\n      {p.description}")

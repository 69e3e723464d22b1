"""Small runtime helpers shared by every lfo node: parameters with descriptions, deliberate signal handling.

Why this exists: rclpy's default SIGTERM handling only shuts the context down, and a node whose work loop is
not ``rclpy.spin`` (the lock-step simulator, the recorder's flush loop) would never notice. Every lfo node
therefore turns SIGINT and SIGTERM into one :class:`StopFlag` and polls it in its own loop.
"""

from __future__ import annotations

import faulthandler
import os
import signal
import threading
import time
from dataclasses import dataclass
from typing import Any, Sequence

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

#: Exit codes of lfo nodes and commands.
EXIT_OK = 0
EXIT_ERROR = 1
EXIT_BAD_INPUT = 2


class ParameterError(ValueError):
    """A parameter value that cannot be used (out of range, unknown name...). The node exits with code 2."""


class NodeFailure(RuntimeError):
    """A failure the node understands (another world on its topics, foreign stamps...): one line, exit code 1.

    Why not a plain exception: :func:`run_node` prints a traceback for the unexpected; a refusal the node
    decided on deserves the sentence that explains it, and nothing else.
    """


class StopFlag:
    """Set by SIGINT/SIGTERM (or by code); loops poll :meth:`is_set` and :meth:`wait`.

    Why a plain flag and short sleeps, not a ``threading.Event``: a signal handler runs in the main thread, in
    between two bytecodes of whatever it was doing, and ``Event.set()`` takes the lock that ``Event.wait()``
    holds while it checks the flag. A signal that lands there deadlocks the process: a simulator in its
    real-time ``stop.wait()`` ignored SIGINT until it was killed (about 1 run in 100 of the signal test; found
    by the SIGUSR1 stack dump). Setting a bool takes no lock.
    """

    #: How often :meth:`wait` looks at the flag (seconds): a stop is seen within this.
    POLL_S = 0.01

    def __init__(self) -> None:
        self._flag = False
        self.signal_name: str | None = None

    def set(self, signal_name: str | None = None) -> None:
        if signal_name and self.signal_name is None:
            self.signal_name = signal_name
        self._flag = True

    def is_set(self) -> bool:
        return self._flag

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until set or ``timeout`` seconds passed (None: until set); whether it is set."""
        deadline = None if timeout is None else time.monotonic() + max(0.0, float(timeout))
        while not self._flag:
            if deadline is None:
                time.sleep(self.POLL_S)
                continue
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                break
            time.sleep(min(remaining, self.POLL_S))
        return self._flag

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

    from lfo_msgs_py.dds import apply_profiles

    apply_profiles()  # before the first DDS participant (lfo_msgs_py.dds)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    # SIGUSR1 prints every thread's Python stack to stderr (the node's log), even while the main thread sits in
    # C++: what a supervisor asks for before it kills a node that ignored SIGINT/SIGTERM (NodeProcess.stop)
    faulthandler.register(signal.SIGUSR1, all_threads=True)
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


def has_flag(args: Sequence[str] | None, *flags: str) -> bool:
    """True if the command line has one of ``flags`` outside the ``--ros-args`` section."""
    import sys

    argv = list(sys.argv[1:] if args is None else args)
    if "--ros-args" in argv:
        argv = argv[: argv.index("--ros-args")]
    return any(a in flags for a in argv)


def wants_help(args: Sequence[str] | None) -> bool:
    """True if the command line asks for ``--help``/``-h`` outside the ``--ros-args`` section."""
    return has_flag(args, "-h", "--help")


def print_help(executable: str, summary: str, params: Sequence[Param]) -> None:
    """Print a node's ``--help``: what it does and its parameters (name, default, range, description)."""
    print(f"usage: {executable} [--ros-args -p NAME:=VALUE ...]\n\n{summary}\n\nparameters:")
    for p in params:
        extra = f"; {p.constraints()}" if p.constraints() else ""
        print(f"  {p.name:<18} default {p.default!r}{extra}\n      {p.description}")


def contract_publisher(node: Any, topic: str, qos: Any = None) -> Any:
    """A publisher of contract topic ``topic``: its type, its QoS, and its name made relative (the namespace
    applies; :func:`lfo_msgs_py.contract.node_topic`)."""
    from lfo_msgs_py import contract as C
    from lfo_msgs_py.message_types import load_message_type
    from lfo_msgs_py.qos import qos_profile

    spec = C.topic(topic)
    return node.create_publisher(load_message_type(spec.type), C.node_topic(topic), qos or qos_profile(spec.qos))


def contract_subscription(node: Any, topic: str, callback: Any, qos: Any = None, raw: bool = False) -> Any:
    """A subscription to contract topic ``topic`` (its type and QoS, relative name), like :func:`contract_publisher`."""
    from lfo_msgs_py import contract as C
    from lfo_msgs_py.message_types import load_message_type
    from lfo_msgs_py.qos import qos_profile

    spec = C.topic(topic)
    return node.create_subscription(load_message_type(spec.type), C.node_topic(topic), callback,
                                    qos or qos_profile(spec.qos), raw=raw)


def wall_timer(node: Any, period: float, callback: Any) -> Any:
    """A timer on the steady (wall) clock, whatever ``use_sim_time`` says.

    Why: rclpy timers run on the node's clock, which is ``/clock`` under ``use_sim_time:=true``. Housekeeping
    (graph polls, chunk flushes, retries) must go on when sim time stands still, e.g. before the simulator starts.
    """
    from rclpy.clock import Clock, ClockType

    return node.create_timer(period, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def uses_sim_time(node: Any) -> bool:
    """The ``use_sim_time`` parameter rclpy declares on every node (True: the node's clock follows /clock)."""
    return bool(node.get_parameter("use_sim_time").value) if node.has_parameter("use_sim_time") else False


def now_ns(node: Any) -> int:
    """The node's clock (``/clock`` under ``use_sim_time``, else system time) in ns: stamps for status messages."""
    return int(node.get_clock().now().nanoseconds)


def describe_endpoints(infos: Sequence[Any]) -> str:
    """``/ns/node`` names of graph endpoints (``get_publishers_info_by_topic``), for a one-line error."""
    names = []
    for i in infos:
        if "_UNKNOWN_" in i.node_name:  # discovered endpoint whose node is not named yet
            names.append("a node not yet discovered")
            continue
        ns = i.node_namespace.rstrip("/")
        names.append(f"{ns}/{i.node_name}")
    return ", ".join(sorted(names)) or "an unknown node"


def make_executor(context: Any) -> Any:
    """The executor nodes spin in: rclpy's C++ ``EventsExecutor`` unless ``LFO_EXECUTOR=single``.

    Why: per message the Python ``SingleThreadedExecutor`` rebuilds its wait set and walks generators, which
    costs a learner more than its filter step (measured with ``lfo bench latency``: learner p50 894 -> 744 µs,
    the null relay 736 -> 635 µs). ``LFO_EXECUTOR=single`` keeps the classic one (to compare, or as a fallback).
    """
    if os.environ.get("LFO_EXECUTOR", "events") == "single":
        from rclpy.executors import SingleThreadedExecutor

        return SingleThreadedExecutor(context=context)
    from rclpy.experimental.events_executor import EventsExecutor

    return EventsExecutor(context=context)


def spin_until_stopped(node: Any, stop: StopFlag, period: float = 0.1) -> None:
    """Spin ``node`` until SIGINT/SIGTERM (our :class:`StopFlag`, polled every ``period`` s)."""
    executor = make_executor(node.context)
    executor.add_node(node)
    try:
        while not stop.is_set():
            executor.spin_once(timeout_sec=period)
    finally:
        executor.remove_node(node)
        executor.shutdown()


def wait_acked(publishers: Sequence[Any], timeout_s: float = 5.0) -> list[str]:
    """Wait until every reliable reader acknowledged everything sent; the topics that did not in time.

    Why: a writer that goes away cannot resend what a reader lost, so nodes call this before exiting.
    """
    from rclpy.duration import Duration

    return [p.topic_name for p in publishers if not p.wait_for_all_acked(Duration(seconds=timeout_s))]


def _first_line(exc: BaseException) -> str:
    """rcl's messages end in ", at /path/file.c:123" and may span lines: the part a user can act on."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    text = text.removeprefix("failed to initialize rcl: ")
    return text.split(", at /")[0].removesuffix(". Error: error not set")


def run_node(executable: str, summary: str, params: Sequence[Param], args: Sequence[str] | None,
             factory: Any, body: Any = None, cleanup: Any = None) -> int:
    """The one ``main`` of every lfo node: ``--help``, rclpy without its signal handlers, exit codes.

    ``factory(stop)`` builds the node; ``body(node, stop)`` does its work and returns an exit code (default:
    spin until SIGINT/SIGTERM, then 0); ``cleanup(node)`` runs whatever happened (e.g. finish a bag file).
    Exit codes: 0 done or stopped by a signal, 1 failure, 2 bad input (:class:`ParameterError`).
    """
    import sys
    import traceback

    if wants_help(args):
        print_help(executable, summary, params)
        return EXIT_OK
    import rclpy
    from rclpy.executors import ExternalShutdownException

    try:
        stop = init_rclpy(args)
    except Exception as exc:  # rcl refuses the command line (e.g. "-p name:=" with no value): bad input
        print(f"{executable}: bad --ros-args: {_first_line(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    node = None
    code = EXIT_OK
    try:
        node = factory(stop)
        if body is None:
            spin_until_stopped(node, stop)
        else:
            code = int(body(node, stop) or EXIT_OK)
    except ParameterError as exc:
        print(f"{executable}: {exc}", file=sys.stderr)
        code = EXIT_BAD_INPUT
    except NodeFailure as exc:
        print(f"{executable}: {exc}", file=sys.stderr)
        code = EXIT_ERROR
    except (KeyboardInterrupt, ExternalShutdownException):
        code = EXIT_OK
    except Exception:  # report, but still run the cleanup (a recorder must finish its file)
        traceback.print_exc()
        code = EXIT_ERROR
    finally:
        if node is not None:
            if cleanup is not None:
                cleanup(node)
            node.destroy_node()
        rclpy.try_shutdown()
    return code


class BackgroundNode:
    """An rclpy node in a context of its own, spun by a background thread, for a process that is not a node.

    Why: ``lfo demo`` watches its own run (a monitor) and ``lfo bench latency`` drives the node it measures,
    both from inside an ordinary command. A private context keeps their rclpy state apart from anything else
    in the process, and ``close()`` stops the thread before shutting the context down (in that order, so the
    executor never spins a destroyed node). ``on_spin`` runs after every spin step, in the spin thread.
    """

    def __init__(self, make_node: Any, period: float = 0.01, on_spin: Any = None) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        from lfo_msgs_py.dds import apply_profiles

        apply_profiles()  # before the first DDS participant (lfo_msgs_py.dds)
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = make_node(self.context)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._period = period
        self._on_spin = on_spin
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self._executor.spin_once(timeout_sec=self._period)
            if self._on_spin is not None:
                self._on_spin()

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join(5)
        self._executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

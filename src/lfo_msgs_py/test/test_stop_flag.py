"""StopFlag: a signal ends a wait promptly, and setting it takes no lock (an Event set from a signal handler
can deadlock the wait it interrupts)."""

from __future__ import annotations

import os
import signal
import threading
import time

from lfo_msgs_py.node_support import StopFlag


def _restoring_handlers(test):
    def run():
        saved = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            test()
        finally:
            for s, h in saved.items():
                signal.signal(s, h)
    return run


@_restoring_handlers
def _signal_ends_the_wait() -> None:
    flag = StopFlag().install()
    threading.Timer(0.1, os.kill, (os.getpid(), signal.SIGTERM)).start()
    t0 = time.monotonic()
    assert flag.wait(10.0) is True
    assert time.monotonic() - t0 < 2.0 and flag.signal_name == "SIGTERM"


def test_a_signal_ends_the_wait_promptly():
    _signal_ends_the_wait()


@_restoring_handlers
def _many_signals_during_short_waits() -> None:
    """The simulator's real-time loop: short waits back to back while a signal may land at any bytecode."""
    flag = StopFlag().install()
    done = threading.Event()

    def pester() -> None:
        while not done.is_set():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.001)

    t = threading.Thread(target=pester, daemon=True)
    t.start()
    try:
        for _ in range(300):
            flag.wait(0.0005)
    finally:
        done.set()
        t.join(5)
    assert flag.is_set() and flag.signal_name == "SIGINT"


def test_many_signals_during_short_waits_never_deadlock():
    _many_signals_during_short_waits()


def test_wait_times_out_unset_and_set_by_code():
    flag = StopFlag()
    t0 = time.monotonic()
    assert flag.wait(0.05) is False and time.monotonic() - t0 >= 0.04
    flag.set()
    assert flag.wait(5.0) is True and flag.is_set() and flag.signal_name is None

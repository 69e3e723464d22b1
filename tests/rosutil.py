"""A probe node inside the test process: subscribes to topics, collects messages, waits on conditions.

Real rclpy over Fast DDS (the node processes under test are separate processes); its own context, spun in
a background thread, shut down cleanly so no shared-memory segments stay behind.
"""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from typing import Any, Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

from lfo_msgs_py.contract import topic as contract_topic
from lfo_msgs_py.qos import qos_profile


def msg_class(type_name: str):
    pkg, _, name = type_name.split("/")
    return getattr(__import__(f"{pkg}.msg", fromlist=[name]), name)


class Probe:
    """``with Probe([topics]) as p: p.wait_for(lambda: len(p.msgs['/lfo/scan']) >= 10, 30)``."""

    def __init__(self, topics: list[str] = (), name: str = "probe", raw: bool = False) -> None:
        self.topics = list(topics)
        self.name = name
        self.raw = raw
        self.msgs: dict[str, list[Any]] = defaultdict(list)
        self.lock = threading.Lock()
        self._stop = threading.Event()

    def __enter__(self) -> Probe:
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(self.name, context=self.context)
        self.subs = {}
        for t in self.topics:
            spec = contract_topic(t)
            self.subs[t] = self.node.create_subscription(msg_class(spec.type), t, self._cb(t), qos_profile(spec.qos),
                                                         raw=self.raw)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        return self

    def _cb(self, t: str) -> Callable[[Any], None]:
        def cb(msg: Any) -> None:
            with self.lock:
                self.msgs[t].append(msg)

        return cb

    def _spin(self) -> None:
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def publisher(self, t: str):
        spec = contract_topic(t)
        return self.node.create_publisher(msg_class(spec.type), t, qos_profile(spec.qos))

    def wait_matched(self, topics: list[str], timeout: float = 60.0, publishers: int = 1) -> None:
        """Wait until each subscription has matched ``publishers`` publishers (discovery takes seconds)."""
        for t in topics:
            self.wait_for(lambda t=t: self.subs[t].get_publisher_count() >= publishers, timeout, f"a publisher on {t}")

    def count(self, t: str) -> int:
        with self.lock:
            return len(self.msgs[t])

    def wait_for(self, cond: Callable[[], bool], timeout: float, what: str = "condition") -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if cond():
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self.thread.join(5)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

"""Benchmark: latency from scan publish to prediction receive through the learner, against a null relay.

Both targets are separate processes on the same DDS path (``/lfo/scan`` in, ``/lfo/predicted/cmd_vel``
out), measured in the same run by the same driver: a ping-pong of scans (the driver then answers each step
with the expert's action, as the simulator/expert pair would). ``max_rate_hz`` is the highest open-loop scan
rate (with the matching actions) at which the learner answers every scan. Aim: learner <= 1.2 x relay.
"""

from __future__ import annotations

import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from lfo_learner.tools.processes import NodeProcess, node_command, ros_env


def _train_bench_model(path: Path, n_states: int = 8, seed: int = 0) -> None:
    """A real LfODBN fitted on synthetic traces (8 binary features, 5 actions), saved like any model."""
    from lfo_learner.data.spec import default_spec
    from lfo_learner.data.synthetic import random_dbn_params, sample_traces
    from lfo_learner.models.io import save_model
    from lfo_learner.models.registry import make_model

    rng = np.random.default_rng(seed)
    spec = default_spec()
    params = random_dbn_params(int(np.prod(spec.x_cards)), n_states, spec.n_actions, rng)
    traces = sample_traces(params, 4, 500, rng)
    for tr in traces:  # sample_traces draws a joint x index: re-express it as the spec's 8 bits
        if tr.x.shape[1] != len(spec.x_cards):
            idx = tr.x[:, 0]
            bits = ((idx[:, None] >> np.arange(len(spec.x_cards))[::-1]) & 1).astype(np.int64)
            tr.x, tr.x_cards = bits, tuple(spec.x_cards)
    model = make_model("lfodbn", n_states=n_states, n_iter=5, n_restarts=1, random_state=seed).fit(traces)
    save_model(model, path, feature_spec=spec.to_dict(), metadata={"purpose": "latency benchmark"})


class _Driver:
    """In-process rclpy node publishing scans/actions and timing prediction receipts."""

    def __init__(self) -> None:
        from geometry_msgs.msg import TwistStamped
        from rclpy.node import Node
        from sensor_msgs.msg import LaserScan

        from lfo_msgs_py import contract as C
        from lfo_msgs_py.node_support import BackgroundNode
        from lfo_msgs_py.qos import qos_profile

        self.received: dict[int, float] = {}
        self.cond = threading.Condition()
        self._bg = BackgroundNode(lambda ctx: Node("latency_driver", context=ctx), period=0.01)
        self.node = self._bg.node
        self.pub_scan = self.node.create_publisher(LaserScan, C.TOPIC_SCAN, qos_profile(C.TOPIC_SCAN))
        self.pub_cmd = self.node.create_publisher(TwistStamped, C.TOPIC_CMD_VEL, qos_profile(C.TOPIC_CMD_VEL))
        self.sub = self.node.create_subscription(TwistStamped, C.TOPIC_PREDICTED_CMD_VEL, self._on_pred,
                                                 qos_profile(C.TOPIC_PREDICTED_CMD_VEL))
        self.rng = np.random.default_rng(0)

    def _on_pred(self, msg) -> None:
        from lfo_msgs_py.codecs import stamp_to_ns

        t = time.perf_counter()
        with self.cond:
            self.received[stamp_to_ns(msg.header.stamp)] = t
            self.cond.notify_all()

    def wait_ready(self, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if (self.pub_scan.get_subscription_count() >= 1 and self.sub.get_publisher_count() >= 1
                    and self.pub_cmd.get_subscription_count() >= 0):
                return
            time.sleep(0.02)
        raise RuntimeError("the benchmarked node did not appear on the graph")

    def _scan(self, stamp: int):
        from lfo_msgs_py.codecs import encode_scan

        d = self.rng.integers(1, 6, size=4)
        return encode_scan(d.tolist(), (self.rng.random(4) < 0.1).tolist(), stamp, 10)

    def ping(self, n: int, stamp0: int, answer: bool) -> list[float]:
        from lfo_msgs_py.codecs import encode_action

        lat = []
        for i in range(n):
            stamp = stamp0 + (i + 1) * 1000
            msg = self._scan(stamp)
            t0 = time.perf_counter()
            self.pub_scan.publish(msg)
            with self.cond:
                ok = self.cond.wait_for(lambda s=stamp: s in self.received, timeout=5.0)
            if not ok:
                raise RuntimeError(f"no prediction for ping {i}")
            lat.append((self.received[stamp] - t0) * 1e6)
            if answer:
                self.pub_cmd.publish(encode_action(int(self.rng.integers(5)), stamp))
        return lat

    def flood(self, rate: float, seconds: float, stamp0: int) -> bool:
        """Open loop at ``rate`` scans/s (each followed by its action): True if every scan got a prediction."""
        from lfo_msgs_py.codecs import encode_action

        n = int(rate * seconds)
        stamps = [stamp0 + (i + 1) * 1000 for i in range(n)]
        t0 = time.perf_counter()
        for i, s in enumerate(stamps):
            target = t0 + i / rate
            while time.perf_counter() < target:
                pass
            self.pub_scan.publish(self._scan(s))
            self.pub_cmd.publish(encode_action(int(self.rng.integers(5)), s))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            with self.cond:
                if all(s in self.received for s in stamps):
                    return True
            time.sleep(0.05)
        return False

    def close(self) -> None:
        self._bg.close()


def run(pings: int = 1000, rates: tuple[float, ...] = (250, 500, 1000, 2000, 4000), domain: int | None = None,
        warmup: int = 50) -> dict:
    import random

    domain = domain if domain is not None else random.SystemRandom().randint(100, 232)
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        model = tmpd / "bench-model.npz"
        _train_bench_model(model)
        env = ros_env(domain_id=domain, log_dir=tmpd / "roslog")
        import os

        os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR")})
        driver = _Driver()
        results: dict[str, float] = {}
        try:
            relay = NodeProcess([sys.executable, "-m", "lfo_learner.nodes.relay"], name="relay", env=env,
                                log_path=tmpd / "relay.log").start()
            try:
                driver.wait_ready()
                driver.ping(warmup, 10_000_000_000, answer=False)
                lat = driver.ping(pings, 20_000_000_000, answer=False)
            finally:
                relay.stop()
            results["relay_p50_us"] = float(np.percentile(lat, 50))
            results["relay_p99_us"] = float(np.percentile(lat, 99))
            driver.received.clear()
            learner = NodeProcess(node_command("lfo_learner", "learner", {"model_path": str(model)}), name="learner",
                                  env=env, log_path=tmpd / "learner.log").start()
            try:
                driver.wait_ready()
                driver.ping(warmup, 30_000_000_000, answer=True)
                lat = driver.ping(pings, 40_000_000_000, answer=True)
                results["learner_p50_us"] = float(np.percentile(lat, 50))
                results["learner_p99_us"] = float(np.percentile(lat, 99))
                max_rate = 0.0
                for k, rate in enumerate(rates):
                    if not driver.flood(rate, 2.0, 100_000_000_000 * (k + 1)):
                        break
                    max_rate = float(rate)
                results["max_rate_hz"] = max_rate
            finally:
                learner.stop()
        finally:
            driver.close()
    results["learner_over_relay_p50"] = results["learner_p50_us"] / results["relay_p50_us"]
    return results

"""Benchmark: latency from scan publish to prediction receive through the learner, against a null relay.

Both targets are separate processes on the same DDS path (a scan topic in, a ``TwistStamped`` prediction
out, the contract's QoS), measured in the same run by the same driver: a ping-pong of scans (for the
learner the driver then answers each step with an action, as the simulator/expert pair would).

Why rounds: on a shared machine the background load drifts over seconds, so two measurements taken one
after the other (all relay pings, then all learner pings) compare two different machines; three such runs
here gave p50 ratios of 1.36, 0.91 and 1.37. Both processes therefore run for the whole benchmark (the relay
on topics of its own, remapped), and the driver alternates rounds relay, learner, learner, relay, ... (ABBA,
so a linear drift favours neither). Each round gives a learner/relay ratio of p50 and of p99 measured under
the same conditions; the figures of merit are the medians of those per-round ratios, with their spread
(quartiles, min, max). The pooled percentiles over every ping (at least 5,000 per target by default) are
reported too. ``max_rate_hz`` is the highest open-loop scan rate (with the matching actions) at which the
learner answers every scan. Aim: median ratios <= 1.2.
"""

from __future__ import annotations

import os
import random
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lfo_learner.errors import BenchmarkError
from lfo_learner.tools.processes import NodeProcess, node_command, ros_env

#: The relay's own topics, so it can stay up while the learner is measured (and the other way round).
RELAY_SCAN = "/lfo/bench/relay/scan"
RELAY_PRED = "/lfo/bench/relay/predicted/cmd_vel"
DEFAULT_RATES: tuple[float, ...] = (250, 500, 1000, 2000, 4000)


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


@dataclass
class _Target:
    """One benchmarked node as the driver sees it: where scans go, where predictions come back."""

    name: str
    pub_scan: Any
    sub_pred: Any
    answer: bool  # publish the step's action after each prediction (the learner closes its steps on it)
    next_stamp: int  # stamps only grow: the learner ignores stale (older) scans


class _Driver:
    """In-process rclpy node publishing scans/actions to both targets and timing prediction receipts."""

    def __init__(self) -> None:
        from geometry_msgs.msg import TwistStamped
        from rclpy.node import Node
        from sensor_msgs.msg import LaserScan

        from lfo_msgs_py import contract as C
        from lfo_msgs_py.node_support import BackgroundNode
        from lfo_msgs_py.qos import qos_profile

        self.received: dict[tuple[str, int], float] = {}
        self.cond = threading.Condition()
        self._bg = BackgroundNode(lambda ctx: Node("latency_driver", context=ctx), period=0.01)
        self.node = self._bg.node
        scan_qos, pred_qos = qos_profile(C.TOPIC_SCAN), qos_profile(C.TOPIC_PREDICTED_CMD_VEL)
        self.pub_cmd = self.node.create_publisher(TwistStamped, C.TOPIC_CMD_VEL, qos_profile(C.TOPIC_CMD_VEL))
        self.targets: dict[str, _Target] = {}
        for name, scan_topic, pred_topic, answer, stamp0 in (
            ("relay", RELAY_SCAN, RELAY_PRED, False, 10_000_000_000),
            ("learner", C.TOPIC_SCAN, C.TOPIC_PREDICTED_CMD_VEL, True, 10_000_000_000),
        ):
            pub = self.node.create_publisher(LaserScan, scan_topic, scan_qos)
            sub = self.node.create_subscription(TwistStamped, pred_topic, self._on_pred(name), pred_qos)
            self.targets[name] = _Target(name, pub, sub, answer, stamp0)
        self.rng = np.random.default_rng(0)

    def _on_pred(self, name: str):
        from lfo_msgs_py.codecs import stamp_to_ns

        def callback(msg) -> None:
            t = time.perf_counter()
            with self.cond:
                self.received[(name, stamp_to_ns(msg.header.stamp))] = t
                self.cond.notify_all()

        return callback

    def wait_ready(self, names: tuple[str, ...], timeout: float = 60.0) -> None:
        """Wait until every target's scan reader and prediction writer matched (discovery takes seconds)."""
        deadline = time.monotonic() + timeout
        pending = list(names)
        while pending and time.monotonic() < deadline:
            t = self.targets[pending[0]]
            if (t.pub_scan.get_subscription_count() >= 1 and t.sub_pred.get_publisher_count() >= 1
                    and (not t.answer or self.pub_cmd.get_subscription_count() >= 1)):
                pending.pop(0)
            else:
                time.sleep(0.02)
        if pending:
            raise BenchmarkError(f"the benchmarked node(s) {', '.join(pending)} did not appear on the graph")

    def _scan(self, stamp: int):
        from lfo_msgs_py.codecs import encode_scan

        d = self.rng.integers(1, 6, size=4)
        return encode_scan(d.tolist(), (self.rng.random(4) < 0.1).tolist(), stamp, 10)

    def _stamps(self, target: _Target, n: int) -> list[int]:
        stamps = [target.next_stamp + (i + 1) * 1000 for i in range(n)]
        target.next_stamp = stamps[-1] if stamps else target.next_stamp
        return stamps

    def ping(self, name: str, n: int) -> list[float]:
        """``n`` ping-pongs with one target; the latencies in microseconds."""
        target = self.targets[name]
        lat = []
        for i, stamp in enumerate(self._stamps(target, n)):
            t = self._round_trip(target, stamp, timeout=5.0)
            if t is None:
                raise BenchmarkError(f"no prediction from the {name} for ping {i} within 5 s")
            lat.append(t)
        return lat

    def handshake(self, name: str, timeout: float = 30.0) -> int:
        """Ping until the target answers: the number of pings lost on the way.

        Matched counts are not symmetric in time: this driver's scan writer may count the target's reader before
        that reader matched the writer (it drops the scan until discovery and the writer's heartbeat repair it),
        and the target's prediction writer may not yet count this driver's reader (a volatile topic: the
        prediction goes to nobody, for good). A ping answered end to end is the one proof that both ways work.
        """
        target = self.targets[name]
        lost = 0
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            (stamp,) = self._stamps(target, 1)
            if self._round_trip(target, stamp, timeout=0.5) is not None:
                return lost
            lost += 1
        raise BenchmarkError(f"the {name} answered none of {lost} pings in {timeout:.0f} s")

    def _round_trip(self, target: _Target, stamp: int, timeout: float) -> float | None:
        """One ping: the microseconds until its prediction came back (None: none within ``timeout``).

        The step is closed with its action either way (the learner waits for it before its next prediction).
        """
        from lfo_msgs_py.codecs import encode_action

        key = (target.name, stamp)
        msg = self._scan(stamp)
        t0 = time.perf_counter()
        target.pub_scan.publish(msg)
        with self.cond:
            self.cond.wait_for(lambda: key in self.received, timeout=timeout)
            t1 = self.received.pop(key, None)
        if target.answer:
            self.pub_cmd.publish(encode_action(int(self.rng.integers(5)), stamp))
        return None if t1 is None else (t1 - t0) * 1e6

    def flood(self, name: str, rate: float, seconds: float) -> bool:
        """Open loop at ``rate`` scans/s (each followed by its action): True if every scan got a prediction."""
        from lfo_msgs_py.codecs import encode_action

        target = self.targets[name]
        stamps = self._stamps(target, max(1, int(rate * seconds)))
        t0 = time.perf_counter()
        for i, s in enumerate(stamps):
            target_t = t0 + i / rate
            while time.perf_counter() < target_t:
                pass
            target.pub_scan.publish(self._scan(s))
            if target.answer:
                self.pub_cmd.publish(encode_action(int(self.rng.integers(5)), s))
        deadline = time.monotonic() + 5.0
        keys = [(name, s) for s in stamps]
        while time.monotonic() < deadline:
            with self.cond:
                if all(k in self.received for k in keys):
                    break
            time.sleep(0.05)
        with self.cond:
            ok = all(k in self.received for k in keys)
            for k in keys:
                self.received.pop(k, None)
        return ok

    def close(self) -> None:
        self._bg.close()


def round_order(rounds: int) -> list[tuple[str, str]]:
    """ABBA order of the pairs: relay first in even rounds, learner first in odd ones."""
    return [("relay", "learner") if r % 2 == 0 else ("learner", "relay") for r in range(rounds)]


def summarize(per_round: list[dict[str, float]]) -> dict[str, Any]:
    """Medians and spread of the per-round learner/relay ratios (the figures a noisy machine cannot fool)."""
    out: dict[str, Any] = {}
    for q in ("p50", "p99"):
        ratios = np.array([r[f"learner_{q}_us"] / r[f"relay_{q}_us"] for r in per_round])
        out[f"ratio_{q}_median"] = float(np.median(ratios))
        out[f"ratio_{q}_iqr"] = [float(np.percentile(ratios, 25)), float(np.percentile(ratios, 75))]
        out[f"ratio_{q}_min"] = float(ratios.min())
        out[f"ratio_{q}_max"] = float(ratios.max())
    return out


def run(pings: int = 5000, rounds: int = 10, rates: tuple[float, ...] = DEFAULT_RATES, domain: int | None = None,
        warmup: int = 50, flood_seconds: float = 2.0) -> dict:
    """Interleaved relay/learner rounds (``pings`` per target in all), then the learner's flood test."""
    if rounds < 1 or pings < rounds:
        raise ValueError(f"need at least one round and one ping per round (pings {pings}, rounds {rounds})")
    domain = domain if domain is not None else random.SystemRandom().randint(100, 232)
    per_round_pings = [pings // rounds + (1 if r < pings % rounds else 0) for r in range(rounds)]
    lat: dict[str, list[float]] = {"relay": [], "learner": []}
    per_round: list[dict[str, float]] = []
    handshake_lost: dict[str, int] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        model = tmpd / "bench-model.npz"
        _train_bench_model(model)
        env = ros_env(domain_id=domain, log_dir=tmpd / "roslog")
        os.environ.update({k: env[k] for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR")})
        from lfo_msgs_py import contract as C

        relay_argv = [sys.executable, "-m", "lfo_learner.nodes.relay", "--ros-args",
                      "-r", f"{C.TOPIC_SCAN}:={RELAY_SCAN}", "-r", f"{C.TOPIC_PREDICTED_CMD_VEL}:={RELAY_PRED}"]
        procs = [
            NodeProcess(relay_argv, name="relay", env=env, log_path=tmpd / "relay.log"),
            NodeProcess(node_command("lfo_learner", "learner", {"model_path": str(model), "min_subscribers": 1}),
                        name="learner",
                        env=env, log_path=tmpd / "learner.log"),
        ]
        driver = _Driver()
        try:
            for p in procs:
                p.start()
            driver.wait_ready(("relay", "learner"))
            for name in ("relay", "learner"):
                handshake_lost[name] = driver.handshake(name)
                driver.ping(name, warmup)
            for n, order in zip(per_round_pings, round_order(rounds)):
                row: dict[str, float] = {}
                for name in order:
                    got = driver.ping(name, n)
                    lat[name] += got
                    row[f"{name}_p50_us"] = float(np.percentile(got, 50))
                    row[f"{name}_p99_us"] = float(np.percentile(got, 99))
                per_round.append(row)
            max_rate = 0.0
            for rate in rates:
                if not driver.flood("learner", rate, flood_seconds):
                    break
                max_rate = float(rate)
        finally:
            driver.close()
            for p in reversed(procs):
                p.stop()
    results: dict[str, Any] = {}
    for name in ("relay", "learner"):
        results[f"{name}_p50_us"] = float(np.percentile(lat[name], 50))
        results[f"{name}_p99_us"] = float(np.percentile(lat[name], 99))
    results["max_rate_hz"] = max_rate
    results["learner_over_relay_p50"] = results["learner_p50_us"] / results["relay_p50_us"]
    results.update(summarize(per_round))
    results["rounds"] = per_round
    results["pings_per_target"] = pings
    results["handshake_lost"] = handshake_lost
    return results

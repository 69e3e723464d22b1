"""``lfo bench latency``: interleaved relay/learner rounds, with the keys other work and the checks rely on."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lfo_learner.benchmarks.latency import round_order, summarize
from lfo_learner.tools.processes import ros_env

LFO = str(Path(sys.prefix) / "bin" / "lfo")


def lfo(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([LFO, *args], capture_output=True, text=True, timeout=timeout, env=ros_env())


@pytest.mark.ros
def test_bench_latency_json_keeps_its_keys_and_adds_the_per_round_medians():
    res = lfo("bench", "latency", "--json", "--pings", "40", "--rounds", "4", "--rates", "50",
              "--flood-seconds", "0.5", "--domain", os.environ["ROS_DOMAIN_ID"])
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert set(out) >= {"relay_p50_us", "relay_p99_us", "learner_p50_us", "learner_p99_us", "max_rate_hz",
                        "learner_over_relay_p50", "ratio_p50_median", "ratio_p99_median"}
    assert out["learner_p50_us"] > 0 and out["relay_p50_us"] > 0 and out["max_rate_hz"] == 50
    assert out["ratio_p50_median"] > 0 and out["ratio_p99_median"] > 0
    assert len(out["rounds"]) == 4 and out["pings_per_target"] == 40
    lo, hi = out["ratio_p50_iqr"]
    assert out["ratio_p50_min"] <= lo <= out["ratio_p50_median"] <= hi <= out["ratio_p50_max"]


def test_bad_options_are_one_line_errors():
    res = lfo("bench", "latency", "--pings", "3", "--rounds", "5")
    assert res.returncode == 2 and "fewer than --rounds" in res.stderr and "Traceback" not in res.stderr
    res = lfo("bench", "latency", "--rates", "fast")
    assert res.returncode == 2 and "--rates" in res.stderr and "Traceback" not in res.stderr


def test_rounds_alternate_abba_and_ratios_are_per_round():
    assert round_order(4) == [("relay", "learner"), ("learner", "relay")] * 2
    rows = [{"relay_p50_us": 100.0, "learner_p50_us": r, "relay_p99_us": 200.0, "learner_p99_us": 2 * r}
            for r in (110.0, 120.0, 300.0)]  # one noisy round does not move the median
    s = summarize(rows)
    assert s["ratio_p50_median"] == pytest.approx(1.2) and s["ratio_p99_median"] == pytest.approx(1.2)
    assert s["ratio_p50_min"] == pytest.approx(1.1) and s["ratio_p50_max"] == pytest.approx(3.0)

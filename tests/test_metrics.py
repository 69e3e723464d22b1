"""Change-point accuracy and state recovery (learning/metrics.py), and how lfo eval reports them."""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lfo_learner.learning.metrics import change_point_accuracy, change_point_mask, memory_keys, state_recovery
from lfo_learner.tools.processes import ros_env

BAGS = Path(__file__).resolve().parent.parent / "bags"


def test_change_points_are_the_steps_whose_action_changed():
    y = np.array([0, 0, 1, 1, 2, 0])
    assert change_point_mask(y).tolist() == [False, False, True, False, True, True]
    acc, n = change_point_accuracy([np.array([0, 0, 0, 1, 2, 1])], [y])  # right at t=4 only
    assert n == 3 and acc == pytest.approx(100 / 3)
    assert math.isnan(change_point_accuracy([np.array([1, 1])], [np.array([1, 1])])[0])


def _states(labels):
    return [[{"state": {"dir": lab, "pos": i}} for i, lab in enumerate(labels)]]


def test_state_recovery_perfect_and_independent():
    rng = np.random.default_rng(0)
    true = rng.integers(0, 2, size=4000)
    names = np.array(["left", "right"])
    # learned states 0,1 -> left, 2 -> right: a perfect many-to-one code
    learned = np.where(true == 0, rng.integers(0, 2, size=4000), 2)
    sr = state_recovery([learned], _states(names[true]), 3)
    assert sr.keys == ["dir"]  # "pos" takes 4000 values: not memory
    assert sr.mapping_accuracy == pytest.approx(100.0)
    assert sr.mutual_information_bits == pytest.approx(sr.true_entropy_bits, rel=1e-9)
    noise = state_recovery([rng.integers(0, 3, size=4000)], _states(names[true]), 3)
    assert noise.mutual_information_bits < 0.01 and noise.mapping_accuracy < 55.0


def test_memory_keys_leave_out_fields_with_many_values():
    states = [{"h": "left" if i % 3 else "right", "cell": [i, i], "const": 1} for i in range(100)]
    assert memory_keys(states) == ["h"]


def test_eval_reports_change_points_state_recovery_and_per_step_rows(tmp_path):
    lfo = str(Path(sys.prefix) / "bin" / "lfo")
    model = tmp_path / "zz.npz"
    train = [str(BAGS / f"zz-{m}-0.mcap") for m in ("8x8", "8x8-2", "8x8-3")]
    res = subprocess.run([lfo, "train", *train, "-o", str(model)], capture_output=True, text=True, timeout=300,
                         env=ros_env())
    assert res.returncode == 0, res.stderr
    per_step, plot = tmp_path / "steps.csv", tmp_path / "sr.png"
    res = subprocess.run([lfo, "eval", str(model), str(BAGS / "zz-8x8-4-0.mcap"), "--json", "--per-step",
                          str(per_step), "--state-plot", str(plot)], capture_output=True, text=True, timeout=300,
                         env=ros_env())
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert 0.0 <= out["change_point_accuracy"] <= 100.0 and out["change_points"] > 100
    sr = out["state_recovery"]
    assert set(sr) >= {"mapping_accuracy", "mutual_information_bits"} and set(sr["state_keys"]) >= {"h", "v"}
    assert sr["mapping_accuracy"] > 90.0  # ZZ's direction is what LfODBN's states learn
    with per_step.open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == out["steps"] == 1000
    assert {"stamp_ns", "action", "predicted", "p_up"} <= set(rows[0])
    assert sum(r["action"] == r["predicted"] for r in rows) == round(out["accuracy"] * 10)
    assert plot.stat().st_size > 1000

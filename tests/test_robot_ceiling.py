"""scripts/robot_ceiling.py: the memory-informed bound on a robot bag's change points (docs/feature_cpts.md)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from lfo_learner.data.traces import Trace

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "robot_ceiling.py"


def _script():
    spec = importlib.util.spec_from_file_location("robot_ceiling", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def _trace(y, x, memory, laps):
    states = [{"state": {"side": m, "laps": k, "turned": 0.5 + t}} for t, (m, k) in enumerate(zip(memory, laps))]
    return Trace(np.array(x)[:, None], np.array(y), (2,), 3, expert_state=states)


def test_fold_table_learns_from_the_training_traces_only():
    rc = _script()
    train = [_trace([0] * 10 + [2] * 10, [0] * 10 + [1] * 10, ["l"] * 10 + ["r"] * 10, range(20))]
    # the held-out trace does the opposite in the same contexts: a table that saw it would get it right
    test = _trace([1] * 30, [0] * 15 + [1] * 15, ["l"] * 15 + ["r"] * 15, range(30))
    assert rc.memory_fields(train, 10) == ["side"]  # laps only grows (a counter), turned is continuous
    assert not rc.fold_ceiling(train, test, ["side"]).any()
    assert rc.fold_ceiling(train + [test], test, ["side"]).all()  # what leaking the held-out trace would give
    # memory given: the same perception gets the action of its memory
    mixed = _trace([0, 2], [1, 1], ["l", "r"], [0, 1])
    assert rc.fold_ceiling([_trace([0, 2], [1, 1], ["l", "r"], [0, 1])] * 5, mixed, ["side"]).all()


def test_ceiling_reads_the_memory_generically_and_reports_every_demonstrator():
    out = subprocess.run([sys.executable, str(SCRIPT), "--bags", str(REPO / "bags" / "diffdrive"), "--json"],
                         capture_output=True, text=True, timeout=300, check=True)
    res = json.loads(out.stdout)
    assert set(res) == {"ALTERNATING", "PATROL", "REACTIVE", "WALL_FOLLOWER"}
    # discrete memory kept; counters (turns, laps, switches) and continuous fields (turned, target) left out
    assert res["ALTERNATING"]["memory"] == ["next_side", "turning"]
    assert res["PATROL"]["memory"] == ["next"]
    assert res["WALL_FOLLOWER"]["memory"] == ["arc", "cornering", "corners", "side"]
    assert res["REACTIVE"]["memory"] == []
    for r in res.values():
        assert 0.0 < r["change_points"] <= 100.0 and 0.0 < r["all_steps"] <= 100.0
        assert 0.0 < r["oracle_change_points"] <= 100.0
    # told the alternation, the table gets the turn directions the memoryless rule cannot: far above chance
    assert res["ALTERNATING"]["change_points"] > 40.0


def test_ceiling_without_bags_is_a_one_line_error(tmp_path):
    out = subprocess.run([sys.executable, str(SCRIPT), "--bags", str(tmp_path)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and out.stderr.count("\n") == 1 and "no .mcap bags" in out.stderr

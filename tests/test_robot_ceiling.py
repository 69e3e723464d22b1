"""scripts/robot_ceiling.py: the memory-informed bound on a robot bag's change points (docs/feature_cpts.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "robot_ceiling.py"


def test_ceiling_reads_the_memory_generically_and_reports_every_demonstrator(tmp_path):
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

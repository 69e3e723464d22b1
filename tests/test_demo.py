"""The README's main job, end to end (shortened): real processes, clean exit, outputs where it says."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from lfo_learner.tools.processes import ros_env, shm_orphans, shm_segments

pytestmark = pytest.mark.ros


def test_demo_runs_end_to_end_and_leaves_nothing_behind(tmp_path):
    before = shm_segments()
    lfo = Path(sys.prefix) / "bin" / "lfo"
    out = tmp_path / "demo"
    proc = subprocess.run([str(lfo), "demo", "--expert", "seq", "--steps", "300", "--control-steps", "100",
                           "--out", str(out)], env=ros_env(), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    # one filter, two users: the live run and lfo eval of its bag are the same steps and the same number
    assert summary["live_steps"] == summary["offline_steps"] == 300
    assert summary["live_accuracy"] == pytest.approx(summary["offline_accuracy"], abs=1e-9)
    assert summary["oracle_accuracy"] == 100.0  # SEQ is deterministic given its position in the sequence
    assert summary["control_run"]["steps"] == 100
    assert len(list((out / "bags" / "train").glob("*.mcap"))) == 6
    assert (out / "model.npz").is_file() and (out / "belief.png").is_file()
    assert "no shared-memory segment(s) left" in proc.stdout
    assert not shm_orphans(before)
    left = subprocess.run(["pgrep", "-f", str(out)], capture_output=True, text=True)
    assert left.stdout.strip() == "", f"processes left: {left.stdout}"

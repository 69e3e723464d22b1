"""``lfo bench viz``: the three kinds of round (without, bare reader, with viz) and the keys it prints."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lfo_learner.tools.processes import ros_env

LFO = str(Path(sys.prefix) / "bin" / "lfo")


@pytest.mark.ros
def test_bench_viz_runs_each_kind_once_per_triple_and_reports_the_floor():
    pytest.importorskip("websockets")
    steps = 150
    res = subprocess.run([LFO, "bench", "viz", "--json", "--steps", str(steps), "--rounds", "1", "--domain",
                          os.environ["ROS_DOMAIN_ID"]], capture_output=True, text=True, timeout=300, env=ros_env())
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout)
    assert [r["kind"] for r in out["rounds"]] == ["without", "bare", "with"]
    for key in ("ratio", "ratio_bare_without", "ratio_with_bare"):
        assert out[f"{key}_min"] <= out[f"{key}_median"] <= out[f"{key}_max"] and out[f"{key}_median"] > 0
    rows = {r["kind"]: r for r in out["rounds"]}
    assert out["ratio_median"] == pytest.approx(rows["with"]["steps_per_s"] / rows["without"]["steps_per_s"])
    assert out["ratio_bare_without_median"] == pytest.approx(rows["bare"]["steps_per_s"]
                                                             / rows["without"]["steps_per_s"])
    # the simulator and the expert waited for the viz's readers: every step's scan, pose, tf, clock, cmd_vel and
    # expert state reached the client (the latched map, dirt and episode besides)
    assert rows["with"]["client_messages"] >= 6 * steps
    assert rows["bare"]["client_messages"] == 0 and rows["bare"]["viz_cpu_s"] > 0
    assert out["slowdown_percent"] == pytest.approx(100 * (1 - out["ratio_median"]))


def test_bad_options_are_one_line_errors():
    res = subprocess.run([LFO, "bench", "viz", "--steps", "0"], capture_output=True, text=True, timeout=60,
                         env=ros_env())
    assert res.returncode == 2 and "must be >= 1" in res.stderr and "Traceback" not in res.stderr


def test_the_layout_client_watches_the_panels_topics_and_what_they_are_built_from():
    pytest.importorskip("foxglove")
    from lfo_learner.benchmarks.viz import watched
    from lfo_learner.viz_layout import VIZ_ACTIONS, VIZ_TF, derived_sources, layout_channels
    from lfo_msgs_py import contract as C

    channels, topics = watched("layout")
    assert channels == frozenset(layout_channels())
    assert {C.TOPIC_SCAN, C.TOPIC_MAP, C.TOPIC_DIRT, C.TOPIC_POSE, VIZ_ACTIONS, VIZ_TF} <= channels
    # derived channels read their sources: the actions plot reads both commands, the frame the pose
    assert {C.TOPIC_CMD_VEL, C.TOPIC_PREDICTED_CMD_VEL, C.TOPIC_POSE, C.TOPIC_TF} <= set(topics)
    assert C.TOPIC_EXPERT_STATE not in topics and C.TOPIC_CLOCK not in topics  # no panel shows them
    assert all(t in C.TOPICS for t in topics) and set(derived_sources()) <= channels
    assert watched("all") == (None, tuple(C.TOPICS))

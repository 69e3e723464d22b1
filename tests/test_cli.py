"""The ``lfo`` command line: the names and JSON shapes other work and the checks rely on."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from lfo_learner.tools.processes import ros_env

REPO = Path(__file__).resolve().parent.parent
BAGS = REPO / "bags"
LFO = str(Path(sys.prefix) / "bin" / "lfo")


def lfo(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run([LFO, *args], capture_output=True, text=True, timeout=timeout, env=ros_env())


def test_help_lists_every_command():
    out = lfo("--help").stdout
    for cmd in ("demo", "dataset", "bag", "train", "eval", "experiment", "monitor", "viz", "bench"):
        assert cmd in out


def test_train_then_eval_json(tmp_path):
    model = tmp_path / "m.npz"
    train = [str(BAGS / f"seq-{m}-0.mcap") for m in ("8x8", "8x8-2", "8x8-3")]
    res = lfo("train", *train, "-o", str(model), "--json")  # no model options: LfODBN, recommended setting
    assert res.returncode == 0, res.stderr
    meta = json.loads(res.stdout)
    assert meta["traces"] == 3 and meta["steps"] == 3000 and model.is_file()
    res = lfo("eval", str(model), str(BAGS / "seq-8x8-4-0.mcap"), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["steps"] == 1000 and 0.0 <= out["accuracy"] <= 100.0
    assert out["oracle_accuracy"] == 100.0 and len(out["confusion"]) == 5
    assert out["accuracy"] > 80.0  # SEQ needs memory; the EM model has it


def test_eval_refuses_a_broken_model_with_exit_2(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a model")
    res = lfo("eval", str(bad), str(BAGS / "seq-8x8-4-0.mcap"))
    assert res.returncode == 2 and "bad.npz" in res.stderr


def test_experiment_table1_json_shape(tmp_path):
    res = lfo("experiment", "table1", "--bags", str(BAGS / "s*-8x8*.mcap"), "--json", "--no-gru", "--no-plots",
              "--out", str(tmp_path), timeout=600)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert set(out) == {"settings", "seconds", "change_points"} and set(out["settings"]) == {"paper", "best"}
    cols = {"NN", "BN", "NNk2", "BNk2", "IOHMM", "LfODBN", "Oracle"}
    folds = json.loads((tmp_path / "folds.json").read_text())
    for setting, table in out["settings"].items():
        assert set(table) == {"STR", "SEQ", "Avg"}
        for expert, row in table.items():
            assert set(row) == cols
            if expert == "Avg":
                continue
            for col, cell in row.items():  # every cell is the pooled accuracy of its 5 held-out maps
                mine = [f for f in folds if (f["setting"], f["expert"], f["column"]) == (setting, expert, col)]
                assert len(mine) == 5 and sum(f["steps"] for f in mine) == 5000
                assert cell == pytest.approx(100.0 * sum(f["correct"] for f in mine) / 5000)
        for col in cols:
            assert table["Avg"][col] == pytest.approx((table["STR"][col] + table["SEQ"][col]) / 2)
        assert table["SEQ"]["Oracle"] == 100.0  # SEQ is deterministic: its own distribution never misses
    assert out["settings"]["best"]["SEQ"]["LfODBN"] >= 95.0
    assert set(out["change_points"]) == {"paper", "best"}
    assert (tmp_path / "table1.md").is_file()


@pytest.mark.parametrize("command", ["table1", "closed-loop", "controller"])
def test_experiments_refuse_an_unknown_feature_spec_with_exit_2(tmp_path, command):
    bags = [] if command == "controller" else ["--bags", str(BAGS / "s*-8x8*.mcap")]
    res = lfo("experiment", command, *bags, "--feature-spec", "no-such-spec")
    assert res.returncode == 2 and "no-such-spec" in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_demo_refuses_an_unknown_feature_spec_before_starting_anything(tmp_path):
    res = lfo("demo", "--feature-spec", "no-such-spec", "--out", str(tmp_path / "demo"))
    assert res.returncode == 2 and "no-such-spec" in res.stderr and not (tmp_path / "demo").exists()


def test_bench_em_json_shape():
    res = lfo("bench", "em", "--json", "--repeats", "1")
    assert res.returncode == 0, res.stderr
    cases = json.loads(res.stdout)["cases"]
    assert {c["states"] for c in cases} >= {4, 16}
    for c in cases:
        assert set(c) >= {"T", "states", "lfo_step_iters_per_s", "hmmlearn_step_iters_per_s"}
        assert c["lfo_step_iters_per_s"] > 0 and c["hmmlearn_step_iters_per_s"] > 0


@pytest.mark.ros
def test_bench_latency_json_shape():
    res = lfo("bench", "latency", "--json", "--pings", "100")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert set(out) >= {"relay_p50_us", "relay_p99_us", "learner_p50_us", "learner_p99_us", "max_rate_hz"}
    assert out["learner_p50_us"] > 0 and out["max_rate_hz"] > 0
    assert set(out["handshake_lost"]) == {"relay", "learner"}  # both answered a ping before the measured ones


def test_bench_lockstep_bad_names_are_bad_input():
    for opts, word in ((("--maps", "nosuch"), "nosuch"), (("--experts", "rnd,nobody"), "nobody")):
        res = lfo("bench", "lockstep", "--steps", "10", *opts)
        assert res.returncode == 2 and word in res.stderr and "Traceback" not in res.stderr


@pytest.mark.ros
def test_monitor_without_a_learner_says_so():
    res = lfo("monitor", "--duration", "2", "--no-live", "--save-plot", "/tmp/lfo-never.png")
    assert res.returncode == 1 and "no belief received" in res.stderr
    assert "steps 0" in res.stdout

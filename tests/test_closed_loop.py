"""``lfo experiment closed-loop``: its metrics, its JSON contract, and that the core loop it runs is the
learner node's control mode (a DDS control run through real nodes commands the same steps)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from rosutil import Probe

from lfo_learner.learning.closed_loop import Controller, drive, path_match_steps, policy_scores, summarise
from lfo_learner.tools.processes import ros_env
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C

REPO = Path(__file__).resolve().parent.parent
BAGS = REPO / "bags"
LFO = str(Path(sys.prefix) / "bin" / "lfo")
FAST = {"n_states": 8, "n_iter": 10, "n_restarts": 1}


def test_path_match_steps_counts_the_steps_before_the_paths_part():
    expert = [(0, 0), (1, 0), (2, 0), (2, 1), (2, 2)]
    assert path_match_steps(expert, expert) == 4
    assert path_match_steps([(0, 0), (1, 0), (1, 1), (2, 1), (2, 2)], expert) == 1  # left it at step 1
    assert path_match_steps([(0, 0), (0, 1)], expert) == 0
    assert path_match_steps([(0, 0), (1, 0), (2, 0)], expert) == 2  # a shorter run that never left


def test_closed_loop_json_contract_and_a_teach_round(tmp_path):
    res = subprocess.run([LFO, "experiment", "closed-loop", "--bags", str(BAGS / "zz-*.mcap"), "--experts", "zz",
                          "--policies", "argmax,sample", "--steps", "150", "--teach-rounds", "1", "--out",
                          str(tmp_path), "--json"], capture_output=True, text=True, timeout=600, env=ros_env())
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert set(out) >= {"rows", "seconds"}
    rows = out["rows"]
    assert len(rows) == 7 * 2 * 2  # 7 held-out maps x 2 policies x (passive + 1 teach round)
    for r in rows:
        assert {"world", "expert", "map", "policy", "expert_run", "learned_run", "teach_round"} <= set(r)
        assert r["world"] == "grid" and r["expert"] == "zz" and r["teach_round"] in (0, 1)
        assert {"dirt_cleaned", "dirt_total", "steps_to_clean", "cells_covered"} <= set(r["expert_run"])
        lr = r["learned_run"]
        assert {"dirt_cleaned", "dirt_total", "steps_to_clean", "cells_covered", "agreement",
                "path_match_steps"} <= set(lr)
        for run in (r["expert_run"], lr):
            # steps_to_clean is null exactly when some dirt is left
            assert (run["steps_to_clean"] is None) == (run["dirt_cleaned"] < run["dirt_total"])
        assert 0.0 <= lr["agreement"] <= 1.0 and 0 <= lr["path_match_steps"] <= 150  # ZZ is deterministic
    assert {r["map"] for r in rows} == {p.name.split("zz-")[1].rsplit("-0.mcap")[0] for p in BAGS.glob("zz-*.mcap")}


def _row(expert, m, e, expert_steps, learned_steps, path=None, dirt=2):
    def run(steps):
        return {"dirt_cleaned": dirt if steps else 1, "dirt_total": dirt, "steps_to_clean": steps}

    lr = dict(run(learned_steps), agreement=0.5, path_match_steps=path)
    return {"world": "grid", "expert": expert, "map": m, "policy": "sample", "teach_round": 0, "episode": e,
            "expert_run": run(expert_steps), "learned_run": lr}


def test_summarise_compares_means_over_episodes_and_shows_the_single_run_noise_floor():
    rows = [_row("str", "a", 0, 10, 20), _row("str", "a", 1, 30, 20),  # means 20 vs 20: ratio 1
            _row("str", "b", 0, 10, None), _row("str", "b", 1, 10, 10)]  # a run left dirt: counts steps + 1
    (s,) = summarise(rows, steps=100)
    assert s["maps"] == 2 and s["episodes"] == 2
    assert s["steps_ratio"] == pytest.approx(np.mean([1.0, (101 + 10) / 20]))
    assert s["steps_ratio_single_run"] == pytest.approx(np.mean([(2 + 2 / 3) / 2, (10.1 + 1) / 2]))
    # the expert against its own other episode: map a 30/10 and 10/30, map b 1 and 1
    assert s["expert_self_ratio_single_run"] == pytest.approx(np.mean([(3 + 1 / 3) / 2, 1.0]))
    assert s["dirt_maps"] == 1  # map b: the learned runs clean less on average
    zz = [_row("zz", "a", e, 5, 5, path=p) for e, p in enumerate((960, 10, 990))] + [_row("zz", "b", 0, 5, 5, path=3)]
    (z,) = summarise(zz, steps=1000)
    assert z["path_match_maps"] == 1 and "steps_ratio" not in z  # a: median 960 >= 950; b: 3


def test_closed_loop_episodes_are_seeded_runs_beside_the_experts_of_the_same_seed(tmp_path):
    res = subprocess.run([LFO, "experiment", "closed-loop", "--bags", str(BAGS / "str-8x8*.mcap"), "--experts", "str",
                          "--steps", "200", "--episodes", "3", "--out", str(tmp_path), "--json"],
                         capture_output=True, text=True, timeout=600, env=ros_env())
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    rows = out["rows"]
    maps = {r["map"] for r in rows}
    assert len(rows) == 3 * len(maps) and len(maps) >= 2
    for m in maps:
        mine = sorted((r for r in rows if r["map"] == m), key=lambda r: r["episode"])
        assert [r["episode"] for r in mine] == [0, 1, 2]
    # STR's random picks: the expert's own runs differ between seeds somewhere
    assert len({json.dumps(r["expert_run"], sort_keys=True) for r in rows}) > len(maps)
    (s,) = out["summary"]
    assert s["expert"] == "str" and s["episodes"] == 3 and s["maps"] == len(maps)
    assert {"dirt_maps", "steps_ratio", "steps_ratio_single_run", "expert_self_ratio_single_run"} <= set(s)
    bad = subprocess.run([LFO, "experiment", "closed-loop", "--episodes", "0"], capture_output=True, text=True,
                         env=ros_env())
    assert bad.returncode == 2 and "--episodes" in bad.stderr and "Traceback" not in bad.stderr


@pytest.mark.ros
def test_a_dds_control_run_commands_the_core_loops_steps(ros_tmp, start):
    """The learner node in control mode (sample, seeded) driving the simulator over DDS chooses, step for
    step, the actions the experiment's core loop chooses with the same model, map and seed; and both drive
    with the model's own block (its control filter): the same steps as the model fitted without its
    trace-cluster components."""
    from lfo_learner.learning.training import drive_config, load_with_spec, train, train_from_bags
    from lfo_sim.closed_loop import GridEnv

    model_path = ros_tmp / "zz.npz"
    bags = [BAGS / "zz-8x8-0.mcap", BAGS / "zz-32x32-0.mcap"]
    train_from_bags(bags, model_path, kind="lfodbn", config=FAST)
    model, spec, _ = load_with_spec(model_path)
    assert model.control_states_ < model.n_states_  # the recommended setting's components are in the file
    steps, seed = 120, 11
    core = drive(model, spec, GridEnv("8x8-2", "zz", seed=0), steps, Controller("sample", 0.5, seed))
    from lfo_learner.data.dataset import load_traces

    alone = train(load_traces(sorted(bags), spec), "lfodbn", drive_config("lfodbn", FAST))  # as train_from_bags
    assert alone.n_states_ == model.control_states_
    assert drive(alone, spec, GridEnv("8x8-2", "zz", seed=0), steps, Controller("sample", 0.5, seed)).actions \
        == core.actions

    with Probe([C.TOPIC_CMD_VEL]) as probe:
        learner = start("learner", "lfo_learner", "learner", {"model_path": str(model_path), "mode": "control",
                                                              "control_policy": "sample", "seed": seed})
        probe.wait_matched([C.TOPIC_CMD_VEL])
        sim = start("simulator", "lfo_sim", "simulator", {"map": "8x8-2", "steps": steps, "expert": "lfodbn",
                                                          "min_subscribers": 1, "step_timeout": 10.0})
        assert sim.wait(120) == 0, sim.output() + learner.output()
        probe.wait_for(lambda: probe.count(C.TOPIC_CMD_VEL) >= steps, 30, "every command")
        dds = [a for _, a in sorted(codecs.decode_action(m) for m in probe.msgs[C.TOPIC_CMD_VEL])]
    assert learner.stop() == 0
    to_contract = [C.ACTIONS.index(n) for n in spec.action_names]
    assert dds == [to_contract[a] for a in core.actions]
    assert len(set(dds)) > 1 and np.mean(np.array(dds) == dds[0]) < 1.0


def test_policy_scores_measure_each_experts_goal():
    def row(expert, policy, temp, pm=None, dirt=(3, 3), steps_to_clean=(10, 12)):
        return {"expert": expert, "policy": policy, "temperature": temp,
                "expert_run": {"dirt_cleaned": dirt[0], "steps_to_clean": steps_to_clean[0]},
                "learned_run": {"dirt_cleaned": dirt[1], "steps_to_clean": steps_to_clean[1], "path_match_steps": pm}}

    rows = [row("zz", "argmax", 0.5, pm=1000), row("zz", "argmax", 0.5, pm=940),
            row("str", "argmax", 0.5), row("str", "argmax", 0.5, dirt=(3, 2), steps_to_clean=(10, None)),
            row("zz", "sharpen", 0.25, pm=999), row("zz", "sharpen", 0.25, pm=950),
            row("str", "sharpen", 0.25, dirt=(3, 1), steps_to_clean=(10, None)), row("str", "sharpen", 0.25)]
    s = policy_scores(rows, 1000)
    assert s["argmax"]["experts"]["zz"] == {"goal": "path_match", "share": 0.5}
    assert s["argmax"]["experts"]["str"]["share"] == 0.5
    assert s["argmax"]["experts"]["str"]["steps_ratio"] == pytest.approx((12 / 10 + 1001 / 10) / 2)
    assert s["sharpen@0.25"]["score"] == pytest.approx((1.0 + 0.5) / 2) and s["argmax"]["score"] == 0.5


def test_controller_choice_json_on_development_maps():
    res = subprocess.run([LFO, "experiment", "controller", "--experts", "zz,str", "--train-maps", "2",
                          "--test-maps", "1", "--steps", "80", "--json"], capture_output=True, text=True,
                         timeout=300, env=ros_env())
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert set(out) == {"rows", "scores", "best", "cpt_state_weights", "seconds"}
    assert out["cpt_state_weights"] == "features"
    assert set(out["scores"]) == {"argmax", "sample", "sharpen@0.5", "sharpen@0.25"} and out["best"] in out["scores"]
    assert {r["map"] for r in out["rows"]} == {"dev-8-2"}  # development maps only, after the training ones
    assert len(out["rows"]) == 2 * 4


def test_expert_specs_parse_a_default_and_per_expert_choices():
    from lfo_learner.data.errors import FeatureSpecError
    from lfo_learner.learning.spec_choice import parse_expert_specs, specs_for

    default = {"*": "vacuum_blocked", "exp": "vacuum_frontier"}
    assert parse_expert_specs(None, default)[:3] == ("vacuum_blocked", {"exp": "vacuum_frontier"}, frozenset())
    assert parse_expert_specs("default", default)[:2] == ("default", {})  # a plain spec is every expert's
    assert parse_expert_specs("EXP=a", default)[:3] == ("vacuum_blocked", {"exp": "a"}, {"exp"})
    assert parse_expert_specs("b,zz=a", "turtlebot3")[:2] == ("b", {"zz": "a"})
    assert specs_for(["STR", "ZZ"], "b", {"zz": "a"}) == {"str": "b", "zz": "a"}
    # the default's choices for experts not driven are dropped; an expert the text names must be driven
    assert parse_expert_specs("str=a", default).for_experts(["STR"]) == {"str": "a"}
    assert parse_expert_specs(None, default).for_experts(["STR", "EXP"]) == {"str": "vacuum_blocked",
                                                                             "exp": "vacuum_frontier"}
    with pytest.raises(FeatureSpecError, match="names experts zz, which are not driven here"):
        parse_expert_specs("zz=a", default).for_experts(["STR"])
    for bad, match in [("a,b", "one spec for the other experts"), ("exp=", "is not EXPERT=SPEC"),
                       ("zz=a,ZZ=b", "given twice"), ("a,,zz=b", "an empty entry")]:
        with pytest.raises(FeatureSpecError, match=match):
            parse_expert_specs(bad, default)
    with pytest.raises(FeatureSpecError, match="names experts exp, which are not driven here"):
        specs_for(["STR"], "b", {"exp": "a"})
    # the same form for the state weights, with the values it allows
    w = dict(flag="--cpt-state-weights", value="W", choices=("features", "bias"))
    assert parse_expert_specs(None, {"*": "features", "str": "bias"}, **w)[:2] == ("features", {"str": "bias"})
    assert parse_expert_specs("bias,zz=features", "features", **w)[:2] == ("bias", {"zz": "features"})
    with pytest.raises(FeatureSpecError, match="--cpt-state-weights names experts zz"):
        parse_expert_specs("zz=bias", "features", **w).for_experts(["STR"])
    with pytest.raises(FeatureSpecError, match="--cpt-state-weights 'zz=own': 'own' is not one of features, bias"):
        parse_expert_specs("zz=own", "features", **w)


def test_closed_loop_drives_each_expert_with_its_own_spec(tmp_path):
    res = subprocess.run([LFO, "experiment", "closed-loop", "--bags", str(BAGS / "*-8x8-[23]-0.mcap"), "--experts",
                          "str,zz", "--feature-spec", "default,zz=vacuum_blocked", "--steps", "60", "--out",
                          str(tmp_path), "--json"], capture_output=True, text=True, timeout=600, env=ros_env())
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out["feature_specs"] == {"str": "default", "zz": "vacuum_blocked"}
    assert {(r["expert"], r["feature_spec"]) for r in out["rows"]} == {("str", "default"), ("zz", "vacuum_blocked")}
    assert out["cpt_state_weights"] == {"str": "bias", "zz": "features"}  # the default's choice for STR
    assert {(r["expert"], r["cpt_state_weights"]) for r in out["rows"]} == {("str", "bias"), ("zz", "features")}
    assert [r["expert"] for r in out["rows"]] == ["str"] * 2 + ["zz"] * 2  # the experts' order, maps within
    # EXPERT=SPEC alone keeps the default's choices for the others, and those of experts not driven do not count
    one = subprocess.run([LFO, "experiment", "closed-loop", "--bags", str(BAGS / "str-8x8-[23]-0.mcap"), "--experts",
                          "str", "--feature-spec", "str=default", "--steps", "30", "--out", str(tmp_path / "one"),
                          "--json"], capture_output=True, text=True, timeout=600, env=ros_env())
    assert one.returncode == 0, one.stderr
    assert json.loads(one.stdout)["feature_specs"] == {"str": "default"}
    for args, msg in [(["--feature-spec", "zz=default"], "not driven here"),
                      (["--cpt-state-weights", "zz=bias"], "not driven here"),
                      (["--cpt-state-weights", "str=own"], "is not one of features, bias")]:
        bad = subprocess.run([LFO, "experiment", "closed-loop", "--experts", "str", *args],
                             capture_output=True, text=True, env=ros_env())
        assert bad.returncode == 2 and msg in bad.stderr and "Traceback" not in bad.stderr, bad.stderr


def test_a_bias_per_state_changes_the_fit_and_only_for_the_expert_it_is_given():
    """``expert_configs`` reaches the fold's fit: STR with a bias per state drives other steps than with its
    own feature weights (the same seed, spec and maps), and an expert without an entry drives as before."""
    from lfo_learner.data.dataset import load_traces
    from lfo_learner.data.spec import FeatureSpec
    from lfo_learner.learning.closed_loop import run_closed_loop
    from lfo_learner.learning.experiments import group_by_expert

    spec = FeatureSpec.load("vacuum_blocked")
    by = group_by_expert(load_traces(sorted(BAGS.glob("*-8x8-[23]-0.mcap")), spec))
    traces = {"str": by["STR"], "seq": by["SEQ"]}
    kw = dict(steps=60, workers=1, config={"n_restarts": 1, "n_iter": 10})
    plain = run_closed_loop(traces, spec, **kw)
    biased = run_closed_loop(traces, spec, expert_configs={"str": {"cpt_state_weights": "bias"}}, **kw)
    key = [(r["expert"], r["map"]) for r in plain]
    assert key == [(r["expert"], r["map"]) for r in biased]
    runs = {(r["expert"], r["map"]): r["learned_run"] for r in plain}
    runs_b = {(r["expert"], r["map"]): r["learned_run"] for r in biased}
    assert all(runs[k] == runs_b[k] for k in key if k[0] == "seq")
    assert any(runs[k]["agreement"] != runs_b[k]["agreement"] for k in key if k[0] == "str")
    # the keys are experts in any case; one that is not driven is an error, not silently ignored
    upper = run_closed_loop({"str": by["STR"][:2]}, spec, expert_configs={"STR": {"cpt_state_weights": "bias"}}, **kw)
    assert [r["learned_run"] for r in upper] == [runs_b[("str", r["map"])] for r in upper]
    with pytest.raises(ValueError, match="not driven: zz"):
        run_closed_loop(traces, spec, expert_configs={"zz": {"cpt_state_weights": "bias"}}, **kw)


def test_the_commands_offer_the_models_state_weights():
    from lfo_learner.learning.control_default import STATE_WEIGHTS
    from lfo_learner.models.dbn import CPT_STATE_WEIGHTS

    assert STATE_WEIGHTS == CPT_STATE_WEIGHTS  # a copy, so that --help needs no numba


def test_choose_specs_ranks_the_specs_per_expert_on_development_maps():
    from lfo_learner.learning.spec_choice import choose_specs, setting_label

    res = choose_specs(["str", "seq"], ["default", "vacuum_blocked"], seeds=(3, 4), n_train=2, n_test=2, steps=80,
                       workers=1, state_weights=("features", "bias"))
    assert res["controller"] == "sharpen@0.25" and res["seeds"] == [3, 4]
    assert list(res["specs"]) == ["default", "default+bias", "vacuum_blocked", "vacuum_blocked+bias"]
    for v in res["specs"].values():
        assert len(v["scores"]) == 2 and v["score"] == pytest.approx(np.mean(v["scores"]))
        assert v["experts"]["str"]["goal"] == "dirt" and v["experts"]["seq"]["goal"] == "path_match"
    for e in ("str", "seq"):
        won = res["specs"][setting_label(res["best"][e], res["best_state_weights"][e])]
        assert won["spec"] == res["best"][e] and won["cpt_state_weights"] == res["best_state_weights"][e]
        assert won["experts"][e]["share"] == max(v["experts"][e]["share"] for v in res["specs"].values())
    with pytest.raises(ValueError, match="each once"):
        choose_specs(["str"], ["default"], state_weights=("bias", "bias"))

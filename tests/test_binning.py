"""Supervised bins (lfo_learner.data.binning): edges chosen where the demonstrator's decisions change, on
training steps only, and read back exactly as the chosen edges read the raw values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lfo_learner.data.binning import conditional_entropy, fold_bins, recode, select_bins
from lfo_learner.data.dataset import fit_spec, load_traces, spec_of
from lfo_learner.data.errors import FeatureSpecError, UnfittedSpecError
from lfo_learner.data.spec import FeatureSpec
from lfo_learner.data.traces import Trace

ROOT = Path(__file__).resolve().parents[1]
ROBOT_BAGS = sorted((ROOT / "bags" / "diffdrive").glob("*.mcap"))


def supervised_spec(q: int = 12, k: int = 3) -> FeatureSpec:
    d = FeatureSpec.load("turtlebot3").to_dict()
    for f in d["features"]:
        f["bins"] = {"quantiles": q, "supervised": k}
    return FeatureSpec.from_dict(d)


def test_conditional_entropy_by_hand():
    y = np.array([0, 0, 1, 1])
    assert conditional_entropy(np.array([0, 0, 1, 1]), y, 2) == pytest.approx(0.0)
    assert conditional_entropy(np.zeros(4, dtype=int), y, 2) == pytest.approx(4 * np.log(2))


def test_the_counted_score_equals_the_entropy_of_the_steps():
    """The greedy's per-cut score (summed count tables) against H(Y | bin, Y_prev) over the steps themselves."""
    from lfo_learner.data.binning import _choose_cuts

    rng = np.random.default_rng(1)
    x, y, prev = rng.integers(0, 8, 500), rng.integers(0, 3, 500), rng.integers(0, 3, 500)
    y[x >= 6] = 2
    scores = {}
    for c in range(1, 8):
        b = (x >= c).astype(int)
        scores[c] = conditional_entropy(b * 3 + prev, y, 3)
    assert _choose_cuts(x, 8, list(range(1, 8)), y, prev, 3, 1) == [min(scores, key=scores.get)] == [6]
    two = {(a, b): conditional_entropy(np.searchsorted([a, b], x, side="right") * 3 + prev, y, 3)
           for a in range(1, 8) for b in range(a + 1, 8)}
    greedy = _choose_cuts(x, 8, list(range(1, 8)), y, prev, 3, 2)
    assert two[tuple(greedy)] == pytest.approx(min(v for k, v in two.items() if 6 in k))


def _candidate_spec(edges: list[float], k: int) -> FeatureSpec:
    d = FeatureSpec.load("turtlebot3").to_dict()
    d["features"] = [{"name": "r", "field": "range_min", "bins": {"quantiles": len(edges) + 1, "supervised": k,
                                                                    "edges": edges}}]
    return FeatureSpec.from_dict(d)


def test_the_cut_goes_where_the_action_changes_given_the_previous_one():
    """A demonstrator that keeps going until the range falls below candidate bin 5, then turns once and goes on:
    H(Y_t | bin, Y_{t-1}) is lowest with the cut at 5 (K = 2: one cut)."""
    rng = np.random.default_rng(0)
    traces = []
    for _ in range(5):
        x = rng.integers(0, 10, size=200)
        y = np.zeros(200, dtype=np.int64)
        for t in range(1, 200):
            y[t] = 1 if (x[t] < 5 and y[t - 1] == 0) else 0
        traces.append(Trace(x[:, None], y, (10,), 4))
    spec = _candidate_spec([float(e) for e in range(1, 10)], 2)
    chosen = select_bins(spec, traces)
    assert not chosen.needs_selection and chosen.features[0].bins == (5.0,)
    assert chosen.x_cards == (2,)
    (rec,) = recode(traces[:1], spec, chosen)
    assert (rec.x[:, 0] == (traces[0].x[:, 0] >= 5)).all()
    assert rec.meta["fitted_spec"]["features"][0]["bins"] == [5.0]


def test_equal_candidate_edges_count_once_and_the_chosen_spec_reloads():
    spec = _candidate_spec([1.0, 2.0, 2.0, 3.0], 3)
    x = np.repeat(np.array([0, 1, 3, 4]), 25)  # candidate bin 2 (between the equal edges) is empty
    y = (x >= 3).astype(np.int64)
    chosen = select_bins(spec, [Trace(x[:, None], y, (5,), 4)])
    edges = chosen.features[0].bins
    # fine values 3 and 4 are raw values >= 2.0 (the equal edges' value): the decision boundary
    assert len(edges) == 2 and len(set(edges)) == 2 and 2.0 in edges
    (rec,) = recode([Trace(x[:, None], y, (5,), 4)], spec, chosen)
    top = rec.x[:, 0] == rec.x[:, 0].max()
    assert (top == (y == 1)).all()
    again = FeatureSpec.from_dict(chosen.to_dict())  # plain increasing bins: a valid spec
    assert again.features[0].bins == edges and again.x_cards == (3,)


def test_spec_keys_are_checked():
    d = FeatureSpec.load("turtlebot3").to_dict()
    d["features"][0]["bins"] = {"quantiles": 4, "supervised": 5}
    with pytest.raises(FeatureSpecError, match="supervised bins must be 2..quantiles"):
        FeatureSpec.from_dict(d)
    d["features"][0]["bins"] = {"quantiles": 4, "supervise": 2}
    with pytest.raises(FeatureSpecError, match="unknown bins keys supervise"):
        FeatureSpec.from_dict(d)
    spec = supervised_spec()
    assert spec.needs_fit and spec.needs_selection and spec.x_cards[0] == 12
    with pytest.raises(UnfittedSpecError, match="fit the spec first"):
        select_bins(spec, [Trace(np.zeros((3, 8)), np.zeros(3), (12,) * 8, 4)])


@pytest.mark.skipif(not ROBOT_BAGS, reason="no committed robot bags")
def test_recoded_traces_equal_the_bags_read_with_the_chosen_edges():
    """Real MCAP: the candidate-level traces, recoded, are exactly what the chosen spec reads from the raw scans."""
    spec = supervised_spec()
    fitted = fit_spec(ROBOT_BAGS, spec)
    assert not fitted.needs_fit and fitted.needs_selection
    assert FeatureSpec.from_dict(fitted.to_dict()).to_dict() == fitted.to_dict()  # the candidates round-trip
    cand = load_traces(ROBOT_BAGS, fitted, lenient=True)
    assert cand[0].x_cards == (12,) * 8
    chosen = select_bins(fitted, cand)
    assert chosen.x_cards == (3,) * 8 and not chosen.needs_selection
    direct = load_traces(ROBOT_BAGS, FeatureSpec.from_dict(chosen.to_dict()), lenient=True)
    rec = recode(cand, fitted, chosen)
    assert len(rec) == len(direct)
    for a, b in zip(rec, direct):
        assert a.x_cards == b.x_cards and (a.x == b.x).all() and (a.y == b.y).all()
    read = load_traces(ROBOT_BAGS, spec, lenient=True)  # a read never chooses from actions: candidates
    assert spec_of(read, spec).to_dict() == fitted.to_dict() and read[0].x_cards == (12,) * 8


@pytest.mark.skipif(not ROBOT_BAGS, reason="no committed robot bags")
def _watch_choices(monkeypatch) -> list[set[str]]:
    """Record the rooms of the traces every supervised-bins choice sees (in the process that chooses)."""
    import lfo_learner.data.binning as binning

    seen: list[set[str]] = []
    real = binning.select_bins

    def watched(spec, traces):
        if spec.needs_selection:
            seen.append({f"{t.meta.get('expert')}/{t.meta.get('map')}" for t in traces})
        return real(spec, traces)

    monkeypatch.setattr(binning, "select_bins", watched)
    return seen


def _assert_leave_one_out(seen: list[set[str]]) -> None:
    rooms: dict[str, set[str]] = {}
    for b in ROBOT_BAGS:
        expert, rest = b.stem.split("-", 1)
        rooms.setdefault(expert, set()).add(rest.rsplit("-", 1)[0])
    assert len(seen) >= sum(len(r) for r in rooms.values())  # at least one choice per fold
    for choice in seen:  # one demonstrator's rooms but one: the held-out room's actions are never seen
        (expert,) = {c.split("/")[0] for c in choice}
        assert len(choice) == len(rooms[expert]) - 1


@pytest.mark.skipif(not ROBOT_BAGS, reason="no committed robot bags")
def test_lfo_experiment_robot_chooses_each_folds_bins_without_the_held_out_room(monkeypatch, capsys, tmp_path):
    from lfo_learner.cli import main

    seen = _watch_choices(monkeypatch)
    assert main(["experiment", "robot", "--bags", str(ROBOT_BAGS[0].parent), "--no-gru", "--no-plots", "--json",
                 "--workers", "1", "--out", str(tmp_path)]) == 0
    _assert_leave_one_out(seen)
    assert '"change_points"' in capsys.readouterr().out


@pytest.mark.skipif(not ROBOT_BAGS, reason="no committed robot bags")
def test_lfo_experiment_closed_loop_chooses_each_folds_bins_without_the_held_out_room(monkeypatch, tmp_path):
    from lfo_learner.cli import main

    seen = _watch_choices(monkeypatch)
    assert main(["experiment", "closed-loop", "--world", "diffdrive", "--bags", str(ROBOT_BAGS[0].parent),
                 "--steps", "50", "--workers", "1", "--json", "--out", str(tmp_path)]) == 0
    _assert_leave_one_out(seen)


@pytest.mark.skipif(not ROBOT_BAGS, reason="no committed robot bags")
def test_leave_one_out_tables_choose_the_bins_per_fold():
    """run_table1 with the spec: each fold's columns learn and are scored on that fold's chosen bins."""
    from lfo_learner.learning.experiments import _fold_job, group_by_expert, run_table1

    spec = fit_spec(ROBOT_BAGS, supervised_spec())
    by = {k: v for k, v in group_by_expert(load_traces(ROBOT_BAGS, spec, lenient=True)).items()
          if k == "PATROL"}
    _tables, folds = run_table1(by, settings=("best",), columns=("BN",), workers=1, spec=spec)
    trs = by["PATROL"]
    for i, res in enumerate(folds):
        _c, train, (test,) = fold_bins(spec, [t for j, t in enumerate(trs) if j != i], [trs[i]])
        alone = _fold_job(("best", "PATROL", "BN", "bn", train, test, 0))
        assert (res.correct, res.change_correct, res.steps) == (alone.correct, alone.change_correct, alone.steps)
        assert res.log_likelihood == pytest.approx(alone.log_likelihood)
    _t, unchosen = run_table1(by, settings=("best",), columns=("BN",), workers=1)  # candidate bins as they are
    assert [f.log_likelihood for f in unchosen] != pytest.approx([f.log_likelihood for f in folds])


@pytest.mark.skipif(not ROBOT_BAGS, reason="no committed robot bags")
def test_a_trained_model_stores_the_chosen_edges(tmp_path):
    from lfo_learner.learning.training import load_with_spec, train_from_bags
    from lfo_learner.models.base import evaluate

    bags = [b for b in ROBOT_BAGS if b.name.startswith("patrol-")]
    spec = supervised_spec()
    model, _meta = train_from_bags(bags, tmp_path / "m.npz", kind="bn", spec=spec)
    loaded, stored, _info = load_with_spec(tmp_path / "m.npz")
    assert not stored.needs_fit and not stored.needs_selection and stored.x_cards == (3,) * 8
    candidates = fit_spec(bags, spec)
    assert [f.bins for f in stored.features] == [f.bins for f in select_bins(candidates, load_traces(
        bags, candidates)).features]
    assert all(c is not None for c in stored.action.commands)  # control mode's commands: learned means
    traces = load_traces(bags, stored)  # what lfo eval reads with the file's spec
    assert evaluate(loaded, traces).accuracy == evaluate(model, traces).accuracy
    with pytest.raises(ValueError, match="supervised bins"):
        train_from_bags(bags, None, kind="lfodbn", spec=spec, cluster="tcp://127.0.0.1:1")


@pytest.mark.skipif(not ROBOT_BAGS, reason="no committed robot bags")
def test_training_learns_the_commands_of_a_spec_with_fixed_bins(tmp_path):
    """Control mode sends an action's mean demonstrated command; with fixed bins nothing else is learned, and
    the commands used to stay unlearned (forward was the bin edge, 0.01 m/s)."""
    from lfo_learner.learning.training import load_with_spec, train_from_bags

    d = FeatureSpec.load("turtlebot3").to_dict()
    for f in d["features"]:
        f["bins"] = [0.35, 1.0]
    spec = FeatureSpec.from_dict(d)
    assert not spec.needs_fit and spec.action.learns_commands
    bags = [b for b in ROBOT_BAGS if b.name.startswith("patrol-")]
    train_from_bags(bags, tmp_path / "m.npz", kind="bn", spec=spec)
    _m, stored, _info = load_with_spec(tmp_path / "m.npz")
    forward = stored.command_for(stored.action_names.index("forward"))
    assert not stored.action.learns_commands and forward["linear.x"] > 0.05  # a real speed, not the edge
    assert spec.command_for(spec.action_names.index("forward"))["linear.x"] == pytest.approx(0.01)

"""The pure-Python episode loop and its summaries."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfo_msgs_py.codecs import scan_features
from lfo_msgs_py.contract import RIGHT, STAND
from lfo_sim.episode import EpisodeSummary, oracle_stats, run_episode, summarize
from lfo_sim.experts import make_expert
from lfo_sim.maps import load_map, parse_map
from lfo_sim.world import MapView, World


@pytest.mark.parametrize("expert", ["rnd", "str", "zz", "seq", "exp"])
@pytest.mark.parametrize("map_name", ["8x8-4", "32x32-2"])
def test_record_is_consistent_with_the_world(expert, map_name):
    spec = load_map(map_name)
    view = MapView.of(spec)
    rec = run_episode(spec, make_expert(expert, seed=11), 400)
    assert len(rec) == 400 and rec.probs.shape == (400, 5) and rec.distances.shape == (400, 4)
    assert tuple(rec.positions[0]) == spec.start
    path = [tuple(p) for p in rec.positions] + [rec.final_position]
    w = World(spec)
    for t in range(len(rec)):
        # position before the step, the perception seen at it, and where the action leads
        assert tuple(path[t]) == w.position
        p = w.perceive()
        assert rec.distances[t].tolist() == list(p.distances) and rec.dirt[t].tolist() == list(p.dirt)
        assert path[t + 1] == view.move(path[t], int(rec.actions[t]))
        assert rec.moved[t] == (path[t + 1] != path[t])
        assert rec.cleaned[t] == w.step(int(rec.actions[t])).cleaned
        assert rec.probs[t][rec.actions[t]] > 0
    feats = rec.features()
    for t in range(0, len(rec), 37):
        assert tuple(feats[t]) == scan_features(rec.distances[t].astype(float), rec.dirt[t].astype(float))
    s = rec.summary
    assert s == summarize(spec, rec.positions, rec.actions)
    assert s == summarize(spec, path)
    assert s.dirt_cleaned == int(rec.cleaned.sum()) and s.path_length == int(rec.moved.sum())
    if s.steps_to_clean is not None:
        k = s.steps_to_clean
        assert int(rec.cleaned[:k].sum()) == s.dirt_total > int(rec.cleaned[: k - 1].sum())
    json.dumps(rec.to_dict())  # JSON-able throughout


def test_state_is_recorded_before_the_decision():
    rec = run_episode(load_map("8x8"), make_expert("seq", sequence_length=15), 30)
    assert [s["index"] for s in rec.states] == [t % 15 for t in range(30)]
    rec = run_episode(load_map("8x8"), make_expert("exp"), 3)
    assert rec.states[0]["visited"] == 1


def test_summary_on_a_hand_made_corridor():
    spec = parse_map("#######\n#V*.*.#\n#######\n", "c")
    rec = run_episode(spec, make_expert("seq", sequence=[RIGHT, RIGHT, RIGHT, RIGHT, RIGHT, STAND]), 8)
    assert rec.summary == EpisodeSummary(steps=8, dirt_total=2, dirt_cleaned=2, path_length=4, cells_covered=5,
                                         steps_to_clean=3)
    # positions only (full path), and an unfinished cleaning
    assert summarize(spec, [(0, 0), (1, 0), (1, 0)]) == EpisodeSummary(2, 2, 1, 1, 2, None)
    assert summarize(spec, [(0, 0)]) == EpisodeSummary(0, 2, 0, 0, 1, None)
    with pytest.raises(ValueError, match="one position before each step"):
        summarize(spec, [(0, 0)], [RIGHT, RIGHT])


def test_summary_two_by_two_counts_cells_not_positions():
    spec = parse_map("######\n#VV*.#\n#VV..#\n######\n", "b")
    s = summarize(spec, [(0, 0)], [RIGHT])
    assert s == EpisodeSummary(steps=1, dirt_total=1, dirt_cleaned=1, path_length=1, cells_covered=6, steps_to_clean=1)


def test_oracle_stats():
    probs = np.array([[0.2] * 5, [0, 0, 0, 1.0, 0], [0.75, 0.0625, 0.0625, 0.0625, 0.0625]])
    o = oracle_stats(probs, np.array([0, 3, 1]))
    assert o.expected_accuracy == pytest.approx((0.2 + 1 + 0.75) / 3)
    assert o.argmax_match == pytest.approx(2 / 3)


def test_same_seed_same_episode_for_every_expert():
    spec = load_map("32x32")
    for name in ("rnd", "str", "zz", "seq", "exp"):
        a = run_episode(spec, make_expert(name, seed=8), 250, episode_index=2)
        b = run_episode(spec, make_expert(name, seed=8), 250, episode_index=2)
        assert np.array_equal(a.actions, b.actions) and a.states == b.states and a.summary == b.summary

"""History features (``history: [{name, coverage: ...}]`` in a spec): the cells covered so far in the episode,
dead-reckoned from the perception and the executed actions. Checked against the grid world's own positions
and moves, offline (bag loader) against online (the stepper, the closed loop), and teacher mode."""

from __future__ import annotations

import json

import numpy as np
import pytest

from lfo_learner.data.dataset import load_traces, write_bag
from lfo_learner.data.errors import FeatureSpecError, SpecVersionError
from lfo_learner.data.spec import FeatureSpec, default_spec
from lfo_learner.errors import ModelFileError
from lfo_learner.learning.closed_loop import Controller, corrections, demonstration_traces, drive
from lfo_learner.learning.history import HistoryFilter, history_filter
from lfo_learner.learning.online import OnlineStepper
from lfo_learner.learning.training import check_spec, train
from lfo_learner.models.io import load_model, save_model
from lfo_msgs_py.contract import ACTIONS
from lfo_msgs_py.episode import Episode
from lfo_sim.closed_loop import GridEnv
from lfo_sim.world import MapView

COV = FeatureSpec.load("vacuum_coverage")
SMALL = {"n_states": 4, "n_iter": 4, "n_restarts": 1, "trace_clusters": 0}


def test_the_shipped_spec_is_the_paper_spec_plus_four_covered_bits_and_round_trips():
    paper = default_spec()
    assert COV.feature_names == (*paper.feature_names, "covered_up", "covered_down", "covered_left",
                                 "covered_right")
    assert COV.x_cards == (2,) * 12
    again = FeatureSpec.from_dict(COV.to_dict())
    assert again.history_features == COV.history_features and again.feature_names == COV.feature_names


def _truth(map_name: str, expert: str, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """The expected bits from the world itself: per move, is the position it leads to (MapView.move, the
    world's own rule) among the positions occupied so far?"""
    env = GridEnv(map_name, expert, seed=1)
    view = MapView.of(env.world.spec)
    rows, acts = [], []
    visited = {env.world.position}
    for _t in range(steps):
        pos = env.world.position
        rows.append([int(view.move(pos, ACTIONS.index(a)) in visited) for a in ("up", "down", "left", "right")])
        a, _p = env.expert_step()
        acts.append(a)
        visited.add(env.world.position)
    return np.asarray(rows), np.asarray(acts)


@pytest.mark.parametrize("map_name,expert", [("8x8-2", "exp"), ("32x32", "exp"), ("8x8", "rnd"),
                                             ("32x32-2", "zz")])
def test_the_covered_bits_are_the_worlds_own_visited_positions(map_name, expert):
    """On the 1x1 and the 2x2 vacuum (whose moves are still one cell), a random walk bumping into walls
    included: the dead reckoning from the 8 perception bits follows the world's positions exactly."""
    tr = demonstration_traces(GridEnv, [map_name], expert, COV, 400, seed=1)[0]
    want, acts = _truth(map_name, expert, 400)
    np.testing.assert_array_equal(tr.y, acts)
    np.testing.assert_array_equal(tr.x[:, 8:], want)
    assert 0 < tr.x[:, 8:].mean() < 1  # neither constant


def test_bags_give_the_same_rows_as_the_world(tmp_path):
    """A recorded bag read through the spec: the loader's rows are the closed loop's, per episode (the
    covered set starts afresh at each episode)."""
    paper = demonstration_traces(GridEnv, ["8x8-3", "8x8-4"], "exp", default_spec(), 150, seed=2)
    bag = write_bag(tmp_path / "two.mcap", paper)
    loaded = load_traces([bag], COV)
    direct = demonstration_traces(GridEnv, ["8x8-3", "8x8-4"], "exp", COV, 150, seed=2)
    assert len(loaded) == 2
    for a, b in zip(loaded, direct):
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.y, b.y)


@pytest.mark.parametrize("spec_name", ["vacuum_coverage", "vacuum_frontier"])
def test_the_stepper_gives_the_offline_predictions(tmp_path, spec_name):
    """The learner node's path (the stepper fed the 8 scan bits and the commands) appends the same history
    bits (covered cells, the frontier) as the loader, so its predictions are ``lfo eval``'s, step for step."""
    spec = FeatureSpec.load(spec_name)
    paper = demonstration_traces(GridEnv, ["8x8", "8x8-2", "8x8-5"], "exp", default_spec(), 200, seed=3)
    traces = load_traces([write_bag(tmp_path / "three.mcap", paper)], spec)
    model = train(traces[:2], "lfodbn", SMALL)
    for tr in traces:
        offline = model.predict_proba_trace(tr)
        s = OnlineStepper(model.make_filter(), spec)
        assert isinstance(s.filter, HistoryFilter)
        st = tr.stamps_ns
        s.episode(Episode(start_stamp_ns=int(st[0]), steps=len(tr), step_period=0.1))
        online = []
        for t, x, y in zip(st.tolist(), tr.x[:, :8], tr.y.tolist()):
            online += [p.probs for p in s.scan(t, x)[0]]
            s.action(t, y)
        np.testing.assert_allclose(np.array(online), offline, atol=1e-9)
    # the bits are an input the model uses: the same steps with every cell read as new predict otherwise
    fresh = traces[2].x.copy()
    fresh[:, 8:] = 0
    moved = model.predict_proba_trace(type(traces[2])(fresh, traces[2].y, spec.x_cards, 5))
    assert np.abs(moved - model.predict_proba_trace(traces[2])).max() > 1e-3


def test_a_new_episode_starts_an_empty_covered_set():
    f = history_filter(COV, _Echo())
    x = np.zeros(8, dtype=np.int64)  # nothing adjacent: every move is free
    f.predict(x)
    f.update(ACTIONS.index("up"))
    assert f.predict(x)[8:].tolist() == [0, 1, 0, 0]  # down leads back to the start
    f.reset()
    assert f.predict(x)[8:].tolist() == [0, 0, 0, 0]
    assert history_filter(COV, f) is f and history_filter(default_spec(), _Echo()).__class__ is _Echo


def test_a_blocked_move_leaves_the_cell_and_reads_covered():
    f = history_filter(COV, _Echo())
    x = np.zeros(8, dtype=np.int64)
    x[COV.feature_names.index("up_near")] = 1  # the wall above: up is blocked
    assert f.predict(x)[8:].tolist() == [1, 0, 0, 0]
    f.update(ACTIONS.index("up"))  # a bump: the vacuum stays
    x[COV.feature_names.index("up_dirt")] = 1  # dirt adjacent above: the move is free (the world's rule)
    assert f.predict(x)[8:].tolist() == [0, 0, 0, 0]


class _Echo:
    """A stand-in model filter that returns the x it was given (the test reads what the wrapper appended)."""

    def reset(self) -> None:
        pass

    def predict(self, x):
        return np.asarray(x)

    def update(self, y: int, executed: int | None = None) -> None:
        pass

    def update_stand_in(self, y: int) -> None:
        pass

    belief = None


def test_drive_feeds_the_model_the_bits_of_its_own_run_and_teacher_mode_reckons_the_executed_actions():
    """The controller's filter appends the bits of the run it drives; teacher corrections are dead-reckoned
    along the learner's executed actions, not the expert's labels."""
    trs = demonstration_traces(GridEnv, ["8x8", "8x8-3"], "exp", COV, 200)
    model = train(trs, "lfodbn", SMALL)
    seen: list = []
    run = drive(model, COV, GridEnv("8x8-2", "exp"), 60, Controller("sample", 0.5, 4),
                on_step=lambda _t, msgs, probs, _a: seen.append((msgs, probs)))
    view = MapView.of(GridEnv("8x8-2", "exp").world.spec)
    replay = model.control_filter()
    replay.reset()
    visited = {run.positions[0]}
    for t, ((msgs, probs), a) in enumerate(zip(seen, run.actions)):
        pos = run.positions[t]
        bits = [int(view.move(pos, ACTIONS.index(m)) in visited) for m in ("up", "down", "left", "right")]
        x = (*COV.features_from_msg(msgs[COV.perception_topic]), *bits)
        np.testing.assert_allclose(replay.predict(np.array(x)), probs, atol=1e-12)
        replay.update(a)
        visited.add(run.positions[t + 1])
    taught = corrections(model, COV, GridEnv, "8x8-2", "exp", 80, "sample", 0.5, 4)
    assert taught.executed is not None and (taught.executed != taught.y).any()
    np.testing.assert_array_equal(taught.x, COV.with_history(taught.x[:, :8], taught.executed))
    assert not np.array_equal(taught.x[:, 8:], COV.with_history(taught.x[:, :8], taught.y)[:, 8:])


def _spec_with(history, version: int = 2) -> dict:
    d = COV.to_dict()
    d["version"] = version
    d["history"] = history
    d["features"] = [*d["features"], {"name": "range", "field": "ranges[0]", "bins": {"quantiles": 3}}]
    return d


@pytest.mark.parametrize("history,match", [
    ([{"name": "c"}], "needs 'name' and 'coverage'"),
    ([{"name": "c", "coverage": {"moves": {"fly": [0, 1]}}}], "not actions"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 0]}}}], "does not move"),
    ([{"name": "c", "coverage": {"moves": {"up": "north"}}}], r"needs \[dx, dy\]"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, "blocked": {"down": {"when": "down_near"}}}}],
     "not a move"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, "blocked": {"up": {"when": "roof"}}}}],
     "not a message feature"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, "blocked": {"up": {"if": "up_near"}}}}],
     "needs {when"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, "turns": 1}}], "unknown coverage keys turns"),
    ({"name": "c"}, "must be a list"),
    ({}, "must be a list"),
    ("", "must be a list"),
    ([{"name": "c", "coverage": {"moves": {"up": [float("inf"), 0]}}}], r"needs \[dx, dy\] integers"),
    ([{"name": "c", "coverage": {"moves": {"up": "01"}}}], r"needs \[dx, dy\] integers"),
    ([{"name": "c", "coverage": {"moves": {"up": [0.6, 1]}}}], r"needs \[dx, dy\] integers"),
    ([{"name": "c", "coverage": {"moves": {"up": [True, 0]}}}], r"needs \[dx, dy\] integers"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}}, 1: 2, "x": 3}], "unknown keys 1, x"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, 1: 2, "x": 3}}], "unknown coverage keys 1, x"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, "blocked": []}}], "blocked needs"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, "blocked": {"up": {"when": "up_near", "unless": 0}}}}],
     "not a message feature"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]},
                                 "blocked": {"up": {"when": "up_near", "unless": "up_near"}}}}],
     "when and unless both"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, "blocked": {"up": {"when": "range"}}}}],
     "whose bins are learned"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, "output": "visited"}}], "output must be one of covered"),
    ([{"name": "c", "coverage": {"moves": {"up": [0, 1]}, "output": ["frontier"]}}], "output must be one of"),
])
def test_bad_history_features_are_one_line_errors(history, match):
    with pytest.raises(FeatureSpecError, match=match) as exc:
        FeatureSpec.from_dict(_spec_with(history))
    assert "\n" not in str(exc.value)


def test_moves_over_k_means_actions_are_refused():
    d = _spec_with([{"name": "c", "coverage": {"moves": {"a": [0, 1]}}}])
    d["action"] = {"topic": "/lfo/cmd_vel", "type": "geometry_msgs/msg/TwistStamped", "stamp": "header.stamp",
                   "rule": "kmeans", "fields": ["twist.linear.x", "twist.linear.y"], "k": 2, "names": ["a", "b"]}
    with pytest.raises(FeatureSpecError, match="not k-means clusters"):
        FeatureSpec.from_dict(d)


def test_a_model_and_a_spec_that_disagree_on_history_features_are_refused(tmp_path):
    trs = demonstration_traces(GridEnv, ["8x8"], "exp", COV, 60)
    model = train(trs, "lfodbn", SMALL)
    check_spec(model, COV, "m.npz")
    twelve = COV.to_dict()  # the same 12 binary features, all read from the scan: no history
    twelve["features"] += [{"name": f"extra{i}", "field": f"ranges[{i}]", "threshold": {"op": "<=", "value": 2.5}}
                           for i in range(4)]
    del twelve["history"]
    plain = FeatureSpec.from_dict(twelve)
    assert plain.x_cards == COV.x_cards
    with pytest.raises(ValueError, match="trained with 4 history features, the feature spec has 0"):
        check_spec(model, plain, "m.npz")
    path = save_model(model, tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(bytes(arrays["__meta__"]).decode())
    meta["history_columns"] = 13  # more than the model's 12 features
    arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)
    np.savez(tmp_path / "bad.npz", **arrays)
    with pytest.raises(ModelFileError, match="history_columns 13"):
        load_model(tmp_path / "bad.npz")


def test_teacher_updates_move_the_cell_along_the_executed_action():
    f = history_filter(COV, _Echo())
    x = np.zeros(8, dtype=np.int64)
    f.predict(x)
    f.update(ACTIONS.index("up"), executed=ACTIONS.index("down"))  # the label said up; down was executed
    assert f.predict(x)[8:].tolist() == [1, 0, 0, 0]  # the start is above


def test_history_features_need_version_2_and_distinct_names():
    with pytest.raises(SpecVersionError, match="history features need 'version: 2'"):
        FeatureSpec.from_dict(_spec_with(COV.to_dict()["history"], version=1))
    twice = COV.to_dict()["history"] * 2
    with pytest.raises(FeatureSpecError, match="feature names repeat"):
        FeatureSpec.from_dict(_spec_with(twice))


def test_a_bag_of_several_episodes_read_unsplit_is_refused(tmp_path):
    paper = demonstration_traces(GridEnv, ["8x8", "8x8-2"], "exp", default_spec(), 30)
    bag = write_bag(tmp_path / "two.mcap", paper)
    with pytest.raises(FeatureSpecError, match="history features need the steps split by episode"):
        load_traces([bag], COV, split_episodes=False)


def test_the_episode_cache_keys_on_the_perception_without_the_history_columns(tmp_path):
    """The covered bits change between two passes of one decision, so LfODBN's episode cache leaves them out
    of its key (``Trace.history_columns``); a saved model keeps that."""
    from lfo_learner.data.traces import Trace
    from lfo_learner.models.dbn import apply_episode_cache

    trs = demonstration_traces(GridEnv, ["8x8", "8x8-3"], "zz", COV, 400)
    assert [t.history_columns for t in trs] == [4, 4]
    model = train(trs[:1], "lfodbn", {**SMALL, "episode_cache": 2.0, "episode_cache_order": 8})
    assert model.history_columns_ == 4
    test = trs[1]
    cached = model.predict_proba_trace(test)
    base = model.set_params(episode_cache=None).predict_proba_trace(test)
    model.set_params(episode_cache=2.0)
    plain = Trace(test.x[:, :8], test.y, test.x_cards[:8], test.n_actions)
    np.testing.assert_allclose(cached, apply_episode_cache(base, plain, 2.0, 8), atol=1e-12)
    keyed_with_bits = apply_episode_cache(base, test, 2.0, 8)
    assert np.abs(cached - keyed_with_bits).max() > 1e-3  # the key matters on this run
    loaded, _ = load_model(save_model(model, tmp_path / "m.npz"))
    assert loaded.history_columns_ == 4
    np.testing.assert_allclose(loaded.predict_proba_trace(test), cached, rtol=1e-12, atol=1e-15)
    with pytest.raises(Exception, match="history features"):
        train([trs[0], Trace(trs[1].x, trs[1].y, trs[1].x_cards, 5)], "lfodbn", SMALL)


def test_an_update_without_its_prediction_is_refused():
    f = history_filter(COV, _Echo())
    with pytest.raises(RuntimeError, match="before predict"):
        f.update(0)


FRONT = FeatureSpec.load("vacuum_frontier")
MOVES = ("up", "down", "left", "right")


def _frontier_truth(map_name: str, expert: str, steps: int) -> np.ndarray:
    """The expected frontier bits from the world itself (its positions and its own moves, MapView.moves, not
    the dead reckoning). The target: the first position not yet occupied, breadth-first through the occupied
    ones; kept until occupied or known to be a wall. The way there: breadth-first through every position not
    known to be a wall (known: a move from an occupied position into it was blocked), unknown ones open on
    every side. Ties in the order up, down, left, right."""
    from collections import deque

    env = GridEnv(map_name, expert, seed=1)
    view = MapView.of(env.world.spec)
    free = view.reachable_positions
    delta = []
    for k in range(4):  # the world's displacement of each move
        p = next(p for p in free if view.move(p, k) != p)
        q = view.move(p, k)
        delta.append((q[0] - p[0], q[1] - p[1]))
    visited, walls, goal, rows = {env.world.position}, set(), None, []

    def search(pos, want):
        first, todo = {pos: -1}, deque([pos])
        while todo:
            p = todo.popleft()
            for k in range(4):
                q = (p[0] + delta[k][0], p[1] + delta[k][1])
                if p in visited and view.move(p, k) == p:  # seen blocked (the vacuum stood at p)
                    continue
                if q in first or q in walls:
                    continue
                f = k if first[p] < 0 else first[p]
                if q == want or (want is None and q not in visited):
                    return q, f
                if want is not None or q in visited:
                    first[q] = f
                    todo.append(q)
        return None, None

    for _t in range(steps):
        pos = env.world.position
        found = search(pos, goal) if goal is not None and goal not in visited | walls else (None, None)
        if found[0] is None:
            found = search(pos, None)
        goal = found[0]
        rows.append([int(k == found[1]) for k in range(4)])
        walls |= {(pos[0] + delta[k][0], pos[1] + delta[k][1]) for k in range(4) if view.move(pos, k) == pos}
        env.expert_step()
        visited.add(env.world.position)
    return np.asarray(rows)


def test_the_shipped_frontier_spec_is_the_paper_spec_plus_four_frontier_bits_and_round_trips():
    assert FRONT.feature_names == (*default_spec().feature_names, *(f"frontier_{m}" for m in MOVES))
    assert FRONT.x_cards == (2,) * 12 and FRONT.n_history_columns == 4
    assert [h.output for h in FRONT.history_features] == ["frontier"]
    again = FeatureSpec.from_dict(FRONT.to_dict())
    assert again.history_features == FRONT.history_features and again.feature_names == FRONT.feature_names


@pytest.mark.parametrize("map_name,expert", [("8x8-2", "exp"), ("32x32", "exp"), ("8x8", "rnd"),
                                             ("32x32-2", "zz")])
def test_the_frontier_is_the_way_to_the_nearest_unoccupied_position_on_the_worlds_own_map(map_name, expert):
    """Dead-reckoned from the 8 perception bits, the frontier bits are those computed on the world's map from
    the true positions, on the 1x1 and the 2x2 vacuum, a random walk bumping into walls included; at most one
    bit is set, and none once the explorer has covered an 8x8 map."""
    tr = demonstration_traces(GridEnv, [map_name], expert, FRONT, 400, seed=1)[0]
    want = _frontier_truth(map_name, expert, 400)
    got = tr.x[:, 8:]
    np.testing.assert_array_equal(got, want)
    assert got.sum(axis=1).max() == 1 and 0 < got.mean()
    if map_name == "8x8-2":
        assert not got[-50:].any()  # everything covered: no frontier left


def test_the_frontier_is_where_the_explorer_plans_to_go():
    """The explorer (EXP) plans on the true map, the frontier on the cells the learner has seen; where the
    explorer plans (no dirt in sight, not stopped: its 0.75 action), the frontier points the same way on
    almost every step (they can differ only where the explorer's way crosses walls the learner has not seen)."""
    tr = demonstration_traces(GridEnv, ["32x32"], "exp", FRONT, 600, seed=3)[0]
    planned = np.isclose(tr.oracle_probs.max(axis=1), 0.75)
    assert planned.sum() > 400
    agree = tr.x[planned, 8:].argmax(axis=1) == tr.oracle_probs[planned].argmax(axis=1)
    assert agree.mean() > 0.99


def test_the_frontier_target_is_kept_until_reached_and_a_walled_target_is_replaced():
    """Hand-made steps on an open plane (nothing blocked unless the bits say so): the target stays while the
    vacuum walks away from it, the way to it goes round a wall through cells not yet seen, and once the
    target itself is seen to be a wall the nearest other cell is taken."""
    hist = FRONT.history()
    frontier = hist.trackers[0]
    free, up_wall = [0] * 8, [0, 0, 0, 1, 0, 0, 0, 0]  # up_near without dirt: up is blocked
    assert frontier.row(free) == (1, 0, 0, 0)  # the nearest cell not covered, ties in the moves' order: up
    hist.update(free, ACTIONS.index("down"))
    hist.update(free, ACTIONS.index("down"))
    assert frontier.pos == (0, -2) and frontier.goal == (0, 1)
    assert frontier.row(free) == (1, 0, 0, 0)  # still the first target, not the nearer (0, -3) below
    hist.update(free, ACTIONS.index("up"))
    hist.update(free, ACTIONS.index("up"))
    assert frontier.row(up_wall) == (0, 0, 1, 0)  # up is blocked now: round by the left, through unseen cells
    hist.update(up_wall, ACTIONS.index("up"))  # bumps: the target is a wall
    assert frontier.pos == (0, 0) and (0, 1) in frontier.walls
    hist.update(up_wall, ACTIONS.index("stand"))
    assert frontier.goal == (-1, 0)  # the nearest cell that is not a wall
    hist.reset()
    assert frontier.goal is None and not frontier.blocked and not frontier.walls and frontier.visited == {(0, 0)}

"""The differential-drive demonstrators: explicit stochastic policies whose memory really matters."""

from __future__ import annotations

import collections
import json
import math

import numpy as np
import pytest

from lfo_sim.diffdrive import registry
from lfo_sim.diffdrive.demonstrators import (
    ACTIONS,
    COMMANDS,
    FORWARD,
    TURN_LEFT,
    TURN_RIGHT,
    Demonstrator,
    Patrol,
)
from lfo_sim.diffdrive.episode import run_diffdrive_episode
from lfo_sim.diffdrive.lidar import Lidar, LidarConfig
from lfo_sim.diffdrive.perception import Observation, Odometry, Scan
from lfo_sim.diffdrive.registry import make_demonstrator
from lfo_sim.diffdrive.rooms import load_room, parse_room

MEMORY = ["alternating", "wall_follower", "patrol"]
ALL = MEMORY + ["reactive"]


def _room(marks: dict[tuple[int, int], str] | None = None):
    """A 2 m x 2 m empty room at 0.1 m (interior 0.1 .. 2.1 m); ``marks`` {(col, row-from-top): char}."""
    rows = [list("#" * 22)] + [list("#" + "." * 20 + "#") for _ in range(20)] + [list("#" * 22)]
    rows[10][10] = "S"
    for (c, r), ch in (marks or {}).items():
        rows[r][c] = ch
    return parse_room("resolution: 0.1\n" + "\n".join("".join(r) for r in rows) + "\n", "open")


ROOM = _room()
CLEAN = Lidar(ROOM.segments, LidarConfig(noise_std=0.0, dropout_prob=0.0))


def obs(pose, room=None, t: float = 0.0) -> Observation:
    """A noise-free observation at ``pose`` (scan from the room's geometry, odometry = the pose)."""
    lidar = CLEAN if room is None else Lidar(room.segments, LidarConfig(noise_std=0.0, dropout_prob=0.0))
    ranges = lidar.measure(lidar.true_ranges(pose), np.random.default_rng(0))
    return Observation(Scan(ranges, time=t), Odometry(tuple(pose), (0.0, 0.0), t), t)


BLOCKED = obs((2.1 - 0.3, 1.15, 0.0))  # the wall 0.3 m ahead, both sides about 1 m away
CLEAR = obs((1.0, 1.15, 0.0))  # 1.1 m of free corridor ahead


def best(demo: Demonstrator, o: Observation) -> int:
    return int(np.argmax(demo.distribution(o)))


# --- interface ---------------------------------------------------------------------------------------------
def test_registry_names_params_and_plugins(monkeypatch):
    assert registry.demonstrator_names()[:4] == ALL
    assert type(make_demonstrator("Wall_Follower")).__name__ == "WallFollower"
    with pytest.raises(ValueError, match="unknown demonstrator 'spin'; valid: alternating, wall_follower"):
        make_demonstrator("spin")
    with pytest.raises(ValueError, match="has no parameter.*speed.*its parameters: obstacle_distance"):
        make_demonstrator("alternating", speed=1)
    with pytest.raises(ValueError, match="corners_per_side must be an integer >= 1"):
        make_demonstrator("wall_follower", corners_per_side=0)
    with pytest.raises(ValueError, match="jitter must be in"):
        make_demonstrator("reactive", jitter=2)

    class Mine(Patrol):
        name = "mine"

    monkeypatch.setattr(registry, "DEMONSTRATORS", dict(registry.DEMONSTRATORS))
    registry.register_demonstrator("Mine", Mine)
    assert isinstance(make_demonstrator("MINE"), Mine)
    with pytest.raises(ValueError, match="already registered"):
        registry.register_demonstrator("mine", Patrol)
    with pytest.raises(TypeError):
        registry.register_demonstrator("x", dict)  # type: ignore[arg-type]


def test_actions_and_canonical_commands():
    assert ACTIONS == ("forward", "turn_left", "turn_right", "stop")
    assert COMMANDS == ((0.2, 0.0), (0.0, 1.5), (0.0, -1.5), (0.0, 0.0))


@pytest.mark.parametrize("name", ALL)
def test_states_are_json_and_distributions_are_jittered_probabilities(name):
    rec = run_diffdrive_episode("twoboxes-5x5", make_demonstrator(name, seed=3), seconds=30.0, seed=1)
    json.loads(json.dumps(rec.states))
    assert rec.probs.shape == (len(rec.actions), 4)
    np.testing.assert_allclose(rec.probs.sum(axis=1), 1.0)
    np.testing.assert_allclose(np.sort(rec.probs, axis=1)[:, ::-1][:, :2], [[0.95, 0.05 / 3]] * len(rec.probs))
    taken = rec.probs[np.arange(len(rec.actions)), rec.actions]
    assert 0.85 < (taken == 0.95).mean() < 1.0  # the jitter really picks other actions, rarely
    np.testing.assert_array_equal(rec.commands, np.array(COMMANDS)[rec.actions])
    if name == "reactive":
        assert all(s == {} for s in rec.states)


def test_act_draws_exactly_one_random_number():
    d = make_demonstrator("alternating", seed=9)
    d.reset(ROOM)
    ref = np.random.default_rng([9, 0])
    for o in (BLOCKED, CLEAR, BLOCKED):
        d.act(o)
        ref.random()
    assert d.rng.random() == ref.random()


# --- the memory matters ------------------------------------------------------------------------------------
def _turn_left_to(d: Demonstrator, degrees: float, step: float = 20.0, start: float = 0.0) -> list[int]:
    """Feed ``d`` clear observations turning left by ``step`` per tick from ``start`` up to ``degrees``
    (odometry headings); its intended actions."""
    out, h = [], start
    while h < degrees:
        h = min(h + step, degrees)
        o = obs((1.0, 1.15, math.radians(h)))
        out.append(best(d, o))
        d.update(o, TURN_LEFT)
    return out


def test_alternating_same_scan_different_turn_depending_on_state():
    d = make_demonstrator("alternating", jitter=0.0)
    d.reset(ROOM)
    assert best(d, BLOCKED) == TURN_LEFT
    d.update(BLOCKED, TURN_LEFT)
    st = d.state()
    assert {k: st[k] for k in ("next_side", "turning", "turned", "last_heading", "turns")} == {
        "next_side": "right", "turning": "left", "turned": 0.0, "last_heading": 0.0, "turns": 1}
    assert 90.0 <= st["target"] <= 270.0  # a new heading 90..180 degrees off the obstacle, reached turning left
    assert best(d, obs((2.1 - 0.5, 1.15, 0.0))) == TURN_LEFT  # within the hysteresis band: keeps turning
    _turn_left_to(d, st["target"] + 1.0)
    assert d.state()["turning"] is None
    assert best(d, obs((2.1 - 0.5, 1.15, 0.0))) == FORWARD  # the same scan, not turning: goes on
    assert best(d, BLOCKED) == TURN_RIGHT  # the very same scan as the first onset: the other way


def test_alternating_turns_to_its_drawn_heading_by_accumulated_odometry():
    d = make_demonstrator("alternating", jitter=0.0, seed=3)
    d.reset(ROOM)
    d.update(BLOCKED, TURN_LEFT)
    target = d.state()["target"]
    acts = _turn_left_to(d, target + 30.0, step=10.0)
    n_turning = sum(1 for a in acts if a == TURN_LEFT)
    assert acts[:n_turning] == [TURN_LEFT] * n_turning and acts[n_turning] == FORWARD  # ends once, at the target
    assert n_turning * 10.0 < target + 10.0 and (n_turning + 1) * 10.0 >= target
    # The turned angle accumulates past 180 degrees (a wrapped heading difference never would).
    d2 = make_demonstrator("alternating", jitter=0.0, turn_min_deg=180.0, turn_max_deg=180.0)
    d2.reset(ROOM)
    d2.update(BLOCKED, TURN_LEFT)
    assert d2.state()["target"] == 180.0
    assert set(_turn_left_to(d2, 170.0, step=10.0)) == {TURN_LEFT}
    assert d2.state()["turned"] == pytest.approx(170.0)
    assert _turn_left_to(d2, 190.0, step=20.0, start=170.0) == [FORWARD]  # 170 -> 190: turned 190 >= 180


def test_alternating_new_heading_is_drawn_from_free_bearings_whatever_the_side():
    left = make_demonstrator("alternating", jitter=0.0, seed=11)
    right = make_demonstrator("alternating", jitter=0.0, seed=11, first_side="right")
    for d in (left, right):
        d.reset(ROOM)
        d.update(BLOCKED, d.intended(BLOCKED))
    # The same draw gives the same new heading: reached by turning left by a, or right by 360 - a.
    assert left.state()["target"] + right.state()["target"] == pytest.approx(360.0)


def test_alternating_turn_side_is_not_given_away_by_the_room():
    """Over every room, the memoryless "turn toward the more open side" rule is near chance at turn onsets."""
    from lfo_sim.diffdrive.perception import sector_openness
    from lfo_sim.diffdrive.rooms import room_names

    hits = total = 0
    for room in room_names():
        rec = run_diffdrive_episode(room, make_demonstrator("alternating", seed=2), seconds=300.0, seed=2)
        for i, side in _onsets(rec):
            sc = Scan(rec.ranges[rec.cmd_scan[i]])
            guess = "left" if sector_openness(sc, 30.0, 150.0) >= sector_openness(sc, -150.0, -30.0) else "right"
            hits += guess == side
            total += 1
    assert total >= 100
    assert 0.35 <= hits / total <= 0.65, hits / total  # neither the rule nor its opposite beats chance by much


def _onsets(rec):
    """(command index, side) of every turn onset of an ``alternating`` episode."""
    out = []
    for i in range(len(rec.states) - 1):
        if rec.states[i]["turning"] is None and rec.states[i + 1]["turning"] is not None:
            out.append((i, rec.states[i + 1]["turning"]))
    return out


def _key(ranges: np.ndarray, sectors: int = 8, bins: tuple = (0.4, 0.8, 1.5)) -> tuple:
    """A discretised scan: nearest valid return in equal sectors (the first centred ahead), binned."""
    r = np.where(ranges < 0.12, np.nan, np.minimum(ranges, 3.5))
    m = np.nanmin(np.roll(r, 180 // sectors).reshape(sectors, -1), axis=1)
    return tuple(np.digitize(m, bins).tolist())


def _memoryless_accuracy(rec, steps=None, **key) -> float:
    """In-sample accuracy of the best predictor of the Oracle's action from the discretised scan alone."""
    steps = range(len(rec.actions)) if steps is None else steps
    by: dict[tuple, collections.Counter] = collections.defaultdict(collections.Counter)
    for i in steps:
        by[_key(rec.ranges[rec.cmd_scan[i]], **key)][int(np.argmax(rec.probs[i]))] += 1
    return sum(c.most_common(1)[0][1] for c in by.values()) / sum(sum(c.values()) for c in by.values())


@pytest.mark.parametrize("room", ["box-3x3", "lwall-6x6"])
def test_alternating_turns_alternate_and_are_not_predictable_from_the_scan(room):
    rec = run_diffdrive_episode(room, make_demonstrator("alternating", seed=2), seconds=300.0, seed=2)
    onsets = _onsets(rec)
    sides = [s for _, s in onsets]
    assert len(sides) >= 20 and set(sides) == {"left", "right"}
    assert all(a != b for a, b in zip(sides, sides[1:]))  # strictly alternating
    for i, side in onsets:  # the onset action is the side's turn (up to jitter)
        assert int(np.argmax(rec.probs[i])) == (TURN_LEFT if side == "left" else TURN_RIGHT)
    # At onsets the same discretised scan (front/left/back/right) is met turning both ways.
    keys: dict[tuple, set] = collections.defaultdict(set)
    for i, side in onsets:
        keys[_key(rec.ranges[rec.cmd_scan[i]], 4, (0.4, 1.0))].add(side)
    assert any(len(v) == 2 for v in keys.values())
    assert _memoryless_accuracy(rec, [i for i, _ in onsets], sectors=4, bins=(0.4, 1.0)) < 1.0


def test_wall_follower_same_scan_different_action_depending_on_side():
    d = make_demonstrator("wall_follower", corners_per_side=1, jitter=0.0)
    d.reset(ROOM)
    assert best(d, BLOCKED) == TURN_RIGHT  # a corner with the wall on the left: turn away, to the right
    d.update(BLOCKED, TURN_RIGHT)
    assert d.state()["corners"] == 1 and d.state()["cornering"]
    d.update(CLEAR, FORWARD)  # the corner ends: N = 1 corner done, change side
    assert d.state()["side"] == "right" and d.state()["corners"] == 0
    assert best(d, BLOCKED) == TURN_LEFT
    near_left = obs((1.0, 2.1 - 0.2, 0.0))  # a wall 0.2 m to the left
    left = make_demonstrator("wall_follower", jitter=0.0)
    right = make_demonstrator("wall_follower", side="right", jitter=0.0)
    left.reset(ROOM)
    right.reset(ROOM)
    assert best(left, near_left) == TURN_RIGHT and best(right, near_left) == FORWARD


@pytest.mark.parametrize("room", ["box-3x3", "hall-6x4"])
def test_wall_follower_switches_side_after_n_corners_and_needs_memory(room):
    rec = run_diffdrive_episode(room, make_demonstrator("wall_follower", seed=4), seconds=300.0, seed=4)
    switches = 0
    for a, b in zip(rec.states, rec.states[1:]):
        if a["side"] != b["side"]:
            switches += 1
            assert a["corners"] == 3 and a["cornering"] and b["corners"] == 0
        assert b["corners"] <= 3
    assert switches >= 3 and {s["side"] for s in rec.states} == {"left", "right"}
    reactive = run_diffdrive_episode(room, make_demonstrator("reactive", seed=4), seconds=300.0, seed=4)
    assert _memoryless_accuracy(rec) < _memoryless_accuracy(reactive) - 0.1


def test_patrol_same_scan_and_pose_different_action_depending_on_next_waypoint():
    room = _room({(3, 3): "1", (18, 18): "2"})  # 1 up-left of the start, 2 down-right
    p = make_demonstrator("patrol", jitter=0.0)
    p.reset(room)
    here = obs((1.05, 1.15, 0.0), room)
    assert p.state() == {"next": 1, "laps": 0} and best(p, here) == TURN_LEFT
    x1, y1 = room.waypoints[0]
    p.update(obs((x1 + 0.05, y1, 0.0), room), FORWARD)  # within reach of 1: heads for 2
    assert p.state() == {"next": 2, "laps": 0} and best(p, here) == TURN_RIGHT
    p.update(obs((room.waypoints[1][0], room.waypoints[1][1], 0.0), room), FORWARD)
    assert p.state() == {"next": 1, "laps": 1}
    with pytest.raises(ValueError, match="has no patrol waypoints"):
        make_demonstrator("patrol").reset(ROOM)


@pytest.mark.parametrize("room", ["box-3x3", "hall-6x4"])
def test_patrol_visits_the_waypoints_in_order(room):
    spec = load_room(room)
    rec = run_diffdrive_episode(spec, make_demonstrator("patrol", seed=5), seconds=240.0, seed=5)
    n = len(spec.waypoints)
    seq = [s["next"] for s in rec.states]
    changes = [(i, a, b) for i, (a, b) in enumerate(zip(seq, seq[1:])) if a != b]
    assert len(changes) >= n + 1 and rec.states[-1]["laps"] >= 1
    for i, a, b in changes:
        assert b == a % n + 1  # in the fixed order, wrapping around
        x, y, _ = rec.odom_pose[rec.cmd_odom[i]]
        wx, wy = spec.waypoints[a - 1]
        assert math.hypot(wx - x, wy - y) < 0.15  # advanced only on reaching it
    assert rec.bumps == 0


def test_reactive_has_no_memory():
    d = make_demonstrator("reactive", jitter=0.0)
    assert not d.MEMORY and all(registry.demonstrator_class(n).MEMORY for n in MEMORY)
    d.reset(ROOM)
    first = {k: d.distribution(o).tolist() for k, o in (("b", BLOCKED), ("c", CLEAR))}
    rng = np.random.default_rng(0)
    for _ in range(50):  # any history leaves the policy unchanged
        o = BLOCKED if rng.random() < 0.5 else CLEAR
        d.update(o, int(rng.integers(4)))
        assert d.state() == {}
    assert {k: d.distribution(o).tolist() for k, o in (("b", BLOCKED), ("c", CLEAR))} == first
    assert best(d, CLEAR) == FORWARD and best(d, BLOCKED) in (TURN_LEFT, TURN_RIGHT)

"""World dynamics and perception, on hand-made maps and against a naive reference on the paper's maps."""

from __future__ import annotations

import time

import numpy as np
import pytest

from lfo_msgs_py.codecs import scan_features
from lfo_msgs_py.contract import ACTION_DELTAS, DOWN, LEFT, RIGHT, STAND, UP
from lfo_sim.maps import MapSpec, load_map, map_names, parse_map
from lfo_sim.world import MapView, Perception, World


def world(text: str) -> World:
    return World(parse_map(text, "t"))


def naive_perception(spec: MapSpec, pos, dirt) -> tuple[tuple[int, ...], tuple[bool, ...]]:
    """Walk each band cell by cell: the first band with an obstacle/wall or dirt decides, obstacle first."""
    x, y = pos
    s = spec.vacuum_size
    dists, seen = [], []
    for dx, dy in ((1, 0), (0, 1), (-1, 0), (0, -1)):
        k = 1
        while True:
            if dx:
                cx = x + s - 1 + k if dx > 0 else x - k
                band = [(cx, y + j) for j in range(s)]
            else:
                cy = y + s - 1 + k if dy > 0 else y - k
                band = [(x + i, cy) for i in range(s)]
            wall = any(not (0 <= a < spec.width and 0 <= b < spec.height) or spec.obstacle[a, b] for a, b in band)
            if wall or any(c in dirt for c in band):
                dists.append(k)
                seen.append(not wall)
                break
            k += 1
    return tuple(dists), tuple(seen)


def test_actions_move_in_ros_frame():
    w = world("#####\n#...#\n#.V.#\n#...#\n#####\n")
    assert w.position == (1, 1)
    for a, want in ((UP, (1, 2)), (DOWN, (1, 1)), (LEFT, (0, 1)), (RIGHT, (1, 1)), (STAND, (1, 1))):
        r = w.step(a)
        assert w.position == want
        assert r.moved == (a != STAND)
    assert ACTION_DELTAS[UP] == (0, 1)


def test_blocked_moves_leave_vacuum_in_place():
    w = world("#####\n#V#.#\n#...#\n#####\n")  # start (0, 1), obstacle right of it, wall above and left
    for a in (UP, LEFT, RIGHT):
        r = w.step(a)
        assert (r.moved, r.cleaned, w.position) == (False, 0, (0, 1))
    assert w.step(DOWN).moved and w.position == (0, 0)
    assert not w.step(DOWN).moved


def test_invalid_action_rejected():
    w = world("###\n#V#\n###\n")
    for bad in (5, -1, 1.5, None):
        with pytest.raises(ValueError):
            w.step(bad)


def test_cleaning_and_reset():
    w = world("######\n#V**.#\n######\n")
    assert w.dirt == {(1, 0), (2, 0)} and w.dirt_total == 2
    assert w.step(RIGHT) == (True, 1)
    assert w.dirt == {(2, 0)}
    assert w.step(STAND) == (False, 0)
    assert w.step(RIGHT).cleaned == 1 and not w.dirt
    w.reset()
    assert w.position == (0, 0) and len(w.dirt) == 2


def test_two_by_two_cleans_every_covered_cell():
    w = world("######\n#VV*.#\n#VV*.#\n#....#\n######\n")
    assert w.spec.vacuum_size == 2 and w.position == (0, 1)
    assert w.step(RIGHT) == (True, 2)
    assert not w.dirt
    assert w.centre == (2.0, 2.0)


def test_perception_one_by_one():
    #  y=3  ######### (wall)
    #  y=2  #..*....#
    #  y=1  #V..#*..#      vacuum (0,1): the dirt on its row is hidden by the obstacle at x=3
    #  y=0  #.......#
    w = world("#########\n#..*....#\n#V..#*..#\n#.......#\n#########\n")
    p = w.perceive()
    # right: obstacle at x=3 -> 3 cells; up: (0,2) free, wall at y=3 -> 2; left: wall -> 1; down: (0,0), wall -> 2
    assert p == Perception((3, 2, 1, 2), (False, False, False, False))
    w.step(UP)  # (0, 2): dirt at (2, 2) two cells right
    assert w.perceive() == Perception((2, 1, 1, 3), (True, False, False, False))
    assert w.perceive().features == (1, 0, 0, 1, 0, 1, 0, 0)


def test_dirt_hidden_behind_obstacle_and_wall_distance_of_far_dirt():
    w = world("#######\n#V#.*.#\n#######\n")
    assert w.perceive() == Perception((1, 1, 1, 1), (False, False, False, False))
    w2 = world("#######\n#V..*.#\n#######\n")
    assert w2.perceive().distances[0] == 3 and w2.perceive().dirt == (True, False, False, False)


def test_two_by_two_band_perception():
    # 2x2 vacuum at (0, 1) covering rows 1..2. Right band = columns x=2.. rows 1..2.
    text = ("#########\n"
            "#.......#\n"   # y=3: above the band
            "#VV..*..#\n"   # y=2: dirt at (4, 2): in the band, 3 columns away
            "#VV.....#\n"   # y=1
            "#......##\n"   # y=0: obstacle at (7, 0): outside the band
            "#########\n")
    w = world(text)
    p = w.perceive()
    assert p.distances == (3, 2, 1, 2) and p.dirt == (True, False, False, False)
    # a band holding both dirt and obstacle reads as obstacle (the vacuum cannot enter it)
    w3 = world("########\n#VV.*..#\n#VV.#..#\n########\n")
    assert w3.perceive().distances[0] == 2 and w3.perceive().dirt[0] is False
    # dirt only half in the band is still seen; the range_max of the map
    w4 = world("#######\n#.....#\n#VV...#\n#VV..*#\n#######\n")
    assert w4.perceive().distances[0] == 3 and w4.perceive().dirt[0]
    assert w4.range_max == 4


def test_features_agree_with_codec():
    for name in map_names()[:7]:
        w = World(load_map(name))
        rng = np.random.default_rng(3)
        for _ in range(300):
            p = w.perceive()
            assert p.features == scan_features([float(d) for d in p.distances], [1.0 if d else 0.0 for d in p.dirt])
            assert Perception.from_scan([float(d) for d in p.distances], [float(d) for d in p.dirt]) == p
            w.step(int(rng.integers(5)))


@pytest.mark.parametrize("name", ["8x8", "8x8-4", "32x32", "32x32-2"])
def test_perception_matches_naive_reference_everywhere(name):
    spec = load_map(name)
    view = MapView.of(spec)
    w = World(spec)
    for pos in view.free_positions:
        w._pos = pos  # white-box: place the vacuum anywhere (dirt kept as at start)
        w._pcache.clear()
        want = naive_perception(spec, pos, spec.dirt)
        got = w.perceive()
        assert (got.distances, got.dirt) == want, pos
        assert max(got.distances) <= w.range_max


def test_free_and_reachable_positions():
    # 2x2 vacuum: the right room (x=4..5) is closed off by a wall column at x=3
    w = world("########\n#VV.#..#\n#VV.#..#\n#...#..#\n########\n")
    free = w.free_positions()
    assert (4, 0) in free and (4, 1) in free and (3, 0) not in free and (2, 1) not in free
    assert w.reachable_positions() == {(0, 0), (1, 0), (0, 1), (1, 1)}
    assert w.view.reachable_from((4, 0)) == {(4, 0), (4, 1)}
    rows = w.occupied_rows_bottom_up()
    assert len(rows) == 3 and all(len(r) == 6 for r in rows)
    assert [r[3] for r in rows] == [True, True, True] and not rows[0][0]


def test_occupancy_rows_match_obstacle_array():
    spec = load_map("32x32")
    rows = World(spec).occupied_rows_bottom_up()
    assert np.array_equal(np.array(rows), spec.obstacle.T)


def test_observation_carries_view_and_position():
    w = World(load_map("8x8"))
    obs = w.observation()
    assert obs.position == w.position and obs.view is MapView.of(w.spec) and obs.perception == w.perceive()
    assert obs.view.move(obs.position, UP) == obs.position  # start is the top-left corner


def test_deterministic_and_fast():
    spec = load_map("32x32")
    acts = np.random.default_rng(0).integers(0, 5, 20000).tolist()

    def run():
        w = World(spec)
        trail = []
        for a in acts:
            trail.append((w.position, w.perceive()))
            w.step(a)
        return trail

    t0 = time.perf_counter()
    first = run()
    rate = len(acts) / (time.perf_counter() - t0)
    assert run() == first
    assert rate > 20_000, f"world core runs {rate:.0f} steps/s"

"""The differential-drive world: rooms, kinematics, collisions, ray casting, sensor rates and determinism."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lfo_sim.diffdrive.episode import run_diffdrive_episode
from lfo_sim.diffdrive.geometry import clearance
from lfo_sim.diffdrive.kinematics import RobotConfig, integrate, move
from lfo_sim.diffdrive.lidar import Lidar, LidarConfig
from lfo_sim.diffdrive.rooms import (
    ROOM_PATH_ENV,
    RoomError,
    builtin_room_names,
    format_room,
    load_room,
    parse_room,
    room_names,
)
from lfo_sim.diffdrive.world import DiffDriveWorld, OdomNoise, Rates

OPEN = "resolution: 0.1\n" + "#" * 22 + "\n" + "".join("#" + "." * 20 + "#\n" for _ in range(9)) + \
       "#.........S..........#\n".replace("#.........S..........#", "#" + "." * 9 + "S" + "." * 10 + "#") + \
       "".join("#" + "." * 20 + "#\n" for _ in range(10)) + "#" * 22 + "\n"
ROBOT = RobotConfig()


def open_room(heading: float = 0.0):
    """A 2 m x 2 m empty room (interior 0.1 .. 2.1 m), start at (1.05, 1.15)."""
    return parse_room(OPEN.replace("resolution: 0.1\n", f"resolution: 0.1\nheading: {heading}\n"), "open")


# --- rooms -------------------------------------------------------------------------------------------------
def test_builtin_rooms_are_sized_furnished_and_patrollable():
    names = builtin_room_names()
    assert len(names) >= 4
    for name in names:
        spec = load_room(name)
        w, h = spec.size_m
        interior = (w - 2 * spec.resolution, h - 2 * spec.resolution)
        assert 3.0 <= min(interior) and max(interior) <= 6.0, (name, interior)
        assert spec.occupied[1:-1, 1:-1].any(), f"{name} has no obstacle"
        assert len(spec.waypoints) >= 3
        assert clearance(spec.start[:2], spec.segments) >= ROBOT.radius
        assert parse_room(format_room(spec), name) == spec


def test_room_lookup_path_env_and_explicit_file(tmp_path, monkeypatch):
    text = format_room(open_room())
    (tmp_path / "mine.txt").write_text(text)
    (tmp_path / "box-3x3.txt").write_text(text)  # overrides a built-in name
    monkeypatch.setenv(ROOM_PATH_ENV, str(tmp_path))
    assert "mine" in room_names()
    assert load_room("mine").shape == (22, 22)
    assert load_room("box-3x3").shape == (22, 22)
    assert load_room(str(tmp_path / "mine.txt")).source == str(tmp_path / "mine.txt")
    with pytest.raises(RoomError, match="unknown room 'nope'.*valid names: .*mine"):
        load_room("nope")
    monkeypatch.delenv(ROOM_PATH_ENV)
    assert load_room("box-3x3").shape == (32, 32)


@pytest.mark.parametrize("text, message", [
    ("resolution: 0.1\n#####\n#S.x#\n#####\n", r"<room t>:3:4: unknown character 'x'"),
    ("resolution: 0.1\n#####\n#S...\n#####\n", r":3:5: missing border"),
    ("resolution: 0.1\n#####\n#...#\n#####\n", "no start"),
    ("#####\n#S..#\n#####\n", "missing header 'resolution"),
    ("resolution: -1\n#####\n#S..#\n#####\n", "resolution must be > 0"),
    ("resolution: 0.1\ncolour: red\n#####\n#S..#\n#####\n", ":2:1: unknown header key 'colour'"),
    ("resolution: 0.1\n#####\n#S.2#\n#####\n", "1 is missing"),
    ("resolution: 0.1\n#####\n#S..#\n#####\n", "does not fit"),  # 0.1 m cells: the disc touches the walls
    ("resolution: 0.1\n#####\n#S..\n#####\n", "ragged rows"),
])
def test_bad_rooms_give_one_line_errors(text, message):
    with pytest.raises(RoomError, match=message) as exc:
        parse_room(text, "t")
    assert "\n" not in str(exc.value)


def test_unreadable_room_file_is_a_room_error(tmp_path):
    with pytest.raises(RoomError, match="no such room file"):
        load_room(str(tmp_path / "missing.txt"))


def test_patrol_legs_are_checked_at_load():
    rows = ["#" * 22] + ["#" + "." * 20 + "#"] * 20 + ["#" * 22]
    rows[10] = "#..1......###.....2.#"[:21] + "#"
    rows[11] = "#.........###.......#"[:21] + "#"
    rows[15] = "#....S...............#"[:21] + "#"
    with pytest.raises(RoomError, match="patrol leg waypoint 1 -> waypoint 2"):
        parse_room("resolution: 0.1\n" + "\n".join(rows) + "\n", "t")


# --- kinematics --------------------------------------------------------------------------------------------
def test_straight_line_turn_in_place_and_arc_reach_known_poses():
    x, y, th = integrate((1.0, 2.0, 0.0), 0.2, 0.0, 1.0)
    assert (x, y, th) == pytest.approx((1.2, 2.0, 0.0))
    assert integrate((1.0, 2.0, math.pi / 2), 0.1, 0.0, 2.0) == pytest.approx((1.0, 2.2, math.pi / 2))
    assert integrate((1.0, 2.0, 0.0), 0.0, 1.5, 1.0) == pytest.approx((1.0, 2.0, 1.5))
    # Quarter circle of radius v / w = 0.4 m counter-clockwise from the origin heading +x: ends at (0.4, 0.4).
    v, w = 0.2, 0.5
    pose = (0.0, 0.0, 0.0)
    ticks = 100
    for _ in range(ticks):
        pose = integrate(pose, v, w, (math.pi / 2 / w) / ticks)
    assert pose == pytest.approx((0.4, 0.4, math.pi / 2), abs=1e-9)
    # A full circle at 20 Hz comes back to the start (exact arcs: no drift from the time slicing).
    pose = (1.0, 1.0, 0.3)
    for _ in range(int(round(2 * math.pi / 0.5 * 20))):
        pose = integrate(pose, 0.2, 2 * math.pi / (round(2 * math.pi / 0.5 * 20) / 20), 0.05)
    assert pose == pytest.approx((1.0, 1.0, 0.3), abs=1e-9)


def test_commands_are_saturated_at_the_turtlebot_limits():
    assert ROBOT.clip(1.0, -9.0) == (0.22, -2.84)
    assert ROBOT.clip(float("nan"), float("inf")) == (0.0, 0.0)
    world = DiffDriveWorld(open_room())
    x0 = world.pose[0]
    world.step(5.0, 0.0, 1.0)
    assert world.pose[0] - x0 == pytest.approx(0.22)


def test_world_pose_follows_commands_at_the_base_tick():
    world = DiffDriveWorld(open_room())
    x0, y0, _ = world.pose
    for _ in range(20):
        world.step(0.2, 0.0, 0.05)
    assert world.pose == pytest.approx((x0 + 0.2, y0, 0.0))
    for _ in range(20):
        world.step(0.0, 1.5, 0.05)
    assert world.pose == pytest.approx((x0 + 0.2, y0, 1.5))
    assert world.bumps == 0


# --- collisions --------------------------------------------------------------------------------------------
def test_driving_into_a_wall_stops_at_contact_and_counts_a_bump():
    world = DiffDriveWorld(open_room())  # facing +x, the wall at x = 2.1
    bumps = []
    for _ in range(200):
        bumps.append(world.step(0.2, 0.0, 0.05).bumped)
    assert world.bumps == sum(bumps) > 0
    first = bumps.index(True)
    assert all(bumps[first:])  # pushing on keeps bumping, never passes
    assert world.pose[0] == pytest.approx(2.1 - ROBOT.radius, abs=1e-6)
    assert world.clearance() >= ROBOT.radius
    m = world.step(0.0, 1.5, 0.05)  # rotation in place never collides
    assert not m.bumped and m.pose[2] == pytest.approx(0.075)


@pytest.mark.parametrize("room", builtin_room_names())
def test_no_penetration_over_a_long_random_run(room):
    spec = load_room(room)
    world = DiffDriveWorld(spec)
    rng = np.random.default_rng(7)
    worst = math.inf
    for k in range(4000):
        if k % 10 == 0:
            v = float(rng.choice([0.22, 0.22, 0.1, -0.22, 0.0]))
            w = float(rng.uniform(-2.84, 2.84)) * float(rng.random() < 0.5)
        world.step(v, w, 0.05)
        worst = min(worst, world.clearance())
        assert world.clearance() >= ROBOT.radius - 1e-9, (k, world.pose)
    assert world.bumps > 0
    assert worst < ROBOT.radius + 1e-3  # it really was at contact


def test_move_from_contact_is_a_bump_without_motion():
    spec = open_room()
    pose = (2.1 - ROBOT.radius, 1.15, 0.0)
    m = move(pose, 0.2, 0.0, 0.05, spec.segments, ROBOT.radius)
    assert m.bumped and m.pose[0] == pytest.approx(pose[0], abs=1e-6) and m.v == pytest.approx(0.0, abs=1e-4)
    back = move(pose, -0.2, 0.0, 0.05, spec.segments, ROBOT.radius)
    assert not back.bumped and back.pose[0] == pytest.approx(pose[0] - 0.01)


# --- ray casting -------------------------------------------------------------------------------------------
def brute_force_range(spec, x: float, y: float, angle: float) -> float:
    """Slow reference: walk the occupancy grid cell by cell along one beam (Amanatides-Woo), exact to rounding."""
    res, occ = spec.resolution, spec.occupied
    dx, dy = math.cos(angle), math.sin(angle)
    i, j = int(x // res), int(y // res)
    si, sj = (1 if dx > 0 else -1), (1 if dy > 0 else -1)
    tx = ((i + (dx > 0)) * res - x) / dx if abs(dx) > 1e-15 else math.inf
    ty = ((j + (dy > 0)) * res - y) / dy if abs(dy) > 1e-15 else math.inf
    ddx = res / abs(dx) if abs(dx) > 1e-15 else math.inf
    ddy = res / abs(dy) if abs(dy) > 1e-15 else math.inf
    while True:
        if tx < ty:
            i, t, tx = i + si, tx, tx + ddx
        else:
            j, t, ty = j + sj, ty, ty + ddy
        if occ[i, j]:
            return t


@pytest.mark.parametrize("room", builtin_room_names())
def test_ray_casting_matches_a_per_beam_brute_force(room):
    spec = load_room(room)
    lidar = Lidar(spec.segments)
    rng = np.random.default_rng(11)
    w, h = spec.size_m
    done = 0
    while done < 6:
        x, y = rng.uniform(0, w), rng.uniform(0, h)
        if clearance((x, y), spec.segments) < ROBOT.radius or spec.occupied[int(x // spec.resolution),
                                                                             int(y // spec.resolution)]:
            continue
        th = rng.uniform(-math.pi, math.pi)
        fast = lidar.true_ranges((x, y, th))
        slow = np.array([brute_force_range(spec, x, y, th + a) for a in lidar.config.angles])
        np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-9)
        done += 1


def test_scan_readings_follow_the_documented_conventions():
    spec = load_room("lwall-6x6")
    cfg = LidarConfig(noise_std=0.01, dropout_prob=0.05)
    lidar = Lidar(spec.segments, cfg)
    pose = (0.5, 5.7, -0.3)
    true = lidar.true_ranges(pose)
    rng = np.random.default_rng(0)
    scans = np.array([lidar.scan(pose, rng) for _ in range(200)])
    assert scans.dtype == np.float32 and scans.shape == (200, 360)
    far = true > cfg.range_max + 0.1
    assert far.any() and (np.isinf(scans[:, far]) | (scans[:, far] == 0.0)).all()  # no return -> inf
    assert np.isinf(scans[:, far]).mean() > 0.9  # ... unless dropped out (0.0, as on every beam)
    dropped = scans == 0.0
    assert 0.03 < dropped[:, ~far].mean() < 0.07  # dropouts read 0.0, at the configured rate
    ok = np.isfinite(scans) & ~dropped
    err = scans[ok] - np.broadcast_to(true, scans.shape)[ok]
    assert abs(err.mean()) < 0.002 and 0.008 < err.std() < 0.012
    assert (scans[ok] >= cfg.range_min).all() and (scans[ok] <= cfg.range_max).all()
    clean = Lidar(spec.segments, LidarConfig(noise_std=0.0, dropout_prob=0.0))
    near = clean.scan((0.1 + 0.11, 3.0, math.pi), rng)  # facing the wall 0.11 m away: too close
    assert near[0] == 0.0
    assert cfg.angle_min == 0.0 and cfg.angle_increment == pytest.approx(2 * math.pi / 360)
    assert cfg.angle_max == pytest.approx(2 * math.pi * 359 / 360)


# --- episodes: rates and determinism -----------------------------------------------------------------------
def test_sensor_and_command_rates():
    rec = run_diffdrive_episode("box-3x3", "alternating", seconds=10.0, seed=1)
    assert rec.ticks == 200 and rec.dt == 0.05
    assert len(rec.scan_tick) == 50 and len(rec.odom_tick) == 200 and len(rec.cmd_tick) == 100
    np.testing.assert_allclose(np.diff(rec.scan_time), 0.2)
    np.testing.assert_allclose(np.diff(rec.odom_time), 0.05)
    np.testing.assert_allclose(np.diff(rec.cmd_time), 0.1)
    assert rec.ranges.shape == (50, 360) and rec.ranges.dtype == np.float32
    # Each decision used the latest scan and odometry at or before it.
    assert (rec.scan_tick[rec.cmd_scan] <= rec.cmd_tick).all()
    assert (rec.cmd_tick - rec.scan_tick[rec.cmd_scan] < 4).all()
    assert (rec.odom_tick[rec.cmd_odom] == rec.cmd_tick).all()
    # Commands are the canonical Twist of the action; odometry without noise is the true state.
    np.testing.assert_array_equal(rec.odom_pose, rec.pose)
    np.testing.assert_allclose(rec.probs.sum(axis=1), 1.0)
    json.dumps(rec.to_dict())
    with pytest.raises(ValueError, match="tick_hz"):
        Rates(scan_hz=3.0)


def _assert_same(a, b):
    for k, v in a.__dict__.items():
        w = b.__dict__[k]
        if isinstance(v, np.ndarray):
            np.testing.assert_array_equal(v, w, err_msg=k)
        else:
            assert v == w, k


def test_same_seed_same_records_different_seed_different_noise():
    a = run_diffdrive_episode("nook-4x3", "wall_follower", seconds=20.0, seed=5)
    b = run_diffdrive_episode("nook-4x3", "wall_follower", seconds=20.0, seed=5)
    _assert_same(a, b)
    c = run_diffdrive_episode("nook-4x3", "wall_follower", seconds=20.0, seed=6)
    assert not np.array_equal(a.ranges[0], c.ranges[0])  # same pose at t=0, other noise
    np.testing.assert_array_equal(a.pose[0], c.pose[0])
    # Odometry noise is seeded too, on its own stream: the lidar readings do not move.
    n1 = run_diffdrive_episode("nook-4x3", "reactive", ticks=40, seed=5, odom_noise=OdomNoise(xy_std=0.01))
    n2 = run_diffdrive_episode("nook-4x3", "reactive", ticks=40, seed=5, odom_noise=OdomNoise(xy_std=0.01))
    n0 = run_diffdrive_episode("nook-4x3", "reactive", ticks=40, seed=5)
    np.testing.assert_array_equal(n1.odom_pose, n2.odom_pose)
    assert not np.array_equal(n1.odom_pose, n1.pose)
    np.testing.assert_array_equal(n1.ranges[0], n0.ranges[0])


def test_development_rooms_are_valid_seeded_never_builtin_and_drivable(tmp_path):
    """Development rooms (for choosing the robot world's configuration) load back from their files, repeat
    with their seed, differ from every built-in room and from each other, and a demonstrator runs in them."""
    from lfo_sim.diffdrive.devrooms import development_rooms, write_room
    from lfo_sim.diffdrive.rooms import read_room_file

    rooms = development_rooms(6, seed=0)
    assert [r.name for r in rooms] == [f"dev-{k}" for k in range(6)]
    assert development_rooms(6, seed=0) == rooms and development_rooms(6, seed=1) != rooms
    builtins = [load_room(n) for n in builtin_room_names()]
    assert not any(r.occupied.shape == b.occupied.shape and (r.occupied == b.occupied).all()
                   for r in rooms for b in builtins)
    assert len({r.occupied.tobytes() for r in rooms}) == 6
    assert any(r.occupied[1:-1, 1:-1].any() for r in rooms)  # some are furnished
    for r in rooms:
        assert len(r.waypoint_cells) == 4 and read_room_file(write_room(r, tmp_path)) == r
    ep = run_diffdrive_episode(rooms[0], "patrol", seconds=10.0, seed=0)
    assert len(ep.commands) == 100

"""A TurtleBot3-style bag written by rosbags' own Writer loads with nothing but the shipped spec file.

The bag is what a new user brings: /scan (LaserScan, 360 beams, 5 Hz, inf / 0 / NaN beams), /cmd_vel
(geometry_msgs/Twist without a header, 10 Hz, continuous values), /odom (20 Hz), no two topics sharing stamps
and each starting at its own offset. The commands follow a known schedule and each scan's sectors a known
nearest obstacle, so the expected x_t and y_t of every step are computed here independently of lfo.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
import yaml

from lfo_learner.data.align import StepAligner
from lfo_learner.data.dataset import load_traces, spec_of
from lfo_learner.data.errors import (
    CommandOutOfBinsError,
    NoActionStepsError,
    SpecTopicMissingError,
    StaleStepError,
)
from lfo_learner.data.spec import SPEC_DIR, FeatureSpec

NS = 1_000_000_000
T0 = 1_700_000_000 * NS
SECTORS = [(338, 23), (23, 68), (68, 113), (113, 158), (158, 203), (203, 248), (248, 293), (293, 338)]
#: (linear.x, angular.z) per 1.5 s segment, cycling: forward, turn_left, stop, turn_right (v within bins)
SCHEDULE = [(0.2, 0.0), (0.0, 0.8), (0.004, 0.02), (0.05, -0.6)]
NAMES = ["forward", "turn_left", "stop", "turn_right"]  # SCHEDULE's actions (spec order differs)
RANGE_MIN, RANGE_MAX = 0.12, 3.5


@dataclass
class Bag:
    path: Path
    scan_stamps: list[int] = field(default_factory=list)
    scan_x: list[list[int]] = field(default_factory=list)
    cmd_times: list[int] = field(default_factory=list)
    cmd_values: list[tuple[float, float]] = field(default_factory=list)
    odom_stamps: list[int] = field(default_factory=list)


def _schedule(t_ns: int, reverse_at: float | None = None) -> tuple[float, float]:
    s = (t_ns - T0) / NS
    if reverse_at is not None and abs(s - reverse_at) < 0.05:
        return (-0.1, 0.0)  # reversing: in no action's bins
    return SCHEDULE[int(s // 1.5) % 4]


def _scan_ranges(rng: np.random.Generator) -> tuple[np.ndarray, list[int]]:
    """360 beams with a designed nearest obstacle per sector (or none), and the sector bins that gives."""
    ranges = np.full(360, np.inf, dtype=np.float32)
    want = []
    for a, b in SECTORS:
        idx = np.r_[a:360, 0:b] if a > b else np.r_[a:b]
        kind = int(rng.integers(4))
        junk = rng.choice(idx, 6, replace=False)
        if kind == 3:  # nothing in range: inf, no-return zeros and NaN only
            ranges[idx] = np.inf
            ranges[junk[:3]] = 0.0
            ranges[junk[3:]] = np.nan
            want.append(2)
            continue
        nearest = (0.2, 0.6, 2.0)[kind]
        ranges[idx] = rng.uniform(nearest + 0.05, RANGE_MAX + 1.0, len(idx)).astype(np.float32)
        ranges[junk[0]] = nearest
        ranges[junk[1]] = 0.0  # no return (below range_min)
        ranges[junk[2]] = np.nan
        ranges[junk[3]] = np.inf
        ranges[junk[4]] = 0.05  # below range_min: no return too
        want.append(kind)
    return ranges, want


def write_turtlebot_bag(out: Path, *, seconds: float = 12.0, seed: int = 0, drop_odom: tuple[float, float] | None
                        = None, reverse_at: float | None = None, with_cmd: bool = True,
                        cmd_until: float | None = None) -> Bag:
    """The bag, through ``rosbags.rosbag2.Writer`` (a rosbag2 directory, mcap storage)."""
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    rng = np.random.default_rng(seed)
    bag = Bag(out)
    events: list[tuple[int, str, bytes]] = []

    def stamp(ns: int):
        return T["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)

    vec = T["geometry_msgs/msg/Vector3"]
    end = T0 + int(seconds * NS)
    t = T0 + 37_000_000  # scans: 5 Hz, header stamp 2 ms before receipt
    while t < end:
        ranges, want = _scan_ranges(rng)
        st = t - 2_000_000
        msg = T["sensor_msgs/msg/LaserScan"](
            header=T["std_msgs/msg/Header"](stamp=stamp(st), frame_id="base_scan"), angle_min=0.0,
            angle_max=2 * math.pi, angle_increment=math.pi / 180, time_increment=0.0, scan_time=0.2,
            range_min=RANGE_MIN, range_max=RANGE_MAX, ranges=ranges, intensities=np.zeros(360, dtype=np.float32))
        events.append((t, "/scan", bytes(ts.serialize_cdr(msg, "sensor_msgs/msg/LaserScan"))))
        bag.scan_stamps.append(st)
        bag.scan_x.append(want)
        t += 200_000_000 + int(rng.integers(-3, 4)) * 1_000_000  # a little jitter
    cmd_end = end + 400_000_000 if cmd_until is None else T0 + int(cmd_until * NS)
    t = T0 + 13_000_000  # commands: 10 Hz, unstamped
    while with_cmd and t < cmd_end:
        v, w = _schedule(t, reverse_at)
        msg = T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w))
        events.append((t, "/cmd_vel", bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/Twist"))))
        bag.cmd_times.append(t)
        bag.cmd_values.append((v, w))
        t += 100_000_000
    t = T0 + 5_000_000  # odometry: 20 Hz, stamped 1 ms before receipt
    while t < end:
        s = (t - T0) / NS
        if drop_odom is None or not drop_odom[0] <= s < drop_odom[1]:
            v, _w = _schedule(t)
            odom = T["nav_msgs/msg/Odometry"](
                header=T["std_msgs/msg/Header"](stamp=stamp(t - 1_000_000), frame_id="odom"),
                child_frame_id="base_footprint",
                pose=T["geometry_msgs/msg/PoseWithCovariance"](
                    pose=T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                                                     orientation=T["geometry_msgs/msg/Quaternion"](
                                                         x=0.0, y=0.0, z=0.0, w=1.0)),
                    covariance=np.zeros(36)),
                twist=T["geometry_msgs/msg/TwistWithCovariance"](
                    twist=T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.0)),
                    covariance=np.zeros(36)))
            events.append((t, "/odom", bytes(ts.serialize_cdr(odom, "nav_msgs/msg/Odometry"))))
            bag.odom_stamps.append(t - 1_000_000)
        t += 50_000_000
    events.sort(key=lambda e: e[0])
    types = {"/scan": "sensor_msgs/msg/LaserScan", "/cmd_vel": "geometry_msgs/msg/Twist",
             "/odom": "nav_msgs/msg/Odometry"}
    with Writer(out, version=9) as w:
        conns = {tp: w.add_connection(tp, ty, typestore=ts) for tp, ty in types.items()
                 if tp != "/cmd_vel" or with_cmd}
        for t, topic, data in events:
            w.write(conns[topic], t, data)
    return bag


def expected_actions(bag: Bag, spec: FeatureSpec) -> list[int]:
    """y per scan: the first (or, with ``select: last``, the last) command received in [stamp, min(next stamp,
    stamp + 0.25 s)), else the one in force."""
    first = spec.pairing.select == "first"
    out = []
    times = np.asarray(bag.cmd_times)
    for k, st in enumerate(bag.scan_stamps):
        end = min(bag.scan_stamps[k + 1] if k + 1 < len(bag.scan_stamps) else st + 250_000_000, st + 250_000_000)
        inside = np.nonzero((times >= st) & (times < end))[0]
        j = (inside[0] if first else inside[-1]) if len(inside) else np.nonzero(times < st)[0][-1]
        v, w = bag.cmd_values[j]
        name = NAMES[SCHEDULE.index((v, w))]
        out.append(spec.action_names.index(name))
    return out


@pytest.fixture(scope="module")
def tb3(tmp_path_factory) -> Bag:
    return write_turtlebot_bag(tmp_path_factory.mktemp("tb3") / "tb3_bag")


def designed_spec() -> FeatureSpec:
    """The shipped spec with fixed bins at this bag's designed levels (nearest 0.2 / 0.6 / 2.0 m, or none):
    near < 0.35 m <= mid < 1.0 m <= far. The shipped spec chooses its edges from the demonstrations
    (supervised bins, tests/test_binning.py); these tests check the reading of the scans themselves. Its first
    feature is the front sector's minimum, as this bag's scans were designed (the shipped spec's corridor ahead
    is checked in tests/test_corridor.py)."""
    d = FeatureSpec.load("turtlebot3").to_dict()
    d["features"][0] = {"name": "front", "field": "ranges[338:23]", "reduce": "min"}
    for f in d["features"]:
        f["bins"] = [0.35, 1.0]
    return FeatureSpec.from_dict(d)


def test_turtlebot_bag_loads_with_only_the_spec_file(tb3):
    spec_file = SPEC_DIR / "turtlebot3.yaml"
    (tr,) = load_traces(tb3.path, spec_file)
    spec = FeatureSpec.load(spec_file)
    assert tr.feature_names == ("ahead", "front_left", "left", "back_left", "back", "back_right", "right",
                                "front_right")
    # the shipped spec's bins are learned: a read keeps the 95 candidate edges, training chooses 2 of them
    assert tr.x_cards == (96,) * 8 and tr.action_names == ("forward", "turn_left", "turn_right", "stop")
    assert len(tr) == len(tb3.scan_stamps) == 60  # one step per scan, none dropped
    assert tr.stamps_ns.tolist() == tb3.scan_stamps
    assert tr.y.tolist() == expected_actions(tb3, spec)
    assert set(tr.y.tolist()) == {0, 1, 2, 3} and "dropped" not in tr.meta
    assert load_traces(tb3.path, "turtlebot3")[0].y.tolist() == tr.y.tolist()  # built-in by name
    (fixed,) = load_traces(tb3.path, designed_spec())
    assert fixed.x.tolist() == tb3.scan_x and fixed.y.tolist() == tr.y.tolist()


def test_replay_through_the_aligner_equals_the_loader(tb3):
    """What the learner node will do: feed each message (raw CDR, then decoded) in log-time order."""
    from rosbags.highlevel import AnyReader

    traces = load_traces(tb3.path, "turtlebot3")
    spec = spec_of(traces, FeatureSpec.load("turtlebot3"))  # the quantile edges fitted on the bag
    (tr,) = traces
    for decoded in (False, True):
        al = StepAligner(spec)
        steps = []
        with AnyReader([tb3.path]) as r:
            for conn, t, raw in r.messages():
                msg = r.deserialize(raw, conn.msgtype) if decoded else raw
                steps += al.push(conn.topic, t, msg)
        steps += al.flush()
        ok = [s for s in steps if s.ok]
        assert [s.time_ns for s in ok] == tr.stamps_ns.tolist()
        assert [list(s.x) for s in ok] == tr.x.tolist() and [s.y for s in ok] == tr.y.tolist()
        assert al.counts["steps"] == len(tr)


def _multi_topic_spec(stale: str = "drop") -> dict:
    d = designed_spec().to_dict()
    d["perception"] = [d["perception"], {"topic": "/odom", "type": "nav_msgs/msg/Odometry", "max_age": 0.1}]
    d["features"] = d["features"][:2] + [
        {"name": "moving", "topic": "/odom", "field": "twist.twist.linear.x", "bins": [0.1]}]
    d["pairing"] = {"by": "time", "clock": {"period": 0.1}, "stale": stale, "action": {"select": "first"}}
    return d


def test_multi_topic_perception_period_clock_and_stale_odometry(tb3, tmp_path):
    spec = FeatureSpec.from_dict(_multi_topic_spec())
    (tr,) = load_traces(tb3.path, spec)
    assert tr.x_cards == (3, 3, 2)
    assert (np.diff(tr.stamps_ns) % 100_000_000 == 0).all()  # a 10 Hz clock from the first perception
    odom = np.asarray(tb3.odom_stamps)
    for t, x in zip(tr.stamps_ns.tolist(), tr.x.tolist()):  # odometry speed held from the latest message
        j = np.nonzero(odom <= t)[0][-1]
        v, _w = _schedule(odom[j] + 1_000_000)
        assert x[2] == int(v >= 0.1)
    # the first step at the first /odom (5 ms in), before any scan: a documented, counted drop
    assert tr.meta["dropped"] == {"no_perception": 1}
    gap = write_turtlebot_bag(tmp_path / "gap", drop_odom=(4.0, 5.0))  # odometry lost for a second
    (tr2,) = load_traces(gap.path, spec)
    assert tr2.meta["dropped"]["stale"] == 9 and len(tr2) == len(tr) - 9
    with pytest.raises(StaleStepError, match=r"9 stale step\(s\).*max_age.*lenient drops them"):
        load_traces(gap.path, FeatureSpec.from_dict(_multi_topic_spec("error")))
    with pytest.warns(UserWarning, match="stale"):
        (tr3,) = load_traces(gap.path, FeatureSpec.from_dict(_multi_topic_spec("error")), lenient=True)
    assert tr3.meta["dropped"]["stale"] == 9
    (held,) = load_traces(gap.path, FeatureSpec.from_dict(_multi_topic_spec("hold")))
    assert len(held) == len(tr) and "stale" not in held.meta.get("dropped", {})


def test_bad_bags_give_one_line_errors(tmp_path):
    d = FeatureSpec.load("turtlebot3").to_dict()
    d["pairing"]["action"] = {**d["pairing"]["action"], "select": "last"}  # the reversing command ends its window
    spec = FeatureSpec.from_dict(d)
    no_cmd = write_turtlebot_bag(tmp_path / "nocmd", seconds=2, with_cmd=False)
    with pytest.raises(SpecTopicMissingError, match=r"'/cmd_vel' not found.*action \(command\) topic") as err:
        load_traces(no_cmd.path, spec)
    assert "\n" not in str(err.value)
    rev = write_turtlebot_bag(tmp_path / "reverse", seconds=4, reverse_at=2.0)
    with pytest.raises(CommandOutOfBinsError, match=r"outside every action's bins.*-0\.1"):
        load_traces(rev.path, spec)
    with pytest.warns(UserWarning, match="action_out_of_bins"):
        (tr,) = load_traces(rev.path, spec, lenient=True)
    assert tr.meta["dropped"] == {"action_out_of_bins": 1} and len(tr) == len(rev.scan_stamps) - 1


def test_trailing_step_is_dropped_even_in_strict_mode(tmp_path):
    """A recorder stopped right after a scan: its step has no command; other missing commands need lenient."""
    d = FeatureSpec.load("turtlebot3").to_dict()
    d["pairing"]["action"] = {"select": "last", "fallback": "none"}
    spec = FeatureSpec.from_dict(d)
    bag = write_turtlebot_bag(tmp_path / "crash", seconds=4, cmd_until=3.9)  # last scan at ~3.84 s
    with pytest.warns(UserWarning, match="1 trailing step"):
        (tr,) = load_traces(bag.path, spec)
    assert len(tr) == len(bag.scan_stamps) - 1 and tr.meta["dropped"] == {"trailing": 1}
    early = write_turtlebot_bag(tmp_path / "early", seconds=4, cmd_until=3.0)
    with pytest.raises(NoActionStepsError, match=r"unpaired steps.*4 step\(s\) with no command"):
        load_traces(early.path, spec)


def test_spec_versions_and_headerless_stamps(tmp_path):
    d = yaml.safe_load((SPEC_DIR / "turtlebot3.yaml").read_text())
    d["version"] = 1
    with pytest.raises(Exception, match=r"need 'version: 2'"):
        FeatureSpec.from_dict(d)
    d["version"] = 4
    with pytest.raises(Exception, match="version 4 is not supported"):
        FeatureSpec.from_dict(d)
    d["version"] = 3  # version 3 (derived features) reads every version-2 key
    assert FeatureSpec.from_dict(d).feature_names == FeatureSpec.from_dict({**d, "version": 2}).feature_names
    d["version"] = 2
    d["action"]["time"] = "header.stamp"
    with pytest.raises(Exception, match=r"Twist has no field 'header'.*use 'time: log'"):
        FeatureSpec.from_dict(d).validate()


def test_lfo_train_and_eval_lenient_drop_and_count_what_strict_refuses(tmp_path):
    """A reversing command (in no action's bins): strict train/eval exit 2 in one line; --lenient drops it."""
    import json
    import subprocess
    import sys

    import yaml

    d = FeatureSpec.load("turtlebot3").to_dict()
    d["pairing"]["action"] = {**d["pairing"]["action"], "select": "last"}  # the reversal ends its window
    spec_file = tmp_path / "tb3.yaml"
    spec_file.write_text(yaml.safe_dump(d))
    rev = write_turtlebot_bag(tmp_path / "reverse", seconds=4, reverse_at=2.0)
    lfo = str(Path(sys.prefix) / "bin" / "lfo")
    model = tmp_path / "m.npz"
    base = [lfo, "train", "--feature-spec", str(spec_file), str(rev.path), "-o", str(model), "--json",
            "--states", "2", "--iterations", "3", "--restarts", "1"]
    strict = subprocess.run(base, capture_output=True, text=True, timeout=300)
    assert strict.returncode == 2 and "outside every action's bins" in strict.stderr and not model.exists()
    assert len(strict.stderr.strip().splitlines()) == 1
    lenient = subprocess.run([*base, "--lenient"], capture_output=True, text=True, timeout=300)
    assert lenient.returncode == 0, lenient.stderr
    assert json.loads(lenient.stdout)["dropped"] == {"action_out_of_bins": 1}
    ev = subprocess.run([lfo, "eval", str(model), str(rev.path), "--json"], capture_output=True, text=True,
                        timeout=300)
    assert ev.returncode == 2 and "outside every action's bins" in ev.stderr
    ev = subprocess.run([lfo, "eval", str(model), str(rev.path), "--json", "--lenient"], capture_output=True,
                        text=True, timeout=300)
    assert ev.returncode == 0, ev.stderr
    out = json.loads(ev.stdout)
    assert out["dropped"] == {"action_out_of_bins": 1} and out["steps"] == len(rev.scan_stamps) - 1
    assert "change_point_accuracy" in out


REPO = Path(__file__).resolve().parent.parent


def _lock_step_sim_bag(out: Path, *, lag: bool, publish_times: bool = True, seconds: float = 8.0) -> list[int]:
    """A lock-step robot run on sim time as our recorder writes it (``log_time:=sim``): base ticks of 50 ms, a
    /clock each tick, a /scan every 4th (header stamp = the tick), one unstamped /cmd_vel per 2nd, published
    after the tick's /clock and scan; publish times are wall-clock source times (1 ms per tick).

    ``lag``: the recorder fell behind and takes its topics round-robin (one message of each per round), so the
    n-th message of every topic is logged at the n-th /clock, seconds before its sim time (the committed robot
    bags look like this). Else each message is logged at the /clock of its tick. ``publish_times=False``: the
    publish times are the log times (a writer without source times). Returns per scan the spec index of the
    command decided at the scan's tick."""
    from lfo_learner.bag.msgdefs import jazzy_typestore
    from lfo_learner.bag.writer import BagWriter

    ts = jazzy_typestore()
    T = ts.types
    spec = FeatureSpec.load("turtlebot3")
    rng = np.random.default_rng(5)
    commands = {"forward": (0.2, 0.0), "turn_left": (0.0, 0.8), "turn_right": (0.05, -0.6), "stop": (0.0, 0.0)}
    t0, w0, dt = 50_000_000, T0, 50_000_000
    ticks = int(seconds / 0.05)
    streams: dict[str, list[tuple[int, int, bytes]]] = {"/clock": [], "/scan": [], "/cmd_vel": []}  # (sim, wall)

    def stamp(ns: int):
        return T["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)

    vec = T["geometry_msgs/msg/Vector3"]
    decided, at_tick = [], {}
    for k in range(ticks):
        sim, wall = t0 + k * dt, w0 + k * 1_000_000
        clk = T["rosgraph_msgs/msg/Clock"](clock=stamp(sim))
        streams["/clock"].append((sim, wall, bytes(ts.serialize_cdr(clk, "rosgraph_msgs/msg/Clock"))))
        if k % 4 == 0:
            scan = T["sensor_msgs/msg/LaserScan"](
                header=T["std_msgs/msg/Header"](stamp=stamp(sim), frame_id="base_scan"), angle_min=0.0,
                angle_max=2 * math.pi, angle_increment=math.pi / 180, time_increment=0.0, scan_time=0.2,
                range_min=RANGE_MIN, range_max=RANGE_MAX, ranges=np.full(360, np.inf, dtype=np.float32),
                intensities=np.zeros(360, dtype=np.float32))
            streams["/scan"].append((sim, wall + 100_000, bytes(ts.serialize_cdr(scan, "sensor_msgs/msg/LaserScan"))))
        if k % 2 == 0:
            name = str(rng.choice(list(commands)))
            v, w = commands[name]
            at_tick[k] = spec.action_names.index(name)
            msg = T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w))
            streams["/cmd_vel"].append((sim, wall + 300_000, bytes(ts.serialize_cdr(msg, "geometry_msgs/msg/Twist"))))
        if k % 4 == 0:
            decided.append(at_tick[k])
    clock_values = [s for s, _w, _d in streams["/clock"]]
    with BagWriter(out) as w:
        w.add_topic("/clock", "rosgraph_msgs/msg/Clock")
        w.add_topic("/scan", "sensor_msgs/msg/LaserScan")
        w.add_topic("/cmd_vel", "geometry_msgs/msg/Twist")
        for n in range(ticks):  # round n: the n-th message of each topic
            for topic in ("/clock", "/scan", "/cmd_vel"):
                if n < len(streams[topic]):
                    sim, wall, data = streams[topic][n]
                    log = clock_values[n] if lag else sim
                    w.write(topic, data, log, wall if publish_times else log)
    return decided


def test_sim_log_times_of_a_lagging_recorder_are_re_derived_from_publish_times(tmp_path):
    """A recorder behind its topics logs a command seconds before its tick (the newest /clock it had taken):
    the loader places every message on the /clock value in force when it was published, so each scan's step
    takes the command decided at it; a recording without lag loads as it did, and without source times the
    log times are all there is."""
    spec = FeatureSpec.load("turtlebot3")
    lagging = tmp_path / "lagging.mcap"
    decided = _lock_step_sim_bag(lagging, lag=True)
    (tr,) = load_traces(lagging, spec)
    assert len(tr) == len(decided) == 40
    assert tr.stamps_ns.tolist() == [50_000_000 + 200_000_000 * i for i in range(40)]
    assert tr.y.tolist() == decided
    assert tr.meta["retimed_log_times"] > 0
    on_time = tmp_path / "on_time.mcap"
    assert _lock_step_sim_bag(on_time, lag=False) == decided
    (tr,) = load_traces(on_time, spec)
    assert tr.y.tolist() == decided and "retimed_log_times" not in tr.meta
    no_source = tmp_path / "no_source.mcap"
    _lock_step_sim_bag(no_source, lag=True, publish_times=False)
    (tr,) = load_traces(no_source, spec, lenient=True)
    assert "retimed_log_times" not in tr.meta and tr.y.tolist() != decided  # the lag is visible only so


@pytest.mark.parametrize("name", sorted(p.name for p in (REPO / "bags" / "diffdrive").glob("*.mcap")))
def test_committed_robot_bags_pair_each_scan_with_the_command_decided_at_it(name):
    """Every step of the committed robot bags has as its action the command the demonstrator decided at the
    scan's tick, and the step's /lfo/expert/state record (the Oracle's) is that tick's. The bags were recorded
    again by the recorder that logs each message at the /clock of its sending. The first recording had log
    times up to 37 s early and needed the loader's re-timing. The lagging case is covered by the synthetic
    bags above."""
    spec = FeatureSpec.load("turtlebot3")
    (tr,) = load_traces(REPO / "bags" / "diffdrive" / name, spec)
    assert len(tr) == 600 and tr.expert_state is not None and tr.oracle_probs is not None
    assert [r["stamp_ns"] for r in tr.expert_state] == tr.stamps_ns.tolist()
    assert tr.y.tolist() == [spec.action_names.index(r["actions"][r["action"]]) for r in tr.expert_state]

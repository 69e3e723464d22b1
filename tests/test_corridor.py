"""The ``corridor`` reduction: the distance ahead inside the strip the robot sweeps driving straight.

Checked three ways: against a beam-by-beam loop over scans full of special values, against the simulator's own
``front_distance`` (lfo_sim, written separately, the rule the demonstrators decide on) on the committed robot
bags read by rosbags, and through the loader and the node's one-message path of the shipped spec.
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from lfo_learner.data.dataset import load_traces, spec_of
from lfo_learner.data.errors import FeatureSpecError, UnknownFeatureError
from lfo_learner.data.spec import FeatureSpec

REPO = Path(__file__).resolve().parents[1]
ROBOT_BAGS = sorted((REPO / "bags" / "diffdrive").glob("*.mcap"))


def _spec(field: str = "ranges[270:90]", half_width: object = 0.135, limits: object = "auto",
          msg_type: str = "sensor_msgs/msg/LaserScan", **extra: object) -> FeatureSpec:
    feat: dict = {"name": "ahead", "field": field, "reduce": "corridor", "bins": [0.4, 0.6], **extra}
    if half_width is not None:
        feat["half_width"] = half_width
    if limits != "auto":
        feat["limits"] = limits
    d = FeatureSpec.load("turtlebot3").to_dict()  # its action, pairing and clock; one feature of our own
    d["perception"] = {"topic": "/scan", "type": msg_type, "stamp": "header.stamp"}
    d["features"] = [feat]
    return FeatureSpec.from_dict(d)


def _loop(ranges, angle_min, inc, lo, hi, idx, half_width) -> float:
    """The module docstring's rule, one beam at a time (lo/hi None: no limits), written from REP 117 directly."""
    best = math.inf if hi is None else hi
    for i in idx:
        r = float(ranges[i])
        if math.isnan(r):
            continue
        if hi is not None:
            if r == -math.inf:
                r = lo  # closer than the sensor can measure: an object at the minimum
            elif r < lo or r >= hi:
                continue  # no return (0 below range, +inf, beyond range): nothing to hit
        elif not math.isfinite(r) or r < 0:
            continue
        a = angle_min + inc * i
        if math.cos(a) > 0 and abs(r * math.sin(a)) < half_width:
            best = min(best, r * math.cos(a))
    return best


def _scans(rng, n_msgs: int, n: int, geometry: str) -> list:
    msgs = []
    shared = (float(np.float32(rng.uniform(-0.1, 0.1))), float(np.float32(2 * math.pi / n)))
    for k in range(n_msgs):
        r = rng.uniform(-0.2, 4.5, n).astype(np.float32)
        specials = rng.random(n)
        r[specials < 0.05] = np.inf
        r[(specials >= 0.05) & (specials < 0.1)] = np.nan
        r[(specials >= 0.1) & (specials < 0.13)] = 0.0
        r[(specials >= 0.13) & (specials < 0.15)] = -np.inf
        if k % 17 == 0:
            r[:] = np.inf  # nothing seen at all
        if geometry == "shared":
            a0, inc = shared
        else:  # every scan its own geometry, some counting clockwise
            a0 = float(np.float32(rng.uniform(-0.1, 0.1)))
            inc = float(np.float32(2 * math.pi / n)) * (-1.0 if k % 3 == 0 else 1.0)
        msgs.append(SimpleNamespace(ranges=r, angle_min=a0, angle_increment=inc, range_min=0.12, range_max=3.5,
                                    header=SimpleNamespace(stamp=0)))
    return msgs


@pytest.mark.parametrize("geometry", ["shared", "per_scan"])
@pytest.mark.parametrize("limits", ["auto", "none", (0.0, 3.0)])
def test_corridor_equals_a_beam_by_beam_loop(limits, geometry):
    rng = np.random.default_rng(7)
    for n in (360, 230):
        msgs = _scans(rng, 120, n, geometry)
        as_spec = list(limits) if isinstance(limits, tuple) else limits
        spec = _spec(field=f"ranges[{3 * n // 4}:{n // 4}]", limits=as_spec)
        (col,) = spec.topic_columns("/scan", msgs)
        idx = [*range(3 * n // 4, n), *range(0, n // 4)]
        lo, hi = {"auto": (0.12, 3.5), "none": (None, None)}[limits] if isinstance(limits, str) else limits
        want = [_loop(m.ranges, m.angle_min, m.angle_increment, lo, hi, idx, 0.135) for m in msgs]
        np.testing.assert_allclose(col, want, rtol=1e-12, atol=0)
        # the node's one-message path gives the same numbers bit for bit
        assert [spec.topic_columns("/scan", [m])[0][0] for m in msgs] == list(col)
        clear = math.inf if hi is None else hi
        assert any(v == clear for v in col) and any(v < 1.0 for v in col)
        if lo == 0.0:  # -inf (too close) is an object at 0, never a clear corridor
            assert any(v == 0.0 for v in col)


@pytest.mark.parametrize("bag", ROBOT_BAGS, ids=lambda p: p.name)
def test_corridor_equals_the_simulators_front_distance(bag):
    """The demonstrators turn on lfo_sim's ``front_distance`` (half width 0.135 m): the spec's corridor, read from
    the bag by rosbags, is that number wherever the corridor holds a return (and range_max where it is clear)."""
    from rosbags.highlevel import AnyReader

    from lfo_sim.diffdrive.perception import Scan, front_distance

    spec = _spec()
    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/scan"]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=conns)]
    assert len(msgs) >= 600
    (col,) = spec.topic_columns("/scan", msgs)
    sim = [front_distance(Scan(np.asarray(m.ranges), m.angle_min, m.angle_increment, m.range_min, m.range_max),
                          0.135) for m in msgs]
    want = np.minimum(sim, [m.range_max for m in msgs])
    np.testing.assert_allclose(col, want, rtol=1e-6)
    assert (np.asarray(col) < 1.0).sum() > 10  # the robot meets walls: the check is not all "clear"


def test_shipped_spec_reads_the_corridor_ahead_the_same_offline_and_per_message():
    bag = REPO / "bags" / "diffdrive" / "wall_follower-box-3x3-0.mcap"
    spec = FeatureSpec.load("turtlebot3")
    f = spec.features[0]
    assert f.name == "ahead" and f.reduction is not None and f.reduction.how == "corridor"
    assert f.reduction.half_width == 0.135 and FeatureSpec.from_dict(spec.to_dict()).features[0] == f
    (tr,) = load_traces(bag, spec)
    spec = spec_of([tr], spec)  # the candidate edges the read used
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as reader:
        conns = [c for c in reader.connections if c.topic == "/scan"]
        msgs = [reader.deserialize(raw, c.msgtype) for c, _t, raw in reader.messages(connections=conns)]
    read = spec.message_reader("/scan")
    by_stamp = {m.header.stamp.sec * 10**9 + m.header.stamp.nanosec: m for m in msgs}
    per_msg = np.array([read(by_stamp[int(s)]) for s in tr.stamps_ns])
    assert per_msg.tolist() == tr.x.tolist()


def test_corridor_spec_errors_are_one_line():
    cases = [
        ({"half_width": None}, FeatureSpecError, "needs 'half_width"),
        ({"half_width": -0.1}, FeatureSpecError, "positive"),
        ({"half_width": "wide"}, FeatureSpecError, "needs 'half_width"),
    ]
    for kw, exc, text in cases:
        with pytest.raises(exc, match=text) as info:
            _spec(**kw)
        assert "\n" not in str(info.value)
    for bad in (True, "0.2", [0.1]):
        with pytest.raises(FeatureSpecError, match="needs 'half_width"):
            _spec(half_width=bad)
    for feat in ({"name": "m", "field": "ranges[0:10]", "reduce": "min", "half_width": 0.1, "bins": [1.0]},
                 {"name": "m", "field": "range_max", "half_width": 0.1, "bins": [1.0]}):
        with pytest.raises(FeatureSpecError, match="corridor only"):
            FeatureSpec.from_dict({**_spec().to_dict(), "features": [feat]})
    # a type without the beam geometry beside the array is refused when checked against the types
    spec = _spec(field="data[0:3]", msg_type="std_msgs/msg/Float32MultiArray", limits="none")
    with pytest.raises(UnknownFeatureError, match="angle_min and angle_increment") as info:
        spec.validate()
    assert "\n" not in str(info.value)
    # nested: the message holding the array is the one named
    nested = _spec(field="pose.covariance[0:3]", msg_type="nav_msgs/msg/Odometry", limits="none")
    with pytest.raises(UnknownFeatureError, match="which geometry_msgs/msg/PoseWithCovariance lacks"):
        nested.validate()
    _spec().validate()  # LaserScan has them

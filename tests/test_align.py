"""StepAligner (steps from unsynchronised streams), reduced slices, learned bins and clusters, action rules.

The aligner is the one object the offline loader and the learner node share; here it is driven message by
message and checked against the loader's vectorised paths and against hand-computed windows.
"""

from __future__ import annotations

import numpy as np
import pytest
from bagutil import make_vacuum_traces
from test_dataset import _copy
from test_turtlebot_bag import write_turtlebot_bag

from lfo_learner.bag.reader import BagReader
from lfo_learner.data.actions import planar_actions
from lfo_learner.data.align import StepAligner
from lfo_learner.data.dataset import fit_spec, load_traces, write_bag
from lfo_learner.data.errors import FeatureSpecError, StampOrderError, UnfittedSpecError
from lfo_learner.data.reduce import Reduction, reduce_rows, slice_indices
from lfo_learner.data.spec import FeatureSpec, FieldPath, default_spec
from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C

MS = 1_000_000


@pytest.fixture(scope="module")
def vacuum_bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("align") / "demo.mcap"
    write_bag(path, make_vacuum_traces(3, 30, seed=11), step_period=0.05)
    return path


def _replay(path, spec, strict=True):
    al = StepAligner(spec, strict=strict)
    steps = []
    with BagReader(path) as r:
        for m in r.messages(spec.topics):
            steps += al.push(m.topic, m.log_time_ns, m.data)
    return steps + al.flush(), al


def test_stamp_pairing_incremental_equals_the_vectorised_loader(vacuum_bag, tmp_path):
    spec = default_spec()
    steps, al = _replay(vacuum_bag, spec)
    (whole,) = load_traces(vacuum_bag, split_episodes=False)
    ok = [s for s in steps if s.ok]
    assert [s.time_ns for s in ok] == whole.stamps_ns.tolist() and al.counts["steps"] == 90
    assert [list(s.x) for s in ok] == whole.x.tolist() and [s.y for s in ok] == whole.y.tolist()
    gaps = tmp_path / "gaps.mcap"  # actions 4 and 50 lost, scan 70 lost
    _copy(vacuum_bag, gaps, keep=lambda i, m: not ((m.topic == C.TOPIC_CMD_VEL and i in (4, 50))
                                                   or (m.topic == C.TOPIC_SCAN and i == 70)))
    steps, al = _replay(gaps, spec)
    with pytest.warns(UserWarning, match="dropped 2 perception and 1 action"):
        (lenient,) = load_traces(gaps, split_episodes=False, strict=False)
    ok = [s for s in steps if s.ok]
    assert [s.time_ns for s in ok] == lenient.stamps_ns.tolist() and [s.y for s in ok] == lenient.y.tolist()
    bad = [(s.dropped, s.index) for s in steps if not s.ok]
    # (indices within the topic as recorded: two actions fewer before the scan-less action 70)
    assert bad == [("unpaired_perception", 4), ("unpaired_perception", 50), ("unpaired_action", 68)]
    assert [s.time_ns for s in steps] == sorted(s.time_ns for s in steps)  # stamp order, drops included


def test_trailing_unpaired_step_of_an_episode_loads_in_strict_mode(vacuum_bag, tmp_path):
    crashed = tmp_path / "crashed.mcap"  # the last cmd_vel of episode 0 (index 29) and of the bag (89) lost
    _copy(vacuum_bag, crashed, keep=lambda i, m: not (m.topic == C.TOPIC_CMD_VEL and i in (29, 89)))
    with pytest.warns(UserWarning, match="dropped 2 trailing step"):
        got = load_traces(crashed)
    assert [len(t) for t in got] == [29, 30, 29]
    assert got[0].meta["dropped"] == {"trailing": 1} and "dropped" not in got[1].meta
    steps, _al = _replay(crashed, default_spec())
    assert [s.dropped for s in steps if not s.ok] == ["unpaired_perception", "trailing"]  # stream end only


def test_stamps_going_back(vacuum_bag):
    spec = default_spec()
    al = StepAligner(spec, strict=True)
    with BagReader(vacuum_bag) as r:
        msgs = list(r.messages([C.TOPIC_SCAN]))[:3]
    al.push(C.TOPIC_SCAN, 0, msgs[1].data)
    with pytest.raises(StampOrderError, match="/lfo/scan message 1"):
        al.push(C.TOPIC_SCAN, 1, msgs[0].data)
    lax = StepAligner(spec)
    lax.push(C.TOPIC_SCAN, 0, msgs[1].data)
    assert lax.push(C.TOPIC_SCAN, 1, msgs[0].data) == [] and lax.counts["out_of_order"] == 1


# --- pairing by time, driven with decoded parts -------------------------------------------------------------
def _time_spec(**pairing) -> FeatureSpec:
    return FeatureSpec.from_dict({
        "version": 2, "name": "t",
        "perception": [{"topic": "/a", "type": "sensor_msgs/msg/LaserScan", "max_age": 0.15},
                       {"topic": "/b", "type": "sensor_msgs/msg/Range", "stamp": "header.stamp", "max_age": 0.15}],
        "features": [{"name": "fa", "field": "range_min", "threshold": {"op": ">", "value": 0}},
                     {"name": "fb", "topic": "/b", "field": "range", "bins": [1.0, 2.0]}],
        "action": {"topic": "/cmd", "type": "geometry_msgs/msg/Twist", "time": "log", "rule": "bins",
                   "axes": [{"name": "v", "field": "linear.x", "bins": [0.5]}],
                   "actions": [{"name": "slow", "v": 0}, {"name": "fast", "v": 1}]},
        "pairing": {"by": "time", **pairing},
    })


def _run(spec, events, **kw):
    al = StepAligner(spec, **kw)
    out = []
    for topic, t, part in events:
        out += al.push_part(topic, t * MS, part)
    return out + al.flush(), al


def test_time_pairing_windows_selection_and_fallback():
    ev = [("/a", 0, (1,)), ("/b", 10, (2,)), ("/cmd", 20, 0), ("/cmd", 60, 1), ("/a", 100, (0,)),
          ("/cmd", 150, 0), ("/a", 200, (1,)), ("/a", 300, (1,)), ("/cmd", 320, 1)]
    steps, al = _run(_time_spec(clock={"topic": "/a"}), ev)
    assert [(s.time_ns // MS, s.dropped) for s in steps] == [
        (0, "no_perception"),  # /b not heard yet at t=0
        (100, None),
        (200, "stale"),  # /b is 190 ms old > max_age 150 ms
        (300, "stale"),
    ]
    assert (steps[1].x, steps[1].y) == ((0, 2), 0)  # the last command of [100, 200)
    assert al.counts["stale"] == 2 and al.counts["no_perception"] == 1 and al.counts["steps"] == 1
    steps, _ = _run(_time_spec(clock={"topic": "/a"}, stale="hold", action={"select": "first"}), ev)
    assert [(s.time_ns // MS, s.x, s.y) for s in steps if s.ok] == [(100, (0, 2), 0), (300, (1, 2), 1)]
    assert [s.dropped for s in steps] == ["no_perception", None, "no_action", None]  # [200, 300): no command
    # with fallback hold, the command in force (150 ms, if young enough) stands in
    steps, al = _run(_time_spec(clock={"topic": "/a"}, stale="hold", action={"fallback": "hold", "max_age": 0.1}),
                     ev)
    assert [(s.time_ns // MS, s.y, s.dropped) for s in steps][1:] == [(100, 0, None), (200, 0, None), (300, 1, None)]
    assert al.counts["action_held"] == 1 and al.counts["stale_held"] == 2
    steps, _ = _run(_time_spec(clock={"topic": "/a"}, stale="hold", action={"fallback": "hold", "max_age": 0.01}),
                    ev)
    assert [s.dropped for s in steps] == ["no_perception", None, "no_action", None]


def test_time_pairing_period_clock_trailing_and_bounded_waiting():
    ev = [("/cmd", 0, 1), ("/a", 5, (1,)), ("/b", 5, (0,)), ("/cmd", 30, 0), ("/a", 55, (1,)), ("/b", 55, (1,)),
          ("/cmd", 70, 1), ("/a", 105, (0,)), ("/b", 105, (0,))]
    steps, al = _run(_time_spec(clock={"period": 0.05}), ev)
    assert [(s.time_ns // MS, s.x, s.y, s.dropped) for s in steps] == [
        (5, (1, 0), 0, None), (55, (1, 1), 1, None), (105, (0, 0), None, "trailing")]
    assert al.counts["steps"] == 2 and al.counts["trailing"] == 1
    before = [("/a", 0, (1,)), ("/b", 0, (1,)), ("/a", 100, (1,)), ("/b", 101, (1,)), ("/cmd", 120, 1),
              ("/a", 200, (1,)), ("/b", 201, (1,)), ("/cmd", 300, 0)]
    steps, _ = _run(_time_spec(clock={"topic": "/a"}), before)
    assert [s.dropped for s in steps] == ["before_first_action", None, None]
    # a stamped command topic gone quiet: at most max_pending steps wait for it
    d = _time_spec(clock={"topic": "/a"}).to_dict()
    d["action"].update(type="geometry_msgs/msg/TwistStamped", stamp="header.stamp")
    d["action"].pop("time")
    d["action"]["axes"][0]["field"] = "twist.linear.x"
    al = StepAligner(FeatureSpec.from_dict(d), max_pending=3)
    got = al.push_part("/b", 0, (1,))
    for k in range(9):
        got += al.push_part("/a", 10 * k * MS, (1,))
    assert [s.dropped for s in got] == ["before_first_action"] * 6
    assert len(al.flush()) == 3


def test_observe_for_control_mode():
    al = StepAligner(_time_spec(clock={"topic": "/a"}))
    assert al.observe(0) == (None, "all_stale")
    al.push_part("/a", 0, (1,))
    al.push_part("/b", 5 * MS, (2,))
    assert al.observe(10 * MS) == ((1, 2), None)
    assert al.observe(400 * MS) == (None, "all_stale")


# --- reductions over slices ---------------------------------------------------------------------------------
def test_slices_wrap_and_special_values():
    assert slice_indices(350, 10, 360).tolist() == list(range(350, 360)) + list(range(10))
    assert slice_indices(None, 3, 5).tolist() == [0, 1, 2] and slice_indices(-2, None, 5).tolist() == [3, 4]
    with pytest.raises(FeatureSpecError):
        slice_indices(0, 400, 360, "ranges[0:400]")
    row = np.array([[np.inf, 0.0, np.nan, 0.5, 5.0, -np.inf, 0.05]])
    lo, hi = np.array([0.12]), np.array([3.5])
    red = lambda how, **kw: reduce_rows(row, np.arange(7), Reduction(how, **kw), lo, hi)[0]  # noqa: E731
    # values seen: inf->3.5, 0->3.5, (nan ignored), 0.5, 5->3.5, -inf->0.12, 0.05->3.5
    assert red("min") == 0.12 and red("max") == 3.5
    assert red("mean") == pytest.approx((3.5 * 4 + 0.5 + 0.12) / 6)
    assert red("median") == 3.5 and red("percentile", q=10) == pytest.approx(np.percentile([3.5] * 4 + [0.5, 0.12], 10))
    nothing = np.array([[np.nan, np.nan]])
    assert reduce_rows(nothing, np.arange(2), Reduction("min"), lo, hi)[0] == 3.5
    assert np.isnan(reduce_rows(nothing, np.arange(2), Reduction("min"), None, None)[0])
    rng = np.random.default_rng(0)
    mat = rng.uniform(0, 4, (50, 360))
    mat[rng.random(mat.shape) < 0.1] = np.inf
    mat[rng.random(mat.shape) < 0.05] = np.nan
    for how in ("min", "max", "mean", "median", "percentile"):
        r = Reduction(how, q=25.0)
        many = reduce_rows(mat, slice_indices(300, 40, 360), r, np.full(50, 0.12), np.full(50, 3.5))
        one = [reduce_rows(mat[i:i + 1], slice_indices(300, 40, 360), r, np.array([0.12]), np.array([3.5]))[0]
               for i in range(50)]
        assert many.tolist() == one  # bit for bit: the node's one-scan path is the loader's


def test_slice_features_are_checked_against_the_type():
    assert FieldPath.parse("ranges[350:10]").slice == (350, 10) and FieldPath.parse("ranges[:]").slice == (None, None)
    for bad in ("ranges[1:2].x", "ranges[a:b]"):
        with pytest.raises(FeatureSpecError):
            FieldPath.parse(bad)
    d = FeatureSpec.load("turtlebot3").to_dict()
    d["features"][0]["field"] = "header[0:3]"
    with pytest.raises(FeatureSpecError, match="not an array"):
        FeatureSpec.from_dict(d).validate()
    d["features"][0]["field"] = "ranges[0:3]"
    del d["features"][0]["reduce"]
    with pytest.raises(FeatureSpecError, match="needs reduce"):
        FeatureSpec.from_dict(d)


# --- learned bins, clusters, inverse map --------------------------------------------------------------------
def test_learned_quantile_bins_and_kmeans_actions_round_trip(tmp_path):
    bag = write_turtlebot_bag(tmp_path / "tb3", seconds=8)
    d = FeatureSpec.load("turtlebot3").to_dict()
    for f in d["features"][1:]:
        f["bins"] = [0.35, 1.0]  # fixed: only the first feature learns its bins here (no supervised choice)
    d["features"][0]["bins"] = {"quantiles": 3}
    d["action"] = {"topic": "/cmd_vel", "type": "geometry_msgs/msg/Twist", "time": "log", "rule": "kmeans",
                   "fields": ["linear.x", "angular.z"], "k": 4, "seed": 1}
    spec = FeatureSpec.from_dict(d)
    assert spec.needs_fit and spec.x_cards[0] == 3
    with pytest.raises(UnfittedSpecError):
        spec.command_for(0)
    fitted = fit_spec(bag.path, spec)
    assert not fitted.needs_fit and len(fitted.features[0].bins) == 2
    again = FeatureSpec.from_dict(fitted.to_dict())
    assert again.to_dict() == fitted.to_dict() and again.features == fitted.features
    centers = sorted(tuple(round(v, 6) for v in fitted.command_for(a).values()) for a in range(4))
    assert centers == sorted([(0.2, 0.0), (0.0, 0.8), (0.004, 0.02), (0.05, -0.6)])  # the schedule's commands
    (tr,) = load_traces(bag.path, spec)  # fits on the fly; the fitted spec rides along for the model file
    assert tr.meta["fitted_spec"] == fitted.to_dict()
    (tr2,) = load_traces(bag.path, again)
    assert (tr.x == tr2.x).all() and (tr.y == tr2.y).all()
    for a in range(4):  # the inverse map: an action's command maps back to the action
        cmd = again.command_for(a)
        assert again.actions_from_raw([(cmd["linear.x"], cmd["angular.z"])]).tolist() == [a]


def test_bins_action_commands_are_learned_means_and_planar_threshold():
    spec = FeatureSpec.load("turtlebot3")
    raws = [(0.2, 0.0), (0.1, 0.05), (0.0, 1.0), (0.0, -1.0), (0.0, 0.0)]
    fitted = spec.action.fit(raws)
    assert fitted.command_for(0) == {"linear.x": pytest.approx(0.15), "angular.z": pytest.approx(0.025)}
    assert fitted.command_for(1) == {"linear.x": 0.0, "angular.z": 1.0}
    assert spec.command_for(3) == {"linear.x": 0.0, "angular.z": 0.0}
    d = default_spec().to_dict()
    d["version"], d["action"]["threshold"] = 2, 0.2
    s2 = FeatureSpec.from_dict(d)
    assert s2.actions_from_raw([(0.3, 0.0)]).tolist() == [s2.action_names.index("right")]
    assert default_spec().actions_from_raw([(0.3, 0.0)]).tolist() == [default_spec().action_names.index("stand")]
    assert planar_actions(np.array([0.3]), np.array([0.0]), 0.2).tolist() == [codecs.action_from_velocity(1.0, 0.0)]
    for a, name in enumerate(default_spec().action_names):  # planar inverse map: the contract's unit velocity
        cmd = default_spec().command_for(a)
        assert codecs.action_from_velocity(cmd["twist.linear.x"], cmd["twist.linear.y"]) == C.ACTIONS.index(name)
    d["version"] = 1
    with pytest.raises(FeatureSpecError, match="planar_twist threshold need 'version: 2'"):
        FeatureSpec.from_dict(d)

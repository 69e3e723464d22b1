"""Episode features: x_t's last features read from the episode description (the vacuum's size), the same way
offline (bags), online (the stepper the node uses) and in the closed loop."""

from __future__ import annotations

import numpy as np
import pytest
from bagutil import make_vacuum_traces

from lfo_learner.data.dataset import load_traces, write_bag
from lfo_learner.data.errors import FeatureSpecError, SpecVersionError
from lfo_learner.data.spec import FeatureSpec, default_spec
from lfo_learner.learning.online import OnlineStepper
from lfo_learner.models.base import Filter
from lfo_msgs_py.episode import Episode

SIZE = FeatureSpec.load("vacuum_size")


def _spec_with(*extra: dict, version: int = 2, episodes: bool = True) -> FeatureSpec:
    d = default_spec().to_dict()
    d["version"] = version
    d["features"] = d["features"] + list(extra)
    if not episodes:
        d.pop("episodes")
    return FeatureSpec.from_dict(d)


# --- the spec ------------------------------------------------------------------------------------------------
def test_the_shipped_spec_is_the_paper_spec_plus_the_size_and_round_trips():
    paper = default_spec()
    assert SIZE.features == paper.features and SIZE.action == paper.action
    assert SIZE.feature_names == (*paper.feature_names, "big_vacuum") and SIZE.x_cards == (*paper.x_cards, 2)
    assert SIZE.episode_row({"vacuum_size": 2}) == (1,) and SIZE.episode_row({"vacuum_size": 1}) == (0,)
    assert SIZE.episode_row({}) == (0,) and SIZE.episode_row(None) == (0,)  # the default: 1, as Episode's
    again = FeatureSpec.from_dict(SIZE.to_dict())
    assert again.to_dict() == SIZE.to_dict() and again.episode_features == SIZE.episode_features
    assert default_spec().episode_row({"vacuum_size": 2}) == ()
    assert SIZE.with_episode(np.zeros((0, 8), dtype=np.int64), {"vacuum_size": 2}).shape == (0, 9)


def test_episode_keys_are_dotted_paths_and_values_follow_the_rule():
    spec = _spec_with({"name": "arm", "episode": "robot.arm", "values": ["none", "gripper"]},
                      {"name": "heavy", "episode": "robot.mass", "bins": [5.0, 20.0], "default": 10.0})
    assert spec.x_cards[-2:] == (2, 3)
    assert spec.episode_row({"robot": {"arm": "gripper", "mass": 30}}) == (1, 2)
    assert spec.episode_row({"robot": {"arm": "none"}}) == (0, 1)  # mass: its default
    with pytest.raises(FeatureSpecError, match="no 'robot.arm'"):
        spec.episode_row({"robot": {}})
    with pytest.raises(FeatureSpecError, match="'tool' is not one of"):
        spec.episode_row({"robot": {"arm": "tool"}})


@pytest.mark.parametrize("feature, match", [
    ({"name": "s", "episode": "vacuum size", "threshold": {"op": ">=", "value": 2}}, "episode must be a key"),
    ({"name": "s", "episode": "vacuum_size", "field": "x", "threshold": {"op": ">=", "value": 2}}, "takes no field"),
    ({"name": "s", "episode": "vacuum_size", "bins": {"quantiles": 3}}, "bins are a list"),
    ({"name": "s", "episode": "vacuum_size", "threshold": {"op": ">=", "value": 2}, "default": "big"}, "bad default"),
    ({"name": "s", "field": "ranges[0]", "threshold": {"op": ">=", "value": 2}, "default": 1}, "episode features only"),
    ({"name": "s", "episode": "vacuum_size", "threshold": {"op": ">=", "value": 2}, "defualt": 1}, "takes no defualt"),
])
def test_bad_episode_features_are_one_line_errors(feature, match):
    with pytest.raises(FeatureSpecError, match=match) as err:
        _spec_with(feature)
    assert "\n" not in str(err.value)


def test_episode_features_need_version_2_the_episodes_topic_and_come_last():
    feat = {"name": "big", "episode": "vacuum_size", "threshold": {"op": ">=", "value": 2}}
    with pytest.raises(SpecVersionError, match="episode features"):
        _spec_with(feat, version=1)
    with pytest.raises(FeatureSpecError, match="need the episodes topic"):
        _spec_with(feat, episodes=False)
    d = SIZE.to_dict()
    d["features"] = [d["features"][-1], *d["features"][:-1]]
    with pytest.raises(FeatureSpecError, match="come after the message features"):
        FeatureSpec.from_dict(d)


# --- offline: the bag loader --------------------------------------------------------------------------------
def _traces(sizes: tuple[int, ...]) -> list:
    trs = make_vacuum_traces(len(sizes), 120, seed=3)
    for tr, vs in zip(trs, sizes):
        tr.meta["vacuum_size"] = vs
    return trs


def test_bags_give_each_episode_its_own_size_after_the_message_features(tmp_path):
    bag = write_bag(tmp_path / "two.mcap", _traces((1, 2, 1)))
    plain = load_traces([bag])
    sized = load_traces([bag], SIZE)
    assert [t.x_cards for t in sized] == [SIZE.x_cards] * 3
    for p, s, big in zip(plain, sized, (0, 1, 0)):
        np.testing.assert_array_equal(s.x[:, :-1], p.x)
        assert (s.x[:, -1] == big).all()
        np.testing.assert_array_equal(s.y, p.y)


def test_a_description_without_the_key_takes_the_default_or_is_refused_naming_the_bag(tmp_path):
    bag = write_bag(tmp_path / "one.mcap", _traces((2,)))
    with_default = _spec_with({"name": "lab", "episode": "site.lab", "values": [0, 1], "default": 1})
    assert (load_traces([bag], with_default)[0].x[:, -1] == 1).all()
    strict = _spec_with({"name": "lab", "episode": "site.lab", "values": [0, 1]})
    with pytest.raises(FeatureSpecError, match=r"one\.mcap: .*no 'site\.lab'") as err:
        load_traces([bag], strict)
    assert "\n" not in str(err.value)


# --- online: the stepper the learner node uses ---------------------------------------------------------------
class XFilter(Filter):
    """A real (trivial) filter that keeps every x it is asked to predict from."""

    def __init__(self) -> None:
        self.xs: list[tuple[int, ...]] = []

    def reset(self) -> None:
        pass

    def predict(self, x):
        self.xs.append(tuple(int(v) for v in np.asarray(x)))
        return np.full(5, 0.2)

    def update(self, y: int) -> None:
        pass


def _ep(start: int, steps: int, size: int | None, name: str) -> Episode:
    return Episode(start_stamp_ns=start, steps=steps, step_period=1e-8, id=name,
                   **({} if size is None else {"vacuum_size": size}))


def test_the_stepper_appends_each_episodes_size():
    f = XFilter()
    s = OnlineStepper(f, SIZE)
    s.episode(_ep(100, 2, 2, "big"))
    s.episode(_ep(120, 2, 1, "small"))
    x = (1, 0, 0, 1, 0, 0, 0, 1)
    for t in (100, 110, 120, 130):
        s.scan(t, np.array(x))
        s.action(t, 3)
    assert f.xs == [(*x, 1), (*x, 1), (*x, 0), (*x, 0)]


def test_a_step_without_its_episode_waits_for_it_when_the_feature_has_no_default():
    spec = _spec_with({"name": "big", "episode": "vacuum_size", "threshold": {"op": ">=", "value": 2}})
    f = XFilter()
    s = OnlineStepper(f, spec)
    x = (0,) * 8
    assert s.scan(100, np.array(x))[0] == [] and s.scan(110, np.array(x))[0] == []
    assert f.xs == [] and s.counts["no_episode"] == 1  # step 100 waits (110 waits behind it, not asked yet)
    s.action(100, 3)  # its action came first: step 100 is passed over for good, and 110 waits
    assert f.xs == [] and s.counts["no_episode"] == 2
    preds, _ = s.episode(_ep(100, 3, 2, "late"))
    assert [p.stamp_ns for p in preds] == [110] and f.xs == [(*x, 1)]
    assert s.counts["no_episode"] == 1  # 110 was predicted after all; 100 stays counted


def test_the_stepper_gives_the_offline_predictions_of_a_model_that_reads_the_size(tmp_path):
    from lfo_learner.learning.training import train

    bag = write_bag(tmp_path / "three.mcap", _traces((1, 2, 2)))
    traces = load_traces([bag], SIZE)
    assert traces[1].x[:, -1].all() and not traces[0].x[:, -1].any()
    model = train(traces[:2], "lfodbn", {"n_states": 6, "n_iter": 5, "n_restarts": 1, "trace_clusters": 0})
    for tr, size in zip(traces, (1, 2, 2)):
        offline = model.predict_proba_trace(tr)
        s = OnlineStepper(model.make_filter(), SIZE)
        st = tr.stamps_ns
        s.episode(Episode(start_stamp_ns=int(st[0]), steps=len(tr), step_period=0.1, vacuum_size=size))
        online = []
        for t, x, y in zip(st.tolist(), tr.x[:, :-1], tr.y.tolist()):  # the scan carries the 8 message features
            online += [p.probs for p in s.scan(t, x)[0]]
            s.action(t, y)
        np.testing.assert_allclose(np.array(online), offline, atol=1e-9)
    # the size is an input the model uses: the same steps read as a small vacuum predict otherwise
    small = traces[1].x.copy()
    small[:, -1] = 0
    moved = model.predict_proba_trace(type(traces[1])(small, traces[1].y, SIZE.x_cards, 5))
    assert np.abs(moved - model.predict_proba_trace(traces[1])).max() > 1e-3


# --- the closed loop ----------------------------------------------------------------------------------------
def test_the_closed_loop_sees_the_maps_vacuum_size():
    from lfo_learner.learning.closed_loop import demonstration_traces
    from lfo_sim.closed_loop import GridEnv

    trs = demonstration_traces(GridEnv, ["8x8", "32x32"], "zz", SIZE, 30)
    assert [int(t.x[0, -1]) for t in trs] == [0, 1] and all(len(set(t.x[:, -1])) == 1 for t in trs)
    assert GridEnv("32x32", "zz").episode()["vacuum_size"] == 2
    plain = demonstration_traces(GridEnv, ["32x32"], "zz", default_spec(), 30)[0]
    np.testing.assert_array_equal(trs[1].x[:, :-1], plain.x)


def test_drive_and_teacher_corrections_read_the_maps_size():
    """The learned model drives a 2x2-vacuum map with the size the simulator would announce (not a default)."""
    from lfo_learner.learning.closed_loop import Controller, corrections, demonstration_traces, drive
    from lfo_learner.learning.training import train
    from lfo_sim.closed_loop import GridEnv

    trs = demonstration_traces(GridEnv, ["8x8", "32x32-2"], "zz", SIZE, 200)
    model = train(trs, "lfodbn", {"n_states": 6, "n_iter": 5, "n_restarts": 1, "trace_clusters": 0})
    seen: list[tuple] = []
    run = drive(model, SIZE, GridEnv("32x32", "zz"), 40, Controller("argmax", 0.5, 0),
                on_step=lambda _t, msgs, probs, _a: seen.append((msgs, probs)))
    replay = model.control_filter()
    replay.reset()
    for (msgs, probs), a in zip(seen, run.actions):  # the same filter fed the message features plus big = 1
        x = (*SIZE.features_from_msg(msgs[SIZE.perception_topic]), 1)
        np.testing.assert_allclose(replay.predict(np.array(x)), probs, atol=1e-12)
        replay.update(a)
    small = model.control_filter()
    small.reset()
    first = (*SIZE.features_from_msg(seen[0][0][SIZE.perception_topic]), 0)
    assert np.abs(small.predict(np.array(first)) - seen[0][1]).max() > 1e-6  # the size reaches the model
    taught = corrections(model, SIZE, GridEnv, "32x32", "zz", 30, "argmax", 0.5, 0)
    assert taught.x.shape == (30, 9) and (taught.x[:, -1] == 1).all()


def test_supervised_bins_keep_the_episode_columns():
    from lfo_learner.data.binning import fold_bins
    from lfo_learner.data.traces import Trace

    d = _spec_with({"name": "big", "episode": "vacuum_size", "threshold": {"op": ">=", "value": 2}}).to_dict()
    d["features"][1] = {"name": "right_near", "field": "ranges[0]", "bins": {"quantiles": 4, "supervised": 2,
                                                                             "edges": [1.0, 2.0, 3.0]}}
    spec = FeatureSpec.from_dict(d)
    rng = np.random.default_rng(0)
    x = rng.integers(0, 2, (300, 9))
    x[:, 1] = rng.integers(0, 4, 300)
    y = np.where(x[:, 1] >= 2, 3, 0)  # the action changes at the second candidate edge
    x[:150, -1], x[150:, -1] = 0, 1
    tr = Trace(x, y, spec.x_cards, 5)
    chosen, (train_tr,), _ = fold_bins(spec, [tr], [])
    assert chosen.features[1].bins == (2.0,) and chosen.x_cards == (2, 2, 2, 2, 2, 2, 2, 2, 2)
    np.testing.assert_array_equal(train_tr.x[:, -1], x[:, -1])
    np.testing.assert_array_equal(train_tr.x[:, 1], (x[:, 1] >= 2).astype(int))


"""Derived features and helpers (lfo_learner.data.derived): the conjunction "adjacent and not dirt" as the
world's geometry has it, the same rows offline and online, and one-line errors for bad specs."""

from __future__ import annotations

import numpy as np
import pytest

from lfo_learner.data.binning import recode, select_bins
from lfo_learner.data.dataset import load_traces, write_bag
from lfo_learner.data.errors import FeatureSpecError, SpecVersionError
from lfo_learner.data.spec import FeatureSpec, default_spec
from lfo_learner.data.traces import Trace
from lfo_learner.learning.closed_loop import Controller, demonstration_traces, drive
from lfo_learner.learning.online import OnlineStepper
from lfo_learner.learning.training import check_spec, train
from lfo_msgs_py.contract import ACTIONS
from lfo_msgs_py.episode import Episode
from lfo_sim.closed_loop import GridEnv
from lfo_sim.world import MapView

BLOCKED = FeatureSpec.load("vacuum_blocked")
BEAMS = ("right", "up", "left", "down")
SMALL = {"n_states": 4, "n_iter": 4, "n_restarts": 1, "trace_clusters": 0}


def test_the_shipped_spec_reads_dirt_and_blocked_per_beam_and_round_trips():
    assert BLOCKED.feature_names == (*(f"{b}_dirt" for b in BEAMS), *(f"{b}_blocked" for b in BEAMS))
    assert BLOCKED.x_cards == (2,) * 8
    assert [f.name for f in BLOCKED.features if f.helper] == [f"{b}_near" for b in BEAMS]
    again = FeatureSpec.from_dict(BLOCKED.to_dict())
    assert again.to_dict() == BLOCKED.to_dict() and again.feature_names == BLOCKED.feature_names
    assert not default_spec().derives


def _geometry(map_name: str, expert: str, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Per step and beam: the paper's dirt bit, and whether the move that way leaves the vacuum where it is
    (MapView.move: the world's own geometry, walls, obstacles and the map's edge)."""
    env = GridEnv(map_name, expert, seed=1)
    view = MapView.of(env.world.spec)
    paper = default_spec()
    dirt, blocked = [], []
    for _t in range(steps):
        x = paper.features_from_msg(env.observe()[paper.perception_topic])
        pos = env.world.position
        dirt.append([x[2 * b] for b in range(4)])
        blocked.append([int(view.move(pos, ACTIONS.index(b)) == pos) for b in BEAMS])
        env.expert_step()
    return np.asarray(dirt), np.asarray(blocked)


@pytest.mark.parametrize("map_name,expert", [("8x8-2", "str"), ("8x8", "rnd"), ("32x32", "exp")])
def test_blocked_is_the_worlds_own_geometry(map_name, expert):
    """The derived bit is 1 exactly where the move would not move the vacuum, on the 1x1 and the 2x2 vacuum,
    a random walk into walls included; the dirt bits are the paper's."""
    tr = demonstration_traces(GridEnv, [map_name], expert, BLOCKED, 300, seed=1)[0]
    dirt, blocked = _geometry(map_name, expert, 300)
    np.testing.assert_array_equal(tr.x[:, :4], dirt)
    np.testing.assert_array_equal(tr.x[:, 4:], blocked)
    assert 0 < tr.x[:, 4:].mean() < 1
    # where dirt is next to the vacuum the paper's "adjacent" bit is set and the move is not blocked
    paper = demonstration_traces(GridEnv, [map_name], expert, default_spec(), 300, seed=1)[0]
    near_dirt = (paper.x[:, 0::2] == 1) & (paper.x[:, 1::2] == 1)
    if near_dirt.any():
        assert not tr.x[:, 4:][near_dirt].any()


def test_bags_give_the_closed_loops_rows(tmp_path):
    """A bag recorded with the paper's perception, read through the spec: the loader derives the same rows as
    the closed loop's per-message path."""
    paper = demonstration_traces(GridEnv, ["8x8-3", "32x32-2"], "str", default_spec(), 150, seed=2)
    loaded = load_traces([write_bag(tmp_path / "two.mcap", paper)], BLOCKED)
    direct = demonstration_traces(GridEnv, ["8x8-3", "32x32-2"], "str", BLOCKED, 150, seed=2)
    for a, b, p in zip(loaded, direct, paper):
        np.testing.assert_array_equal(a.x, b.x)
        np.testing.assert_array_equal(a.y, p.y)
        assert a.feature_names == BLOCKED.feature_names


def test_the_stepper_gives_the_offline_predictions(tmp_path):
    """The learner node's path: the stepper is fed the 8 scan bits as read (helpers included) and derives
    x_t itself, so its predictions are ``lfo eval``'s, step for step."""
    paper = demonstration_traces(GridEnv, ["8x8", "8x8-2", "8x8-5"], "str", default_spec(), 200, seed=3)
    traces = load_traces([write_bag(tmp_path / "three.mcap", paper)], BLOCKED)
    model = train(traces[:2], "lfodbn", SMALL)
    for tr, raw in zip(traces, paper):
        offline = model.predict_proba_trace(tr)
        s = OnlineStepper(model.make_filter(), BLOCKED)
        st = tr.stamps_ns
        s.episode(Episode(start_stamp_ns=int(st[0]), steps=len(tr), step_period=0.1))
        online = []
        for t, x, y in zip(st.tolist(), raw.x, tr.y.tolist()):  # the message features, before deriving
            online += [p.probs for p in s.scan(t, tuple(int(v) for v in x))[0]]
            s.action(t, y)
        np.testing.assert_allclose(np.array(online), offline, atol=1e-9)


def test_drive_feeds_the_model_the_derived_row():
    """The closed loop's model sees x_t as the loader builds it: its control filter, fed the rows derived from
    the paper's bits of the same run and the actions taken, gives the probabilities the run drove on."""
    trs = demonstration_traces(GridEnv, ["8x8", "8x8-4"], "str", BLOCKED, 200, seed=0)
    model = train(trs, "lfodbn", SMALL)
    paper, seen = default_spec(), []
    run = drive(model, BLOCKED, GridEnv("8x8-2", "str", seed=0), 60, Controller("argmax"),
                on_step=lambda _t, msgs, _p, _a: seen.append(paper.features_from_msg(msgs[paper.perception_topic])))
    filt = model.control_filter()
    filt.reset()
    for x, a, p in zip(BLOCKED.derive(np.asarray(seen)), run.actions, run.probs):
        np.testing.assert_allclose(filt.predict(x), p, atol=1e-12)
        filt.update(a)
    assert BLOCKED.derive(np.asarray(seen)).tolist() != np.asarray(seen).tolist()


def test_write_bag_refuses_traces_read_with_another_spec(tmp_path):
    tr = demonstration_traces(GridEnv, ["8x8"], "str", BLOCKED, 20)[0]
    with pytest.raises(ValueError, match="the paper's 8 binary features"):
        write_bag(tmp_path / "x.mcap", [tr])


def test_a_model_is_refused_with_a_spec_of_other_features_of_the_same_sizes():
    """The paper's 8 bits and vacuum_blocked's have the same cardinalities; the names tell them apart."""
    model = train(demonstration_traces(GridEnv, ["8x8"], "str", BLOCKED, 60), "lfodbn", SMALL)
    check_spec(model, BLOCKED, "m.npz")
    with pytest.raises(ValueError, match="the model's feature 1 is 'up_dirt', the feature spec's is 'right_near'"):
        check_spec(model, default_spec(), "m.npz")


def _spec_with(features=None, derived=None, version=3, **extra):
    d = BLOCKED.to_dict()
    d["version"] = version
    if features is not None:
        d["features"] = features
    if derived is not None:
        d["derived"] = derived
    d.update(extra)
    return d


_FEATS = [{"name": "a", "field": "ranges[0]", "threshold": {"op": "<=", "value": 1.5}},
          {"name": "b", "field": "intensities[0]", "threshold": {"op": ">=", "value": 0.5}}]


@pytest.mark.parametrize("features,derived,match", [
    (_FEATS, [{"name": "c", "all": ["z"]}], "names 'z', which is not a message feature"),
    (_FEATS, [{"name": "c"}], "all and none are both empty"),
    (_FEATS, [{"name": "c", "all": ["a"], "none": ["a"]}], "a in both all and none"),
    (_FEATS, [{"name": "c", "all": ["a", "a"]}], "a feature repeats"),
    (_FEATS, [{"name": "c", "all": ["a"], "any": ["b"]}], "unknown keys any"),
    (_FEATS, [{"name": "c", "all": [1]}], "all must be a list of feature names"),
    (_FEATS, [{"all": ["a"]}], "a derived feature needs a name"),
    (_FEATS, {"name": "c"}, "derived must be a list"),
    (_FEATS, [{"name": "a", "all": ["b"]}], "feature names repeat"),
    ([{**_FEATS[0], "helper": True}, _FEATS[1]], [], "helper features \\['a'\\] are read by no derived feature"),
    ([{**_FEATS[0], "helper": "yes"}, _FEATS[1]], [], "helper must be true or false"),
    ([{"name": "r", "field": "ranges[0]", "bins": {"quantiles": 3}}, _FEATS[1]], [{"name": "c", "all": ["r"]}],
     "whose bins are learned"),
])
def test_bad_derived_features_are_one_line_errors(features, derived, match):
    with pytest.raises(FeatureSpecError, match=match) as exc:
        FeatureSpec.from_dict(_spec_with(features, derived))
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("version", [1, 2])
def test_derived_features_and_helpers_need_version_3(version):
    """A version-2 reader ignores the keys and would read the message features as x_t (the same sizes): the
    files say version 3, which such a reader refuses."""
    with pytest.raises(SpecVersionError, match=f"derived features, helper features need 'version: 3' \\(the spec "
                       f"says version {version}\\)"):
        FeatureSpec.from_dict(_spec_with(version=version))
    assert BLOCKED.version == 3 and FeatureSpec.load("vacuum_blocked_frontier").version == 3


def test_history_reads_the_derived_features_and_not_the_helpers():
    hist = [{"name": "covered", "coverage": {"output": "covered", "moves": {"up": [0, 1]},
                                             "blocked": {"up": {"when": "up_blocked"}}}}]
    spec = FeatureSpec.from_dict(_spec_with(history=hist))
    assert spec.feature_names[8:] == ("covered_up",)
    # reckoned from the derived bit: up moves, then is blocked twice, and the blocked move reads the cell it
    # stays in (covered); without the rule the cell above would read new
    x = np.zeros((3, 8), dtype=np.int64)
    x[:, BLOCKED.feature_names.index("up_blocked")] = [0, 1, 1]
    cols = spec.history().columns(x, np.array([ACTIONS.index("up")] * 3))
    assert cols[:, 0].tolist() == [0, 1, 1]
    hist[0]["coverage"]["blocked"]["up"] = {"when": "up_near"}
    with pytest.raises(FeatureSpecError, match="names 'up_near', a helper \\(left out of x_t\\)"):
        FeatureSpec.from_dict(_spec_with(history=hist))


def test_supervised_bins_are_chosen_on_their_own_column_behind_a_helper():
    """x_t leaves helpers out, so a supervised feature after a helper is read from its x_t column."""
    feats = [{"name": "h", "field": "intensities[1]", "threshold": {"op": ">=", "value": 0.5}, "helper": True},
             {"name": "r", "field": "ranges[0]", "bins": {"quantiles": 3, "supervised": 2, "edges": [1.0, 2.0]}},
             {"name": "k", "field": "intensities[0]", "threshold": {"op": ">=", "value": 0.5}}]
    spec = FeatureSpec.from_dict(_spec_with(feats, [{"name": "not_h", "none": ["h"]}]))
    assert spec.feature_names == ("r", "k", "not_h") and spec.x_column(1) == 0 and spec.x_column(2) == 1
    with pytest.raises(FeatureSpecError, match="is a helper"):
        spec.x_column(0)
    rng = np.random.default_rng(0)
    r = rng.integers(0, 3, 400)
    y = (r == 2).astype(np.int64)  # the action changes at the second candidate edge only
    x = np.stack([r, rng.integers(0, 2, 400), rng.integers(0, 2, 400)], axis=1)
    tr = Trace(x, y, spec.x_cards, 5)
    chosen = select_bins(spec, [tr])
    assert chosen.features[1].bins == (2.0,)
    np.testing.assert_array_equal(recode([tr], spec, chosen)[0].x[:, 0], y)

"""Teacher mode: the expert labels the steps another node drove; training keeps the two actions apart.

The executed action keys the transition (it is what moved the world and the expert's state), the label is
the emission target. Checked in the core (batch EM data, the filter, the loaders) and through real nodes
(the expert in ``mode:=teach`` beside a driving learner, recorded and loaded back).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lfo_learner.data.dataset import load_traces, write_bag
from lfo_learner.data.synthetic import random_dbn_params, sample_traces
from lfo_learner.data.traces import Trace
from lfo_learner.models.dbn import _flatten
from lfo_learner.models.registry import make_model
from lfo_msgs_py import contract as C


def _vacuum_traces(n: int, T: int, seed: int) -> list[Trace]:
    rng = np.random.default_rng(seed)
    params = random_dbn_params(256, 3, 5, rng)
    out = []
    for tr in sample_traces(params, n, T, rng):
        idx = tr.x[:, 0]
        bits = ((idx[:, None] >> np.arange(8)[::-1]) & 1).astype(np.int64)
        out.append(Trace(bits, tr.y, (2,) * 8, 5, feature_names=C.FEATURE_NAMES, action_names=C.ACTIONS,
                         meta={"map": f"m{len(out)}", "expert": "synthetic"}))
    return out


def _teach(tr: Trace, seed: int) -> Trace:
    """The same perceptions, labels y, and an executed action that differs from the label on ~40 % of steps."""
    rng = np.random.default_rng(seed)
    done = np.where(rng.random(len(tr)) < 0.4, rng.integers(0, 5, len(tr)), tr.y)
    return Trace(tr.x, tr.y, tr.x_cards, tr.n_actions, feature_names=tr.feature_names,
                 action_names=tr.action_names, meta=dict(tr.meta), executed=done)


def test_transitions_are_keyed_by_the_executed_action():
    tr = _teach(_vacuum_traces(1, 50, 0)[0], 1)
    assert (tr.executed != tr.y).any()
    d = _flatten([tr], n_fb=5)
    x = tr.x_index()
    assert d.tkey[0] == -1
    np.testing.assert_array_equal(d.tkey[1:], x[1:] * 5 + tr.executed[:-1])  # executed, not the label
    np.testing.assert_array_equal(d.y, tr.y)  # the emission observes the label
    plain = _flatten([Trace(tr.x, tr.y, tr.x_cards, 5)], n_fb=5)
    assert (plain.tkey[1:] != d.tkey[1:]).any()


def test_batch_score_equals_the_filter_fed_both_actions():
    """The batch forward pass (EM's) and the online filter (the node's) agree on a teacher trace, and both
    differ from reading the label as the executed action."""
    train = _vacuum_traces(6, 200, 2)
    model = make_model("lfodbn", n_states=3, n_iter=5, n_restarts=1, random_state=0).fit(
        train + [_teach(t, 10 + i) for i, t in enumerate(train[:3])])
    tr = _teach(_vacuum_traces(1, 120, 3)[0], 4)
    f = model.make_filter()
    f.reset()
    ll = ll_as_label = 0.0
    g = model.make_filter()
    g.reset()
    for t in range(len(tr)):
        ll += float(np.log(f.predict(tr.x[t])[tr.y[t]]))
        f.update(int(tr.y[t]), executed=int(tr.executed[t]))
        ll_as_label += float(np.log(g.predict(tr.x[t])[tr.y[t]]))
        g.update(int(tr.y[t]))
    assert model.score([tr]) == pytest.approx(ll, rel=1e-9, abs=1e-9)
    assert model.score([Trace(tr.x, tr.y, tr.x_cards, 5)]) == pytest.approx(ll_as_label, rel=1e-9, abs=1e-9)
    assert ll != pytest.approx(ll_as_label)


def test_window_and_gru_inputs_take_the_executed_action():
    tr = _teach(_vacuum_traces(1, 40, 5)[0], 6)
    nnk = make_model("nnk", k=2, max_iter=5).fit([tr])
    inputs = nnk.inputs(tr)
    onehot = inputs[1:, -5:]  # the lag-1 action block
    np.testing.assert_array_equal(onehot.argmax(axis=1), tr.executed[:-1])
    gru_prev = np.zeros((len(tr), 5))
    gru_prev[np.arange(1, len(tr)), tr.executed[:-1]] = 1.0
    pytest.importorskip("torch")
    got = make_model("gru", hidden=4, epochs=1).fit([tr]).inputs(tr)[:, -5:]
    np.testing.assert_array_equal(got, gru_prev)


def test_a_teacher_bag_loads_back_with_both_actions(tmp_path):
    traces = [_teach(t, 20 + i) for i, t in enumerate(_vacuum_traces(2, 60, 7))]
    bag = write_bag(tmp_path / "teach.mcap", traces, expert_state=False)
    back = load_traces([bag])
    assert len(back) == 2
    for a, b in zip(traces, back):
        np.testing.assert_array_equal(a.y, b.y)  # /lfo/expert/label
        np.testing.assert_array_equal(a.executed, b.executed)  # /lfo/cmd_vel
        assert b.meta["labelled_steps"] == 120
    plain = write_bag(tmp_path / "plain.mcap", [Trace(t.x, t.y, t.x_cards, 5, meta=t.meta) for t in traces],
                      expert_state=False)
    assert all(t.executed is None for t in load_traces([plain]))


@pytest.mark.ros
def test_the_expert_teaches_while_the_learner_drives(ros_tmp):
    """Real nodes: the learner drives in control mode, the expert (mode:=teach) labels every step on
    /lfo/expert/label and follows the executed commands; the recorder keeps both; the bag loads back with
    y = the labels and executed = the commands, and the labels are what the expert, replayed offline along
    the executed actions, would have chosen."""
    from lfo_learner.learning.training import train_from_bags
    from lfo_learner.tools.processes import ros_env
    from lfo_learner.tools.sessions import run_session
    from lfo_sim.closed_loop import GridEnv

    bags = Path(__file__).resolve().parent.parent / "bags"
    model = ros_tmp / "zz.npz"
    train_from_bags([bags / "zz-8x8-0.mcap", bags / "zz-32x32-0.mcap"], model, kind="lfodbn",
                    config={"n_states": 8, "n_iter": 10, "n_restarts": 1})
    steps = 120
    res = run_session(env=ros_env(), log_dir=ros_tmp / "logs", maps=["8x8-2"], steps=steps, seed=0, expert="zz",
                      label="lfodbn", record_dir=ros_tmp / "rec", expert_params={"mode": "teach"},
                      learner={"model_path": str(model), "mode": "control", "control_policy": "sample", "seed": 3},
                      timeout=240)
    logs = {k: Path(v).read_text() for k, v in res.logs.items()}
    assert res.ok, (res.code, res.codes, logs)
    (trace,) = load_traces(res.files)
    assert len(trace) == steps and trace.executed is not None, trace.meta
    assert trace.meta["labelled_steps"] == steps, (trace.meta, logs["recorder"][-3000:], logs["expert"][-2000:])
    env = GridEnv("8x8-2", "zz", seed=0)
    want = []
    for a in trace.executed.tolist():
        want.append(int(np.argmax(env.expert_probs())))  # ZZ is deterministic: its draw is its argmax
        env.step_action(a)
    assert trace.y.tolist() == want
    assert (trace.y != trace.executed).any(), "the sampling learner never left the expert's path"
    assert "'disagreed': " in logs["expert"] and "'mismatch': 0" in logs["expert"], logs["expert"]

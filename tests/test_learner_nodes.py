"""The learner node over real DDS: replayed bags give exactly ``lfo eval``'s predictions; live and control runs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from rosutil import Probe

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C

pytestmark = pytest.mark.ros

BAGS = Path(__file__).resolve().parent.parent / "bags"
# one quick restart, from the last distinct action (the recommended setting's first restart keeps repeats, for
# SEQ's clock; alone, on ZZ, it scores ~83 % live here instead of ~96 %)
# a quick model for node tests; without trace clusters, which on 3 traces and 10 iterations mislead the first
# 150 steps of 8x8-4 (84 % against 99 %; in the recommended setting, at 20 iterations, they help: 92 -> 99 %)
FAST = {"n_states": 8, "n_iter": 10, "n_restarts": 1, "history_depths": (1,), "trace_clusters": 0}


def _trained(tmp_path_factory, name: str, bags: list[str], spec: str | None = None) -> Path:
    """A quick LfODBN trained on committed bags, saved under a module-wide temp dir."""
    from lfo_learner.learning.training import train_from_bags

    out = tmp_path_factory.mktemp("model") / name
    train_from_bags([BAGS / b for b in bags], out, kind="lfodbn", config=FAST, spec=spec)
    return out


@pytest.fixture(scope="module")
def zz_model(tmp_path_factory):
    return _trained(tmp_path_factory, "zz.npz", ["zz-8x8-0.mcap", "zz-8x8-2-0.mcap", "zz-32x32-0.mcap"])


PRED_TOPICS = [C.TOPIC_PREDICTED_CMD_VEL, C.TOPIC_PREDICTED_ACTION_PROBS, C.TOPIC_PREDICTED_BELIEF]


@pytest.fixture(scope="module")
def zz_size_model(tmp_path_factory):
    """A model whose spec reads the vacuum's size from /lfo/episode (an episode feature)."""
    return _trained(tmp_path_factory, "zz-size.npz", ["zz-8x8-0.mcap", "zz-32x32-0.mcap"], "vacuum_size")


@pytest.fixture(scope="module")
def exp_coverage_model(tmp_path_factory):
    """A model whose spec dead-reckons the cells covered (history features, appended by the node's filter)."""
    return _trained(tmp_path_factory, "exp-coverage.npz", ["exp-8x8-0.mcap", "exp-8x8-2-0.mcap"], "vacuum_coverage")


@pytest.fixture(scope="module")
def exp_blocked_model(tmp_path_factory):
    """A model whose spec derives "blocked" from two scan features (helpers left out of x_t) and dead-reckons
    the frontier along the derived bits."""
    return _trained(tmp_path_factory, "exp-blocked.npz", ["exp-8x8-0.mcap", "exp-8x8-2-0.mcap"],
                    "vacuum_blocked_frontier")


def test_replayed_bag_gives_the_same_predictions_as_offline_eval(start, zz_model):
    _replay_equals_offline(start, zz_model, BAGS / "zz-8x8-3-0.mcap")


def test_a_spec_with_the_vacuums_size_from_the_episode_gives_offline_eval_live(start, zz_size_model):
    """The node takes the episode feature from /lfo/episode, as the loader takes it from the bag's."""
    _replay_equals_offline(start, zz_size_model, BAGS / "zz-32x32-2-0.mcap", size=2)


def test_a_spec_with_history_features_gives_offline_eval_live(start, exp_coverage_model):
    """The node's filter dead-reckons the covered cells from the scans and commands, as the loader does."""
    _replay_equals_offline(start, exp_coverage_model, BAGS / "exp-8x8-3-0.mcap")


def test_a_spec_with_derived_features_gives_offline_eval_live(start, exp_blocked_model):
    """The node reads the 8 scan features, derives x_t's message part and the frontier from it, as the loader."""
    _replay_equals_offline(start, exp_blocked_model, BAGS / "exp-8x8-3-0.mcap")


def _replay_equals_offline(start, model_path: Path, bag: Path, size: int | None = None) -> None:
    from lfo_learner.data.dataset import load_traces
    from lfo_learner.learning.training import load_with_spec

    model, spec, _ = load_with_spec(model_path)
    trace = load_traces([bag], spec)[0]
    if size is not None:
        assert spec.episode_features and (trace.x[:, -1] == int(size >= 2)).all()
    offline = model.predict_proba_trace(trace)
    n = len(trace)
    with Probe(PRED_TOPICS) as probe:
        # a long action_timeout: a replay at full speed on a loaded machine may stall for seconds, and this test
        # is about equality (the timeout has a test of its own)
        learner = start("learner", "lfo_learner", "learner", {"model_path": str(model_path), "action_timeout": 60.0})
        probe.wait_matched(PRED_TOPICS)
        player = start("player", "lfo_learner", "player",
                       {"rate": 0.0, "wait_topics": [C.TOPIC_SCAN, C.TOPIC_CMD_VEL, C.TOPIC_EPISODE]}, extra=[str(bag)])
        assert player.wait(120) == 0, player.output()
        probe.wait_for(lambda: probe.count(C.TOPIC_PREDICTED_ACTION_PROBS) >= n, 60, "all predictions")
        assert learner.stop() == 0, learner.output()
        preds = sorted(codecs.decode_action(m) for m in probe.msgs[C.TOPIC_PREDICTED_CMD_VEL])
        probs = sorted(codecs.decode_distribution(m) for m in probe.msgs[C.TOPIC_PREDICTED_ACTION_PROBS])
        beliefs = probe.msgs[C.TOPIC_PREDICTED_BELIEF]
    assert [s for s, _ in preds] == list(trace.stamps_ns)
    assert [a for _, a in preds] == list(np.argmax(offline, axis=1))
    online = np.array([p for _, _, p in probs])
    np.testing.assert_allclose(online, offline, atol=1e-6)
    assert len(beliefs) == n and len(beliefs[0].probabilities) == model.n_states_
    log = learner.output()
    assert f"{n} steps" in log and "'missing_actions': 0" in log and "'out_of_order': 0" in log, log


def test_bad_model_file_stops_the_node_with_a_clear_message(start, tmp_path):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"PK\x03\x04 definitely not a model")
    proc = start("learner", "lfo_learner", "learner", {"model_path": str(bad)})
    assert proc.wait(60) == 2
    assert "broken.npz" in proc.output() and "cannot use the model" in proc.output()
    missing = start("learner2", "lfo_learner", "learner", {"model_path": str(tmp_path / "nope.npz")})
    assert missing.wait(60) == 2 and "nope.npz" in missing.output()


def test_the_node_trains_with_the_state_weights_it_is_given(start, tmp_path):
    """``train_bags`` with ``cpt_state_weights:=bias`` writes a model whose rows keep a bias per state (how STR
    drives); the option on another kind stops the node with a one-line message."""
    import time

    from lfo_learner.models.io import load_model

    out = tmp_path / "str-bias.npz"
    bag = str(BAGS / "str-8x8-2-0.mcap")
    proc = start("learner", "lfo_learner", "learner", {"train_bags": [bag], "model_path": str(out), "states": 4,
                                                       "cpt_state_weights": "bias"})
    deadline = time.monotonic() + 120
    while not out.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert out.exists(), proc.output()
    assert load_model(out)[0].cpt_state_weights == "bias"
    bad = start("learner2", "lfo_learner", "learner", {"train_bags": [bag], "model_path": str(tmp_path / "bn.npz"),
                                                       "model": "bn", "cpt_state_weights": "bias"})
    assert bad.wait(60) == 2 and "cpt_state_weights bias is LfODBN's, not bn's" in bad.output()
    assert "Traceback" not in bad.output()


def test_live_prediction_and_closed_loop_control(start, zz_model):
    steps = 150
    with Probe([C.TOPIC_LEARNER_STATUS, *PRED_TOPICS]) as probe:
        learner = start("learner", "lfo_learner", "learner", {"model_path": str(zz_model), "status_period": 0.2})
        probe.wait_matched(PRED_TOPICS)
        expert = start("expert", "lfo_sim", "expert", {"expert": "zz", "min_subscribers": 2})
        sim = start("simulator", "lfo_sim", "simulator", {"map": "8x8-4", "steps": steps, "expert": "zz",
                                                          "min_subscribers": 2})
        assert sim.wait(120) == 0, sim.output()
        probe.wait_for(lambda: probe.count(C.TOPIC_PREDICTED_CMD_VEL) >= steps, 30, "predictions")

        def status():
            msgs = probe.msgs[C.TOPIC_LEARNER_STATUS]
            return {kv.key: kv.value for kv in msgs[-1].status[0].values} if msgs else {}

        probe.wait_for(lambda: status().get("steps") == str(steps), 30, "status with every step")
        # the model scores ~96 % on this map offline; a memoryless BN ~65 %: memory must show live
        assert float(status()["accuracy_percent"]) >= 90.0
        expert.stop()
        learner.stop()

    with Probe([C.TOPIC_CMD_VEL, C.TOPIC_PREDICTED_ACTION_PROBS]) as probe:
        control = start("controller", "lfo_learner", "learner", {"model_path": str(zz_model), "mode": "control",
                                                                 "control_policy": "argmax"})
        probe.wait_matched([C.TOPIC_CMD_VEL, C.TOPIC_PREDICTED_ACTION_PROBS])  # the probe hears from step 0
        sim2 = start("simulator2", "lfo_sim", "simulator", {"map": "8x8-4", "steps": steps, "expert": "lfodbn",
                                                            "min_subscribers": 1, "step_timeout": 5.0})
        assert sim2.wait(120) == 0, sim2.output() + control.output()
        probe.wait_for(lambda: probe.count(C.TOPIC_CMD_VEL) >= steps and
                       probe.count(C.TOPIC_PREDICTED_ACTION_PROBS) >= steps, 30, "every command")
        commanded = dict(codecs.decode_action(m) for m in probe.msgs[C.TOPIC_CMD_VEL])
        chosen = {}
        for m in probe.msgs[C.TOPIC_PREDICTED_ACTION_PROBS]:
            stamp, names, probs = codecs.decode_distribution(m)
            assert m.chosen == int(np.argmax(probs)) and names == list(C.ACTIONS)  # argmax policy
            chosen[stamp] = m.chosen
    assert len(commanded) == steps and commanded == chosen  # every step drove the filter's own choice
    out = sim2.output()
    summary = json.loads(out.split("episode 0 done: ")[1].split(" counts")[0])
    counts = json.loads(out.split("episode 0 done: ")[1].split(" counts ")[1].splitlines()[0])
    assert summary["steps"] == steps and counts["timeouts"] == 0
    assert control.stop() == 0


def test_a_missing_action_is_closed_after_action_timeout_and_counted(start, zz_model):
    """The expert goes silent after a scan: after action_timeout the step closes on the model's own guess."""
    with Probe([C.TOPIC_LEARNER_STATUS, C.TOPIC_PREDICTED_CMD_VEL]) as probe:
        start("learner", "lfo_learner", "learner", {"model_path": str(zz_model), "action_timeout": 0.3,
                                                    "status_period": 0.1})
        pub = probe.publisher(C.TOPIC_SCAN)
        probe.wait_for(lambda: pub.get_subscription_count() >= 1, 60, "the learner's scan subscription")
        probe.wait_matched([C.TOPIC_PREDICTED_CMD_VEL])
        pub.publish(codecs.encode_scan([1, 2, 3, 4], [False, True, False, False], 100_000_000, 8))
        probe.wait_for(lambda: probe.count(C.TOPIC_PREDICTED_CMD_VEL) >= 1, 30, "the prediction")

        def status():
            msgs = probe.msgs[C.TOPIC_LEARNER_STATUS]
            return {kv.key: kv.value for kv in msgs[-1].status[0].values} if msgs else {}

        probe.wait_for(lambda: status().get("missing_actions") == "1", 30, "the timed-out step")
        assert status()["steps"] == "1" and status()["accuracy_percent"] == "no steps yet"


def test_min_command_publishers_holds_the_perception_until_the_command_reader_matched(start, zz_model):
    """A world starts once the learner reads its scans; with min_command_publishers the learner reads them only
    after its command reader has matched a writer, so the first commands cannot pass it by."""
    with Probe([]) as probe:
        start("learner", "lfo_learner", "learner", {"model_path": str(zz_model), "min_command_publishers": 1})
        episode, scan = probe.publisher(C.TOPIC_EPISODE), probe.publisher(C.TOPIC_SCAN)
        probe.wait_for(lambda: episode.get_subscription_count() >= 1, 60, "the learner's episode reader")
        assert scan.get_subscription_count() == 0  # the episode and command readers exist; the scan one not yet
        probe.publisher(C.TOPIC_CMD_VEL)
        probe.wait_for(lambda: scan.get_subscription_count() >= 1, 60, "the scan reader after a command writer")

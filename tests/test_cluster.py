"""EM on a real loopback Dask cluster (lfo issue 14): equal to the single-process fit, survives a killed worker,
fails early and in one line on an unreachable scheduler or a shard set too big for a worker.

Every cluster here is a LocalCluster of worker processes bound to 127.0.0.1 (no dashboard): no traffic leaves
loopback. The whole module takes ~20 s.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from lfo_learner.data.dataset import load_traces, write_bag  # noqa: E402
from lfo_learner.data.spec import default_spec  # noqa: E402
from lfo_learner.data.synthetic import random_dbn_params, sample_traces  # noqa: E402
from lfo_learner.learning.cluster import (  # noqa: E402
    ClusterError,
    ClusterMemoryError,
    ClusterSource,
    assign_shards,
    connect,
    parse_address,
)
from lfo_learner.models.dbn import IOHMM, DBNModel  # noqa: E402

TABLES = ("start_", "trans_table_", "trans_backoff_", "emit_table_", "emit_backoff_", "loglik_history_",
          "data_loglik_history_")


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory) -> list[str]:
    d = tmp_path_factory.mktemp("cluster-bags")
    rng = np.random.default_rng(7)
    params = random_dbn_params(256, 3, 5, rng)
    for b in range(5):  # unsorted names: the fit's order is the sorted paths'
        traces = sample_traces(params, 2 + b % 2, 150, rng, x_cards=(2,) * 8)
        write_bag(d / f"bag-{(3 * b) % 5}.mcap", traces, expert_state=False)
    return [str(p) for p in d.glob("*.mcap")]


@pytest.fixture(scope="module")
def client():
    with connect("local:2") as c:
        yield c


def _assert_same_fit(a: DBNModel, b: DBNModel) -> None:
    assert a.n_states_ == b.n_states_ and a.control_states_ == b.control_states_
    none = np.zeros(0, dtype=np.int64)  # a loaded model has no labels (they are not stored)
    np.testing.assert_array_equal(getattr(a, "trace_cluster_labels_", none), getattr(b, "trace_cluster_labels_", none))
    np.testing.assert_array_equal(a.trans_keys_, b.trans_keys_)
    np.testing.assert_array_equal(a.emit_keys_, b.emit_keys_)
    for name in TABLES:
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-9, err_msg=name)
    assert a.state_scores_.keys() == b.state_scores_.keys()
    for k in a.state_scores_:
        assert a.state_scores_[k] == pytest.approx(b.state_scores_[k], rel=1e-9)


def test_cluster_is_loopback_only(client) -> None:
    info = client.scheduler_info()
    assert info["address"].startswith("tcp://127.0.0.1:")
    assert len(info["workers"]) == 2 and all(w.startswith("tcp://127.0.0.1:") for w in info["workers"])
    assert all(d["nthreads"] == 1 for d in info["workers"].values())


@pytest.mark.parametrize("config", [
    {"n_states": 3, "n_iter": 6, "n_restarts": 3},  # history init, a mixture of 3 parallel restarts
    {"n_states": 3, "n_iter": 4, "n_restarts": 3, "history_depths": (-3, 2, 3)},  # the recommended labels
    {"n_states": "auto", "state_candidates": (2, 3), "n_iter": 4, "n_restarts": 2, "cpt": "emission"},
    {"n_states": 3, "n_iter": 5, "n_restarts": 2, "init_modes": 3, "combine": "best"},
    {"n_states": 2, "n_iter": 4, "n_restarts": 2, "cpt": "emission", "trace_clusters": 2},  # trace pieces
    # the split start and the reassignment rounds score every trace in one round per model (trace_scores)
    {"n_states": 2, "n_iter": 4, "n_restarts": 1, "trace_clusters": 3, "trace_cluster_init": "split"},
])
def test_cluster_fit_equals_the_single_process_fit(client, bags, config) -> None:
    ref = DBNModel(**config).fit(load_traces(sorted(bags)))
    source = ClusterSource.load(client, bags, default_spec(), n_fb=5)
    assert source.n_traces == ref.fit_stats_["n_traces"] and source.n_steps == ref.fit_stats_["n_steps"]
    msgs: list[tuple[str, float]] = []
    m = DBNModel(**config).fit_source(source, progress=lambda msg, f: msgs.append((msg, f)))
    _assert_same_fit(m, ref)
    # progress per iteration with the (penalised) log-likelihood, fractions never going back
    assert any("iteration" in msg and "J/step" in msg for msg, _ in msgs)
    fracs = [f for _, f in msgs]
    assert fracs == sorted(fracs) and fracs[-1] == 1.0
    # bytes per step held on the workers: the y, keys and context indices of the steps (int64)
    mem = source.memory()
    assert 30 <= mem["bytes_per_step"] <= 100


def test_iohmm_on_the_cluster_equals_the_single_process_fit(client, bags) -> None:
    config = {"n_states": 2, "n_iter": 5, "n_restarts": 2}
    ref = IOHMM(**config).fit(load_traces(sorted(bags)))
    m = IOHMM(**config).fit_source(ClusterSource.load(client, bags, default_spec(), n_fb=1))
    _assert_same_fit(m, ref)


def test_a_worker_killed_mid_iteration_is_replaced_and_the_fit_is_the_same(bags) -> None:
    config = {"n_states": 3, "n_iter": 8, "n_restarts": 1, "tol": 0.0}
    ref = DBNModel(**config).fit(load_traces(sorted(bags)))
    with connect("local:2") as c:
        source = ClusterSource.load(c, bags, default_spec(), n_fb=5)
        pids = c.run(os.getpid)
        victim = sorted(pids.items())[0]
        rounds = {"n": 0}
        killed: list[int] = []

        def kill_on_third_round() -> None:  # tasks of the round are submitted, results not in yet
            rounds["n"] += 1
            if rounds["n"] == 6 and not killed:
                os.kill(victim[1], signal.SIGKILL)
                killed.append(victim[1])

        source.shards.on_submit = kill_on_third_round
        m = DBNModel(**config).fit_source(source)
        assert killed
        alive = c.run(os.getpid)
        assert victim[1] not in alive.values()
    _assert_same_fit(m, ref)


def test_a_shard_set_bigger_than_the_worker_memory_fails_before_loading(bags) -> None:
    import dask

    # the nanny must not kill the tiny worker before the check runs: no memory management at all
    off = {f"distributed.worker.memory.{k}": False for k in ("target", "spill", "pause", "terminate")}
    with dask.config.set(off), connect("local:1", memory_limit="100kB") as c:
        t0 = time.monotonic()
        with pytest.raises(ClusterMemoryError, match="memory limit") as err:
            ClusterSource.load(c, bags, default_spec(), n_fb=5)
        assert time.monotonic() - t0 < 5 and "\n" not in str(err.value)
        assert not c.who_has()  # nothing was loaded


def test_assignment_balances_shards_over_workers() -> None:
    owners = assign_shards([5, 4, 3, 3, 1], {"a": 0, "b": 0})
    load = {w: sum(n for n, o in zip([5, 4, 3, 3, 1], owners) if o == w) for w in ("a", "b")}
    assert sorted(load.values()) == [8, 8]


def test_addresses() -> None:
    assert parse_address("local:3") == ("local", 3)
    assert parse_address("tcp://127.0.0.1:8786") == ("remote", "tcp://127.0.0.1:8786")
    assert parse_address("127.0.0.1:8786") == ("remote", "tcp://127.0.0.1:8786")
    for bad in ("local:0", "local:x", "tcp://127.0.0.1", "http//x"):
        with pytest.raises(ClusterError):
            parse_address(bad)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_unreachable_scheduler_fails_in_one_line_within_the_timeout(bags, tmp_path: Path, capsys) -> None:
    from lfo_learner.cli import main

    t0 = time.monotonic()
    rc = main(["train", *bags, "-o", str(tmp_path / "m.npz"), "--cluster", f"tcp://127.0.0.1:{_free_port()}",
               "--cluster-timeout", "2"])
    err = capsys.readouterr().err
    assert rc == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "cannot reach the Dask scheduler" in lines[0] and "within 2 s" in lines[0], err
    assert time.monotonic() - t0 < 15
    assert not (tmp_path / "m.npz").exists()
    assert main(["train", *bags, "-o", str(tmp_path / "m.npz"), "--cluster", "local:0"]) == 2
    assert "local:N needs a worker count" in capsys.readouterr().err


def test_lfo_train_on_a_local_cluster_equals_lfo_train(bags, tmp_path: Path, capsys) -> None:
    from lfo_learner.cli import main
    from lfo_learner.models.io import load_model

    common = ["--states", "3", "--iterations", "4", "--restarts", "2", "--cpt", "tabular", "--json"]
    out = {}
    for name, extra in (("single", []), ("cluster", ["--cluster", "local:2"])):
        assert main(["train", *bags, "-o", str(tmp_path / f"{name}.npz"), *common, *extra]) == 0
        meta = json.loads(capsys.readouterr().out)
        out[name] = load_model(tmp_path / f"{name}.npz")[0]
    assert meta["cluster"]["workers"] == 2 and meta["cluster"]["shards"] == len(bags)
    assert 30 <= meta["cluster"]["bytes_per_step_on_workers"] <= 100
    _assert_same_fit(out["cluster"], out["single"])


def test_bench_cluster_prints_its_contract_on_a_small_set(tmp_path: Path) -> None:
    """``lfo bench cluster --json``'s keys, on a set small enough for a test (the figures mean nothing here)."""
    from lfo_learner.benchmarks.cluster import run

    res = run(steps=8_000, n_bags=2, states=3, iterations=2, data=tmp_path, worker_counts=(1, 2), repeats=1)
    assert res["steps"] == 8_000 and res["single_step_iters_per_s"] > 0
    assert [w["n"] for w in res["workers"]] == [1, 2] and all(w["step_iters_per_s"] > 0 for w in res["workers"])
    assert res["ratio_1_worker_vs_single"] > 0 and res["ratio_2_vs_1_workers"] > 0
    json.dumps(res)

"""Benchmark: LfODBN EM step·iterations/s on a loopback Dask cluster of 1 and 2 workers (1 thread each) against
the single-process fit, in the same run (lfo issue 14).

The data: a synthetic vacuum-world bag set (``--bags`` files, ``--steps`` steps in all, 1000-step episodes,
sampled from a random |C| = 8 LfODBN) written once by :func:`lfo_learner.data.dataset.write_bag` into
``--data`` and reused by later runs. Every fit is the same: ``--states`` states, ``--iterations`` EM
iterations (tol 0), one random start, tabular CPTs; the fits' tables agree (checked). Timed: the fit
itself (contexts, init, the iterations, the final log-likelihood), not the bag loading or the flattening of the
traces into EM's arrays, which each side does once (the workers from the bag paths, the single process into one
``LocalSource``); step·iterations/s = steps x iterations / fit seconds, the best of
``--repeats`` fits, each cluster fit followed by a single-process fit (so both see the same machine load).

Also reported: per-iteration bytes each way per shard task (the CPT tables down, the expected counts up),
the median E-step round, the load average (the machine may be shared), bytes per step on the workers.

The default size, 4 x 10^6 steps, makes one iteration take about a second in one process (~3.5 M
step·iterations/s), as the issue asks ("one iteration takes seconds"). At 10^6 steps an E-step round is
~0.3 s and the engine's fixed cost per round (~50-80 ms: the tables' upload, two or three task round trips, the
counts' download) shows as a ~20 % loss; it is O(tables), not O(steps).

    lfo bench cluster [--steps 4000000] [--iterations 8] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_DATA = Path("runs/bench-cluster/bags")
EPISODE = 1000


def _write_one(args: tuple[str, int, int]) -> str:
    from lfo_learner.data.dataset import write_bag
    from lfo_learner.data.synthetic import random_dbn_params, sample_traces

    path, steps, seed = args
    params = random_dbn_params(256, 8, 5, np.random.default_rng(0))  # one model for every bag
    rng = np.random.default_rng(1000 + seed)
    traces = sample_traces(params, max(1, steps // EPISODE), EPISODE, rng, x_cards=(2,) * 8)
    for k, tr in enumerate(traces):
        tr.meta.update({"id": f"b{seed}-ep{k}", "map": "bench", "expert": "synthetic"})
    tmp = Path(path).with_suffix(".part")
    write_bag(tmp, traces, expert_state=False, clock=False, step_period=0.001)
    tmp.rename(path)
    return path


def make_bag_set(directory: Path, steps: int, n_bags: int) -> list[str]:
    """The synthetic bag set (written in parallel the first time; reused when complete)."""
    directory.mkdir(parents=True, exist_ok=True)
    per = int(np.ceil(steps / n_bags / EPISODE)) * EPISODE
    paths = [str(directory / f"synthetic-{per}-{i:03d}.mcap") for i in range(n_bags)]
    todo = [(p, per, i) for i, p in enumerate(paths) if not Path(p).exists()]
    if todo:
        with ProcessPoolExecutor(max_workers=min(2, len(todo))) as pool:
            list(pool.map(_write_one, todo))
    return paths


def _config(states: int, iterations: int) -> dict[str, Any]:
    return {"n_states": states, "n_iter": iterations, "tol": 0.0, "n_restarts": 1, "init": "random",
            "cpt": "tabular"}


DEFAULT_STEPS = 4_000_000


def run(steps: int = DEFAULT_STEPS, n_bags: int = 8, states: int = 16, iterations: int = 8,
        data: Path = DEFAULT_DATA, worker_counts: tuple[int, ...] = (1, 2), repeats: int = 2) -> dict[str, Any]:
    from lfo_learner.data.dataset import load_traces
    from lfo_learner.data.spec import default_spec
    from lfo_learner.learning.cluster import ClusterSource, connect
    from lfo_learner.models import inference
    from lfo_learner.models.dbn import DBNModel, LocalSource, _flatten

    load0 = os.getloadavg()[0]
    paths = make_bag_set(Path(data), steps, n_bags)
    inference.warmup()
    traces = load_traces(sorted(paths))
    n = int(sum(len(t) for t in traces))
    cfg = _config(states, iterations)
    first = traces[0]
    local = LocalSource(_flatten(traces, first.n_actions), x_cards=first.x_cards, n_actions=first.n_actions,
                        feature_names=first.feature_names, action_names=first.action_names)
    del traces  # the single process keeps EM's flat arrays, as the workers do

    def single_fit() -> tuple[float, DBNModel]:
        t0 = time.perf_counter()
        model = DBNModel(**cfg).fit_source(local)
        return n * iterations / (time.perf_counter() - t0), model

    single, ref = single_fit()
    K, A = states, 5
    n_t, n_e = len(ref.trans_keys_), len(ref.emit_keys_)
    table_bytes = 8 * (K + n_t * K * K + n_e * A * K)
    out: dict[str, Any] = {"steps": n, "single_step_iters_per_s": 0.0, "workers": []}
    for w in worker_counts:
        with connect(f"local:{w}") as client:
            client.run(inference.warmup)
            source = ClusterSource.load(client, paths, default_spec(), n_fb=A)
            best = 0.0
            for _ in range(repeats):  # interleaved with the single-process fit: the machine may be shared
                t0 = time.perf_counter()
                m = DBNModel(**cfg).fit_source(source)
                best = max(best, n * iterations / (time.perf_counter() - t0))
                single = max(single, single_fit()[0])
            rounds = sorted(r["seconds"] for r in source.shards.rounds)
            mem = source.memory()
        np.testing.assert_allclose(m.emit_table_, ref.emit_table_, rtol=1e-6, atol=1e-12)
        out["workers"].append({
            "n": w,
            "step_iters_per_s": round(best, 1),
            "estep_round_seconds_median": round(rounds[len(rounds) // 2], 4),
            "bytes_per_step_on_workers": round(mem["bytes_per_step"], 1),
        })
    out["single_step_iters_per_s"] = round(single, 1)
    by_n = {d["n"]: d["step_iters_per_s"] for d in out["workers"]}
    out.update({
        "states": states,
        "iterations": iterations,
        "shards": len(paths),
        "bytes_down_per_shard_task": table_bytes,
        "bytes_up_per_shard_task": table_bytes,
        "ratio_1_worker_vs_single": round(by_n[1] / single, 3) if 1 in by_n else None,
        "ratio_2_vs_1_workers": round(by_n[2] / by_n[1], 3) if 1 in by_n and 2 in by_n else None,
        "loadavg_1min_before_after": [round(load0, 2), round(os.getloadavg()[0], 2)],
        "cpus": os.cpu_count(),
    })
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="lfo bench cluster", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", type=int, default=DEFAULT_STEPS,
                   help="steps in the bag set (default 4 x 10^6: one EM iteration takes about a second)")
    p.add_argument("--bags", type=int, default=8, help="bag files = shards (default 8)")
    p.add_argument("--states", type=int, default=16, help="|C| (default 16)")
    p.add_argument("--iterations", type=int, default=8, help="EM iterations per fit (default 8)")
    p.add_argument("--data", type=Path, default=DEFAULT_DATA, help=f"bag set directory (default {DEFAULT_DATA})")
    p.add_argument("--repeats", type=int, default=2,
                   help="fits per worker count, each followed by a single-process fit; best of each (default 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    if min(args.steps, args.bags, args.states, args.iterations, args.repeats) < 1:
        print("lfo bench cluster: --steps, --bags, --states, --iterations and --repeats must be >= 1", file=sys.stderr)
        return 2
    res = run(args.steps, args.bags, args.states, args.iterations, args.data, repeats=args.repeats)
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"{res['steps']:,} steps, |C|={res['states']}, {res['iterations']} iterations, {res['shards']} shards "
          f"(load average {res['loadavg_1min_before_after']} on {res['cpus']} cores)")
    print(f"single process : {res['single_step_iters_per_s']:>12,.0f} step·iter/s")
    for w in res["workers"]:
        print(f"{w['n']} worker(s)    : {w['step_iters_per_s']:>12,.0f} step·iter/s  (E-step round "
              f"{w['estep_round_seconds_median']:.3f} s, {w['bytes_per_step_on_workers']:.0f} B/step on workers)")
    print(f"1 worker / single: x{res['ratio_1_worker_vs_single']} (aim >= 0.85); 2 / 1 workers: "
          f"x{res['ratio_2_vs_1_workers']} (aim >= 1.6); {res['bytes_down_per_shard_task']:,} B per shard "
          "task each way per iteration")
    return 0


if __name__ == "__main__":
    sys.exit(main())

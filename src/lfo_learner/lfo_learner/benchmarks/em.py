"""EM speed of our LfODBN against hmmlearn's CategoricalHMM on the same action sequences.

Why this benchmark: the LfODBN is a richer model than an HMM (its transition and emission depend on the
perception and the previous action), yet its EM must not be slower than a compiled plain-HMM EM, or the
35-fold evaluation and ``n_states="auto"`` become too slow. Figures are step-iterations per second,
T x (EM iterations actually run) / wall seconds, best of ``repeats``, both measured in this process
(numba compilation excluded by a warm-up; hmmlearn with tol=0 and a fixed n_iter; threading env
variables are left as they are). Data: traces of 1000 steps with 8 binary features taking ~40 of the 256
values (as a vacuum expert's perception does) and 5 actions drawn from a random LfODBN.

Usage: ``python -m lfo_learner.benchmarks.em [--json] [--iters N] [--repeats R]``.
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from typing import Sequence

import numpy as np

from lfo_learner.data.synthetic import random_dbn_params, sample_traces
from lfo_learner.data.traces import Trace
from lfo_learner.models import inference as fb
from lfo_learner.models.dbn import DBNModel

DEFAULT_CASES: tuple[tuple[int, int], ...] = ((1000, 4), (1000, 16), (6000, 4), (6000, 16))


def make_traces(T: int, seed: int, trace_len: int = 1000, n_seen: int = 40) -> list[Trace]:
    """T steps as traces of ``trace_len``: sparse 8-bit perceptions and 5 actions from a random LfODBN."""
    rng = np.random.default_rng(seed)
    params = random_dbn_params(n_seen, 4, 5, rng, peaked=True)
    values = rng.choice(256, size=n_seen, replace=False)
    out = []
    for n in [trace_len] * (T // trace_len) + ([T % trace_len] if T % trace_len else []):
        (tr,) = sample_traces(params, 1, n, rng)
        xi = values[tr.x[:, 0]]
        bits = (xi[:, None] >> np.arange(7, -1, -1)) & 1
        out.append(Trace(x=bits, y=tr.y, x_cards=(2,) * 8, n_actions=5))
    return out


def _time_lfo(traces: list[Trace], K: int, iters: int, seed: int) -> tuple[float, int]:
    m = DBNModel(n_states=K, n_iter=iters, tol=0.0, n_restarts=1, random_state=seed)
    t0 = time.perf_counter()
    m.fit(traces)
    dt = time.perf_counter() - t0
    return dt, len(m.loglik_history_) - 1


def _time_hmmlearn(traces: list[Trace], K: int, iters: int, seed: int, implementation: str) -> tuple[float, int]:
    from hmmlearn.hmm import CategoricalHMM

    y = np.concatenate([tr.y for tr in traces])[:, None]
    lengths = [len(tr) for tr in traces]
    hmm = CategoricalHMM(
        n_components=K, n_features=5, n_iter=iters, tol=0.0, random_state=seed, implementation=implementation
    )
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "model is not converging" when round-off makes one step negative
        hmm.fit(y, lengths)
    dt = time.perf_counter() - t0
    return dt, int(hmm.monitor_.iter)


def run(
    cases: Sequence[tuple[int, int]] = DEFAULT_CASES, repeats: int = 3, seed: int = 0, iters: int = 20
) -> dict:
    """Measure every (T, |C|) case; returns ``{"cases": [{"T", "states", "lfo_step_iters_per_s", ...}]}``."""
    fb.warmup()
    rows = []
    for T, K in cases:
        traces = make_traces(int(T), seed)
        _time_lfo(traces[:1], K, 1, seed)  # first use of this |C|: any lazy work outside the timing
        best = {"lfo": np.inf, "hmm_log": np.inf, "hmm_scaling": np.inf}
        its = {}
        for r in range(repeats):
            for name in ("lfo", "hmm_log", "hmm_scaling"):
                if name == "lfo":
                    dt, n_it = _time_lfo(traces, K, iters, seed + r)
                else:
                    dt, n_it = _time_hmmlearn(traces, K, iters, seed + r, name[4:])
                rate = T * n_it / dt
                if dt / max(n_it, 1) < best[name]:
                    best[name] = dt / max(n_it, 1)
                    its[name] = rate
        rows.append(
            {
                "T": int(T),
                "states": int(K),
                "iterations": int(iters),
                "lfo_step_iters_per_s": float(its["lfo"]),
                "hmmlearn_step_iters_per_s": float(its["hmm_log"]),
                "hmmlearn_scaling_step_iters_per_s": float(its["hmm_scaling"]),
                "speedup_vs_hmmlearn": float(its["lfo"] / its["hmm_log"]),
            }
        )
    return {"cases": rows, "repeats": int(repeats), "seed": int(seed)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--iters", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    res = run(repeats=args.repeats, seed=args.seed, iters=args.iters)
    if args.json:
        print(json.dumps(res, indent=2))
        return 0
    print(f"{'T':>6} {'|C|':>4} {'lfo':>12} {'hmmlearn':>12} {'hmm(scal.)':>12} {'speed-up':>9}   step*iter/s")
    for c in res["cases"]:
        print(
            f"{c['T']:>6} {c['states']:>4} {c['lfo_step_iters_per_s']:>12.3g} {c['hmmlearn_step_iters_per_s']:>12.3g}"
            f" {c['hmmlearn_scaling_step_iters_per_s']:>12.3g} {c['speedup_vs_hmmlearn']:>8.1f}x"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

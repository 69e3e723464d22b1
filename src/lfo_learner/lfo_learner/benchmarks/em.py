"""EM speed of our LfODBN against hmmlearn's fastest CategoricalHMM on the same action sequences.

Why this benchmark: the LfODBN is a richer model than an HMM (its transition and emission depend on the
perception and the previous action), yet its EM must not be slower than a compiled plain-HMM EM, or the
35-fold evaluation and ``n_states="auto"`` become too slow. The target is at least 2x hmmlearn's *fastest*
implementation on every case.

What each side computes, per EM iteration, on the same T steps (traces of 1000), |C| states, 5 symbols:

* lfo (``DBNModel``, tabular CPTs): a scaled forward-backward in which step t uses the transition matrix
  of its context (x_t, y_{t-1}) (~200 distinct K x K matrices) and the emission row of x_t (40 contexts),
  the expected counts per context, and the MAP M-step with back-off of every context table plus the log
  prior of the result (the objective J). That is strictly more work than an HMM's iteration.
* hmmlearn (``CategoricalHMM``): a scaled (``implementation="scaling"``, C++) or log-space (``"log"``)
  forward-backward with one K x K matrix, its expected counts and its M-step. Both implementations run in
  every round; the figure compared against is the faster one's (by median rate), named in the output.

How it is measured, so that a shared, noisy machine still gives an honest ratio:

* Time per EM iteration, setup excluded on both sides: each side stamps the clock right after each M-step
  (lfo through ``fit``'s progress callback, hmmlearn through its convergence monitor, the hook its docs
  show), and the figure is the median interval between consecutive stamps (one iteration pre-empted by
  another process does not count as the cost of EM). Whole-fit seconds (with each side's initialisation)
  are reported beside it. Both sides fit with tol=0 and the same ``iters``.
* Threads pinned and stated: numpy's BLAS (threadpoolctl) and numba (``set_num_threads``) get the same
  count for both sides, 1 by default. hmmlearn's C++ loops are single-threaded whatever the setting.
* Rounds interleaved: every round runs every side once, in alternating order (ABBA), and the ratio is
  taken per round (lfo / fastest hmmlearn, same round); the result is the median of those ratios, with
  their min and max. Rates are the medians over rounds.
* OpenBLAS: the BLAS kernel in use and any ``OPENBLAS_CORETYPE`` / ``OPENBLAS_L2_SIZE`` setting are
  reported (those variables select a slower kernel on some processors; they are read when numpy loads, so
  unset them in the benchmark's command to remove them).
* The feature-CPT LfODBN (``cpt="features"``, log-linear CPTs fitted by L-BFGS) is an extra row, and the
  recommended configuration's CPTs (``cpt="emission"`` with shared weights, :func:`recommended_cpt`) another:
  same data, fewer iterations (they are ~2-30x slower per iteration than the tabular CPTs) and at most 3 rounds.

Data: traces of 1000 steps with 8 binary features taking ~40 of the 256 values (as a vacuum expert's
perception does) and 5 actions drawn from a random LfODBN.

Usage: ``python -m lfo_learner.benchmarks.em [--json] [--repeats ROUNDS] [--iters N] [--threads 1,2]
[--no-features]``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from typing import Any, Callable, Sequence

import numpy as np

from lfo_learner.data.synthetic import random_dbn_params, sample_traces
from lfo_learner.data.traces import Trace
from lfo_learner.models import inference as fb
from lfo_learner.models.dbn import DBNModel

DEFAULT_CASES: tuple[tuple[int, int], ...] = ((1000, 4), (1000, 16), (6000, 4), (6000, 16))
HMMLEARN_IMPLEMENTATIONS: tuple[str, ...] = ("scaling", "log")
#: Feature CPTs: EM iterations per fit and rounds (each iteration runs L-BFGS on both CPTs).
FEATURE_ITERS, FEATURE_ROUNDS = 4, 3
_OPENBLAS_VARS = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")

#: One timed fit: (whole-fit seconds, seconds per EM iteration, EM iterations run).
Timing = tuple[float, float, int]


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


def _per_iteration(t_start: float, t_end: float, stamps: list[float]) -> Timing:
    """Seconds per EM iteration: the median interval between consecutive post-M-step stamps (robust to an
    iteration that another process pre-empted; whole fit / iterations if only one ran, setup included)."""
    whole = t_end - t_start
    n = len(stamps)
    per = float(np.median(np.diff(stamps))) if n >= 2 else whole / max(n, 1)
    return whole, per, n


def recommended_cpt() -> dict[str, Any]:
    """The CPT part of the recommended LfODBN configuration (``cpt`` and its penalties), timed as its own row:
    the fit cost users get by default, beside the paper's tabular CPTs that the ratio to hmmlearn is about."""
    from lfo_learner.learning.training import RECOMMENDED_LFODBN

    return {k: v for k, v in RECOMMENDED_LFODBN.items() if k.startswith("cpt")}


def time_lfo(traces: list[Trace], K: int, iters: int, seed: int, cpt: str = "tabular", **config: Any) -> Timing:
    """One ``DBNModel.fit`` (one restart, tol=0), stamped after every EM iteration's M-step; ``config``: more
    DBNModel parameters (the recommended CPT's penalties)."""
    stamps: list[float] = []

    def progress(message: str, fraction: float) -> None:
        if message.startswith("restart"):  # one per EM iteration; the final "done" line is not one
            stamps.append(time.perf_counter())

    m = DBNModel(n_states=K, n_iter=iters, tol=0.0, n_restarts=1, random_state=seed, cpt=cpt,
                 **config)
    t0 = time.perf_counter()
    m.fit(traces, progress=progress)
    return _per_iteration(t0, time.perf_counter(), stamps)


def time_hmmlearn(traces: list[Trace], K: int, iters: int, seed: int, implementation: str) -> Timing:
    """One ``CategoricalHMM.fit`` of the same action sequences (tol=0), stamped after every M-step."""
    from hmmlearn.base import ConvergenceMonitor
    from hmmlearn.hmm import CategoricalHMM

    stamps: list[float] = []

    class StampedMonitor(ConvergenceMonitor):
        """hmmlearn reports every iteration's lower bound right after its M-step: stamp it there."""

        def report(self, log_prob: float) -> None:
            stamps.append(time.perf_counter())
            super().report(log_prob)

    y = np.concatenate([tr.y for tr in traces])[:, None]
    lengths = [len(tr) for tr in traces]
    hmm = CategoricalHMM(
        n_components=K, n_features=5, n_iter=iters, tol=0.0, random_state=seed, implementation=implementation
    )
    hmm.monitor_ = StampedMonitor(hmm.tol, hmm.n_iter, hmm.verbose)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "model is not converging" when round-off makes one step negative
        hmm.fit(y, lengths)
    return _per_iteration(t0, time.perf_counter(), stamps)


def _features_available() -> bool:
    try:
        DBNModel(cpt="features")._validate()
    except Exception:  # noqa: BLE001 - any refusal means "not in this version"
        return False
    return True


def _pin_threads(n: int):
    """Context manager pinning numpy's BLAS and numba to ``n`` threads (restores numba's count after)."""
    import contextlib

    import numba
    from threadpoolctl import threadpool_limits

    if n > numba.config.NUMBA_NUM_THREADS:
        raise ValueError(f"--threads {n}: numba has only {numba.config.NUMBA_NUM_THREADS} threads here")

    @contextlib.contextmanager
    def pinned():
        before = numba.get_num_threads()
        with threadpool_limits(limits=n):
            numba.set_num_threads(n)
            try:
                yield
            finally:
                numba.set_num_threads(before)

    return pinned()


def environment() -> dict[str, Any]:
    """What the figures ran on: library versions, the BLAS kernels (threadpoolctl) and OpenBLAS variables."""
    import hmmlearn
    import numba
    from threadpoolctl import threadpool_info

    blas = [
        {k: p.get(k) for k in ("internal_api", "version", "architecture", "threading_layer")}
        for p in threadpool_info()
    ]
    return {
        "numpy": np.__version__,
        "numba": numba.__version__,
        "hmmlearn": hmmlearn.__version__,
        "blas": blas,
        "openblas_env": {v: os.environ[v] for v in _OPENBLAS_VARS if v in os.environ},
        "cpus": os.cpu_count(),
    }


def _median(v: Sequence[float]) -> float:
    return float(np.median(np.asarray(v, dtype=float)))


def _case(T: int, K: int, rounds: int, iters: int, seed: int, features: bool) -> dict[str, Any]:
    """All rounds of one (T, |C|) case at the current thread setting."""
    traces = make_traces(T, seed)
    sides: dict[str, Callable[[int], Timing]] = {"lfo": lambda r: time_lfo(traces, K, iters, seed + r)}
    for impl in HMMLEARN_IMPLEMENTATIONS:
        sides[f"hmmlearn_{impl}"] = lambda r, impl=impl: time_hmmlearn(traces, K, iters, seed + r, impl)
    # the extra rows (feature CPTs): row key -> DBNModel CPT parameters, each timed as the side "lfo_<key>"
    extra = {"features": {"cpt": "features"}, "recommended": recommended_cpt()} if features else {}
    for key, cfg in extra.items():
        sides[f"lfo_{key}"] = lambda r, cfg=cfg: time_lfo(traces, K, FEATURE_ITERS, seed + r, **cfg)
    # warm-up on one trace: compilation, caches and lazy imports stay out of the rounds
    time_lfo(traces[:1], K, 2, seed)
    for impl in HMMLEARN_IMPLEMENTATIONS:
        time_hmmlearn(traces[:1], K, 2, seed, impl)
    for cfg in extra.values():
        time_lfo(traces[:1], K, 2, seed, **cfg)
    runs: dict[str, list[Timing]] = {name: [] for name in sides}
    names = list(sides)
    for r in range(rounds):
        for name in names if r % 2 == 0 else names[::-1]:  # ABBA: drift in the machine's load cancels out
            if name.removeprefix("lfo_") in extra and r >= FEATURE_ROUNDS:
                continue
            runs[name].append(sides[name](r))

    def rates(name: str) -> list[float]:
        return [T / per for _, per, _ in runs[name]]

    by_impl = {impl: _median(rates(f"hmmlearn_{impl}")) for impl in HMMLEARN_IMPLEMENTATIONS}
    fastest = max(by_impl, key=by_impl.get)
    hmm_rates = rates(f"hmmlearn_{fastest}")
    ratios = [a / b for a, b in zip(rates("lfo"), hmm_rates)]
    row: dict[str, Any] = {
        "T": int(T),
        "states": int(K),
        "symbols": 5,
        "rounds": int(rounds),
        "iterations": int(iters),
        "lfo_step_iters_per_s": _median(rates("lfo")),
        "hmmlearn_step_iters_per_s": by_impl[fastest],
        "hmmlearn_implementation": fastest,
        "hmmlearn_step_iters_per_s_by_implementation": by_impl,
        "ratio_median": _median(ratios),
        "ratio_min": float(min(ratios)),
        "ratio_max": float(max(ratios)),
        "lfo_iterations_run": int(np.median([n for _, _, n in runs["lfo"]])),
        "hmmlearn_iterations_run": int(np.median([n for _, _, n in runs[f"hmmlearn_{fastest}"]])),
        "lfo_fit_seconds": _median([w for w, _, _ in runs["lfo"]]),
        "hmmlearn_fit_seconds": _median([w for w, _, _ in runs[f"hmmlearn_{fastest}"]]),
    }
    for key, config in extra.items():
        f_rates = rates(f"lfo_{key}")
        f_ratios = [a / b for a, b in zip(f_rates, hmm_rates)]
        row[key] = {
            "cpt": config["cpt"],
            "config": config,
            "iterations": FEATURE_ITERS,
            "rounds": len(f_rates),
            "step_iters_per_s": _median(f_rates),
            "ratio_median": _median(f_ratios),
            "ratio_min": float(min(f_ratios)),
            "ratio_max": float(max(f_ratios)),
            "fit_seconds": _median([w for w, _, _ in runs[f"lfo_{key}"]]),
        }
    return row


def run(
    cases: Sequence[tuple[int, int]] = DEFAULT_CASES,
    repeats: int = 7,
    seed: int = 0,
    iters: int = 20,
    threads: Sequence[int] = (1,),
    features: bool = True,
) -> dict[str, Any]:
    """Measure every (T, |C|) case at every thread count, in ``repeats`` interleaved rounds.

    Returns ``{"cases": [{"T", "states", "threads", "lfo_step_iters_per_s", "hmmlearn_step_iters_per_s",
    "hmmlearn_implementation", "ratio_median", "ratio_min", "ratio_max", ...}], "environment": {...}, ...}``;
    ``features`` adds the ``cpt="features"`` and ``"recommended"`` rows to each case (when this DBNModel has
    feature CPTs).
    """
    if repeats < 1 or iters < 2:
        raise ValueError(f"need at least 1 round and 2 EM iterations (got {repeats} rounds, {iters} iterations)")
    with_features = bool(features) and _features_available()
    fb.warmup()
    rows = []
    for n in threads:
        with _pin_threads(int(n)):
            for T, K in cases:
                row = _case(int(T), int(K), int(repeats), int(iters), int(seed), with_features)
                rows.append({"threads": int(n), **row})
    return {
        "cases": rows,
        "repeats": int(repeats),
        "seed": int(seed),
        "threads": [int(n) for n in threads],
        "features": "measured" if with_features else ("not requested" if not features else "unavailable"),
        "environment": environment(),
    }


def format_text(res: dict[str, Any]) -> str:
    """The human-readable table of :func:`run`'s result."""
    lines = [
        f"{'thr':>3} {'T':>6} {'|C|':>4} {'lfo':>10} {'hmmlearn':>10} {'impl':>8}  {'ratio (median [min, max])':<26}"
        " step*iter/s, per EM iteration"
    ]
    for c in res["cases"]:
        lines.append(
            f"{c['threads']:>3} {c['T']:>6} {c['states']:>4} {c['lfo_step_iters_per_s']:>10.4g}"
            f" {c['hmmlearn_step_iters_per_s']:>10.4g} {c['hmmlearn_implementation']:>8}"
            f"  x{c['ratio_median']:.2f} [{c['ratio_min']:.2f}, {c['ratio_max']:.2f}]"
        )
        for key in ("features", "recommended"):
            f = c.get(key)
            if f:
                lines.append(
                    f"{'':>3} {'':>6} {'':>4} {f['step_iters_per_s']:>10.4g} {'':>10} {key:>8}"
                    f"  x{f['ratio_median']:.2f} [{f['ratio_min']:.2f}, {f['ratio_max']:.2f}]"
                    f"  (cpt={f['cpt']}, {f['iterations']} iterations, {f['rounds']} rounds)"
                )
    env = res["environment"]
    blas = ", ".join(f"{b['internal_api']} {b['version']} {b['architecture']}" for b in env["blas"]) or "none"
    lines.append(
        f"{res['repeats']} interleaved rounds; threads pinned (BLAS and numba) to {res['threads']}; "
        f"BLAS: {blas}; OpenBLAS variables: {env['openblas_env'] or 'unset'}; feature CPTs: {res['features']}"
    )
    return "\n".join(lines)


def _threads(text: str) -> tuple[int, ...]:
    try:
        out = tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a comma-separated list of thread counts") from None
    if not out or any(n < 1 for n in out):
        raise argparse.ArgumentTypeError(f"{text!r}: thread counts must be >= 1")
    return out


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not >= 1")
    return value


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    ap.add_argument("--repeats", type=_positive, default=7, help="interleaved rounds (default 7)")
    ap.add_argument("--iters", type=_positive, default=20, help="EM iterations per fit (default 20, at least 2)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=_threads, default=(1,), metavar="N,N,...",
                    help="thread counts for both sides (BLAS and numba), e.g. 1,2 (default 1)")
    ap.add_argument("--no-features", action="store_true", help="skip the cpt=features and recommended-CPT rows")
    args = ap.parse_args(argv)
    try:
        res = run(repeats=args.repeats, seed=args.seed, iters=args.iters, threads=args.threads,
                  features=not args.no_features)
    except ValueError as exc:
        print(f"lfo bench em: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(res, indent=2) if args.json else format_text(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The paper's Table 1 protocol: leave-one-map-out accuracy per expert, for every model, in two settings.

Pure Python (no rclpy). For each expert, the 7 traces (one per map) give 7 folds: train on 6, predict every
action of the 7th given x_t and the past (the argmax of the model's filter), and pool the correct
predictions over the 7 000 test steps. Settings:

* ``paper``: the paper's own — |C| = 4, 20 EM iterations, one random start, no smoothing priors;
* ``best``: our recommended defaults (:data:`lfo_learner.learning.training.DEFAULTS`), the same for all experts,
  chosen on development maps only (never these maps; LfODBN's emission over the perception's features).

Besides the pooled accuracy, each fold records the accuracy on *change points* (steps whose action differs
from the previous step's, :func:`change_points`): there "keep doing it" is wrong, so memory decides.

The Oracle column predicts with the expert's own recorded distribution (its true internal state): the
ceiling of this metric. Folds run in parallel processes (``workers``).
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from lfo_learner.data.traces import Trace

ROWS = ("RND", "STR", "ZZ", "SEQ", "EXP")
#: Column name -> model kind.
COLUMNS: dict[str, str] = {"NN": "nn", "BN": "bn", "NNk2": "nnk", "BNk2": "bnk", "IOHMM": "iohmm",
                           "LfODBN": "lfodbn", "Oracle": "oracle", "GRU": "gru"}
#: The paper's Table 1, for the side-by-side.
PAPER_TABLE1: dict[str, dict[str, float]] = {
    "RND": {"NN": 32.0, "BN": 30.9, "NNk2": 32.0, "BNk2": 31.0, "IOHMM": 31.0, "LfODBN": 31.1},
    "STR": {"NN": 40.0, "BN": 40.7, "NNk2": 85.1, "BNk2": 84.8, "IOHMM": 77.2, "LfODBN": 84.3},
    "ZZ": {"NN": 41.3, "BN": 40.9, "NNk2": 73.7, "BNk2": 91.6, "IOHMM": 65.2, "LfODBN": 83.4},
    "SEQ": {"NN": 43.2, "BN": 36.2, "NNk2": 66.4, "BNk2": 51.9, "IOHMM": 85.8, "LfODBN": 88.2},
    "EXP": {"NN": 48.4, "BN": 49.3, "NNk2": 79.1, "BNk2": 77.6, "IOHMM": 65.3, "LfODBN": 79.3},
    "Avg": {"NN": 41.0, "BN": 39.6, "NNk2": 67.26, "BNk2": 67.38, "IOHMM": 64.9, "LfODBN": 72.3},
}


@dataclass
class FoldResult:
    setting: str
    expert: str
    column: str
    test_map: str
    correct: int
    steps: int
    seconds: float
    log_likelihood: float
    n_states: int | None = None
    loglik_history: list[float] | None = None
    change_correct: int = 0  # correct predictions on steps whose action differs from the previous step's
    change_steps: int = 0


def setting_config(setting: str, kind: str, seed: int = 0) -> dict[str, Any]:
    """Model configuration of a column in a setting (see the module docstring)."""
    from lfo_learner.learning.training import model_config
    from lfo_learner.models.registry import model_params

    cfg = model_config(kind, setting=setting)
    params = model_params(kind)
    for name in ("random_state", "seed"):
        if name in params:
            cfg.setdefault(name, seed)
    return cfg


def _fold_job(args: tuple) -> FoldResult:
    setting, expert, column, kind, train, test, seed = args
    from lfo_learner.models.base import evaluate
    from lfo_learner.models.registry import make_model

    t0 = time.perf_counter()
    model = make_model(kind, **setting_config(setting, kind, seed))
    if kind != "oracle":
        model.fit(train)
    res = evaluate(model, [test])
    hist = getattr(model, "loglik_history_", None)
    correct = res.correct_mask if res.correct_mask is not None else np.zeros(len(test), dtype=bool)
    change = change_points(test.y)
    return FoldResult(setting, expert, column, str(test.meta.get("map", "?")), int(np.trace(res.confusion)),
                      res.steps, time.perf_counter() - t0, res.log_likelihood, getattr(model, "n_states_", None),
                      [float(v) for v in hist] if hist is not None else None,
                      int(correct[change].sum()), int(change.sum()))


def change_points(y: np.ndarray) -> np.ndarray:
    """Steps whose action differs from the previous step's (never the first): where memory decides, since
    "keep doing what you did" is right everywhere else."""
    y = np.asarray(y)
    out = np.zeros(len(y), dtype=bool)
    out[1:] = y[1:] != y[:-1]
    return out


def expert_of(trace: Trace) -> str:
    return str(trace.meta.get("expert", "?")).upper()


def group_by_expert(traces: Sequence[Trace]) -> dict[str, list[Trace]]:
    """Traces per expert row (RND, STR, ...), each list sorted by map name."""
    groups: dict[str, list[Trace]] = {}
    for tr in traces:
        groups.setdefault(expert_of(tr), []).append(tr)
    for g in groups.values():
        g.sort(key=lambda t: str(t.meta.get("map", "")))
    return groups


def run_table1(by_expert: Mapping[str, Sequence[Trace]], *, settings: Sequence[str] = ("paper", "best"),
               columns: Sequence[str] = tuple(c for c in COLUMNS if c != "GRU"), seed: int = 0,
               workers: int | None = None,
               progress: Callable[[str, float], None] | None = None,
               cluster: str | None = None, spec: Any = None) -> tuple[dict, list[FoldResult]]:
    """Run every (setting, expert, column, fold); returns ({setting: TABLE}, fold results).

    ``cluster`` (``tcp://HOST:PORT`` or ``local:N``): every fold is one task on that Dask cluster instead of
    a local process pool (the folds' traces are small; each fold is an independent fit and evaluation).

    ``spec``: the feature spec the traces were read with. If it has supervised bins (read with their candidate
    edges, as ``load_traces`` leaves them), each fold chooses them on its training traces only and every
    column of the fold learns and is scored on the same chosen bins (:func:`lfo_learner.data.binning.fold_bins`).

    TABLE maps each row (experts present, then ``Avg``) to {column: accuracy %} pooled over that row's folds.
    """
    folds: dict[tuple[str, int], tuple[list[Trace], Trace]] = {}

    def fold_data(expert: str, i: int) -> tuple[list[Trace], Trace]:
        if (expert, i) not in folds:
            traces = by_expert[expert]
            train = [t for j, t in enumerate(traces) if j != i]
            test = traces[i]
            if spec is not None and spec.needs_selection:
                from lfo_learner.data.binning import fold_bins

                _chosen, train, (test,) = fold_bins(spec, train, [test])
            folds[expert, i] = (train, test)
        return folds[expert, i]

    # A column whose configuration is the same in two settings (the baselines) is run once and shared.
    jobs: dict[tuple, tuple] = {}
    wanted: list[tuple[str, tuple]] = []
    for setting in settings:
        for expert, traces in by_expert.items():
            for column in columns:
                kind = COLUMNS[column]
                cfg_key = json.dumps(setting_config(setting, kind, seed), sort_keys=True)
                for i in range(len(traces)):
                    key = (expert, column, i, cfg_key)
                    if key not in jobs:
                        train, test_i = fold_data(expert, i)
                        jobs[key] = (setting, expert, column, kind, train, test_i, seed)
                    wanted.append((setting, key))
    # Heaviest first, so the pool's tail is short.
    weight = {"lfodbn": 4, "iohmm": 3, "gru": 5, "nnk": 2, "nn": 2}
    order = sorted(jobs, key=lambda k: -weight.get(jobs[k][3], 1))
    done: dict[tuple, FoldResult] = {}
    workers = workers or min(os.cpu_count() or 1, 2)
    if cluster is not None:
        done.update(_folds_on_cluster(cluster, order, jobs, progress))
    elif workers <= 1:
        for n, key in enumerate(order):
            done[key] = _fold_job(jobs[key])
            if progress:
                progress(f"{jobs[key][1]} {jobs[key][2]}", (n + 1) / len(order))
    else:
        with ProcessPoolExecutor(max_workers=workers, initializer=_worker_init) as pool:
            for n, (key, res) in enumerate(zip(order, pool.map(_fold_job, [jobs[k] for k in order], chunksize=1))):
                done[key] = res
                if progress:
                    progress(f"{res.expert} {res.column}", (n + 1) / len(order))
    results = [dataclasses.replace(done[key], setting=setting) for setting, key in wanted]
    return tables_from_folds(results, settings, columns), results


def _folds_on_cluster(address: str, order: list[tuple], jobs: dict[tuple, tuple],
                      progress: Callable[[str, float], None] | None) -> dict[tuple, FoldResult]:
    """Each fold as a task on the cluster, heaviest first; results as they complete."""
    from distributed import as_completed

    from lfo_learner.learning.cluster import connect

    with connect(address) as client:
        futures = {client.submit(_fold_job, jobs[k], pure=False, key=f"lfo-fold-{n}-{os.getpid()}-{id(jobs)}"): k
                   for n, k in enumerate(order)}
        out: dict[tuple, FoldResult] = {}
        for n, fut in enumerate(as_completed(futures)):
            res = fut.result()
            out[futures[fut]] = res
            if progress:
                progress(f"{res.expert} {res.column}", (n + 1) / len(order))
    return out


def _worker_init() -> None:
    # One BLAS thread per worker: the pool already uses the cores.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass


def tables_from_folds(results: Sequence[FoldResult], settings: Sequence[str], columns: Sequence[str]) -> dict:
    out: dict[str, dict[str, dict[str, float]]] = {}
    for setting in settings:
        table: dict[str, dict[str, float]] = {}
        rows = [r for r in ROWS if any(f.expert == r and f.setting == setting for f in results)]
        rows += sorted({f.expert for f in results if f.setting == setting} - set(rows))
        for row in rows:
            table[row] = {}
            for col in columns:
                fs = [f for f in results if f.setting == setting and f.expert == row and f.column == col]
                if fs:
                    table[row][col] = 100.0 * sum(f.correct for f in fs) / max(sum(f.steps for f in fs), 1)
        table["Avg"] = {col: float(np.mean([table[r][col] for r in rows if col in table[r]]))
                        for col in columns if any(col in table[r] for r in rows)}
        out[setting] = table
    return out


def change_point_tables(results: Sequence[FoldResult], settings: Sequence[str], columns: Sequence[str]) -> dict:
    """{setting: {expert: {column: accuracy % on change points}}} pooled over folds (see :func:`change_points`)."""
    out: dict[str, dict[str, dict[str, float]]] = {}
    for setting in settings:
        table: dict[str, dict[str, float]] = {}
        rows = [r for r in ROWS if any(f.expert == r and f.setting == setting for f in results)]
        rows += sorted({f.expert for f in results if f.setting == setting} - set(rows))
        for row in rows:
            table[row] = {}
            for col in columns:
                fs = [f for f in results if f.setting == setting and f.expert == row and f.column == col]
                if fs:
                    steps = max(sum(f.change_steps for f in fs), 1)
                    table[row][col] = 100.0 * sum(f.change_correct for f in fs) / steps
        out[setting] = table
    return out


def markdown_table(table: Mapping[str, Mapping[str, float]], paper: Mapping[str, Mapping[str, float]] | None = None,
                   title: str = "") -> str:
    """A markdown table; with ``paper``, each cell reads ``ours (paper)``."""
    cols = list(next(iter(table.values())).keys())
    lines = [f"**{title}**", ""] if title else []
    lines.append("| | " + " | ".join(cols) + " |")
    lines.append("|---|" + "---:|" * len(cols))
    for row, vals in table.items():
        cells = []
        for c in cols:
            v = vals.get(c)
            s = "" if v is None else f"{v:.1f}"
            p = (paper or {}).get(row, {}).get(c)
            if p is not None and s:
                s += f" ({p:.1f})"
            cells.append(s)
        lines.append(f"| {row} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"

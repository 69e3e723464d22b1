"""How far a robot bag's perception can go: change points of a count table told the demonstrator's true memory.

Why: `lfo experiment robot` asks LfODBN for 90 % of the Oracle's change-point accuracy. The Oracle knows the
demonstrator's whole state, its continuous parts included (the angle turned since a turn began, the odometry
pose). This script measures what the *perception* leaves undetermined even when the memory is given: per
demonstrator, leave-one-room-out as in `lfo experiment robot` (the same per-fold supervised bins), it fits
p(Y_t | memory_t, x_t) by counts with back-off (to memory and the first feature, then memory alone, each
level adding 2 pseudo-counts of the coarser one) and predicts the held-out room's steps with the true memory.
It is not a learner (it is handed what LfODBN must infer); it bounds what a model of this perception can do.

The memory is the bag's expert-state records, read generically on each fold's training traces: the fields
with at most ``--max-values`` distinct values that are not counters (a field that never decreases within an
episode, as a number of laps, is left out: it fragments the table and decides nothing). Continuous fields
(angles, poses) are left out. Folds leave one trace out per demonstrator, as `lfo experiment robot` does
(one room per trace in a recorded set).

    .venv/bin/python scripts/robot_ceiling.py --bags bags/diffdrive [--feature-spec turtlebot3] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from lfo_learner.data.binning import fold_bins
from lfo_learner.data.dataset import load_traces, spec_of
from lfo_learner.data.spec import FeatureSpec
from lfo_learner.data.traces import Trace
from lfo_learner.errors import LfoLearnerError
from lfo_learner.learning.experiments import change_points, group_by_expert


def memory_fields(traces: list[Trace], max_values: int) -> list[str]:
    """The state fields that are the demonstrator's discrete memory (module docstring)."""
    values: dict[str, set] = defaultdict(set)
    counter: dict[str, bool] = defaultdict(lambda: True)
    for tr in traces:
        last: dict[str, object] = {}
        for rec in tr.expert_state or []:
            for k, v in rec["state"].items():
                values[k].add(json.dumps(v))
                number = isinstance(v, (int, float)) and not isinstance(v, bool)
                if not number or (isinstance(last.get(k), (int, float)) and v < last[k]):
                    counter[k] = False
                last[k] = v if number else None
    return sorted(k for k, vs in values.items()
                  if len(vs) <= max_values and not counter[k] and all(not _is_float(v) for v in vs))


def _is_float(text: str) -> bool:
    v = json.loads(text)
    return isinstance(v, float) and not float(v).is_integer()


def _keys(tr: Trace, fields: list[str]) -> list[tuple]:
    return [tuple(json.dumps(rec["state"].get(k)) for k in fields) for rec in tr.expert_state or []]


def fold_ceiling(train: list[Trace], test: Trace, fields: list[str]) -> np.ndarray:
    """Per test step, whether the memory-informed count table predicts the demonstrator's action."""
    A = test.n_actions
    levels = (lambda m, x: (m, tuple(x)), lambda m, x: (m, int(x[0])), lambda m, x: (m,))
    tables: list[dict] = [defaultdict(lambda: np.zeros(A)) for _ in levels]
    for tr in train:
        for m, x, y in zip(_keys(tr, fields), tr.x, tr.y):
            for level, tab in zip(levels, tables):
                tab[level(m, x)][y] += 1
    correct = np.zeros(len(test), dtype=bool)
    for t, (m, x) in enumerate(zip(_keys(test, fields), test.x)):
        p = np.full(A, 1.0 / A)
        for level, tab in reversed(list(zip(levels, tables))):
            cnt = tab.get(level(m, x))
            if cnt is not None:
                p = (cnt + 2.0 * p) / (cnt.sum() + 2.0)
        correct[t] = int(np.argmax(p)) == int(test.y[t])
    return correct


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bags", default="bags/diffdrive", help="directory of robot bags with expert-state records")
    ap.add_argument("--feature-spec", default="turtlebot3", help="feature spec (default: the shipped turtlebot3)")
    ap.add_argument("--max-values", type=int, default=10, help="most distinct values of a memory field (10)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    files = sorted(Path(args.bags).glob("*.mcap"))
    if not files:
        print(f"robot_ceiling: no .mcap bags in {args.bags}", file=sys.stderr)
        return 2
    try:
        out = ceilings(files, FeatureSpec.load(args.feature_spec), args.max_values)
    except LfoLearnerError as exc:
        print(f"robot_ceiling: {exc}", file=sys.stderr)
        return 2
    if not out:
        print("robot_ceiling: no demonstrator with two or more traces carrying expert-state records", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(out))
    else:
        for expert, r in out.items():
            memory = ", ".join(r["memory"]) or "-"
            print(f"{expert:>14}: all steps {r['all_steps']:5.1f} %, change points {r['change_points']:5.1f} % "
                  f"(90 % of the Oracle's: {0.9 * r['oracle_change_points']:5.1f}); memory {memory}")
    return 0


def ceilings(files: list[Path], spec: FeatureSpec, max_values: int) -> dict[str, dict]:
    """Per demonstrator with >= 2 traces: the fields used as memory and the ceiling's figures (%)."""
    traces = load_traces(files, spec, lenient=True)
    spec = spec_of(traces, spec)
    out: dict[str, dict] = {}
    for expert, trs in group_by_expert(traces).items():
        if len(trs) < 2 or any(tr.expert_state is None or tr.oracle_probs is None for tr in trs):
            continue
        fields: set[str] = set()
        hits = n = cp_hits = cp_n = oracle_cp = 0
        for i in range(len(trs)):
            _chosen, train, (test,) = fold_bins(spec, [t for j, t in enumerate(trs) if j != i], [trs[i]])
            memory = memory_fields(train, max_values)
            fields.update(memory)
            ok, cp = fold_ceiling(train, test, memory), change_points(test.y)
            oracle_ok = np.argmax(test.oracle_probs, axis=1) == test.y
            hits, n = hits + int(ok.sum()), n + len(ok)
            cp_hits, cp_n = cp_hits + int(ok[cp].sum()), cp_n + int(cp.sum())
            oracle_cp += int(oracle_ok[cp].sum())
        if not cp_n:
            continue
        out[expert] = {"memory": sorted(fields), "all_steps": 100.0 * hits / n,
                       "change_points": 100.0 * cp_hits / cp_n, "oracle_change_points": 100.0 * oracle_cp / cp_n}
    return out


if __name__ == "__main__":
    raise SystemExit(main())

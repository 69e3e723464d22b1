"""``lfo experiment table1``: the paper's Table 1 on the recorded bags, in the paper's and our best setting.

Reads the 35 bags (5 experts x 7 maps, ``bags/`` by default), runs leave-one-map-out per expert for NN, BN,
NNk2, BNk2, IOHMM, LfODBN, the Oracle and (when PyTorch is installed, unless ``--no-gru``) the GRU, and
writes into ``--out``: ``table1.md`` (ours beside the paper's), ``folds.json`` (every fold), and plots
(accuracy bars per setting, EM log-likelihood curves, a belief-over-time heatmap per expert).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="reproduce the paper's experiments")
    esub = p.add_subparsers(dest="experiment", metavar="NAME")
    esub.required = True
    t = esub.add_parser("table1", help="leave-one-map-out accuracy of every model on the 35 traces",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    t.add_argument("--bags", default="bags", help="directory (or glob) of the recorded bags (default bags/)")
    t.add_argument("--feature-spec", default="default",
                   help="feature spec every column reads the bags with (default: the paper's; vacuum_size adds "
                   "the vacuum's size from the episode description, vacuum_coverage the cells covered so far, "
                   "vacuum_frontier the way to the nearest cell not yet covered)")
    t.add_argument("--out", default="runs/table1", help="output directory (default runs/table1)")
    t.add_argument("--settings", default="paper,best", help="comma-separated: paper, best")
    t.add_argument("--no-gru", action="store_true", help="leave the GRU column out")
    t.add_argument("--no-plots", action="store_true")
    t.add_argument("--workers", type=int, default=0, help="parallel processes (default: up to 2)")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="run the folds as tasks on a Dask cluster (tcp://HOST:PORT, or local:N loopback workers)")
    t.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    t.set_defaults(func=table1)
    from lfo_learner.commands import experiment_worlds  # lfo experiment robot, lfo experiment closed-loop

    experiment_worlds.register(esub)


def _bag_files(spec: str) -> list[Path]:
    p = Path(spec)
    if p.is_dir():
        return sorted(p.glob("*.mcap"))
    import glob

    return sorted(Path(x) for x in glob.glob(spec))


def table1(args: argparse.Namespace) -> int:
    from lfo_learner.data.dataset import load_traces
    from lfo_learner.data.spec import FeatureSpec
    from lfo_learner.errors import LfoLearnerError
    from lfo_learner.learning.experiments import (
        COLUMNS,
        PAPER_TABLE1,
        change_point_tables,
        group_by_expert,
        markdown_table,
        run_table1,
    )
    from lfo_learner.learning.training import SETTINGS
    from lfo_learner.models.gru import gru_available
    from lfo_learner.tools.progress import progress_bar

    settings = [s.strip() for s in args.settings.split(",") if s.strip()]
    unknown = [s for s in settings if s not in SETTINGS]
    if unknown or not settings:
        print(f"lfo experiment table1: unknown --settings {args.settings!r}; choose from {', '.join(SETTINGS)}",
              file=sys.stderr)
        return 2
    files = _bag_files(args.bags)
    if not files:
        print(f"lfo experiment table1: no bags in {args.bags} (record them: lfo dataset record)", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    try:
        traces = load_traces(files, FeatureSpec.load(args.feature_spec))
    except LfoLearnerError as exc:  # a bad spec, unreadable bags, and streams that do not make steps
        print(f"lfo experiment table1: {exc}", file=sys.stderr)
        return 2
    by_expert = group_by_expert(traces)
    columns = [c for c in COLUMNS if c != "GRU"]
    if not args.no_gru and gru_available():
        columns.append("GRU")
    try:
        with progress_bar("table1", enabled=not args.json) as bar:
            tables, folds = run_table1(by_expert, settings=settings, columns=columns, seed=args.seed,
                                       workers=args.workers or None, progress=bar, cluster=args.cluster)
    except LfoLearnerError as exc:  # --cluster: bad address, unreachable scheduler
        print(f"lfo experiment table1: {exc}", file=sys.stderr)
        return 2
    seconds = time.monotonic() - t0
    changes = change_point_tables(folds, settings, columns)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = [f"# Table 1 — leave-one-map-out accuracy (%), {len(traces)} traces, {seconds:.0f} s\n",
          "Cells read `ours (paper)`.\n"]
    for s in settings:
        md.append(markdown_table(tables[s], PAPER_TABLE1, title=f"setting: {s}"))
    for s in settings:
        md.append(markdown_table(changes[s], title=f"setting: {s}, change points only (action differs from the "
                                                   "previous step's: where memory decides)"))
    (out / "table1.md").write_text("\n".join(md))
    (out / "folds.json").write_text(json.dumps([f.__dict__ for f in folds], indent=1))
    (out / "table1.json").write_text(json.dumps({"settings": tables, "change_points": changes, "seconds": seconds},
                                                indent=1))
    if not args.no_plots:
        _plots(out, tables, folds, by_expert, settings)
    if args.json:
        print(json.dumps({"settings": tables, "change_points": changes, "seconds": round(seconds, 2)}))
    else:
        print("\n".join(md))
        print(f"written: {out}/table1.md, folds.json, plots")
    return 0


def _plots(out: Path, tables: dict, folds: list, by_expert: dict, settings: list[str]) -> None:
    from lfo_learner.learning.experiments import setting_config
    from lfo_learner.models.registry import make_model
    from lfo_learner.tools.plots import accuracy_bars, belief_heatmap, loglik_curves
    from lfo_msgs_py.contract import ACTIONS

    for s in settings:
        accuracy_bars(tables[s], out / f"accuracy-{s}.png", title=f"Table 1, setting {s}")
    curves: dict[str, list[list[float]]] = {}
    for f in folds:
        if f.column == "LfODBN" and f.loglik_history and f.setting == settings[-1]:
            steps = 6000.0
            curves.setdefault(f.expert, []).append([v / steps for v in f.loglik_history])
    if curves:
        loglik_curves(curves, out / "em-loglik.png", title=f"LfODBN EM, setting {settings[-1]} (one line per fold)")
    setting = settings[-1]
    for expert, traces in by_expert.items():
        if len(traces) < 2:
            continue
        model = make_model("lfodbn", **setting_config(setting, "lfodbn")).fit(traces[1:])
        test = traces[0]
        f = model.make_filter()
        f.reset()
        beliefs, preds = [], []
        for t in range(len(test)):
            p = f.predict(test.x[t])
            preds.append(int(p.argmax()))
            beliefs.append(f.belief)
            f.update(int(test.y[t]))
        belief_heatmap(beliefs, test.y, preds, ACTIONS, out / f"belief-{expert}.png",
                       title=f"{expert} on {test.meta.get('map')}: LfODBN belief ({setting} setting)")

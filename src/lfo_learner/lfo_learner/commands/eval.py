"""``lfo eval MODEL BAG...``: prediction accuracy of a saved model on bags.

Filters each trace exactly as the learner node does online (predict from x_t and the past, then condition
on the expert's action) and reports accuracy of the argmax, log-likelihood, the confusion matrix, the
accuracy on change points (steps whose action differs from the previous one: where memory decides) and,
when the bags carry the expert's state, the Oracle's accuracy (the ceiling) and how well the learned hidden
state recovers the expert's (``state_recovery``; ``--state-plot`` draws which learned state holds what).

``--lenient`` drops the steps strict loading refuses (unpaired, stale or unaligned steps; see the feature
spec README) and reports how many, per reason. ``--per-step FILE`` writes one CSV row per step: trace,
stamp, features, action, prediction and the predicted probabilities.
"""

from __future__ import annotations

import argparse
import json
import sys


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate a model on bags", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("model", metavar="MODEL", help="model file written by lfo train")
    p.add_argument("bags", nargs="+", metavar="BAG")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--lenient", action="store_true",
                   help="drop (and count) the steps strict loading refuses instead of failing")
    p.add_argument("--per-step", metavar="FILE", help="write a CSV row per step (stamp, features, action, "
                   "prediction, probabilities)")
    p.add_argument("--state-keys", metavar="K1,K2", help="fields of the expert's state that make its true state "
                   "(default: the fields with few distinct values)")
    p.add_argument("--state-plot", metavar="PNG", help="draw p(true state | learned state)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from lfo_learner.data.dataset import load_traces
    from lfo_learner.errors import LfoLearnerError
    from lfo_learner.learning.metrics import change_point_accuracy, filter_trace, state_recovery
    from lfo_learner.learning.training import load_with_spec
    from lfo_learner.models.base import evaluate

    try:
        model, spec, info = load_with_spec(args.model)
        traces = load_traces(args.bags, spec, lenient=args.lenient)
    except (LfoLearnerError, ValueError, OSError) as exc:
        print(f"lfo eval: {exc}", file=sys.stderr)
        return 2
    if not traces or not sum(len(t) for t in traces):
        print(f"lfo eval: no steps in {', '.join(args.bags)}", file=sys.stderr)
        return 2
    res = evaluate(model, traces)
    filtered = [filter_trace(model, t) for t in traces]
    predicted = [np.argmax(f.probs, axis=1) for f in filtered]
    cp_acc, cp_n = change_point_accuracy(predicted, [t.y for t in traces])
    out = {"model": args.model, "kind": info.get("kind"), "traces": len(traces), **res.to_dict(),
           "action_names": list(spec.action_names), "change_point_accuracy": cp_acc, "change_points": cp_n}
    dropped: dict[str, int] = {}
    for t in traces:
        for reason, n in (t.meta.get("dropped") or {}).items():
            dropped[reason] = dropped.get(reason, 0) + int(n)
    if args.lenient:
        out["dropped"] = dropped
    with_oracle = [t for t in traces if t.oracle_probs is not None]
    if len(with_oracle) == len(traces):
        from lfo_learner.models.registry import make_model

        out["oracle_accuracy"] = evaluate(make_model("oracle"), traces).accuracy
    recovery = None
    if all(t.expert_state for t in traces) and all(f.belief is not None for f in filtered):
        keys = [k for k in (args.state_keys or "").split(",") if k] or None
        recovery = state_recovery([np.argmax(f.belief, axis=1) for f in filtered], [t.expert_state for t in traces],
                                  filtered[0].belief.shape[1], keys)
        if recovery is not None:
            out["state_recovery"] = recovery.to_dict()
    if args.per_step:
        try:
            _write_per_step(args.per_step, traces, filtered, spec)
        except OSError as exc:
            print(f"lfo eval: cannot write {args.per_step}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    if args.state_plot and recovery is not None:
        from lfo_learner.tools.plots import state_recovery_map

        state_recovery_map(recovery.joint, recovery.true_labels, args.state_plot,
                           title=f"{info.get('kind')}: which learned state holds which expert state")
    if args.json:
        print(json.dumps(out))
        return 0
    _print_text(out, res, spec)
    return 0


def _print_text(out: dict, res, spec) -> None:
    print(f"{out['kind']} on {out['traces']} trace(s), {res.steps} steps: accuracy {res.accuracy:.2f}%"
          + (f" (Oracle {out['oracle_accuracy']:.2f}%)" if "oracle_accuracy" in out else "")
          + f", mean log-likelihood {out['mean_log_likelihood']:.4f}")
    print(f"change points ({out['change_points']} steps whose action differs from the previous one): "
          f"accuracy {out['change_point_accuracy']:.2f}%")
    if "state_recovery" in out:
        sr = out["state_recovery"]
        print(f"state recovery over {', '.join(sr['state_keys']) or 'the whole state'}: mapping accuracy "
              f"{sr['mapping_accuracy']:.1f}%, mutual information {sr['mutual_information_bits']:.2f} of "
              f"{sr['true_entropy_bits']:.2f} bits")
    if out.get("dropped"):
        print("dropped (lenient): " + ", ".join(f"{k} {v}" for k, v in sorted(out["dropped"].items())))
    names = list(spec.action_names)
    print("confusion (rows = expert, columns = predicted):")
    print("        " + "".join(f"{n:>8}" for n in names))
    for i, row in enumerate(res.confusion):
        print(f"{names[i]:>8}" + "".join(f"{v:>8}" for v in row))


def _write_per_step(path: str, traces, filtered, spec) -> None:
    """One CSV row per step: trace id, stamp, the features, the action, the prediction, p(action)."""
    import csv

    import numpy as np

    names = list(spec.action_names)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["trace", "stamp_ns", *[f"x_{n}" for n in spec.feature_names], "action", "predicted",
                    *[f"p_{n}" for n in names]])
        for k, (tr, f) in enumerate(zip(traces, filtered)):
            tid = tr.meta.get("id", k)
            stamps = tr.stamps_ns if tr.stamps_ns is not None else np.full(len(tr), -1)
            for t in range(len(tr)):
                pred = int(np.argmax(f.probs[t]))
                w.writerow([tid, int(stamps[t]), *tr.x[t].tolist(), names[int(tr.y[t])], names[pred],
                            *[f"{p:.6g}" for p in f.probs[t]]])

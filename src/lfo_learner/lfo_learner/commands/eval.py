"""``lfo eval MODEL BAG...``: prediction accuracy of a saved model on bags.

Filters each trace exactly as the learner node does online (predict from x_t and the past, then condition
on the expert's action) and reports accuracy of the argmax, log-likelihood, the confusion matrix and, when
the bags carry the expert's state, the Oracle's accuracy (the ceiling).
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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lfo_learner.bag.errors import BagError
    from lfo_learner.data.dataset import load_traces
    from lfo_learner.errors import LfoLearnerError
    from lfo_learner.learning.training import load_with_spec
    from lfo_learner.models.base import evaluate

    try:
        model, spec, info = load_with_spec(args.model)
        traces = load_traces(args.bags, spec)
    except (BagError, LfoLearnerError, ValueError, OSError) as exc:
        print(f"lfo eval: {exc}", file=sys.stderr)
        return 2
    res = evaluate(model, traces)
    out = {"model": args.model, "kind": info.get("kind"), "traces": len(traces), **res.to_dict(),
           "action_names": list(spec.action_names)}
    with_oracle = [t for t in traces if t.oracle_probs is not None]
    if len(with_oracle) == len(traces):
        from lfo_learner.models.registry import make_model

        out["oracle_accuracy"] = evaluate(make_model("oracle"), traces).accuracy
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{out['kind']} on {len(traces)} trace(s), {res.steps} steps: accuracy {res.accuracy:.2f}%"
          + (f" (Oracle {out['oracle_accuracy']:.2f}%)" if "oracle_accuracy" in out else "")
          + f", mean log-likelihood {out['mean_log_likelihood']:.4f}")
    names = list(spec.action_names)
    print("confusion (rows = expert, columns = predicted):")
    print("        " + "".join(f"{n:>8}" for n in names))
    for i, row in enumerate(res.confusion):
        print(f"{names[i]:>8}" + "".join(f"{v:>8}" for v in row))
    return 0

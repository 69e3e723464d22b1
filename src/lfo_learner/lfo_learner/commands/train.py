"""``lfo train BAG... -o MODEL``: fit a model on recorded bags and save it (JSON + npz, never pickle).

Without model options it trains LfODBN with the recommended **best** setting (|C| = 16, 3 restarts as a
mixture, an emission log-linear in the perception's features with a part shared by every hidden state, a
tabular back-off transition, components fitted on clusters of the traces (one per trace for up to six
traces, six k-means clusters beyond) and one with tabular CPTs: with six traces |C| = 16 x 3 x 8 = 384, of
which a controller drives with the model's own 48), and an episode cache on the prediction (where the run met
the same perception after the same last 8 actions, what the expert did there; never in control). ``--cpt``
picks the CPTs of LfODBN / IOHMM: ``tabular``, ``features`` (both conditionals over the features) or
``emission``; ``--states auto`` chooses |C| by held-out likelihood within the training traces.
"""

from __future__ import annotations

import argparse
import json
import sys

from lfo_learner.learning.control_default import STATE_WEIGHTS


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train a model on bags", description=__doc__,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bags", nargs="+", metavar="BAG", help="bag files or rosbag2 directories")
    p.add_argument("-o", "--output", required=True, metavar="MODEL", help="model file to write (.npz)")
    p.add_argument("--model", default="lfodbn", help="lfodbn (default), iohmm, bn, bnk, nn, nnk, gru")
    p.add_argument("--states", default=None, help="hidden states |C| (a number, or 'auto')")
    p.add_argument("--iterations", type=int, default=None, help="EM iterations")
    p.add_argument("--restarts", type=int, default=None, help="EM random restarts (the best is kept)")
    p.add_argument("--cpt", choices=("tabular", "features", "emission"), default=None,
                   help="lfodbn / iohmm CPTs: tabular (per perception value), features (both conditionals "
                        "log-linear in the perception's features) or emission (only p(Y|C,X) over features); "
                        "default: the setting's")
    p.add_argument("--cpt-state-weights", choices=STATE_WEIGHTS, default=None,
                   help="lfodbn's feature CPTs with shared weights (the best setting's emission): features "
                        "(default; each hidden state also weighs the perception) or bias (a state's row is a bias "
                        "per action, the perception's weights shared by every state: how STR drives best)")
    p.add_argument("--k", type=int, default=None, help="window length for bnk / nnk")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--setting", choices=("best", "paper"), default="best",
                   help="base configuration: best (default) or the paper's")
    p.add_argument("--feature-spec", default=None, help="feature spec file (default: the paper's 8 features)")
    p.add_argument("--cluster", default=None, metavar="ADDRESS",
                   help="run EM (lfodbn / iohmm) on a Dask cluster: a scheduler address (tcp://HOST:PORT) or "
                        "local:N for N loopback worker processes; every worker must read the bag paths")
    p.add_argument("--cluster-timeout", type=float, default=10.0, metavar="S",
                   help="seconds to wait for the scheduler (default 10); an unreachable one exits with 2")
    p.add_argument("--bags-per-shard", type=int, default=1, metavar="N",
                   help="bag files per shard on the cluster (default 1)")
    p.add_argument("--lenient", action="store_true",
                   help="drop (and count) the steps strict loading refuses: unpaired, stale or unaligned ones "
                        "(the feature spec README lists the reasons) instead of failing")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from lfo_learner.bag.errors import BagError
    from lfo_learner.errors import LfoLearnerError
    from lfo_learner.learning.training import model_config, train_from_bags
    from lfo_learner.models.registry import make_model
    from lfo_learner.tools.progress import progress_bar

    overrides: dict = {}
    if args.states is not None:
        if args.states != "auto" and not args.states.isdigit():
            print(f"lfo train: --states must be a positive integer or 'auto', got {args.states!r}", file=sys.stderr)
            return 2
        overrides["n_states"] = args.states if args.states == "auto" else int(args.states)
    if args.iterations is not None:
        overrides["n_iter"] = args.iterations
    if args.restarts is not None:
        overrides["n_restarts"] = args.restarts
    if args.k is not None:
        overrides["k"] = args.k
    if args.cpt is not None:
        if args.model not in ("lfodbn", "iohmm"):
            print(f"lfo train: --cpt applies to lfodbn and iohmm, not {args.model}", file=sys.stderr)
            return 2
        if args.setting == "paper" and args.cpt != "tabular":
            print("lfo train: the paper setting is tabular; use --setting best for --cpt " + args.cpt, file=sys.stderr)
            return 2
        overrides["cpt"] = args.cpt
    if args.cpt_state_weights is not None:
        if args.model != "lfodbn":
            print(f"lfo train: --cpt-state-weights applies to lfodbn, not {args.model}", file=sys.stderr)
            return 2
        overrides["cpt_state_weights"] = args.cpt_state_weights
    if args.seed is not None:
        from lfo_learner.models.registry import model_params

        name = "random_state" if "random_state" in model_params(args.model) else "seed"
        overrides[name] = args.seed
    config = model_config(args.model, overrides, setting=args.setting)
    try:  # the model's own check of its configuration, before any bag is read
        make_model(args.model, **config)
    except LfoLearnerError as exc:
        print(f"lfo train: {exc}", file=sys.stderr)
        return 2
    if args.cluster is not None and args.model not in ("lfodbn", "iohmm"):
        print(f"lfo train: --cluster trains lfodbn and iohmm (EM), not {args.model}", file=sys.stderr)
        return 2
    if args.lenient and args.cluster is not None:
        print("lfo train: --lenient loads on this machine; the cluster's workers load strictly (drop --lenient)",
              file=sys.stderr)
        return 2
    if args.cluster_timeout <= 0 or args.bags_per_shard < 1:
        print("lfo train: --cluster-timeout must be > 0 and --bags-per-shard >= 1", file=sys.stderr)
        return 2
    try:
        with progress_bar(f"train {args.model}", enabled=not args.json) as bar:
            model, meta = train_from_bags(args.bags, args.output, kind=args.model, config=config,
                                          spec=args.feature_spec, progress=bar, cluster=args.cluster,
                                          cluster_timeout=args.cluster_timeout,
                                          bags_per_shard=args.bags_per_shard, lenient=args.lenient)
    except (BagError, LfoLearnerError, ValueError, OSError) as exc:
        print(f"lfo train: {exc or type(exc).__name__}", file=sys.stderr)
        return 2
    meta["output"] = args.output
    meta["n_states"] = getattr(model, "n_states_", None)
    if args.json:
        print(json.dumps(meta))
    else:
        print(f"trained {args.model} on {meta['traces']} trace(s), {meta['steps']} steps in {meta['fit_seconds']} s"
              + (f", |C| = {meta['n_states']}" if meta["n_states"] else "") + f" -> {args.output}")
        if meta.get("dropped"):
            print("dropped (lenient or trailing): " + ", ".join(f"{k} {v}" for k, v in sorted(meta["dropped"].items())))
        if "cluster" in meta:
            c = meta["cluster"]
            print(f"cluster {c['address']}: {c['workers']} worker(s), {c['shards']} shard(s), "
                  f"{c['bytes_per_step_on_workers']:.0f} bytes per step held on the workers, "
                  f"E-step round {c['estep_round_seconds_median']} s (median)")
    return 0

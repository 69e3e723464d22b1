"""``lfo experiment robot`` and ``lfo experiment closed-loop``: the experiments beyond the paper's Table 1.

* ``robot``: leave-one-room-out per demonstrator on the differential-drive robot bags (``bags/diffdrive`` by
  default, read through the shipped TurtleBot3 feature spec), for BN, BNk2, IOHMM, LfODBN, the GRU (when
  PyTorch is installed) and the Oracle; accuracy over all steps and on change points (steps whose action
  differs from the previous one: the turn onsets, where the demonstrator's memory decides); a plot.
* ``closed-loop``: per expert and held-out map, LfODBN trained on the other maps drives the world in the core
  loop (the learner node's control mode without DDS), and the expert's own run stands beside it: task
  metrics (dirt cleaned, steps to clean all, cells covered, path length) and behaviour metrics
  (``agreement``: how likely the expert, shadowing the learner, finds the learner's actions;
  ``path_match_steps``: for a deterministic expert, the steps before the learned run leaves its path).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from lfo_learner.commands.experiment import _bag_files  # one reading of --bags for every experiment
from lfo_learner.learning.control_default import (
    DEFAULT_GRID_SPEC,
    DEFAULT_GRID_SPECS,
    DEFAULT_GRID_STATE_WEIGHTS,
    DEFAULT_POLICY,
    STATE_WEIGHTS,
)

#: Seeded closed-loop runs per map and policy by default (see ``--episodes``).
EPISODES = 1

ROBOT_COLUMNS = ("BN", "BNk2", "IOHMM", "LfODBN", "GRU", "Oracle")


def register(esub: argparse._SubParsersAction) -> None:
    r = esub.add_parser("robot", help="leave-one-room-out on the robot world's bags (all steps, change points)",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("--bags", default="bags/diffdrive", help="directory (or glob) of robot bags")
    r.add_argument("--feature-spec", default="turtlebot3", help="feature spec (default: the shipped turtlebot3)")
    r.add_argument("--out", default="runs/robot", help="output directory (default runs/robot)")
    r.add_argument("--no-gru", action="store_true", help="leave the GRU column out")
    r.add_argument("--no-plots", action="store_true")
    r.add_argument("--workers", type=int, default=0, help="parallel processes (default: up to 2)")
    r.add_argument("--json", action="store_true", help="print one JSON object")
    r.set_defaults(func=robot)
    c = esub.add_parser("closed-loop", help="the learned model drives every held-out map; the expert beside it",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    c.add_argument("--world", default="grid", choices=("grid", "diffdrive"))
    c.add_argument("--bags", default=None, help="bags to learn from (default bags/ or bags/diffdrive)")
    c.add_argument("--feature-spec", default=None, metavar="SPEC[,EXPERT=SPEC...]",
                   help="feature spec, for every expert or per expert (default on the grid: "
                   + ", ".join(f"{e}={n}" for e, n in DEFAULT_GRID_SPECS.items() if e != "*")
                   + f" and {DEFAULT_GRID_SPECS['*']} for the others, chosen per expert on development maps by "
                   "lfo experiment controller --feature-spec A,B,...; the shipped turtlebot3 on diffdrive). A plain "
                   "SPEC is every expert's but those named; e.g. default is the paper's perception, vacuum_blocked "
                   "has 'blocked' for 'adjacent', vacuum_size adds the vacuum's size from the episode description, "
                   "vacuum_frontier the way to the nearest cell not yet covered")
    c.add_argument("--cpt-state-weights", default=None, metavar="W[,EXPERT=W...]",
                   help="LfODBN's emission rows per hidden state, for every expert or per expert: features (each "
                   "state weighs the perception) or bias (a bias per action; the perception's weights shared by "
                   "every state). Default on the grid: "
                   + ", ".join(f"{e}={n}" for e, n in DEFAULT_GRID_STATE_WEIGHTS.items() if e != "*")
                   + f" and {DEFAULT_GRID_STATE_WEIGHTS['*']} for the others, chosen with the specs by lfo "
                   "experiment controller --cpt-state-weights features,bias; features on diffdrive")
    c.add_argument("--experts", default=None, help="comma-separated (default: every expert with structure: "
                   "str,zz,seq,exp on the grid; all demonstrators on diffdrive)")
    c.add_argument("--policies", default=DEFAULT_POLICY[0],
                   help=f"comma-separated control policies: argmax, sample, sharpen (default {DEFAULT_POLICY[0]})")
    c.add_argument("--temperature", type=float, default=DEFAULT_POLICY[1],
                   help=f"sharpen's temperature (default {DEFAULT_POLICY[1]})")
    c.add_argument("--steps", type=int, default=1000, help="steps of each closed-loop run")
    c.add_argument("--teach-rounds", type=int, default=0, help="rounds of teacher mode after the passive run")
    c.add_argument("--episodes", type=int, default=EPISODES,
                   help=f"seeded runs per map and policy, each beside the expert's own run of the same seed "
                   f"(default {EPISODES}: one run of a stochastic expert is a draw, not its behaviour)")
    c.add_argument("--workers", type=int, default=0, help="parallel processes (default: up to 2)")
    c.add_argument("--out", default="runs/closed-loop", help="output directory (table, plot, rows.json)")
    c.add_argument("--json", action="store_true", help="print one JSON object")
    c.set_defaults(func=closed_loop)
    k = esub.add_parser("controller", help="choose the control policy on development maps (never the test maps)",
                        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    k.add_argument("--experts", default="str,zz,seq,exp", help="comma-separated grid experts (default: the four "
                   "with structure)")
    k.add_argument("--train-maps", type=int, default=6, help="development maps the model learns from (default 6)")
    k.add_argument("--test-maps", type=int, default=6, help="development maps it then drives (default 6)")
    k.add_argument("--steps", type=int, default=1000, help="steps of each demonstration and closed-loop run")
    k.add_argument("--seed", type=int, default=0, help="seed of the development maps and the controllers")
    k.add_argument("--seeds", default=None, metavar="LIST",
                   help="with several specs: the seeds to average over, e.g. 0-5 or 0,2 (default: --seed)")
    k.add_argument("--feature-spec", default=DEFAULT_GRID_SPEC,
                   help=f"feature spec of the demonstrations and the driving model (default {DEFAULT_GRID_SPEC}, "
                   "the closed loop's for the experts it chooses no other for; default is the paper's). Several, "
                   "comma-separated: compare the specs with the default controller and choose one per expert (lfo "
                   "experiment closed-loop --feature-spec SPEC,EXPERT=SPEC drives with such a choice)")
    k.add_argument("--cpt-state-weights", default="features", metavar="LIST",
                   help="LfODBN's emission rows per hidden state: features (default) or bias; both, "
                   "comma-separated: compare every spec with each and choose one pair per expert (lfo experiment "
                   "closed-loop --cpt-state-weights W,EXPERT=W drives with the choice)")
    k.add_argument("--workers", type=int, default=0, help="parallel processes (default: up to 2)")
    k.add_argument("--json", action="store_true", help="print one JSON object")
    k.set_defaults(func=controller)


def robot(args: argparse.Namespace) -> int:
    from lfo_learner.data.dataset import load_traces, spec_of
    from lfo_learner.data.spec import FeatureSpec
    from lfo_learner.errors import LfoLearnerError
    from lfo_learner.learning.experiments import change_point_tables, group_by_expert, markdown_table, run_table1
    from lfo_learner.models.gru import gru_available
    from lfo_learner.tools.progress import progress_bar

    files = _bag_files(args.bags)
    if not files:
        print(f"lfo experiment robot: no bags in {args.bags} (record them: lfo dataset record --world diffdrive)",
              file=sys.stderr)
        return 2
    t0 = time.monotonic()
    try:
        spec = FeatureSpec.load(args.feature_spec)
        # supervised bins stay on their candidates here and are chosen per fold, on the training rooms only
        traces = load_traces(files, spec, lenient=True)
        spec = spec_of(traces, spec)
    except (LfoLearnerError, ValueError, OSError) as exc:
        print(f"lfo experiment robot: {exc}", file=sys.stderr)
        return 2
    by_expert = {k: v for k, v in group_by_expert(traces).items() if len(v) >= 2}
    if not by_expert:
        print("lfo experiment robot: leave-one-room-out needs every demonstrator in at least two rooms",
              file=sys.stderr)
        return 2
    columns = [c for c in ROBOT_COLUMNS if c != "GRU" or (not args.no_gru and gru_available())]
    if any(t.oracle_probs is None for t in traces):
        columns.remove("Oracle")
    with progress_bar("robot", enabled=not args.json) as bar:
        tables, folds = run_table1(by_expert, settings=("best",), columns=columns, workers=args.workers or None,
                                   progress=bar, spec=spec)
    changes = change_point_tables(folds, ("best",), columns)["best"]
    table = tables["best"]
    seconds = time.monotonic() - t0
    result = {"experts": {e: {"all_steps": table[e], "change_points": changes[e]} for e in by_expert},
              "seconds": round(seconds, 2)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    md = [f"# Robot world — leave-one-room-out accuracy (%), {len(traces)} traces, {seconds:.0f} s\n",
          markdown_table(table, title="all steps"),
          markdown_table(changes, title="change points (the action differs from the previous step's)")]
    (out / "robot.md").write_text("\n".join(md))
    (out / "robot.json").write_text(json.dumps(result, indent=1))
    if not args.no_plots:
        from lfo_learner.tools.plots import accuracy_bars

        accuracy_bars({e: table[e] for e in by_expert}, out / "robot-all-steps.png", title="robot world, all steps")
        accuracy_bars({e: changes[e] for e in by_expert}, out / "robot-change-points.png",
                      title="robot world, change points (turn onsets, corners, waypoints)")
    print(json.dumps(result) if args.json else "\n".join(md))
    return 0


def closed_loop(args: argparse.Namespace) -> int:
    from lfo_learner.data.dataset import load_traces, spec_of
    from lfo_learner.data.errors import FeatureSpecError
    from lfo_learner.data.spec import FeatureSpec
    from lfo_learner.errors import LfoLearnerError
    from lfo_learner.learning import closed_loop as cl
    from lfo_learner.learning.experiments import group_by_expert
    from lfo_learner.learning.spec_choice import parse_expert_specs
    from lfo_learner.tools.progress import progress_bar

    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    bad = [p for p in policies if p not in cl.POLICIES]
    if bad or not policies:
        print(f"lfo experiment closed-loop: unknown --policies {args.policies!r}; policies: {', '.join(cl.POLICIES)}",
              file=sys.stderr)
        return 2
    if args.teach_rounds < 0 or args.steps < 1 or args.episodes < 1:
        print("lfo experiment closed-loop: --steps and --episodes must be >= 1 and --teach-rounds >= 0",
              file=sys.stderr)
        return 2
    robot = args.world == "diffdrive"
    files = _bag_files(args.bags or ("bags/diffdrive" if robot else "bags"))
    if not files:
        print(f"lfo experiment closed-loop: no bags in {args.bags}", file=sys.stderr)
        return 2
    t0 = time.monotonic()
    loaded: dict[str, tuple[Any, dict[str, list]]] = {}  # spec name -> (spec, traces by expert)
    try:
        cl.world_class(args.world)  # an unknown world: refused before any bag is read
        spec_choice = parse_expert_specs(args.feature_spec, "turtlebot3" if robot else DEFAULT_GRID_SPECS)
        weight_choice = parse_expert_specs(args.cpt_state_weights,
                                           "features" if robot else DEFAULT_GRID_STATE_WEIGHTS,
                                           flag="--cpt-state-weights", value="W", choices=STATE_WEIGHTS)

        def read(name: str) -> tuple[Any, dict[str, list]]:
            if name not in loaded:
                spec = FeatureSpec.load(name)
                traces = load_traces(files, spec, lenient=robot)  # supervised bins: candidates, chosen per fold
                loaded[name] = (spec_of(traces, spec), group_by_expert(traces))
            return loaded[name]

        by_expert = read(spec_choice.base)[1]
        wanted = list(dict.fromkeys(  # the experts in the order given, each once
            [e.strip().upper() for e in args.experts.split(",") if e.strip()] if args.experts
            else (list(by_expert) if robot else ["STR", "ZZ", "SEQ", "EXP"])))
        missing = [e for e in wanted if e not in by_expert]
        if missing:
            print(f"lfo experiment closed-loop: no bags of {', '.join(missing)} (have {', '.join(by_expert)})",
                  file=sys.stderr)
            return 2
        # the default's per-expert choices apply to the experts driven here; only experts the user named and
        # does not drive are an error
        spec_of_expert = spec_choice.for_experts(wanted)
        weights_of_expert = weight_choice.for_experts(wanted)
        lost = [e for e, name in spec_of_expert.items() if e.upper() not in read(name)[1]]
        if lost:
            raise FeatureSpecError(f"no steps of {', '.join(lost)} read through "
                                   f"{', '.join(sorted({spec_of_expert[e] for e in lost}))}")
    except (LfoLearnerError, cl.WorldNotFoundError, ValueError, OSError) as exc:
        print(f"lfo experiment closed-loop: {exc}", file=sys.stderr)
        return 2
    chosen = {e: loaded[name][1][e.upper()] for e, name in spec_of_expert.items()}
    try:
        with progress_bar("closed loop", enabled=not args.json) as bar:
            rows = cl.run_closed_loop(chosen, {e: loaded[n][0] for e, n in spec_of_expert.items()},
                                      world=args.world, steps=args.steps, policies=policies,
                                      temperature=args.temperature, workers=args.workers or None,
                                      teach_rounds=args.teach_rounds, episodes=args.episodes, progress=bar,
                                      expert_configs={e: {"cpt_state_weights": w} for e, w in
                                                      weights_of_expert.items()})
    except FeatureSpecError as exc:  # a spec the world cannot drive with (checked before any fold runs)
        print(f"lfo experiment closed-loop: {exc}", file=sys.stderr)
        return 2
    rows = [{**r, "feature_spec": spec_of_expert[r["expert"]], "cpt_state_weights": weights_of_expert[r["expert"]]}
            for r in rows]
    seconds = time.monotonic() - t0
    summary = cl.summarise(rows, args.steps)
    result = {"rows": rows, "summary": summary, "feature_specs": spec_of_expert,
              "cpt_state_weights": weights_of_expert, "seconds": round(seconds, 2)}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "rows.json").write_text(json.dumps(result, indent=1))
    text = ("feature specs: " + ", ".join(f"{e} {n}" for e, n in spec_of_expert.items())
            + "; LfODBN state weights: " + ", ".join(f"{e} {w}" for e, w in weights_of_expert.items()) + "\n\n"
            + _closed_loop_table(rows) + "\n" + _summary_table(summary))
    (out / "closed-loop.md").write_text(text)
    try:
        _closed_loop_plot(rows, out / "closed-loop.png")
    except Exception as exc:  # a plot is a convenience: never lose the results for it
        print(f"lfo experiment closed-loop: no plot ({exc})", file=sys.stderr)
    print(json.dumps(result) if args.json else text + f"\n{len(rows)} runs in {seconds:.0f} s; written: {out}/")
    return 0


def controller(args: argparse.Namespace) -> int:
    """``lfo experiment controller``: every candidate controller on development maps, and the best; with several
    specs, the specs compared with the default controller and the best per expert
    (:func:`~lfo_learner.learning.spec_choice.choose_specs`)."""
    from lfo_learner.data.spec import FeatureSpec
    from lfo_learner.errors import LfoLearnerError
    from lfo_learner.learning.closed_loop import choose_policy
    from lfo_learner.learning.spec_choice import check_state_weights, choose_specs

    experts = [e.strip().lower() for e in args.experts.split(",") if e.strip()]
    if not experts or min(args.train_maps, args.test_maps, args.steps) < 1:
        print("lfo experiment controller: give experts, and --train-maps, --test-maps and --steps >= 1",
              file=sys.stderr)
        return 2
    t0 = time.monotonic()
    names = [n.strip() for n in str(args.feature_spec).split(",") if n.strip()]
    weights = [w.strip() for w in str(args.cpt_state_weights).split(",") if w.strip()]
    several = len(names) > 1 or len(weights) > 1 or bool(args.seeds)
    try:
        check_state_weights(weights, f"--cpt-state-weights {args.cpt_state_weights!r}")
        if several:
            seeds = _seed_list(args.seeds) if args.seeds else [args.seed]
            if len(set(names)) != len(names):
                raise ValueError(f"--feature-spec {args.feature_spec!r}: a spec is listed twice")
            res = choose_specs(experts, names, seeds=seeds, n_train=args.train_maps, n_test=args.test_maps,
                               steps=args.steps, workers=args.workers or None, state_weights=weights)
        else:
            if not names:
                raise ValueError("--feature-spec names no spec")
            res = choose_policy(experts, FeatureSpec.load(names[0]), n_train=args.train_maps,
                                n_test=args.test_maps, steps=args.steps, seed=args.seed, workers=args.workers or None,
                                config={"cpt_state_weights": weights[0]})
            res["cpt_state_weights"] = weights[0]
    except (LfoLearnerError, ValueError) as exc:
        print(f"lfo experiment controller: {exc}", file=sys.stderr)
        return 2
    res["seconds"] = round(time.monotonic() - t0, 2)
    if args.json:
        print(json.dumps(res))
    elif several:
        _print_spec_choice(res, experts)
    else:
        _print_controller_choice(res)
    return 0


def _print_controller_choice(res: dict) -> None:
    names = sorted({e for v in res["scores"].values() for e in v["experts"]})
    print("| controller | " + " | ".join(names) + " | score |\n|---|" + "---:|" * (len(names) + 1))
    for key, v in res["scores"].items():
        cells = [_goal_cell(v["experts"].get(e, {})) for e in names]
        print(f"| {key} | " + " | ".join(cells) + f" | {v['score']:.3f} |")
    print(f"best on development maps: {res['best']} (LfODBN state weights {res['cpt_state_weights']}; "
          f"{res['seconds']:.0f} s; share of held-out development maps "
          "where the goal is met: path followed >= 95 % of the steps, or all the expert's dirt cleaned)")


def _print_spec_choice(res: dict, experts: list[str]) -> None:
    print(f"| spec ({res['controller']}, seeds {','.join(map(str, res['seeds']))}) | " + " | ".join(experts)
          + " | score |\n|---|" + "---:|" * (len(experts) + 1))
    for name, v in res["specs"].items():
        setting = (v["spec"], v["cpt_state_weights"])
        won = {e for e in experts if (res["best"][e], res["best_state_weights"][e]) == setting}
        cells = [_goal_cell(v["experts"][e], "**" if e in won else "") for e in experts]
        print(f"| {name} | " + " | ".join(cells) + f" | {v['score']:.3f} |")
    choice = ",".join(f"{e}={n}" for e, n in res["best"].items())
    w_choice = ",".join(f"{e}={w}" for e, w in res["best_state_weights"].items())
    print(f"best spec per expert on development maps: {choice}, state weights {w_choice} ({res['seconds']:.0f} s; "
          f"lfo experiment closed-loop --feature-spec {choice} --cpt-state-weights {w_choice} drives with it)")


def _goal_cell(x: dict, mark: str = "") -> str:
    """One expert's goal measure in a controller table: the share of maps (and the steps ratio, if any)."""
    ratio = f", steps x{x['steps_ratio']:.2f}" if x.get("steps_ratio") is not None else ""
    return f"{mark}{100 * x.get('share', 0):.0f} % {x.get('goal', '')}{ratio}{mark}"


def _seed_list(text: str) -> list[int]:
    """``"0-5"`` / ``"0,2,4"`` / ``"1"`` -> seeds (ValueError on anything else)."""
    out: list[int] = []
    for part in (p.strip() for p in text.split(",")):
        lo, sep, hi = part.partition("-")
        if not (lo.isascii() and lo.isdigit()) or (sep and not (hi.isascii() and hi.isdigit())) or (
                sep and int(hi) < int(lo)):
            raise ValueError(f"--seeds {text!r}: give seeds like 0-5 or 0,2,4")
        out += list(range(int(lo), int(hi) + 1)) if sep else [int(lo)]
    if not out or len(set(out)) != len(out):
        raise ValueError(f"--seeds {text!r}: give seeds like 0-5 or 0,2,4, each once")
    return out


def _closed_loop_table(rows: list[dict]) -> str:
    head = ("| expert | map | policy | round | dirt (expert → learned) | steps to clean | cells | agreement "
            "| path match |\n|---|---|---|---:|---|---|---|---:|---:|")
    lines = [head]
    for r in rows:
        e, lr = r["expert_run"], r["learned_run"]
        dirt = (f"{e.get('dirt_cleaned')}/{e.get('dirt_total')} → {lr.get('dirt_cleaned')}/{lr.get('dirt_total')}"
                if "dirt_total" in e else f"bumps {e.get('bumps')} → {lr.get('bumps')}")
        stc = f"{e.get('steps_to_clean') or '–'} → {lr.get('steps_to_clean') or '–'}"
        cells = f"{e.get('cells_covered', e.get('area_m2', '–'))} → {lr.get('cells_covered', lr.get('area_m2', '–'))}"
        pm = lr.get("path_match_steps")
        lines.append(f"| {r['expert']} | {r['map']} | {r['policy']} | {r['teach_round']} | {dirt} | {stc} | {cells} "
                     f"| {lr['agreement']:.2f} | {'–' if pm is None else pm} |")
    return "\n".join(lines) + "\n"


def _summary_table(summary: list[dict]) -> str:
    """The goals' measures (:func:`lfo_learner.learning.closed_loop.summarise`), one line per expert/policy/round."""
    lines = ["| expert | policy | round | episodes | path ≥ 95 % (maps) | dirt ≥ expert's (maps) | steps ratio "
             "(of means) | single-run ratio | expert vs itself, single run |",
             "|---|---|---:|---:|---|---|---:|---:|---:|"]

    def f(x: Any) -> str:
        return "–" if x is None else f"{x:.2f}"

    for s in summary:
        pm = f"{s['path_match_maps']}/{s['maps']}" if "path_match_maps" in s else "–"
        dm = f"{s['dirt_maps']}/{s['maps']}" if "dirt_maps" in s else "–"
        lines.append(f"| {s['expert']} | {s['policy']} | {s['teach_round']} | {s['episodes']} | {pm} | {dm} "
                     f"| {f(s.get('steps_ratio'))} | {f(s.get('steps_ratio_single_run'))} "
                     f"| {f(s.get('expert_self_ratio_single_run'))} |")
    return "\n".join(lines) + "\n"


def _closed_loop_plot(rows: list[dict], path: Path) -> None:
    """Agreement and path match per expert and map (one bar group per expert, passive runs)."""
    from lfo_learner.tools.plots import accuracy_bars

    table: dict[str, dict[str, float]] = {}
    for r in rows:
        if r["teach_round"] == 0:
            table.setdefault(f"{r['expert']}\n({r['policy']})", {})[r["map"]] = 100.0 * r["learned_run"]["agreement"]
    accuracy_bars(table, path, title="closed loop: agreement with the expert (%), per held-out map",
                  ylabel="expert's probability of the learner's action (%)")

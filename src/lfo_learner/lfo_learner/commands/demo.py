"""``lfo demo``: the main job, end to end, every node a real process over DDS.

1. record: simulator + expert + recorder on six maps (one 1000-step demonstration each);
2. train: LfODBN with the recommended setting on those six bags, through the perception the closed loop drives
   that expert with (``DEFAULT_GRID_SPECS``; for STR with a bias per state, ``DEFAULT_GRID_STATE_WEIGHTS``);
3. predict: simulator + expert + learner on the seventh, held-out map; live and final accuracy next to the
   Oracle (the expert's own action distribution), and ``lfo eval`` of the recorded bag (the same numbers);
4. control: the learned model drives the vacuum on the held-out map; what it achieves next to the expert.

Leaves the bags, the model and the plots in ``--out`` (default ``runs/demo``), and no processes or Fast DDS
shared-memory segments behind.

``--world diffdrive`` runs the same job on the differential-drive robot world: demonstrations in four rooms
(``--seconds`` of sim time each), LfODBN on the shipped TurtleBot3 feature spec (360-beam scan sectors,
unstamped Twist commands aligned in time), live prediction in the held-out room, then the learned model
drives the robot there; bumps, distance and waypoints next to the demonstrator's own run.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import sys
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run the main job end to end (real ROS 2 processes)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--world", default="grid", choices=("grid", "diffdrive"),
                   help="grid: the paper's vacuum world (default); diffdrive: the differential-drive robot")
    p.add_argument("--expert", default=None, help="expert to learn from: rnd, str, zz, seq, exp (grid, default zz); "
                   "alternating, wall_follower, patrol, reactive (diffdrive, default alternating)")
    p.add_argument("--test-map", default=None, help="held-out map (grid, default 8x8-4; the other six train) or "
                   "room (diffdrive, default lwall-6x6; the others train)")
    p.add_argument("--seconds", type=float, default=120.0, help="diffdrive: sim seconds per episode (default 120)")
    p.add_argument("--steps", type=int, default=1000, help="steps per demonstration and per test run")
    p.add_argument("--control-steps", type=int, default=1000, help="steps of the closed-loop run")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--feature-spec", default=None,
                   help="grid: the spec the model learns and predicts with (default: the one lfo experiment "
                   "closed-loop drives the expert with, e.g. vacuum_blocked_size for zz; default is the paper's; "
                   "vacuum_size adds "
                   "the vacuum's size, which the live learner reads from /lfo/episode; vacuum_coverage the cells "
                   "covered, which it dead-reckons from the scans and commands; vacuum_frontier the "
                   "way to the nearest cell not yet covered)")
    p.add_argument("--out", default="runs/demo", help="directory for logs, bags, model and plots")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: random 100..232)")
    p.set_defaults(func=run)


def _say(msg: str) -> None:
    print(f"[demo] {msg}", flush=True)


def run(args: argparse.Namespace) -> int:
    from lfo_learner.tools.processes import shm_orphans
    from lfo_learner.tools.sessions import builtin_maps, run_session

    if args.world == "diffdrive":
        return _run_robot(args)
    maps = builtin_maps()
    args.test_map = args.test_map or "8x8-4"
    if args.test_map not in maps:
        print(f"lfo demo: --test-map must be one of {', '.join(maps)}", file=sys.stderr)
        return 2
    expert = (args.expert or "zz").lower()
    from lfo_learner.data.errors import FeatureSpecError
    from lfo_learner.data.spec import FeatureSpec
    from lfo_learner.learning.control_default import DEFAULT_GRID_SPECS, DEFAULT_GRID_STATE_WEIGHTS

    # the closed loop's per-expert choice (development maps): the spec, and for STR a bias per state
    spec_name = args.feature_spec or DEFAULT_GRID_SPECS.get(expert, DEFAULT_GRID_SPECS["*"])
    weights = DEFAULT_GRID_STATE_WEIGHTS.get(expert, DEFAULT_GRID_STATE_WEIGHTS["*"])
    try:
        spec = FeatureSpec.load(spec_name)
    except FeatureSpecError as exc:
        print(f"lfo demo: {exc}", file=sys.stderr)
        return 2
    out, domain, env, shm_before = _prepare(args)
    train_maps = [m for m in maps if m != args.test_map]
    t_start = time.monotonic()
    _say(f"ROS_DOMAIN_ID={domain}; expert {expert}; training maps {', '.join(train_maps)}; "
         f"held-out map {args.test_map}; feature spec {spec_name}"
         + (f", LfODBN state weights {weights}" if weights != "features" else "") + f"; output in {out}/")

    # 1. record ------------------------------------------------------------------------------------------------
    t0 = time.monotonic()
    rec = run_session(env=env, log_dir=out / "logs", maps=train_maps, steps=args.steps, seed=args.seed,
                      expert=expert, record_dir=out / "bags" / "train", tag="record")
    if not rec.ok or len(rec.files) != len(train_maps):
        return _fail("recording", rec, out)
    _say(f"1/4 recorded {len(rec.files)} demonstrations ({len(rec.files) * args.steps} steps) in "
         f"{time.monotonic() - t0:.1f} s -> {out / 'bags' / 'train'}/")

    # 2. train -------------------------------------------------------------------------------------------------
    from lfo_learner.learning.training import train_from_bags
    from lfo_learner.tools.progress import progress_bar

    t0 = time.monotonic()
    model_path = out / "model.npz"
    with progress_bar("train LfODBN") as bar:
        model, meta = train_from_bags(rec.files, model_path, kind="lfodbn", config={"cpt_state_weights": weights},
                                      spec=spec, progress=bar)
    _say(f"2/4 trained LfODBN (|C| = {getattr(model, 'n_states_', '?')}) on {meta['steps']} steps in "
         f"{time.monotonic() - t0:.1f} s -> {model_path}")

    # 3. predict, live -----------------------------------------------------------------------------------------
    t0 = time.monotonic()
    monitor = _LiveMonitor(env, every=max(args.steps // 5, 1))
    try:
        pred = run_session(env=env, log_dir=out / "logs", maps=[args.test_map], steps=args.steps, seed=args.seed,
                           expert=expert, record_dir=out / "bags" / "test", tag="predict", extra_readers=1,
                           learner={"model_path": str(model_path), "mode": "predict",
                                    "min_subscribers": 2})  # the monitor and the recorder see every prediction
        monitor.wait_steps(args.steps, timeout=60)
    finally:
        live = monitor.close()
    if not pred.ok or not pred.files:
        return _fail("prediction run", pred, out)
    from lfo_learner.data.dataset import load_traces
    from lfo_learner.models.base import evaluate
    from lfo_learner.models.registry import make_model

    test_traces = load_traces(pred.files, spec)
    offline = evaluate(model, test_traces)
    oracle = evaluate(make_model("oracle"), test_traces)
    _say(f"3/4 predicted {expert} on the held-out map {args.test_map}: live accuracy {live['accuracy']:.1f}% "
         f"over {live['steps']} steps (Oracle {oracle.accuracy:.1f}%); lfo eval of the recorded bag: "
         f"{offline.accuracy:.1f}%; learner latency (scan in -> prediction out) p50 "
         f"{live['learner_status'].get('latency_p50_us', '?')} us ({time.monotonic() - t0:.1f} s)")
    plot = None
    if live["belief"] is not None and len(live["belief"]):
        from lfo_learner.tools.plots import belief_heatmap
        from lfo_msgs_py.contract import ACTIONS

        plot = belief_heatmap(live["belief"], live["actual"], live["predicted"], ACTIONS, out / "belief.png",
                              title=f"LfODBN belief while watching {expert} on {args.test_map}")

    # 4. control -----------------------------------------------------------------------------------------------
    t0 = time.monotonic()
    ctl = run_session(env=env, log_dir=out / "logs", maps=[args.test_map], steps=args.control_steps, seed=args.seed,
                      expert=None, label="lfodbn", tag="control", record_dir=out / "bags" / "control",
                      learner={"model_path": str(model_path), "mode": "control", "seed": args.seed})
    if not ctl.ok or not ctl.episodes:
        return _fail("closed-loop run", ctl, out)
    exp_run = pred.episodes[0]
    ctl_run = ctl.episodes[0]
    _say(f"4/4 closed loop on {args.test_map}: the learned model drove for {ctl_run['steps']} steps "
         f"({time.monotonic() - t0:.1f} s)")
    print(f"\n{'':22}{'expert ' + expert:>14}{'learned LfODBN':>16}")
    for key, label in (("dirt_cleaned", "dirt cleaned"), ("cells_covered", "cells covered"),
                       ("steps_to_clean", "steps to clean all"), ("path_length", "path length")):
        a, b = exp_run.get(key), ctl_run.get(key)
        if key == "dirt_cleaned":
            a, b = f"{a}/{exp_run['dirt_total']}", f"{b}/{ctl_run['dirt_total']}"
        print(f"{label:<22}{str(a if a is not None else '-'):>14}{str(b if b is not None else '-'):>16}")
    behaviour = _control_behaviour(ctl.files, args.test_map, expert, args.seed)
    if behaviour is not None:
        # the expert, shadowing the learner's recorded commands: how likely it finds them, how long it is followed
        pm = behaviour["path_match_steps"]
        print(f"{'agreement':<22}{'1.00':>14}{behaviour['agreement']:>16.2f}")
        print(f"{'path match steps':<22}{ctl_run['steps'] if pm is not None else '-':>14}"
              f"{pm if pm is not None else '-':>16}")
        ctl_run = {**ctl_run, **behaviour}
    summary = {"expert": expert, "test_map": args.test_map, "live_accuracy": live["accuracy"],
               "live_steps": live["steps"], "offline_accuracy": offline.accuracy, "offline_steps": offline.steps,
               "oracle_accuracy": oracle.accuracy,
               "expert_run": exp_run, "control_run": ctl_run, "model": str(model_path),
               "seconds": round(time.monotonic() - t_start, 1)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    left = shm_orphans(shm_before)  # segments of this run's processes that no live process holds
    print()
    _say(f"done in {summary['seconds']} s: bags in {out / 'bags'}/, model {model_path}, "
         f"{'plot ' + str(plot) + ', ' if plot else ''}summary {out / 'summary.json'}; "
         f"{'no' if not left else len(left)} shared-memory segment(s) left")
    return 0


def _prepare(args: argparse.Namespace) -> tuple[Path, int, dict, set]:
    """Both worlds' start: a clean output directory (its bags and logs), the run's ROS domain (``--domain-id``
    or a random one) and environment, and the shared-memory segments before the run (to check none is left)."""
    from lfo_learner.tools.processes import ros_env, shm_segments

    out = Path(args.out)
    for sub in ("bags", "logs"):
        shutil.rmtree(out / sub, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    domain = args.domain_id if args.domain_id is not None else random.SystemRandom().randint(100, 232)
    return out, domain, ros_env(domain_id=domain, log_dir=out / "logs" / "roslog"), shm_segments()


def _control_behaviour(files: list[Path], test_map: str, expert: str, seed: int) -> dict | None:
    """Behaviour metrics of the recorded control run (its executed commands replayed beside the expert)."""
    from lfo_learner.data.dataset import load_traces
    from lfo_learner.learning.closed_loop import behaviour_of_actions, world_class

    try:
        (trace,) = load_traces(files)
        names = [trace.action_names[int(a)] for a in trace.executed_actions()]
        return behaviour_of_actions(world_class("grid"), test_map, expert, names, seed=seed)
    except Exception as exc:  # the table is a convenience: never fail the demo for it
        print(f"lfo demo: no behaviour metrics for the control run ({type(exc).__name__}: {exc})", file=sys.stderr)
        return None


def _run_robot(args: argparse.Namespace) -> int:
    """The main job on the differential-drive robot world (see the module docstring)."""
    import numpy as np

    from lfo_learner.data.dataset import load_traces
    from lfo_learner.data.spec import FeatureSpec
    from lfo_learner.learning.metrics import change_point_accuracy, filter_trace
    from lfo_learner.learning.training import load_with_spec, train_from_bags
    from lfo_learner.models.base import evaluate
    from lfo_learner.models.registry import make_model
    from lfo_learner.tools.processes import shm_orphans
    from lfo_learner.tools.progress import progress_bar
    from lfo_learner.tools.sessions import builtin_maps, run_session

    rooms = builtin_maps("diffdrive")
    test = args.test_map or "lwall-6x6"
    if test not in rooms:
        print(f"lfo demo: --test-map must be one of the rooms {', '.join(rooms)}", file=sys.stderr)
        return 2
    expert = (args.expert or "alternating").lower()
    train_rooms = [r for r in rooms if r != test][:4]
    out, domain, env, shm_before = _prepare(args)
    t_start = time.monotonic()
    spec = FeatureSpec.load("turtlebot3")
    session = {"env": env, "log_dir": out / "logs", "steps": 0, "seed": args.seed, "world": "diffdrive",
               "seconds": args.seconds}
    _say(f"ROS_DOMAIN_ID={domain}; robot world, demonstrator {expert}; training rooms {', '.join(train_rooms)}; "
         f"held-out room {test}; {args.seconds:g} s each; output in {out}/")
    t0 = time.monotonic()
    rec = run_session(**session, maps=train_rooms, expert=expert, record_dir=out / "bags" / "train", tag="record")
    if not rec.ok or len(rec.files) != len(train_rooms):
        return _fail("recording", rec, out)
    _say(f"1/4 recorded {len(rec.files)} demonstrations in {time.monotonic() - t0:.1f} s -> {out / 'bags' / 'train'}/")
    t0 = time.monotonic()
    model_path = out / "model.npz"
    with progress_bar("train LfODBN") as bar:
        model, meta = train_from_bags(rec.files, model_path, kind="lfodbn", spec=spec, progress=bar)
    _say(f"2/4 trained LfODBN (|C| = {getattr(model, 'n_states_', '?')}) on {meta['steps']} steps of the "
         f"TurtleBot3 spec in {time.monotonic() - t0:.1f} s -> {model_path}")
    t0 = time.monotonic()
    learner = {"model_path": str(model_path), "mode": "predict", "use_sim_time": True, "min_subscribers": 1}
    pred = run_session(**session, maps=[test], expert=expert, record_dir=out / "bags" / "test", tag="predict",
                       learner=learner)
    if not pred.ok or not pred.files:
        return _fail("prediction run", pred, out)
    live = _learner_summary(pred.logs.get("learner"))
    _, fitted_spec, _info = load_with_spec(model_path)  # the spec as trained (supervised bins: chosen edges)
    traces = load_traces(pred.files, fitted_spec, lenient=True)
    offline = evaluate(model, traces)
    oracle = evaluate(make_model("oracle"), traces) if all(t.oracle_probs is not None for t in traces) else None
    pred_y = [np.argmax(filter_trace(model, t).probs, axis=1) for t in traces]
    cp_acc, cp_n = change_point_accuracy(pred_y, [t.y for t in traces])
    cp_oracle = (change_point_accuracy([np.argmax(t.oracle_probs, axis=1) for t in traces], [t.y for t in traces])[0]
                 if oracle is not None else None)
    _say(f"3/4 predicted {expert} in the held-out room {test}: live accuracy {live.get('accuracy', '?')} over "
         f"{live.get('steps', '?')} steps; lfo eval of the recorded bag {offline.accuracy:.1f}% "
         f"(Oracle {oracle.accuracy if oracle else float('nan'):.1f}%), on the {cp_n} turn/change points "
         f"{cp_acc:.1f}% (Oracle {cp_oracle if cp_oracle is not None else float('nan'):.1f}%) "
         f"({time.monotonic() - t0:.1f} s)")
    t0 = time.monotonic()
    ctl = run_session(**session, maps=[test], expert=None, label="lfodbn", tag="control",
                      learner={"model_path": str(model_path), "mode": "control", "seed": args.seed,
                               "use_sim_time": True})
    if not ctl.ok or not ctl.episodes:
        return _fail("closed-loop run", ctl, out)
    exp_run, ctl_run = pred.episodes[0], ctl.episodes[0]
    _say(f"4/4 closed loop in {test}: the learned model drove for {ctl_run.get('ticks', 0) / 20:.0f} s of sim time "
         f"({time.monotonic() - t0:.1f} s)")
    print(f"\n{'':22}{'expert ' + expert:>20}{'learned LfODBN':>16}")
    for key, label in (("bumps", "bumps"), ("distance_m", "distance (m)"), ("timeouts", "missed commands")):
        print(f"{label:<22}{str(exp_run.get(key, '-')):>20}{str(ctl_run.get(key, '-')):>16}")
    summary = {"world": "diffdrive", "expert": expert, "test_map": test, "live": live,
               "offline_accuracy": offline.accuracy, "offline_steps": offline.steps,
               "oracle_accuracy": oracle.accuracy if oracle else None, "change_point_accuracy": cp_acc,
               "change_point_oracle": cp_oracle, "change_points": cp_n, "expert_run": exp_run, "control_run": ctl_run,
               "model": str(model_path), "seconds": round(time.monotonic() - t_start, 1)}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    left = shm_orphans(shm_before)
    print()
    _say(f"done in {summary['seconds']} s: bags in {out / 'bags'}/, model {model_path}, summary "
         f"{out / 'summary.json'}; {'no' if not left else len(left)} shared-memory segment(s) left")
    return 0


def _learner_summary(log: Path | None) -> dict:
    """Steps and accuracy the learner node reported when it stopped (its last log line says them)."""
    import re

    text = log.read_text(errors="replace") if log is not None and log.exists() else ""
    m = re.findall(r"stopping \([^)]*\): (\d+) steps, (?:accuracy ([0-9.]+)%|no steps yet)", text)
    if not m:
        return {}
    steps, acc = m[-1]
    return {"steps": int(steps), "accuracy": f"{float(acc):.1f}%" if acc else "no steps yet"}


def _fail(what: str, res, out: Path) -> int:
    print(f"[demo] {what} failed: simulator exit {res.code}, others {res.codes}; logs in {out / 'logs'}/",
          file=sys.stderr)
    return 1


class _LiveMonitor:
    """A MonitorNode in this process (own context, background spin) that prints running accuracy."""

    def __init__(self, env: dict, every: int) -> None:
        import os

        from lfo_learner.nodes.monitor import MonitorNode
        from lfo_msgs_py.node_support import BackgroundNode

        for k in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE", "ROS_LOG_DIR"):
            os.environ[k] = env[k]
        self.every = every
        self._shown = 0
        self._last_report = 0.0
        self._bg = BackgroundNode(lambda ctx: MonitorNode(name="demo_monitor", context=ctx), period=0.05,
                                  on_spin=self._report)
        self.node = self._bg.node

    def _report(self) -> None:
        now = time.monotonic()  # stats() walks every step: at most twice a second, not after every callback
        if now - self._last_report < 0.5:
            return
        self._last_report = now
        st = self.node.state.stats()
        if st["steps"] >= self._shown + self.every:
            self._shown = st["steps"] - st["steps"] % self.every
            print(f"       live: step {st['steps']:>5}  accuracy {st['accuracy']:5.1f}%  "
                  f"oracle {st['oracle_accuracy']:5.1f}%", flush=True)

    def wait_steps(self, n: int, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and self.node.state.stats()["steps"] < n:
            time.sleep(0.05)

    def close(self) -> dict:
        self._bg.close()
        st = self.node.state.stats()
        belief, actual, predicted = self.node.state.arrays()
        return {**st, "belief": belief, "actual": actual, "predicted": predicted,
                "learner_status": dict(self.node.state.status)}

"""Closed loop: the learned model drives a world, and the expert's own run stands beside it.

Pure Python (no rclpy). The world comes from a plug-in (entry-point group ``lfo.worlds``; lfo_sim registers
``grid``), so the learner still never imports the simulator. The loop is the learner node's control mode
without DDS: at each step the world's messages go through the feature spec (the same code the node uses),
the model's filter predicts, the controller chooses an action, the filter is updated with the action that
was *executed*, and the world steps. One DDS control run through the node gives the same steps (a test).

Controllers (``policy``):

* ``argmax``: the most likely action (ties: lowest index);
* ``sample``: draw from the predicted distribution (seeded);
* ``sharpen``: draw from the distribution raised to ``1 / temperature`` and renormalised (``temperature``
  < 1 moves sampling toward argmax while keeping a way out of loops).

Behaviour metrics (see :func:`drive`): ``agreement`` is the mean probability that the expert, its state
updated with the learner's executed actions, gives the action the learner took; ``path_match_steps`` is, for
a deterministic expert, the number of steps before the learned run first leaves the expert's own path.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lfo_learner.data.spec import FeatureSpec
from lfo_learner.data.traces import Trace
from lfo_learner.learning.control_default import DEFAULT_POLICY, POLICIES
from lfo_learner.learning.history import history_filter
from lfo_learner.models.base import Model

WORLD_GROUP = "lfo.worlds"


class WorldNotFoundError(LookupError):
    """No installed package provides a closed-loop world of that name."""


def check_spec(spec: FeatureSpec, env: Any) -> None:
    """Refuse (one line, :class:`~lfo_learner.data.errors.FeatureSpecError`) a spec the world's closed loop
    cannot drive with: its perception topic, its actions and its episode features must be the world's.

    Why: the closed loop reads the world's own messages through the spec; a spec for another robot would fail
    steps into a run, with a message about a dictionary key."""
    from lfo_learner.data.errors import FeatureSpecError

    world = getattr(env, "world_name", type(env).__name__)
    msgs = env.observe()
    if len(spec.sources) != 1 or spec.perception_topic not in msgs:
        raise FeatureSpecError(f"feature spec {spec.name!r}: the {world} closed loop perceives "
                               f"{', '.join(msgs)}, the spec reads {', '.join(s.topic for s in spec.sources)}")
    missing = [a for a in spec.action_names if a not in env.action_names]
    if missing:
        raise FeatureSpecError(f"feature spec {spec.name!r}: actions {missing} are not the {world} world's "
                               f"({', '.join(env.action_names)})")
    try:
        spec.features_from_msg(msgs[spec.perception_topic])
    except (AttributeError, TypeError, ValueError, IndexError, KeyError) as exc:
        raise FeatureSpecError(f"feature spec {spec.name!r} cannot read the {world} world's "
                               f"{spec.perception_topic}: {' '.join(str(exc).split())}") from None
    spec.episode_row(env.episode())


def world_class(name: str) -> Any:
    """The closed-loop environment class of a world (entry-point group ``lfo.worlds``)."""
    from importlib.metadata import entry_points

    eps = {ep.name: ep for ep in entry_points(group=WORLD_GROUP)}
    if name not in eps:
        known = ", ".join(sorted(eps)) or "none installed"
        raise WorldNotFoundError(f"no closed-loop world {name!r} (worlds: {known})")
    return eps[name].load()


@dataclass
class Controller:
    """Chooses actions from the model's predicted distribution (see the module docstring)."""

    policy: str = "argmax"
    temperature: float = 0.5
    seed: int = 0
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"unknown control policy {self.policy!r}; policies: {', '.join(POLICIES)}")
        if not self.temperature > 0:
            raise ValueError(f"temperature must be positive, got {self.temperature}")
        self.rng = np.random.default_rng(self.seed)

    def choose(self, probs: np.ndarray) -> int:
        p = np.asarray(probs, dtype=float)
        if self.policy == "argmax":
            return int(np.argmax(p))
        if self.policy == "sharpen":
            logp = np.log(np.maximum(p, 1e-300)) / self.temperature
            p = np.exp(logp - logp.max())
        p = p / p.sum()
        return int(min(np.searchsorted(np.cumsum(p), self.rng.random() * p.sum(), side="right"), len(p) - 1))


@dataclass
class Run:
    """One closed-loop episode: what the learned model did, step by step, and the task metrics."""

    actions: list[int]
    probs: list[np.ndarray]
    agreement_probs: list[float]
    positions: list[Any]
    task: dict[str, Any]
    steps: int

    @property
    def agreement(self) -> float:
        return float(np.mean(self.agreement_probs)) if self.agreement_probs else float("nan")


def drive(model: Model, spec: FeatureSpec, env: Any, steps: int, controller: Controller,
          on_step: Callable[[int, dict, np.ndarray, int], None] | None = None) -> Run:
    """Let ``model`` drive ``env`` for ``steps`` steps (see the module docstring)."""
    filt = history_filter(spec, model.control_filter())  # history features (cells covered), if the spec has any
    filt.reset()
    names = list(env.action_names)
    to_env = [names.index(a) for a in spec.action_names]
    actions: list[int] = []
    probs_l: list[np.ndarray] = []
    agree: list[float] = []
    ep_row = spec.episode_row(env.episode(steps))  # the episode features (e.g. the vacuum's size), if any
    for t in range(int(steps)):
        msgs = env.observe()
        x = np.asarray((*spec.features_from_msg(msgs[spec.perception_topic]), *ep_row), dtype=np.int64)
        probs = np.asarray(filt.predict(x), dtype=float)
        a = controller.choose(probs)
        expert_p = env.expert_probs()
        agree.append(float(expert_p[to_env[a]]))
        if on_step is not None:
            on_step(t, msgs, probs, a)
        filt.update(a)
        env.step_action(to_env[a])
        actions.append(a)
        probs_l.append(probs)
    return Run(actions, probs_l, agree, list(env.positions), env.task_metrics(env.summary()), int(steps))


def path_match_steps(learned_positions: Sequence[Any], expert_positions: Sequence[Any]) -> int:
    """Steps before the learned path first differs from the expert's (both lists include the start)."""
    n = min(len(learned_positions), len(expert_positions)) - 1
    for t in range(n):
        if tuple(learned_positions[t + 1]) != tuple(expert_positions[t + 1]):
            return t
    return max(n, 0)


def expert_reference(env_cls: Any, map_name: Any, expert: str, steps: int, seed: int = 0) -> dict[str, Any]:
    """The expert's own run on ``map_name``: task metrics, path, and whether the expert is deterministic."""
    env = env_cls(map_name, expert, seed=seed)
    rec = env.expert_run(steps)
    positions = [tuple(p) for p in rec.positions.tolist()] + [tuple(rec.final_position)]
    deterministic = bool(np.all(rec.probs.max(axis=1) >= 1.0 - 1e-12))
    return {"task": env.task_metrics(rec.summary), "positions": positions, "deterministic": deterministic}


def learned_metrics(run: Run, ref: dict[str, Any]) -> dict[str, Any]:
    """A learned run's task metrics with its behaviour metrics beside them: ``agreement`` and, against the
    expert's own run ``ref`` (:func:`expert_reference`) of a deterministic expert, ``path_match_steps``."""
    out = dict(run.task)
    out["agreement"] = run.agreement
    out["path_match_steps"] = path_match_steps(run.positions, ref["positions"]) if ref["deterministic"] else None
    return out


def behaviour_of_actions(env_cls: Any, map_name: Any, expert: str, actions: Sequence[str],
                         seed: int = 0) -> dict[str, Any]:
    """The behaviour metrics of a run given by its executed actions (by name), e.g. a recorded DDS control run:
    the world and the shadowing expert replayed along them give ``agreement`` and ``path_match_steps``
    exactly as :func:`drive` computes them (for a deterministic expert; else None)."""
    env = env_cls(map_name, expert, seed=seed)
    names = list(env.action_names)
    ref = expert_reference(env_cls, map_name, expert, len(actions), seed=seed)
    agree = []
    for name in actions:
        a = names.index(str(name))
        agree.append(float(env.expert_probs()[a]))
        env.step_action(a)
    pm = path_match_steps(list(env.positions), ref["positions"]) if ref["deterministic"] else None
    return {"agreement": float(np.mean(agree)) if agree else None, "path_match_steps": pm}


def demonstration_traces(env_cls: Any, maps: Sequence[Any], expert: str, spec: FeatureSpec, steps: int,
                         seed: int = 0) -> list[Trace]:
    """Traces of the expert's own runs on ``maps``, read through the feature spec (development data)."""
    traces = []
    for k, m in enumerate(maps):
        env = env_cls(m, expert, seed=seed)
        xs, ys, ps = [], [], []
        names = list(env.action_names)
        from_env = [spec.action_names.index(n) for n in names]
        cols = [names.index(n) for n in spec.action_names]
        ep_row = spec.episode_row(env.episode(steps))
        for _t in range(int(steps)):
            msgs = env.observe()
            xs.append((*spec.features_from_msg(msgs[spec.perception_topic]), *ep_row))
            a, p = env.expert_step()
            ys.append(from_env[a])
            ps.append(p[cols])
        traces.append(spec.trace(np.asarray(xs, dtype=np.int64), ys, oracle_probs=np.asarray(ps),
                                 meta={"map": getattr(m, "name", str(m)), "expert": expert, "id": f"dev-{k}"}))
    return traces


# --- choosing the controller on development maps -------------------------------------------------------------
#: The controllers compared by :func:`choose_policy`: (policy, temperature; only sharpen reads it).
CANDIDATES: tuple[tuple[str, float], ...] = (("argmax", 0.5), ("sample", 0.5), ("sharpen", 0.5), ("sharpen", 0.25))


def _policy_job(args: tuple) -> list[dict[str, Any]]:
    """One expert: demonstrations on ``n_train`` development maps, one model, every candidate on the others."""
    from lfo_learner.learning.training import drive_config, train

    world, expert, spec_dict, n_train, n_test, steps, seed, kind, config, candidates = args
    spec = FeatureSpec.from_dict(spec_dict)
    env_cls = world_class(world)
    maps = env_cls.development_maps(n_train + n_test, seed)
    model = train(demonstration_traces(env_cls, maps[:n_train], expert, spec, steps, seed), kind,
                  drive_config(kind, config))
    rows = []
    for m in maps[n_train:]:
        ref = expert_reference(env_cls, m, expert, steps, seed=seed)
        for policy, temperature in candidates:
            run = drive(model, spec, env_cls(m, expert, seed=seed), steps, Controller(policy, temperature, seed))
            rows.append({"world": world, "expert": expert, "map": getattr(m, "name", str(m)), "policy": policy,
                         "temperature": temperature, "expert_run": dict(ref["task"]),
                         "learned_run": learned_metrics(run, ref)})
    return rows


def steps_to_clean_or_over(run: dict[str, Any], steps: int) -> int:
    """A run's steps to clean all the dirt, ``steps + 1`` if it left some (what every steps ratio counts)."""
    return run["steps_to_clean"] if run["steps_to_clean"] is not None else steps + 1


def policy_scores(rows: Sequence[dict[str, Any]], steps: int) -> dict[str, dict[str, Any]]:
    """Per candidate (``"sharpen@0.25"``...): per expert the closed-loop goal's measure, and their mean.

    The goals of the closed-loop issue: a deterministic expert's path followed for at least 95 % of the steps
    (the share of maps where it is); otherwise all the expert's dirt cleaned (the share of maps where it is,
    with the mean ratio of steps to clean, learned against expert, beside it: a run that leaves dirt counts
    ``steps + 1`` steps). ``score`` is the mean share over the experts (higher is better).
    """
    groups: dict[str, dict[str, list[dict]]] = {}
    for r in rows:
        key = r["policy"] if r["policy"] != "sharpen" else f"sharpen@{r['temperature']:g}"
        groups.setdefault(key, {}).setdefault(r["expert"], []).append(r)
    out: dict[str, dict[str, Any]] = {}
    for key, by_expert in groups.items():
        per: dict[str, dict[str, float]] = {}
        for expert, rs in by_expert.items():
            if all(r["learned_run"]["path_match_steps"] is not None for r in rs):
                share = float(np.mean([r["learned_run"]["path_match_steps"] >= 0.95 * steps for r in rs]))
                per[expert] = {"goal": "path_match", "share": share}
                continue
            ok = [r["learned_run"]["dirt_cleaned"] >= r["expert_run"]["dirt_cleaned"] for r in rs]
            ratios = [steps_to_clean_or_over(r["learned_run"], steps) / r["expert_run"]["steps_to_clean"]
                      for r in rs if r["expert_run"]["steps_to_clean"]]
            per[expert] = {"goal": "dirt", "share": float(np.mean(ok)),
                           "steps_ratio": float(np.mean(ratios)) if ratios else None}
        out[key] = {"experts": per, "score": float(np.mean([v["share"] for v in per.values()]))}
    return out


def choose_policy(experts: Sequence[str], spec: FeatureSpec, *, world: str = "grid", n_train: int = 6,
                  n_test: int = 6, steps: int = 1000, seed: int = 0, kind: str = "lfodbn",
                  config: dict[str, Any] | None = None, candidates: Sequence[tuple[str, float]] = CANDIDATES,
                  workers: int | None = None) -> dict[str, Any]:
    """Every candidate controller on development maps (the world's ``development_maps``, never its test maps):
    per expert one model trained on ``n_train`` maps drives the other ``n_test``; the candidates' scores
    (:func:`policy_scores`) and the best one. The learner node's default ``control_policy`` comes from here."""
    import os
    from concurrent.futures import ProcessPoolExecutor

    env_cls = world_class(world)
    if experts:
        check_spec(spec, env_cls(env_cls.development_maps(1, seed)[0], experts[0], seed=seed))
    jobs = [(world, e, spec.to_dict(), n_train, n_test, steps, seed, kind, config, tuple(candidates))
            for e in experts]
    n = workers or min(len(jobs), os.cpu_count() or 1) or 1
    rows: list[dict[str, Any]] = []
    if n <= 1:
        for job in jobs:
            rows += _policy_job(job)
    else:
        with ProcessPoolExecutor(n) as pool:
            for part in pool.map(_policy_job, jobs):
                rows += part
    scores = policy_scores(rows, steps)
    best = max(scores, key=lambda k: (scores[k]["score"], -list(scores).index(k)))
    return {"rows": rows, "scores": scores, "best": best}


__all__ = ["CANDIDATES", "DEFAULT_POLICY", "POLICIES", "Controller", "Run", "WorldNotFoundError",
           "behaviour_of_actions", "choose_policy", "demonstration_traces", "drive", "expert_reference",
           "learned_metrics", "path_match_steps", "policy_scores", "summarise", "world_class"]


# --- the experiment -----------------------------------------------------------------------------------------
@dataclass
class ClosedLoopRow:
    """One (expert, held-out map, policy, teach round) of ``lfo experiment closed-loop``."""

    world: str
    expert: str
    map: str
    policy: str
    expert_run: dict[str, Any]
    learned_run: dict[str, Any]
    teach_round: int = 0
    episode: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"world": self.world, "expert": self.expert, "map": self.map, "policy": self.policy,
                "expert_run": self.expert_run, "learned_run": self.learned_run, "teach_round": self.teach_round,
                "episode": self.episode}


def run_fold(world: str, expert: str, test_map: str, train_traces: Sequence[Trace], spec: FeatureSpec,
             steps: int, policies: Sequence[str], kind: str = "lfodbn", config: dict[str, Any] | None = None,
             seed: int = 0, temperature: float = 0.5, teach_rounds: int = 0,
             episodes: int = 1) -> list[ClosedLoopRow]:
    """Train on ``train_traces``, drive ``test_map`` once per policy and episode, and stand the expert's own run
    beside each.

    Episode ``e`` seeds the world's expert (its own run and its shadow), and the controller, with ``seed + e``;
    episode 0 is the single run of ``episodes=1``. A stochastic expert's steps to clean vary several-fold from
    one seed to the next (STR on 32x32: 74 to over 600), so one run per map compares two draws, not two
    behaviours: see :func:`summarise`.

    ``teach_rounds`` > 0: after the passive run, each round trains again with the expert's corrections of
    the learner's own runs on the *training* maps added (the expert, shadowing the learner, labels every
    step with the action it would have taken: DAgger-style aggregation), then drives the test map again.
    The corrections never come from the held-out map. A correction trace keeps both actions, as a bag
    recorded in teacher mode does: ``y`` the expert's label (the emission target), ``executed`` the learner's
    action (what moved the world and the expert's state: the transition's input). See docs/teacher_mode.md.
    """
    from lfo_learner.learning.training import drive_config, train

    env_cls = world_class(world)
    refs = [expert_reference(env_cls, test_map, expert, steps, seed=seed + e) for e in range(int(episodes))]
    data = list(train_traces)
    train_maps = [str(t.meta.get("map")) for t in train_traces]
    rows = []
    for rnd in range(int(teach_rounds) + 1):
        model = train(data, kind, drive_config(kind, config))
        for policy in policies:
            for e, ref in enumerate(refs):
                env = env_cls(test_map, expert, seed=seed + e)
                run = drive(model, spec, env, steps, Controller(policy, temperature, seed + e))
                rows.append(ClosedLoopRow(world, expert, str(test_map), policy, dict(ref["task"]),
                                          learned_metrics(run, ref), rnd, e))
        if rnd < teach_rounds:
            data += [corrections(model, spec, env_cls, m, expert, steps, policies[0], temperature, seed + rnd + 1)
                     for m in train_maps]
    return rows


def corrections(model: Model, spec: FeatureSpec, env_cls: Any, map_name: Any, expert: str, steps: int,
                policy: str, temperature: float, seed: int) -> Trace:
    """The learner drives ``map_name``; the trace of what it perceived and did, labelled by the expert.

    The label of a step is a draw from the expert's distribution there (its state following the executed
    actions), as the expert node's teach mode draws it; ``executed`` is the learner's action.
    """
    env = env_cls(map_name, expert, seed=seed)
    names = list(env.action_names)
    rng = np.random.default_rng([int(seed), 7])
    labels: list[int] = []
    done: list[int] = []
    xs: list[tuple[int, ...]] = []
    ep_row = spec.episode_row(env.episode(steps))

    def record(_t: int, msgs: dict, _probs: np.ndarray, a: int) -> None:
        xs.append((*spec.features_from_msg(msgs[spec.perception_topic]), *ep_row))
        p = env.expert_probs()
        labels.append(spec.action_names.index(names[int(rng.choice(len(p), p=p / p.sum()))]))
        done.append(int(a))

    drive(model, spec, env, steps, Controller(policy, temperature, seed), on_step=record)
    # the history features are dead-reckoned along what was executed, not the labels
    return spec.trace(np.asarray(xs, dtype=np.int64), labels, executed=np.asarray(done, dtype=np.int64),
                      meta={"map": str(map_name), "expert": expert, "id": f"teach-{map_name}-{seed}"})


def _fold_job(args: tuple) -> list[dict[str, Any]]:
    (world, expert, test_map, train_traces, spec_dict, steps, policies, kind, config, seed, temperature, teach,
     episodes) = args
    spec = FeatureSpec.from_dict(spec_dict)
    rows = run_fold(world, expert, test_map, train_traces, spec, steps, policies, kind, config, seed, temperature,
                    teach, episodes)
    return [r.to_dict() for r in rows]


def run_closed_loop(traces_by_expert: dict[str, Sequence[Trace]], spec: FeatureSpec | Mapping[str, FeatureSpec], *,
                    world: str = "grid",
                    steps: int = 1000, policies: Sequence[str] = (DEFAULT_POLICY[0],), kind: str = "lfodbn",
                    config: dict[str, Any] | None = None, seed: int = 0, temperature: float = DEFAULT_POLICY[1],
                    workers: int | None = None, progress: Callable[[str, float], None] | None = None,
                    teach_rounds: int = 0, episodes: int = 1,
                    expert_configs: Mapping[str, dict[str, Any]] | None = None) -> list[dict[str, Any]]:
    """Leave-one-map-out closed loop per expert: every map is held out once (folds in parallel processes),
    driven ``episodes`` times per policy (see :func:`run_fold`). ``spec``: one for every expert, or one per
    expert (:mod:`lfo_learner.learning.spec_choice`; each expert's traces read through its own); every spec is
    checked against the world before any fold runs, and the folds of all experts share one pool. A spec with
    supervised bins (traces read with its candidate edges) has them chosen per fold on the training traces,
    and the fold drives with them. ``expert_configs``: per expert, model options on top of ``config`` (e.g.
    STR's ``cpt_state_weights``, :data:`~lfo_learner.learning.control_default.DEFAULT_GRID_STATE_WEIGHTS`)."""
    import os
    from concurrent.futures import ProcessPoolExecutor

    from lfo_learner.data.binning import fold_bins

    jobs = []
    env_cls = world_class(world)
    specs = {e: spec[e] if isinstance(spec, Mapping) else spec for e in traces_by_expert}
    by_lower = {k.lower(): v for k, v in (expert_configs or {}).items()}
    extra = sorted(set(by_lower) - {e.lower() for e in traces_by_expert})
    if extra:
        raise ValueError(f"expert_configs names experts that are not driven: {', '.join(extra)}")
    for expert, traces in traces_by_expert.items():  # every spec, before any fold's bins are chosen
        if traces:
            check_spec(specs[expert], env_cls(str(traces[0].meta.get("map")), expert, seed=seed))
    for expert, traces in traces_by_expert.items():
        maps = [str(t.meta.get("map")) for t in traces]
        cfg = {**(config or {}), **(by_lower.get(expert.lower()) or {})} or None
        for test_map in maps:
            train_tr = [t for t, m in zip(traces, maps) if m != test_map]
            fold_spec, train_tr, _ = fold_bins(specs[expert], train_tr, [])
            jobs.append((world, expert, test_map, train_tr, fold_spec.to_dict(), steps, tuple(policies), kind,
                         cfg, seed, temperature, int(teach_rounds), int(episodes)))
    n_workers = workers or min(len(jobs), os.cpu_count() or 1) or 1
    rows: list[dict[str, Any]] = []
    if n_workers <= 1:
        for k, job in enumerate(jobs):
            rows += _fold_job(job)
            if progress:
                progress(f"{job[1]} {job[2]}", (k + 1) / len(jobs))
        return rows
    with ProcessPoolExecutor(n_workers) as pool:
        for k, out in enumerate(pool.map(_fold_job, jobs)):
            rows += out
            if progress:
                progress(f"{jobs[k][1]} {jobs[k][2]}", (k + 1) / len(jobs))
    return rows


def summarise(rows: Sequence[dict[str, Any]], steps: int) -> list[dict[str, Any]]:
    """The closed-loop goals' measures per (expert, policy, teach round), over maps and episodes.

    * a deterministic expert (``path_match_steps`` not None): ``path_match_maps``, the maps where the median
      episode follows the expert's path for at least 95 % of the steps (of ``maps``);
    * otherwise:
      - ``dirt_maps``: the maps where the learned runs clean, on average, at least the expert's dirt;
      - ``steps_ratio``: over the maps where the expert cleans everything in every episode, the mean of
        (mean learned steps to clean) / (mean expert steps to clean), a run that leaves dirt counting
        ``steps + 1``;
      - ``steps_ratio_single_run``: the same mean of per-episode ratios (what one run per map measures);
      - ``expert_self_ratio_single_run``: that single-run figure for the expert itself, each of its runs
        against the next episode's (with 2+ episodes): the noise floor of a single-run comparison (STR, ten
        episodes on the seven maps: 1.11, the expert against itself).
    """
    groups: dict[tuple, dict[str, list[dict]]] = {}
    for r in rows:
        key = (r["expert"], r["policy"], r.get("teach_round", 0))
        groups.setdefault(key, {}).setdefault(str(r["map"]), []).append(r)
    out = []
    for (expert, policy, rnd), by_map in groups.items():
        res: dict[str, Any] = {"expert": expert, "policy": policy, "teach_round": rnd, "maps": len(by_map),
                               "episodes": max(len(v) for v in by_map.values())}
        some = next(iter(by_map.values()))[0]["learned_run"]
        if some.get("path_match_steps") is not None:
            res["path_match_maps"] = int(sum(
                np.median([r["learned_run"]["path_match_steps"] for r in rs]) >= 0.95 * steps
                for rs in by_map.values()))
            out.append(res)
            continue
        if "dirt_cleaned" not in some:  # a world without dirt (the robot world): its table says what it has
            out.append(res)
            continue

        def stc(run: dict) -> int:
            return steps_to_clean_or_over(run, steps)

        res["dirt_maps"] = int(sum(
            np.mean([r["learned_run"]["dirt_cleaned"] for r in rs])
            >= np.mean([r["expert_run"]["dirt_cleaned"] for r in rs]) for rs in by_map.values()))
        full = {m: rs for m, rs in by_map.items() if all(r["expert_run"]["steps_to_clean"] for r in rs)}
        if full:
            res["steps_ratio"] = float(np.mean([
                np.mean([stc(r["learned_run"]) for r in rs]) / np.mean([stc(r["expert_run"]) for r in rs])
                for rs in full.values()]))
            res["steps_ratio_single_run"] = float(np.mean([
                np.mean([stc(r["learned_run"]) / stc(r["expert_run"]) for r in rs]) for rs in full.values()]))
            if res["episodes"] > 1:
                res["expert_self_ratio_single_run"] = float(np.mean([
                    np.mean([stc(rs[(k + 1) % len(rs)]["expert_run"]) / stc(r["expert_run"])
                             for k, r in enumerate(rs)]) for rs in full.values()]))
        out.append(res)
    return out


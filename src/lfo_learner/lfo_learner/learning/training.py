"""Train a model from bags and save it: the one code path behind ``lfo train`` and the learner node.

Pure Python (no rclpy). ``DEFAULTS`` holds the configuration we recommend per model kind: ``lfo train``
without model options uses it, and so does the **best** setting of ``lfo experiment table1``. The **paper**
setting of the EM models is :func:`lfo_learner.models.dbn.paper_config` (one definition, read here).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

from lfo_learner.data.spec import FeatureSpec, default_spec
from lfo_learner.data.traces import Trace
from lfo_learner.models.base import Model, Progress
from lfo_learner.models.io import load_model, save_model
from lfo_learner.models.registry import make_model

#: Recommended configuration per model kind (the "best" setting; chosen on development maps only, see
#: docs/feature_cpts.md). The EM models' other values are their class defaults (|C| = 16, 50 iterations,
#: 3 restarts as a mixture, history initialisation). LfODBN's emission is log-linear in the perception's
#: features with a per-perception residual (lfo issue 10: unseen perceptions get a row from their features);
#: its transition keeps the tabular back-off CPT, which scored higher on the development maps than
#: log-linear transitions (cpt="features") at a quarter of their fitting time. Its first restart starts from
#: labels of the last 3 actions with repeats kept (history_depths -3), the other two from the last 2 and 3
#: distinct actions: on three development sets SEQ went from 87-93 % to 100 %, ZZ, EXP and STR unchanged.
#: The emission rows share a part across the hidden states (cpt_shared), with the per-perception residual
#: penalised at 2: on eight development sets offline 86.0 -> 87.4 % (EXP 68 -> 73), and in closed loop more of
#: STR's and EXP's dirt cleaned (docs/feature_cpts.md, "Weights shared by every hidden state"). Two components
#: fitted on clusters of the training traces join the online mixture (trace_clusters=2): on eight development
#: sets 87.4 -> 89.4 % (ZZ 85.7 -> 88.5, EXP 73.2 -> 78.3), and on four sparse-obstacle sets, where the vacuum's
#: size is the memory that matters, ZZ 95.1 -> 96.3 and EXP 75.6 -> 78.9; a controller drives without them
#: (DBNModel.control_filter), since they drove worse (docs/feature_cpts.md, "Components fitted on clusters").
#: Since then the clusters are six, so with six training traces or fewer (Table 1's folds, the robot's) every
#: trace has a component of its own, fitted with 25 EM iterations: on the eight development sets 90.0 -> 90.5 %
#: (ZZ 87.8 -> 89.7), on the sparse-obstacle sets ZZ 96.3 -> 97.0, Table 1's time unchanged
#: (docs/feature_cpts.md, "A component per training trace").
#: A component with tabular CPTs joins the online mixture too (tabular_component): on eight development sets
#: 89.5 -> 90.0 %, from two folds where the log-linear rows failed and the tabular ones did not (EXP 5.9 ->
#: 95.4 %, ZZ 59.9 -> 79.8 %), every other fold within 0.4 (docs/feature_cpts.md, "A tabular component").
#: The episode cache (episode_cache=2, episode_cache_order=8; models/dbn.py, EpisodeCache) corrects the
#: prediction where the run has met the same perception after the same last 8 actions before: on eight
#: development sets 90.28 -> 92.62 % (ZZ 89.62 -> 99.13, STR 90.59 -> 90.44, EXP and SEQ unchanged), on the
#: sparse-obstacle sets ZZ 97.01 -> 99.17 (docs/feature_cpts.md, "The episode cache"). A controller drives
#: without it.
RECOMMENDED_LFODBN: dict[str, Any] = {"cpt": "emission", "cpt_l2": 1.0, "cpt_context_l2": 2.0,
                                      "cpt_shared": True, "history_depths": (-3, 2, 3), "trace_clusters": 6,
                                      "trace_cluster_iter": 25,
                                      "tabular_component": True, "episode_cache": 2.0, "episode_cache_order": 8}
DEFAULTS: dict[str, dict[str, Any]] = {
    "lfodbn": dict(RECOMMENDED_LFODBN),
    "iohmm": {},
    "bn": {},
    "bnk": {"k": 2},
    "nn": {},
    "nnk": {"k": 2},
    "gru": {},
}

#: The settings :func:`model_config` knows.
SETTINGS: tuple[str, ...] = ("best", "paper")
#: Kinds whose paper setting differs from the best one: the EM models, whose paper setting is
#: :func:`lfo_learner.models.dbn.paper_config` (|C| = 4, 20 iterations, one random start, plain ML CPTs).
PAPER_KINDS: tuple[str, ...] = ("lfodbn", "iohmm")


def model_config(kind: str, overrides: dict[str, Any] | None = None, setting: str = "best") -> dict[str, Any]:
    """The configuration of ``kind`` in a setting (``best`` or ``paper``), with explicit overrides on top."""
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; settings: {', '.join(SETTINGS)}")
    if setting == "paper" and kind in PAPER_KINDS:
        from lfo_learner.models.dbn import paper_config  # numba: imported only when an EM model is configured

        base = paper_config()
    else:
        base = DEFAULTS.get(kind, {})
    cfg = dict(base)
    cfg.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return cfg


def train(traces: Sequence[Trace], kind: str = "lfodbn", config: dict[str, Any] | None = None,
          progress: Progress | None = None) -> Model:
    """A fitted model of ``kind`` (config completed from :data:`DEFAULTS`)."""
    model = make_model(kind, **model_config(kind, config))
    return model.fit(traces, progress=progress)


def drive_config(kind: str, config: dict[str, Any] | None = None) -> dict[str, Any]:
    """``config`` for a model that will only drive (closed loop, the controller choice, teach rounds): an EM
    model's trace-cluster and tabular components are left out, since its control filter never uses them
    (:meth:`lfo_learner.models.dbn.DBNModel.control_filter`); the model's own block is fitted the same way,
    so it drives the same steps, in less than half the fitting time."""
    cfg = dict(config or {})
    full = model_config(kind, cfg)
    if full.get("trace_clusters"):
        cfg["trace_clusters"] = 0
    if full.get("tabular_component"):
        cfg["tabular_component"] = False
    return cfg


def train_from_bags(bags: Iterable[str | os.PathLike], out: str | os.PathLike | None, *, kind: str = "lfodbn",
                    config: dict[str, Any] | None = None, spec: FeatureSpec | str | None = None,
                    progress: Progress | None = None, cluster: str | None = None,
                    cluster_timeout: float = 10.0, bags_per_shard: int = 1,
                    lenient: bool = False) -> tuple[Model, dict[str, Any]]:
    """Load traces from bags, fit, save to ``out`` (if given); returns (model, training metadata).

    Bags are taken in sorted path order (traces in their order within a bag), so a fit is reproducible and
    equal to the same fit on a cluster. ``cluster`` (``tcp://HOST:PORT`` or ``local:N``, LfODBN / IOHMM only):
    the workers load the bags themselves, ``bags_per_shard`` at a time, and run the E-steps
    (:mod:`lfo_learner.learning.cluster`); nothing but counts and tables passes through this process.
    ``lenient``: drop (and count, in the metadata) the steps strict loading refuses. A spec that learns its
    bins or action clusters from the data is fitted on these bags first (supervised bins on their steps), and
    the fitted spec is saved."""
    from lfo_learner.data.binning import fold_bins
    from lfo_learner.data.dataset import bag_paths, fit_spec, load_traces

    fs = spec if isinstance(spec, FeatureSpec) else (FeatureSpec.load(spec) if spec else default_spec())
    bag_list = [str(b) for b in sorted(bag_paths(list(bags)))]
    t0 = time.monotonic()
    if cluster is not None:
        if fs.needs_selection:
            raise ValueError(f"feature spec {fs.name!r} has supervised bins, which are chosen on the loaded traces: "
                             "train it without --cluster, or give its chosen edges as plain bins")
        return _train_on_cluster(bag_list, out, kind, config, fs, progress, cluster, cluster_timeout,
                                 bags_per_shard, t0)
    fs = fit_spec(bag_list, fs)  # bins, clusters, and the commands control mode sends (itself if none)
    traces = load_traces(bag_list, fs, lenient=lenient)
    if not traces:
        raise ValueError(f"no traces in {', '.join(bag_list)}")
    fs, traces, _ = fold_bins(fs, traces, [])  # supervised bins: chosen on the training traces' actions
    model = train(traces, kind, config, progress)
    meta = {
        "bags": [os.path.basename(b) for b in bag_list],
        "traces": len(traces),
        "steps": int(sum(len(t) for t in traces)),
        "episodes": [t.meta.get("id") for t in traces],
        "fit_seconds": round(time.monotonic() - t0, 3),
        "dropped": _dropped(traces),
        "kind": kind,
        "config": model.get_config(),
    }
    if out is not None:
        save_model(model, out, feature_spec=fs.to_dict(), metadata=meta)
    return model, meta


#: Model kinds whose fit runs on a cluster (EM: sums of expected counts over traces).
CLUSTER_KINDS: tuple[str, ...] = ("lfodbn", "iohmm")


def _train_on_cluster(bag_list: list[str], out: str | os.PathLike | None, kind: str, config: dict[str, Any] | None,
                      fs: FeatureSpec, progress: Progress | None, address: str, timeout: float,
                      bags_per_shard: int, t0: float) -> tuple[Model, dict[str, Any]]:
    from lfo_learner.learning.cluster import ClusterSource, connect

    if kind not in CLUSTER_KINDS:
        raise ValueError(f"--cluster trains {' and '.join(CLUSTER_KINDS)} (EM), not {kind}")
    model = make_model(kind, **model_config(kind, config))
    n_fb = fs.n_actions if model.action_feedback else 1
    with connect(address, timeout=timeout) as client:
        source = ClusterSource.load(client, bag_list, fs, n_fb, bags_per_shard=bags_per_shard)
        if source.n_traces == 0:
            raise ValueError(f"no traces in {', '.join(bag_list)}")
        model.fit_source(source, progress=progress)
        memory = source.memory()
        workers = len(client.scheduler_info().get("workers", {}))
        rounds = sorted(r["seconds"] for r in source.shards.rounds)
    meta = {
        "bags": [os.path.basename(b) for b in bag_list],
        "traces": source.n_traces,
        "steps": source.n_steps,
        "episodes": [t["id"] for t in source.traces],
        "fit_seconds": round(time.monotonic() - t0, 3),
        "kind": kind,
        "config": model.get_config(),
        "cluster": {"address": address, "workers": workers, "shards": len(source.shards.futures),
                    "load_seconds": round(source.shards.load_seconds, 3),
                    "bytes_per_step_on_workers": round(memory["bytes_per_step"], 1),
                    "estep_round_seconds_median": round(rounds[len(rounds) // 2], 4) if rounds else None},
    }
    if out is not None:
        save_model(model, out, feature_spec=fs.to_dict(), metadata=meta)
    return model, meta


def load_with_spec(path: str | os.PathLike) -> tuple[Model, FeatureSpec, dict[str, Any]]:
    """A saved model with the feature spec it was trained with (the default spec if the file has none)."""
    model, info = load_model(path)
    spec_dict = info.get("feature_spec")
    spec = FeatureSpec.from_dict(spec_dict, source=str(Path(path))) if spec_dict else default_spec()
    check_spec(model, spec, str(path))
    return model, spec, info


def check_spec(model: Model, spec: FeatureSpec, where: str) -> None:
    """ValueError if the model's input/output sizes do not match the feature spec's."""
    cards = getattr(model, "x_cards_", None)
    n_act = getattr(model, "n_actions_", None)
    if cards is not None and tuple(cards) != tuple(spec.x_cards):
        raise ValueError(f"{where}: the model expects features {tuple(cards)}, the feature spec gives "
                         f"{tuple(spec.x_cards)}: use the spec the model was trained with")
    if n_act is not None and int(n_act) != spec.n_actions:
        raise ValueError(f"{where}: the model has {n_act} actions, the feature spec {spec.n_actions}")
    hist = int(getattr(model, "history_columns_", 0))
    if cards is not None and hist != spec.n_history_columns:
        raise ValueError(f"{where}: the model was trained with {hist} history features, the feature spec has "
                         f"{spec.n_history_columns}: use the spec the model was trained with")
    names = tuple(getattr(model, "feature_names_", ()) or ())
    if names and spec.feature_names and names != tuple(spec.feature_names):
        # equal cardinalities are not enough: the paper's 8 bits and vacuum_blocked's are both (2,) * 8
        theirs = tuple(spec.feature_names)
        diff = next((i for i, (a, b) in enumerate(zip(names, theirs)) if a != b), min(len(names), len(theirs)))
        mine = repr(names[diff]) if diff < len(names) else "missing"
        other = repr(theirs[diff]) if diff < len(theirs) else "missing"
        raise ValueError(f"{where}: the model's feature {diff} is {mine}, the feature spec's is {other}: use the "
                         "spec the model was trained with")


def _dropped(traces: Sequence[Trace]) -> dict[str, int]:
    """Steps the loader dropped, per reason, over all traces (lenient loading, trailing half steps)."""
    out: dict[str, int] = {}
    for t in traces:
        for reason, n in (t.meta.get("dropped") or {}).items():
            out[reason] = out.get(reason, 0) + int(n)
    return out

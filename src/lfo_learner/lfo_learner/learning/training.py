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
#: log-linear transitions (cpt="features") at a quarter of their fitting time.
RECOMMENDED_LFODBN: dict[str, Any] = {"cpt": "emission", "cpt_l2": 1.0, "cpt_context_l2": 0.2}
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


def train_from_bags(bags: Iterable[str | os.PathLike], out: str | os.PathLike | None, *, kind: str = "lfodbn",
                    config: dict[str, Any] | None = None, spec: FeatureSpec | str | None = None,
                    progress: Progress | None = None) -> tuple[Model, dict[str, Any]]:
    """Load traces from bags, fit, save to ``out`` (if given); returns (model, training metadata)."""
    from lfo_learner.data.dataset import load_traces

    fs = spec if isinstance(spec, FeatureSpec) else (FeatureSpec.load(spec) if spec else default_spec())
    bag_list = [str(b) for b in bags]
    t0 = time.monotonic()
    traces = load_traces(bag_list, fs)
    if not traces:
        raise ValueError(f"no traces in {', '.join(bag_list)}")
    model = train(traces, kind, config, progress)
    meta = {
        "bags": [os.path.basename(b) for b in bag_list],
        "traces": len(traces),
        "steps": int(sum(len(t) for t in traces)),
        "episodes": [t.meta.get("id") for t in traces],
        "fit_seconds": round(time.monotonic() - t0, 3),
        "kind": kind,
        "config": model.get_config(),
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

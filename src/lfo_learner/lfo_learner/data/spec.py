"""Feature specs: a small data file saying which message fields become discrete features and actions.

The learner never sees a message: :mod:`lfo_learner.data.dataset` turns bags into
:class:`~lfo_learner.data.traces.Trace` objects through a :class:`FeatureSpec` (and
:class:`~lfo_learner.data.align.StepAligner` makes the steps), so learning from another robot is writing a
spec file (see the documented ``feature_specs/default.yaml``, which reproduces the paper's 8 binary scan
features and 5 actions and agrees with :func:`lfo_msgs_py.codecs.scan_features` /
:func:`~lfo_msgs_py.codecs.action_from_velocity`, and ``feature_specs/turtlebot3.yaml`` for a real robot).

Field paths look like ``twist.linear.x``, ``ranges[0]`` or ``ranges[350:10]`` (a slice, reduced by ``reduce``);
they are checked against the message type's definition (from the bag, or rosbags' Jazzy typestore) and a
name the type lacks raises :class:`~lfo_learner.data.errors.UnknownFeatureError` naming it. Specs are YAML
or JSON, ``version: 1`` (one perception topic, exact-stamp pairing), ``version: 2`` or ``version: 3`` (derived
features and helpers, :mod:`lfo_learner.data.derived`; see the README beside the specs). Bins and clusters
learned from data are written back by :meth:`FeatureSpec.fit`, so ``FeatureSpec.from_dict(spec.to_dict())``
(what a model file stores) discretises the same way.
"""

from __future__ import annotations

import bisect
import json
import operator
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lfo_learner.bag.msgdefs import compile_field_reader, normalize_type
from lfo_learner.data.actions import V2_RULES, ActionSpec, planar_actions
from lfo_learner.data.derived import Derived, check_derived, derive_rows, row_deriver
from lfo_learner.data.errors import FeatureSpecError, SpecVersionError, UnfittedSpecError, UnknownFeatureError
from lfo_learner.data.fieldpath import FieldPath, stamp_value_ns
from lfo_learner.data.history import Coverage, History
from lfo_learner.data.pairing import Pairing, Source
from lfo_learner.data.reduce import ANGLE_FIELDS, Reduction, clean_rows, corridor_clean, reduce_clean, slice_indices
from lfo_learner.data.traces import Trace

SPEC_DIR = Path(__file__).resolve().parent / "feature_specs"
VERSIONS = (1, 2, 3)
_OPS: dict[str, Callable[[Any, Any], Any]] = {
    ">=": operator.ge,
    ">": operator.gt,
    "<=": operator.le,
    "<": operator.lt,
    "==": operator.eq,
    "!=": operator.ne,
}
_LIMIT_FIELDS = ("range_min", "range_max")


# --- features ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Feature:
    """One discrete feature: a field (or a reduced slice) and a rule (threshold -> 2, bins -> len+1, values)."""

    name: str
    field: FieldPath
    rule: str  # "threshold" | "bins" | "values"
    op: str = ""
    value: float = 0.0
    bins: tuple[float, ...] = ()
    values: tuple[Any, ...] = ()
    topic: str | None = None  # None: the spec's first perception topic
    reduction: Reduction | None = None
    quantiles: int = 0  # > 0: bins learned from the data (quantiles - 1 edges), empty until fitted
    #: > 0: supervised bins. The quantile edges are candidates, of which the fit keeps the ``supervised`` - 1
    #: that best predict the action (:mod:`lfo_learner.data.binning`); the feature then has plain bins.
    supervised: int = 0
    #: Not empty: an *episode feature*. Its raw value is the key ``episode`` (a dotted path) of the episode's
    #: description on the spec's episodes topic, the same for every step of the episode (e.g. the vacuum's
    #: size); ``default`` stands in where a description lacks the key (None: that is an error).
    episode: str = ""
    default: Any = None
    #: A helper is read by derived features (:mod:`lfo_learner.data.derived`) and left out of x_t.
    helper: bool = False

    @property
    def card(self) -> int:
        if self.rule == "threshold":
            return 2
        if self.rule == "bins":
            return self.quantiles if self.quantiles else len(self.bins) + 1
        return len(self.values)

    @property
    def needs_fit(self) -> bool:
        return self.rule == "bins" and self.quantiles > 0 and not self.bins

    @property
    def needs_selection(self) -> bool:
        """True while the edges are the candidates of supervised bins, not yet chosen on labelled steps."""
        return self.rule == "bins" and self.supervised > 0

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Feature:
        if isinstance(d, Mapping) and "name" in d and "episode" in d:
            return cls._episode_from_dict(d)
        if not isinstance(d, Mapping) or "name" not in d or "field" not in d:
            raise FeatureSpecError(f"a feature needs 'name' and 'field' (or 'episode'): {d!r}")
        if "default" in d:
            raise FeatureSpecError(f"feature {d['name']!r}: default is for episode features only")
        if "helper" in d:
            if not isinstance(d["helper"], bool):
                raise FeatureSpecError(f"feature {d['name']!r}: helper must be true or false, not {d['helper']!r}")
            plain = cls.from_dict({k: v for k, v in d.items() if k != "helper"})
            return replace(plain, helper=True) if d["helper"] else plain
        name, path = str(d["name"]), FieldPath.parse(d["field"])
        rules = [k for k in ("threshold", "bins", "values") if k in d]
        if len(rules) != 1:
            raise FeatureSpecError(f"feature {name!r} needs exactly one rule of threshold, bins, values")
        rule = rules[0]
        topic = str(d["topic"]) if d.get("topic") else None
        red = None
        if "reduce" in d:
            if not path.is_slice:
                raise FeatureSpecError(f"feature {name!r}: reduce needs a slice field such as ranges[0:45]")
            red = Reduction.from_dict(name, d["reduce"], d.get("percentile"), d.get("limits", "auto"),
                                     d.get("half_width"))
        elif path.is_slice:
            raise FeatureSpecError(f"feature {name!r}: a slice field {path.text!r} needs reduce (min, mean, ...)")
        elif "half_width" in d:
            raise FeatureSpecError(f"feature {name!r}: half_width is for reduce corridor only")
        if rule == "values" and red is not None:
            raise FeatureSpecError(f"feature {name!r}: a reduced slice needs a threshold or bins rule")
        common = {"topic": topic, "reduction": red}
        try:
            if rule == "threshold":
                th = d["threshold"]
                op, value = str(th["op"]), float(th["value"])
                if op not in _OPS:
                    raise FeatureSpecError(f"feature {name!r}: unknown op {op!r} (use {' '.join(_OPS)})")
                return cls(name, path, rule, op=op, value=value, **common)
            if rule == "bins":
                spec = d["bins"]
                if isinstance(spec, Mapping):
                    unknown = sorted(set(spec) - {"quantiles", "edges", "supervised"})
                    if unknown:
                        raise FeatureSpecError(f"feature {name!r}: unknown bins keys {', '.join(unknown)} "
                                               "(use quantiles, supervised, edges)")
                    q = int(spec.get("quantiles", 0))
                    if q < 2:
                        raise FeatureSpecError(f"feature {name!r}: learned bins need quantiles >= 2")
                    sup = int(spec.get("supervised", 0))
                    if sup and not 2 <= sup <= q:
                        raise FeatureSpecError(f"feature {name!r}: supervised bins must be 2..quantiles ({q}), "
                                               f"got {sup}")
                    edges = tuple(float(b) for b in spec.get("edges") or ())
                    if edges and (len(edges) != q - 1 or any(b2 < b1 for b1, b2 in zip(edges, edges[1:]))):
                        raise FeatureSpecError(f"feature {name!r}: edges must be {q - 1} non-decreasing numbers")
                    return cls(name, path, rule, bins=edges, quantiles=q, supervised=sup, **common)
                bins = tuple(float(b) for b in spec)
                if not bins or any(b2 <= b1 for b1, b2 in zip(bins, bins[1:])):
                    raise FeatureSpecError(f"feature {name!r}: bins must be a non-empty increasing list")
                return cls(name, path, rule, bins=bins, **common)
            values = tuple(d["values"])
            if len(values) < 2 or len(set(map(repr, values))) != len(values):
                raise FeatureSpecError(f"feature {name!r}: values must list at least 2 distinct values")
            return cls(name, path, rule, values=values, **common)
        except (KeyError, TypeError, ValueError) as exc:
            raise FeatureSpecError(f"feature {name!r}: bad {rule} rule ({exc})") from None

    @classmethod
    def _episode_from_dict(cls, d: Mapping[str, Any]) -> Feature:
        """An episode feature: ``{name, episode: key, threshold|bins|values, default?}`` (no topic, no slice)."""
        name, key = str(d["name"]), d["episode"]
        if not isinstance(key, str) or not key or not all(p.isidentifier() for p in key.split(".")):
            raise FeatureSpecError(f"feature {name!r}: episode must be a key of the episode description such as "
                                   f"vacuum_size or robot.size, not {key!r}")
        extra = sorted(map(str, set(d) - {"name", "episode", "threshold", "bins", "values", "default"}))
        if extra:
            raise FeatureSpecError(f"feature {name!r}: an episode feature takes no {', '.join(map(str, extra))} "
                                   "(its keys: name, episode, threshold|bins|values, default)")
        if isinstance(d.get("bins"), Mapping):
            raise FeatureSpecError(f"feature {name!r}: an episode feature's bins are a list of edges (none learned)")
        plain = cls.from_dict({k: v for k, v in d.items() if k not in ("episode", "default")} | {"field": key})
        feat = replace(plain, episode=key, default=d.get("default"))
        if feat.default is not None:
            try:
                feat.scalar_discretizer()(feat.default)
            except (TypeError, ValueError, FeatureSpecError) as exc:
                raise FeatureSpecError(f"feature {name!r}: bad default {feat.default!r} "
                                       f"({' '.join(str(exc).split())})") from None
        return feat

    def episode_value(self, description: Mapping[str, Any]) -> int:
        """The discrete value of an episode feature for an episode description (a mapping: its JSON form)."""
        v: Any = description
        for part in self.episode.split("."):
            if not isinstance(v, Mapping) or part not in v:
                v = None
                break
            v = v[part]
        if v is None:
            if self.default is None:
                raise FeatureSpecError(f"feature {self.name!r}: the episode description has no {self.episode!r} "
                                       "(give the feature a default)")
            v = self.default
        try:
            return int(self.scalar_discretizer()(v))
        except (TypeError, ValueError) as exc:
            raise FeatureSpecError(f"feature {self.name!r}: episode value {v!r} of {self.episode!r} is not usable "
                                   f"({' '.join(str(exc).split())})") from None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "field": self.field.text}
        if self.episode:
            d = {"name": self.name, "episode": self.episode}
            if self.default is not None:
                d["default"] = self.default
        if self.topic:
            d["topic"] = self.topic
        if self.reduction is not None:
            d.update(self.reduction.to_dict())
        if self.helper:
            d["helper"] = True
        if self.rule == "threshold":
            d["threshold"] = {"op": self.op, "value": self.value}
        elif self.rule == "bins":
            if self.quantiles:
                d["bins"] = {"quantiles": self.quantiles, "edges": list(self.bins)}
                if self.supervised:
                    d["bins"]["supervised"] = self.supervised
            else:
                d["bins"] = list(self.bins)
        else:
            d["values"] = list(self.values)
        return d

    def fit(self, raw: np.ndarray) -> Feature:
        """A copy with learned quantile bins (NaN ignored); itself if nothing is learned."""
        if not self.needs_fit:
            return self
        v = np.asarray(raw, dtype=np.float64)
        v = v[np.isfinite(v)]
        if not len(v):
            raise UnfittedSpecError(f"feature {self.name!r}: no finite values to learn its quantile bins from")
        edges = np.quantile(v, np.arange(1, self.quantiles) / self.quantiles)
        return replace(self, bins=tuple(float(e) for e in edges))

    def scalar_discretizer(self) -> Callable[[Any], int]:
        """The rule for one value at a time (the online per-message path), compiled once.

        Why: the learner decodes one message per callback, where numpy's per-call overhead costs more than
        the rule itself. Gives exactly :meth:`discretize_column`'s value (NaN included: a threshold is
        false, a bin search puts it past the last edge, as ``np.searchsorted`` does).
        """
        if self.rule == "threshold":
            op, value = _OPS[self.op], float(self.value)
            return lambda v: 1 if op(float(v), value) else 0
        if self.rule == "bins":
            self._check_fitted()
            edges = [float(e) for e in self.bins]
            return lambda v: bisect.bisect_right(edges, float(v))
        return self._value_index

    def discretize_column(self, raw: Sequence[Any]) -> np.ndarray:
        """Vectorised :meth:`discretize` over one column of raw values."""
        if self.rule == "values":
            return np.fromiter((self._value_index(v) for v in raw), dtype=np.int64, count=len(raw))
        arr = np.asarray(raw, dtype=np.float64)
        if self.rule == "threshold":
            return _OPS[self.op](arr, self.value).astype(np.int64)
        self._check_fitted()
        return np.searchsorted(np.asarray(self.bins), arr, side="right").astype(np.int64)

    def _check_fitted(self) -> None:
        if self.needs_fit:
            raise UnfittedSpecError(
                f"feature {self.name!r}: its bins are learned from data (quantiles) and not learned yet; "
                "fit the spec first (lfo_learner.data.dataset.fit_spec)"
            )

    def _value_index(self, v: Any) -> int:
        for i, x in enumerate(self.values):
            if x == v or (isinstance(x, int | float) and isinstance(v, int | float | np.number) and float(x) == v):
                return i
        raise FeatureSpecError(f"feature {self.name!r}: value {v!r} is not one of {list(self.values)}")


# --- the spec ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FeatureSpec:
    """A loaded feature spec (see the module docstring and ``feature_specs/README.md``)."""

    name: str
    sources: tuple[Source, ...]
    features: tuple[Feature, ...]
    action: ActionSpec
    pairing: Pairing = field(default_factory=Pairing)
    expert_state_topic: str | None = None
    episode_topic: str | None = None
    label_topic: str | None = None  # teacher mode: the expert's labels (the action topic's type), if recorded
    #: Features read from the episode description (:attr:`Feature.episode`), after the message features in x_t.
    episode_features: tuple[Feature, ...] = ()
    #: Features computed from the episode so far (:mod:`lfo_learner.data.history`), last in x_t.
    history_features: tuple[Coverage, ...] = ()
    #: Logical combinations of the message features (:mod:`lfo_learner.data.derived`), after the message
    #: features that are not helpers in x_t.
    derived_features: tuple[Derived, ...] = ()
    description: str = ""
    version: int = 1
    source: str = ""
    _getters: tuple = field(default=(), repr=False, compare=False)

    # construction
    @classmethod
    def load(cls, path_or_name: str | Path | None = "default") -> FeatureSpec:
        """A built-in spec by name (``default``, ``turtlebot3``) or a YAML/JSON file."""
        if path_or_name is None:
            path_or_name = "default"
        p = Path(path_or_name)
        if not p.is_file():
            builtin = SPEC_DIR / f"{path_or_name}.yaml"
            if isinstance(path_or_name, str) and "/" not in path_or_name and builtin.is_file():
                p = builtin
            else:
                names = sorted(x.stem for x in SPEC_DIR.glob("*.yaml"))
                raise FeatureSpecError(
                    f"no feature spec file {str(path_or_name)!r} (built-in specs: {', '.join(names)})"
                )
        try:
            text = p.read_text(encoding="utf-8")
            d = json.loads(text) if p.suffix == ".json" else yaml.safe_load(text)
        except (OSError, UnicodeDecodeError, ValueError, yaml.YAMLError) as exc:
            raise FeatureSpecError(f"{p}: cannot read feature spec ({' '.join(str(exc).split())})") from None
        return cls.from_dict(d, source=str(p))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "") -> FeatureSpec:
        where = source or "feature spec"
        if not isinstance(d, Mapping):
            raise FeatureSpecError(f"{where}: not a mapping")
        try:
            version = int(d.get("version", 1))
        except (TypeError, ValueError):
            raise SpecVersionError(f"{where}: version must be an integer, not {d.get('version')!r}") from None
        if version not in VERSIONS:
            raise SpecVersionError(
                f"{where}: feature spec version {version} is not supported "
                f"(this lfo reads {', '.join(map(str, VERSIONS))})"
            )
        try:
            perc = d["perception"]
            sources = tuple(Source.from_dict(p) for p in (perc if isinstance(perc, list) else [perc]))
            all_feats = tuple(Feature.from_dict(f) for f in d["features"])
            action = ActionSpec.from_dict(d["action"])
        except FeatureSpecError as exc:
            raise type(exc)(f"{where}: {exc}" if source else str(exc)) from None
        except (KeyError, TypeError, AttributeError) as exc:
            raise FeatureSpecError(f"{where}: missing or bad key {exc}") from None
        if not sources:
            raise FeatureSpecError(f"{where}: perception lists no topic")
        n_msg = sum(1 for f in all_feats if not f.episode)
        feats, ep_feats = all_feats[:n_msg], all_feats[n_msg:]
        if any(not f.episode for f in ep_feats):
            raise FeatureSpecError(f"{where}: episode features come after the message features (x_t lists them "
                                   "last)")
        if not feats:
            raise FeatureSpecError(f"{where}: no features read from a message")
        used3 = _v3_keys(d, all_feats)
        if version < 3 and used3:
            raise SpecVersionError(f"{where}: {', '.join(used3)} need 'version: 3' (the spec says version {version})")
        learned = [f.name for f in feats if f.quantiles or f.supervised]  # values change when bins are fitted
        der_raw = () if d.get("derived") is None else d["derived"]
        if not isinstance(der_raw, (list, tuple)):
            raise FeatureSpecError(f"{where}: derived must be a list of derived features")
        try:
            derived = tuple(Derived.from_dict(x) for x in der_raw)
            check_derived(derived, [f.name for f in feats], [f.name for f in feats if f.helper], learned)
        except FeatureSpecError as exc:
            raise FeatureSpecError(f"{where}: {exc}") from None
        if any(f.helper for f in ep_feats):
            raise FeatureSpecError(f"{where}: episode features cannot be helpers")
        names = [f.name for f in all_feats] + [x.name for x in derived]
        if len(set(names)) != len(names):
            raise FeatureSpecError(f"{where}: feature names repeat: {names}")
        topics = [s.topic for s in sources]
        if len(set(topics)) != len(topics):
            raise FeatureSpecError(f"{where}: perception topics repeat: {topics}")
        bad = [f.name for f in feats if f.topic is not None and f.topic not in topics]
        if bad:
            raise FeatureSpecError(f"{where}: features {bad} name a topic that is not a perception topic {topics}")
        if action.topic in topics:
            raise FeatureSpecError(f"{where}: the action topic {action.topic} is also a perception topic")
        pairing = Pairing.from_dict(d.get("pairing"), topics[0])
        if pairing.by == "stamp":
            if len(sources) > 1:
                raise FeatureSpecError(f"{where}: pairing by stamp takes one perception topic (use pairing by time)")
            if sources[0].stamp is None or action.stamp is None:
                raise FeatureSpecError(
                    f"{where}: pairing by stamp needs stamp fields on both topics; with 'time: log' use pairing "
                    "by time (version 2)"
                )
        elif pairing.clock_topic is not None and pairing.clock_topic not in topics:
            raise FeatureSpecError(f"{where}: pairing.clock.topic {pairing.clock_topic} is not a perception topic")
        used = _v2_keys(d, sources, all_feats, action, pairing)
        if version == 1 and used:
            raise SpecVersionError(f"{where}: {', '.join(used)} need 'version: 2' (the spec says version 1)")
        es = d.get("expert_state")
        ep = d.get("episodes")
        lb = d.get("label")
        hist_raw = () if d.get("history") is None else d["history"]
        if not isinstance(hist_raw, (list, tuple)):
            raise FeatureSpecError(f"{where}: history must be a list of history features")
        try:
            hist = tuple(Coverage.from_dict(h) for h in hist_raw)
            x_msg = [f.name for f in feats if not f.helper] + [x.name for x in derived]
            helpers = [f.name for f in feats if f.helper]
            for h in hist:
                h.check(action.names, x_msg, learned, action.rule == "kmeans", helpers)
        except FeatureSpecError as exc:
            raise FeatureSpecError(f"{where}: {exc}") from None
        every = names + [n for h in hist for n in h.feature_names]
        if len(set(every)) != len(every):
            raise FeatureSpecError(f"{where}: feature names repeat: {every}")
        if ep_feats and not (isinstance(ep, Mapping) and ep.get("topic")):
            raise FeatureSpecError(f"{where}: episode features {[f.name for f in ep_feats]} need the episodes "
                                   "topic (episodes: {topic: ...})")
        spec = cls(
            name=str(d.get("name", Path(source).stem if source else "spec")),
            sources=sources,
            features=feats,
            action=action,
            pairing=pairing,
            expert_state_topic=str(es["topic"]) if isinstance(es, Mapping) and es.get("topic") else None,
            episode_topic=str(ep["topic"]) if isinstance(ep, Mapping) and ep.get("topic") else None,
            label_topic=str(lb["topic"]) if isinstance(lb, Mapping) and lb.get("topic") else None,
            episode_features=ep_feats,
            history_features=hist,
            derived_features=derived,
            description=str(d.get("description", "")),
            version=version,
            source=source,
        )
        object.__setattr__(spec, "_getters", tuple(f.field.getter() for f in feats))
        return spec

    def to_dict(self) -> dict[str, Any]:
        """The spec as plain data (what a spec file holds; stored with trained models)."""
        perc: Any = [s.to_dict() for s in self.sources]
        d: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "version": self.version,
            "perception": perc[0] if len(perc) == 1 else perc,
            "features": [f.to_dict() for f in (*self.features, *self.episode_features)],
            "action": self.action.to_dict(),
            "pairing": self.pairing.to_dict(),
        }
        if self.expert_state_topic:
            d["expert_state"] = {"topic": self.expert_state_topic}
        if self.episode_topic:
            d["episodes"] = {"topic": self.episode_topic}
        if self.label_topic:
            d["label"] = {"topic": self.label_topic}
        if self.derived_features:
            d["derived"] = [x.to_dict() for x in self.derived_features]
        if self.history_features:
            d["history"] = [h.to_dict() for h in self.history_features]
        return d

    # description
    @property
    def perception_topic(self) -> str:
        return self.sources[0].topic

    @property
    def perception_type(self) -> str:
        return self.sources[0].type

    @property
    def perception_stamp(self) -> FieldPath:
        s = self.sources[0].stamp
        if s is None:
            raise FeatureSpecError(f"perception {self.perception_topic} uses the log time, it has no stamp field")
        return s

    @property
    def message_names(self) -> tuple[str, ...]:
        """x_t's message part: the message features that are not helpers, then the derived features."""
        return (*(f.name for f in self.features if not f.helper), *(x.name for x in self.derived_features))

    @property
    def message_cards(self) -> tuple[int, ...]:
        return (*(f.card for f in self.features if not f.helper), *(x.card for x in self.derived_features))

    @property
    def feature_names(self) -> tuple[str, ...]:
        """Every feature of x_t: the message part (:attr:`message_names`), the episode features, then the
        history features."""
        return (*self.message_names, *(f.name for f in self.episode_features),
                *(n for h in self.history_features for n in h.feature_names))

    @property
    def x_cards(self) -> tuple[int, ...]:
        """The cardinalities of x_t's features (message part, episode, then history features)."""
        return (*self.message_cards, *(f.card for f in self.episode_features),
                *(c for h in self.history_features for c in h.cards))

    def x_column(self, i: int) -> int:
        """The column of x_t holding message feature ``i`` (not a helper: helpers are left out of x_t)."""
        if self.features[i].helper:
            raise FeatureSpecError(f"feature {self.features[i].name!r} is a helper: x_t has no column for it")
        return sum(1 for f in self.features[:i] if not f.helper)

    @property
    def derives(self) -> bool:
        """True if x_t's message part is not the message features as read (helpers or derived features)."""
        return bool(self.derived_features) or any(f.helper for f in self.features)

    def derive(self, x: np.ndarray) -> np.ndarray:
        """(T, len(features)) discretised message features -> x_t's message part (itself without derived
        features or helpers): what the loader does per episode before the episode and history features."""
        if not self.derives:
            return x
        return derive_rows(np.asarray(x, dtype=np.int64).reshape(-1, len(self.features)), self.derived_features,
                           [f.name for f in self.features], [f.helper for f in self.features])

    def derive_row(self, x: tuple[int, ...]) -> tuple[int, ...]:
        """:meth:`derive` of one step's row (the per-step paths: the learner's stepper, the closed loop)."""
        fn = self.__dict__.get("_row_deriver")
        if fn is None:
            fn = row_deriver(self.derived_features, [f.name for f in self.features],
                             [f.helper for f in self.features]) if self.derives else tuple
            object.__setattr__(self, "_row_deriver", fn)
        return fn(x)

    def episode_row(self, description: Mapping[str, Any] | None) -> tuple[int, ...]:
        """The episode features' values for an episode description (its JSON form); () without such features.

        A missing description counts as one without keys (each feature's ``default``, else an error).
        """
        if not self.episode_features:
            return ()
        desc = description or {}
        return tuple(f.episode_value(desc) for f in self.episode_features)

    def with_episode(self, x: np.ndarray, description: Mapping[str, Any] | None) -> np.ndarray:
        """(T, F_msg) message-feature rows with the episode features' columns appended: x_t as models see it."""
        x = np.asarray(x, dtype=np.int64)
        if not self.episode_features:
            return x
        row = np.asarray(self.episode_row(description), dtype=np.int64)
        if x.ndim != 2:
            x = x.reshape(-1, len(self.message_names))
        return np.hstack([x, np.broadcast_to(row, (len(x), len(row)))])

    @property
    def n_history_columns(self) -> int:
        """How many of x_t's last features are history features (:attr:`Trace.history_columns`)."""
        return sum(len(h.cards) for h in self.history_features)

    def history(self) -> History:
        """A fresh tracker of the history features over one episode (:mod:`lfo_learner.data.history`)."""
        return History(self.history_features, self.action.names, list(self.message_names))

    def with_history(self, x: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """One episode's rows (message, then episode features) with the history features' columns appended,
        dead-reckoned along the *executed* ``actions``: x_t as models see it."""
        x = np.asarray(x, dtype=np.int64)
        if not self.history_features:
            return x
        return np.hstack([x, self.history().columns(x, actions)])

    def trace(self, x: np.ndarray, y: np.ndarray, *, executed: np.ndarray | None = None, **fields: Any) -> Trace:
        """One episode read through this spec as a :class:`Trace`: ``x`` holds the message and episode features,
        the history features are appended (dead-reckoned along ``executed``, else ``y``), and the spec's
        cardinalities, names and history columns are set; ``fields`` are the trace's others (meta, stamps...)."""
        y = np.asarray(y, dtype=np.int64)
        x = self.with_history(x, y if executed is None else executed)
        return Trace(x, y, self.x_cards, self.n_actions, feature_names=self.feature_names,
                     action_names=self.action_names, executed=executed, history_columns=self.n_history_columns,
                     **fields)

    @property
    def action_names(self) -> tuple[str, ...]:
        return self.action.names

    @property
    def n_actions(self) -> int:
        return len(self.action.names)

    @property
    def topics(self) -> tuple[str, ...]:
        """Every topic the steps are made from: perception topics, then the action topic."""
        return (*(s.topic for s in self.sources), self.action.topic)

    def topic_type(self, topic: str) -> str:
        if topic == self.action.topic:
            return self.action.type
        return self.source_of(topic).type

    def source_of(self, topic: str) -> Source:
        for s in self.sources:
            if s.topic == topic:
                return s
        raise FeatureSpecError(f"{topic} is not a perception topic of the spec ({', '.join(self.topics[:-1])})")

    def features_of(self, topic: str) -> tuple[int, ...]:
        """Indices of the features read from ``topic``."""
        first = self.sources[0].topic
        return tuple(i for i, f in enumerate(self.features) if (f.topic or first) == topic)

    @property
    def needs_fit(self) -> bool:
        """True if bins or clusters are learned from data and not learned yet (see :meth:`fit`)."""
        return any(f.needs_fit for f in self.features) or self.action.needs_fit

    @property
    def needs_selection(self) -> bool:
        """True if supervised bins still hold their candidate edges (:func:`lfo_learner.data.binning.select_bins`)."""
        return any(f.needs_selection for f in self.features)

    def validate(self, store: Any = None) -> None:
        """Check every field path against the types (bag typestore or Jazzy); UnknownFeatureError if not."""
        for f in self.features:
            t = self.source_of(f.topic or self.perception_topic).type
            kind, desc = _resolve(f.field, t, store, f"feature {f.name!r}")
            if kind != "BASE" or desc[0] in ("string", "wstring"):
                if f.rule != "values":
                    raise UnknownFeatureError(f"feature {f.name!r}: field {f.field.text!r} of {t} is not a number")
            if f.reduction is not None and f.reduction.how == "corridor" and not f.field.sibling_numbers(
                    t, ANGLE_FIELDS, store):
                holder = f.field.holder_type(t, store) or t  # a nested array: the message holding it
                raise UnknownFeatureError(f"feature {f.name!r}: reduce corridor needs the beam geometry "
                                          f"({' and '.join(ANGLE_FIELDS)}) beside {f.field.text!r}, which "
                                          f"{holder} lacks")
        for s in self.sources:
            if s.stamp is not None:
                _check_stamp(s.stamp, s.type, store, f"perception {s.topic} stamp")
        a = self.action
        if a.stamp is not None:
            _check_stamp(a.stamp, a.type, store, "action stamp")
        for fp in a.fields:
            _resolve(fp, a.type, store, "action field" if a.rule == "discrete" else f"action field {fp.text!r}")

    def limits_from_message(self, f: Feature) -> bool:
        """True if a reduced feature takes its range limits from the message (``range_min``/``range_max``)."""
        if f.reduction is None or f.reduction.limits != "auto":
            return False
        t = self.source_of(f.topic or self.perception_topic).type
        return f.field.sibling_numbers(t, _LIMIT_FIELDS)

    # learning
    def learned(self, **changes: Any) -> FeatureSpec:
        """A copy with what was learned (``features`` with new bins, a fitted ``action``): the same fields, so the
        compiled field getters carry over."""
        spec = replace(self, **changes)
        object.__setattr__(spec, "_getters", self._getters)
        return spec

    def fit(self, columns: Mapping[int, np.ndarray], action_raws: Sequence[Any]) -> FeatureSpec:
        """A copy with learned bins (raw values of feature i in ``columns[i]``) and action clusters/commands."""
        feats = tuple(f.fit(columns[i]) if f.needs_fit else f for i, f in enumerate(self.features))
        return self.learned(features=feats, action=self.action.fit(action_raws))

    def command_for(self, action_index: int) -> dict[str, Any]:
        """The command message fields of an action (control mode): field path -> value."""
        return self.action.command_for(int(action_index))

    # per message (decoded: rclpy or rosbags objects alike)
    def raw_features(self, msg: Any) -> tuple[Any, ...]:
        """The raw values of the features (before discretisation) of a single-perception-topic spec."""
        if len(self.sources) > 1:
            raise FeatureSpecError("raw_features reads one message: this spec has several perception topics")
        cols = self.topic_columns(self.perception_topic, [msg])
        return tuple(c[0] for c in cols)

    def topic_columns(self, topic: str, msgs: Sequence[Any]) -> list[Any]:
        """Raw values of ``topic``'s features over many decoded messages: one column per feature.

        Reduced slices are computed on the stacked arrays (one matrix per field), so one message and a
        thousand give the same numbers.
        """
        out: list[Any] = []
        arrays: dict[tuple, tuple[np.ndarray, np.ndarray | None, np.ndarray | None]] = {}
        cleaned: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}
        geometry: dict[tuple, tuple[np.ndarray, ...]] = {}  # beam angle_min, angle_increment per row
        held: dict[tuple, list[Any]] = {}  # the messages holding each array (range limits, beam geometry)

        def held_numbers(f: Feature, key: tuple, names: tuple[str, ...]) -> tuple[np.ndarray, ...]:
            """Per message, the numbers ``names`` of the message holding the array (one walk per array)."""
            if key not in held:
                pget = f.field.parent_getter()
                held[key] = [pget(m) for m in msgs]
            return tuple(np.array([getattr(p, n) for p in held[key]], dtype=np.float64) for n in names)

        for i in self.features_of(topic):
            f = self.features[i]
            get = self._getters[i]
            if f.reduction is None:
                out.append([get(m) for m in msgs])
                continue
            key = f.field.steps
            if key not in arrays:
                rows = [np.asarray(get(m)) for m in msgs]
                lengths = {len(a) for a in rows}
                if len(lengths) > 1:
                    raise UnknownFeatureError(f"field {f.field.text!r}: arrays of different lengths {sorted(lengths)}")
                mat = np.stack(rows) if rows else np.zeros((0, 0))
                lo = hi = None
                if self.limits_from_message(f):
                    lo, hi = held_numbers(f, key, _LIMIT_FIELDS)
                arrays[key] = (mat, lo, hi)
            mat, lo, hi = arrays[key]
            if f.reduction.how == "corridor" and key not in geometry:
                geometry[key] = held_numbers(f, key, ANGLE_FIELDS)
            lim = f.reduction.limits
            if isinstance(lim, tuple):
                lo, hi = np.full(len(mat), lim[0]), np.full(len(mat), lim[1])
            elif lim == "none":
                lo = hi = None
            if not len(mat):
                out.append(np.zeros(0))
                continue
            ck = (key, lim)
            if ck not in cleaned:  # clean each array once for all its sectors
                empty = hi if hi is not None else np.full(len(mat), np.nan)
                cleaned[ck] = (clean_rows(mat, lo, hi), np.asarray(empty, dtype=np.float64))
            v, empty_value = cleaned[ck]
            assert f.field.slice is not None
            idx = slice_indices(f.field.slice[0], f.field.slice[1], mat.shape[1], f.field.text)
            if f.reduction.how == "corridor":
                a0, da = geometry[key]
                out.append(corridor_clean(v, idx, a0, da, f.reduction.half_width, None if lo is None else hi))
            else:
                out.append(reduce_clean(v, idx, f.reduction, empty_value))
        return out

    def discretize_topic(self, topic: str, columns: Sequence[Any]) -> np.ndarray:
        """(N, F_topic) feature values of ``topic``'s features from :meth:`topic_columns`."""
        idx = self.features_of(topic)
        if not idx:
            return np.zeros((0, 0), dtype=np.int64)
        return np.stack([self.features[i].discretize_column(c) for i, c in zip(idx, columns)], axis=1)

    def message_reader(self, topic: str) -> Callable[[Any], tuple[int, ...]]:
        """``decoded message -> x values of topic's features``, compiled once for the per-message path.

        Plain fields are read and discretised one value at a time; a topic with a reduced slice (sector
        minima...) goes through :meth:`topic_columns`, so both paths give the same numbers.
        """
        idx = self.features_of(topic)
        if any(self.features[i].reduction is not None for i in idx):
            return lambda msg: tuple(int(v) for v in self.discretize_topic(topic, self.topic_columns(topic, [msg]))[0])
        pairs = [(self._getters[i], self.features[i].scalar_discretizer()) for i in idx]
        return lambda msg: tuple([d(g(msg)) for g, d in pairs])

    def message_action_reader(self) -> Callable[[Any], int]:
        """``decoded command -> action index`` compiled once (:meth:`action_from_msg`, per message)."""
        a = self.action
        if a.rule == "planar_twist":
            gx, gy = (fp.getter() for fp in a.fields)
            index_of = a.planar_index
            return lambda msg: index_of(float(gx(msg)), float(gy(msg)))
        return self.action_from_msg

    def features_from_msg(self, msg: Any) -> tuple[int, ...]:
        """x_t's message part of one perception message of a single-perception-topic spec (the closed loop's
        per-step call): :meth:`message_reader` of the perception topic, compiled on the first call and kept,
        then :meth:`derive_row`."""
        read = self.__dict__.get("_x_reader")
        if read is None:
            if len(self.sources) > 1:
                raise FeatureSpecError("features_from_msg reads one message: this spec has several perception "
                                       "topics")
            read = self.message_reader(self.perception_topic)
            if self.derives:
                raw, derive = read, self.derive_row
                read = lambda msg: derive(raw(msg))  # noqa: E731
            object.__setattr__(self, "_x_reader", read)
        return read(msg)

    def features_from_raw(self, rows: Sequence[Sequence[Any]]) -> np.ndarray:
        """Vectorised discretisation of many raw rows, shape (T, F)."""
        if not rows:
            return np.zeros((0, len(self.features)), dtype=np.int64)
        cols = list(zip(*rows))
        return np.stack([f.discretize_column(c) for f, c in zip(self.features, cols)], axis=1)

    def action_raw(self, msg: Any) -> Any:
        """The raw value(s) the action rule reads: (vx, vy) for planar_twist, the field for discrete, a tuple."""
        a = self.action
        if a.rule == "discrete":
            assert a.field is not None
            return a.field.getter()(msg)
        return tuple(float(fp.getter()(msg)) for fp in a.fields)

    def action_from_msg(self, msg: Any) -> int:
        """y_t of one action message, as an index into :attr:`action_names` (-1: out of every bin)."""
        return int(self.actions_from_raw([self.action_raw(msg)])[0])

    def actions_from_raw(self, raws: Sequence[Any]) -> np.ndarray:
        return self.action.indices(raws)

    # raw CDR readers (offline loading)
    def perception_reader(self, store: Any) -> Callable[[bytes], tuple[int, tuple[Any, ...]]]:
        """``raw CDR -> (stamp_ns, raw feature values)`` of a one-topic stamp spec, fields only where possible."""
        paths = [self.perception_stamp.steps, *(f.field.steps for f in self.features)]
        fast = None if any(f.reduction for f in self.features) else compile_field_reader(
            store, self.perception_type, paths)
        if fast is not None:

            def read(data: bytes) -> tuple[int, tuple[Any, ...]]:
                vals = fast(data)
                return int(vals[0]), vals[1:]

            return read
        deser, typ = store.deserialize_cdr, self.perception_type

        def read_full(data: bytes) -> tuple[int, tuple[Any, ...]]:
            msg = deser(data, typ)
            return self.perception_stamp_ns(msg), self.raw_features(msg)

        return read_full

    def action_reader(self, store: Any) -> Callable[[bytes], tuple[int | None, Any]]:
        """``raw CDR -> (stamp_ns or None for log time, raw action value)``, fields only where possible."""
        a = self.action
        stamp_paths = [a.stamp.steps] if a.stamp is not None else []
        fast = compile_field_reader(store, a.type, [*stamp_paths, *(f.steps for f in a.fields)])
        ns = len(stamp_paths)
        if fast is not None:
            if a.rule == "discrete":

                def read_one(data: bytes) -> tuple[int | None, Any]:
                    vals = fast(data)
                    return (int(vals[0]) if ns else None), vals[ns]

                return read_one

            def read(data: bytes) -> tuple[int | None, Any]:
                vals = fast(data)
                return (int(vals[0]) if ns else None), tuple(float(v) for v in vals[ns:])

            return read
        deser, typ = store.deserialize_cdr, a.type

        def read_full(data: bytes) -> tuple[int | None, Any]:
            msg = deser(data, typ)
            return (self.action_stamp_ns(msg) if ns else None), self.action_raw(msg)

        return read_full

    def perception_stamp_ns(self, msg: Any) -> int:
        return stamp_value_ns(self.perception_stamp.getter()(msg))

    def action_stamp_ns(self, msg: Any) -> int:
        if self.action.stamp is None:
            raise FeatureSpecError(f"action {self.action.topic} uses the log time, it has no stamp field")
        return stamp_value_ns(self.action.stamp.getter()(msg))


def _v3_keys(d: Mapping[str, Any], feats: Sequence[Feature]) -> list[str]:
    """What a spec uses that version 2 lacks. Why a new version: a version-2 reader ignores these keys and would
    read x_t as the message features themselves, with the same cardinalities, so it must refuse the file."""
    used = []
    if d.get("derived") is not None:
        used.append("derived features")
    if any(f.helper for f in feats):
        used.append("helper features")
    return used


def _v2_keys(d: Mapping[str, Any], sources: Sequence[Source], feats: Sequence[Feature], action: ActionSpec,
             pairing: Pairing) -> list[str]:
    """What a spec uses that version 1 lacks (so a version-1 file using it is refused, naming it)."""
    used = []
    if isinstance(d.get("perception"), list):
        used.append("a list of perception topics")
    if any(s.stamp is None for s in sources) or action.stamp is None:
        used.append("'time: log'")
    if any(s.max_age_ns is not None for s in sources):
        used.append("'max_age'")
    if pairing.by != "stamp":
        used.append("pairing by time")
    if any(f.reduction is not None for f in feats):
        used.append("reduced slices")
    if any(f.quantiles for f in feats):
        used.append("learned (quantile) bins")
    if any(f.topic is not None for f in feats):
        used.append("feature topics")
    if any(f.episode for f in feats):
        used.append("episode features")
    if d.get("history") is not None:
        used.append("history features")
    if action.rule in V2_RULES:
        used.append(f"action rule {action.rule!r}")
    if action.rule == "planar_twist" and "threshold" in d.get("action", {}):
        used.append("planar_twist threshold")
    return used


def _resolve(fp: FieldPath, type_name: str, store: Any, label: str) -> tuple[str, Any]:
    try:
        return fp.resolve(type_name, store)
    except UnknownFeatureError as exc:
        raise UnknownFeatureError(f"{label}: {exc}") from None


def _check_stamp(fp: FieldPath, type_name: str, store: Any, label: str) -> None:
    try:
        kind, desc = _resolve(fp, type_name, store, label)
    except UnknownFeatureError as exc:
        raise UnknownFeatureError(f"{exc} (a headerless type? use 'time: log', feature spec version 2)") from None
    ok = (kind == "NAME" and desc == "builtin_interfaces/msg/Time") or (
        kind == "BASE" and desc[0] in ("int64", "uint64", "int32", "uint32")
    )
    if not ok:
        raise UnknownFeatureError(
            f"{label}: field {fp.text!r} of {type_name} is not a Time or an integer of ns"
            " (a headerless type? use 'time: log')"
        )


def default_spec() -> FeatureSpec:
    """The built-in spec reproducing the paper (cached)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = FeatureSpec.load("default")
    return _DEFAULT


_DEFAULT: FeatureSpec | None = None

__all__ = [
    "SPEC_DIR",
    "ActionSpec",
    "Feature",
    "FeatureSpec",
    "FieldPath",
    "Pairing",
    "Source",
    "default_spec",
    "normalize_type",
    "planar_actions",
    "stamp_value_ns",
]

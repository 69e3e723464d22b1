"""Feature specs: a small data file saying which message fields become discrete features and actions.

The learner never sees a message: :mod:`lfo_learner.data.dataset` turns bags into
:class:`~lfo_learner.data.traces.Trace`
objects through a :class:`FeatureSpec`, so learning from another robot is writing a spec file (see the
documented ``feature_specs/default.yaml``, which reproduces the paper's 8 binary scan features and 5 actions
and agrees with :func:`lfo_msgs_py.codecs.scan_features` / :func:`~lfo_msgs_py.codecs.action_from_velocity`).

Field paths look like ``twist.linear.x`` or ``ranges[0]``; they are checked against the message type's
definition (from the bag, or rosbags' Jazzy typestore) and a name the type lacks raises
:class:`~lfo_learner.bag.errors.UnknownFeatureError` naming it. Specs are YAML or JSON.
"""

from __future__ import annotations

import json
import operator
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from lfo_learner.bag.msgdefs import compile_field_reader, jazzy_typestore, normalize_type
from lfo_learner.data.errors import FeatureSpecError, UnknownFeatureError
from lfo_msgs_py.codecs import NS
from lfo_msgs_py.contract import ACTION_DELTAS, ACTIONS, STAND

SPEC_DIR = Path(__file__).resolve().parent / "feature_specs"
_OPS: dict[str, Callable[[Any, Any], Any]] = {
    ">=": operator.ge,
    ">": operator.gt,
    "<=": operator.le,
    "<": operator.lt,
    "==": operator.eq,
    "!=": operator.ne,
}
_PATH_TOKEN = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(-?\d+)\]")


# --- field paths -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FieldPath:
    """A path into a message: attribute names and integer indices (``header.stamp``, ``ranges[0]``)."""

    text: str
    steps: tuple[str | int, ...]

    @classmethod
    def parse(cls, text: str) -> FieldPath:
        if not isinstance(text, str) or not text.strip():
            raise FeatureSpecError(f"field path must be a non-empty string, not {text!r}")
        s = text.strip()
        steps: list[str | int] = []
        pos = 0
        while pos < len(s):
            m = _PATH_TOKEN.match(s, pos)
            if not m or (pos == 0 and s.startswith(".")) or (m.group(1) and pos > 0 and s[pos] != "."):
                raise FeatureSpecError(f"bad field path {text!r} near {s[pos:]!r} (use a.b.c and x[0])")
            steps.append(m.group(1) if m.group(1) is not None else int(m.group(2)))
            pos = m.end()
        if not isinstance(steps[0], str):
            raise FeatureSpecError(f"field path {text!r} must start with a field name")
        return cls(s, tuple(steps))

    def getter(self) -> Callable[[Any], Any]:
        """A fast accessor; errors name the path (UnknownFeatureError)."""
        steps = self.steps

        def get(msg: Any) -> Any:
            v = msg
            try:
                for st in steps:
                    v = getattr(v, st) if isinstance(st, str) else v[st]
            except AttributeError:
                raise UnknownFeatureError(f"field {self.text!r} not found in {type(msg).__name__}") from None
            except (IndexError, TypeError):
                raise UnknownFeatureError(f"field {self.text!r}: index out of range or not a sequence") from None
            return v

        return get

    def resolve(self, type_name: str, store: Any = None) -> tuple[str, Any]:
        """Walk the type definition; returns (leaf kind, leaf desc). UnknownFeatureError if a step is wrong."""
        store = store if store is not None else jazzy_typestore()
        t = normalize_type(type_name)
        if t not in store.fielddefs:
            raise UnknownFeatureError(f"type {t} is unknown, cannot check field {self.text!r}")
        desc: Any = ("NAME", t)
        where = t
        for st in self.steps:
            kind = desc[0] if isinstance(desc[0], str) else desc[0].name
            if isinstance(st, str):
                if kind != "NAME":
                    raise UnknownFeatureError(f"field {self.text!r}: {where} has no fields (it is not a message)")
                fields = store.fielddefs[desc[1]][1]
                names = [f[0] for f in fields]
                if st not in names:
                    raise UnknownFeatureError(
                        f"field {self.text!r}: {desc[1]} has no field {st!r} (fields: {', '.join(names)})"
                    )
                desc = fields[names.index(st)][1]
                where = f"{where}.{st}"
            else:
                if kind not in ("ARRAY", "SEQUENCE"):
                    raise UnknownFeatureError(f"field {self.text!r}: {where} is not an array, cannot index [{st}]")
                size = desc[1][1]
                if kind == "ARRAY" and not -size <= st < size:
                    raise UnknownFeatureError(f"field {self.text!r}: index {st} out of range for {where}[{size}]")
                desc = desc[1][0]
                where = f"{where}[{st}]"
        kind = desc[0] if isinstance(desc[0], str) else desc[0].name
        return kind, desc[1]


def stamp_value_ns(v: Any) -> int:
    """A stamp field's value in ns: a builtin_interfaces/Time (sec, nanosec) or an integer of ns."""
    if hasattr(v, "sec"):
        return int(v.sec) * NS + int(v.nanosec)
    return int(v)


# --- features ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Feature:
    """One discrete feature: a field and a rule (threshold -> 2 values, bins -> len+1, values -> len)."""

    name: str
    field: FieldPath
    rule: str  # "threshold" | "bins" | "values"
    op: str = ""
    value: float = 0.0
    bins: tuple[float, ...] = ()
    values: tuple[Any, ...] = ()

    @property
    def card(self) -> int:
        if self.rule == "threshold":
            return 2
        if self.rule == "bins":
            return len(self.bins) + 1
        return len(self.values)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Feature:
        if not isinstance(d, Mapping) or "name" not in d or "field" not in d:
            raise FeatureSpecError(f"a feature needs 'name' and 'field': {d!r}")
        name, path = str(d["name"]), FieldPath.parse(d["field"])
        rules = [k for k in ("threshold", "bins", "values") if k in d]
        if len(rules) != 1:
            raise FeatureSpecError(f"feature {name!r} needs exactly one rule of threshold, bins, values")
        rule = rules[0]
        try:
            if rule == "threshold":
                th = d["threshold"]
                op, value = str(th["op"]), float(th["value"])
                if op not in _OPS:
                    raise FeatureSpecError(f"feature {name!r}: unknown op {op!r} (use {' '.join(_OPS)})")
                return cls(name, path, rule, op=op, value=value)
            if rule == "bins":
                bins = tuple(float(b) for b in d["bins"])
                if not bins or any(b2 <= b1 for b1, b2 in zip(bins, bins[1:])):
                    raise FeatureSpecError(f"feature {name!r}: bins must be a non-empty increasing list")
                return cls(name, path, rule, bins=bins)
            values = tuple(d["values"])
            if len(values) < 2 or len(set(map(repr, values))) != len(values):
                raise FeatureSpecError(f"feature {name!r}: values must list at least 2 distinct values")
            return cls(name, path, rule, values=values)
        except (KeyError, TypeError, ValueError) as exc:
            raise FeatureSpecError(f"feature {name!r}: bad {rule} rule ({exc})") from None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "field": self.field.text}
        if self.rule == "threshold":
            d["threshold"] = {"op": self.op, "value": self.value}
        elif self.rule == "bins":
            d["bins"] = list(self.bins)
        else:
            d["values"] = list(self.values)
        return d

    def discretize(self, v: Any) -> int:
        """The feature value (0..card-1) of one raw field value."""
        if self.rule == "threshold":
            return 1 if _OPS[self.op](float(v), self.value) else 0
        if self.rule == "bins":
            return int(np.searchsorted(np.asarray(self.bins), float(v), side="right"))
        return self._value_index(v)

    def discretize_column(self, raw: Sequence[Any]) -> np.ndarray:
        """Vectorised :meth:`discretize` over one column of raw values."""
        if self.rule == "values":
            return np.fromiter((self._value_index(v) for v in raw), dtype=np.int64, count=len(raw))
        arr = np.asarray(raw, dtype=np.float64)
        if self.rule == "threshold":
            return _OPS[self.op](arr, self.value).astype(np.int64)
        return np.searchsorted(np.asarray(self.bins), arr, side="right").astype(np.int64)

    def _value_index(self, v: Any) -> int:
        for i, x in enumerate(self.values):
            if x == v or (isinstance(x, int | float) and isinstance(v, int | float | np.number) and float(x) == v):
                return i
        raise FeatureSpecError(f"feature {self.name!r}: value {v!r} is not one of {list(self.values)}")


# --- actions -----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ActionSpec:
    """Where the action comes from and how it becomes an action index."""

    topic: str
    type: str
    stamp: FieldPath
    rule: str  # "planar_twist" | "discrete"
    names: tuple[str, ...]
    x: FieldPath | None = None
    y: FieldPath | None = None
    field: FieldPath | None = None
    mapping: tuple[tuple[Any, str], ...] = ()

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ActionSpec:
        try:
            topic, type_ = str(d["topic"]), normalize_type(str(d["type"]))
            stamp = FieldPath.parse(d.get("stamp", "header.stamp"))
            rule = str(d.get("rule", "planar_twist"))
            names = tuple(str(n) for n in d.get("names", ACTIONS))
        except (KeyError, TypeError, AttributeError) as exc:
            raise FeatureSpecError(f"action needs topic and type: {exc}") from None
        except FeatureSpecError:
            raise
        except Exception as exc:  # normalize_type's UnknownTypeError
            raise FeatureSpecError(f"action: {exc}") from None
        if len(set(names)) != len(names) or len(names) < 2:
            raise FeatureSpecError(f"action names must be at least 2 distinct names: {list(names)}")
        if rule == "planar_twist":
            if sorted(names) != sorted(ACTIONS):
                raise FeatureSpecError(f"planar_twist produces the actions {list(ACTIONS)}; names are {list(names)}")
            return cls(
                topic,
                type_,
                stamp,
                rule,
                names,
                x=FieldPath.parse(d.get("x", "twist.linear.x")),
                y=FieldPath.parse(d.get("y", "twist.linear.y")),
            )
        if rule == "discrete":
            if "field" not in d:
                raise FeatureSpecError("discrete action rule needs 'field'")
            mapping = d.get("mapping") or {}
            if not isinstance(mapping, Mapping):
                raise FeatureSpecError("action mapping must be a dict raw value -> action name")
            bad = [v for v in mapping.values() if v not in names]
            if bad:
                raise FeatureSpecError(f"action mapping names {bad} are not in names {list(names)}")
            return cls(
                topic, type_, stamp, rule, names, field=FieldPath.parse(d["field"]), mapping=tuple(mapping.items())
            )
        raise FeatureSpecError(f"unknown action rule {rule!r} (planar_twist, discrete)")

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"topic": self.topic, "type": self.type, "stamp": self.stamp.text, "rule": self.rule}
        if self.rule == "planar_twist":
            assert self.x is not None and self.y is not None
            d["x"], d["y"] = self.x.text, self.y.text
        else:
            assert self.field is not None
            d["field"] = self.field.text
            if self.mapping:
                d["mapping"] = dict(self.mapping)
        d["names"] = list(self.names)
        return d


def planar_actions(vx: np.ndarray, vy: np.ndarray) -> np.ndarray:
    """Vectorised :func:`lfo_msgs_py.codecs.action_from_velocity` (contract action ids)."""
    vx, vy = np.asarray(vx, dtype=np.float64), np.asarray(vy, dtype=np.float64)
    ax, ay = np.abs(vx), np.abs(vy)
    right, left = ACTION_DELTAS.index((1, 0)), ACTION_DELTAS.index((-1, 0))
    up, down = ACTION_DELTAS.index((0, 1)), ACTION_DELTAS.index((0, -1))
    horiz = np.where(vx > 0, right, left)
    vert = np.where(vy > 0, up, down)
    out = np.where(ax >= ay, horiz, vert)
    return np.where((ax < 0.5) & (ay < 0.5), STAND, out).astype(np.int64)


# --- the spec ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FeatureSpec:
    """A loaded feature spec (see the module docstring and ``feature_specs/default.yaml``)."""

    name: str
    perception_topic: str
    perception_type: str
    perception_stamp: FieldPath
    features: tuple[Feature, ...]
    action: ActionSpec
    pairing: str = "stamp"
    expert_state_topic: str | None = None
    episode_topic: str | None = None
    description: str = ""
    version: int = 1
    source: str = ""
    _getters: tuple = field(default=(), repr=False, compare=False)

    # construction
    @classmethod
    def load(cls, path_or_name: str | Path | None = "default") -> FeatureSpec:
        """A built-in spec by name (``default``) or a YAML/JSON file."""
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
            raise FeatureSpecError(f"{p}: cannot read feature spec ({exc})") from None
        return cls.from_dict(d, source=str(p))

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "") -> FeatureSpec:
        if not isinstance(d, Mapping):
            raise FeatureSpecError(f"{source or 'feature spec'}: not a mapping")
        try:
            perc = d["perception"]
            feats = tuple(Feature.from_dict(f) for f in d["features"])
            action = ActionSpec.from_dict(d["action"])
            p_topic, p_type = str(perc["topic"]), normalize_type(str(perc["type"]))
            p_stamp = FieldPath.parse(perc.get("stamp", "header.stamp"))
        except FeatureSpecError:
            raise
        except (KeyError, TypeError, AttributeError) as exc:
            raise FeatureSpecError(f"{source or 'feature spec'}: missing or bad key {exc}") from None
        except Exception as exc:  # noqa: BLE001 - e.g. a malformed type name
            raise FeatureSpecError(f"{source or 'feature spec'}: {exc}") from None
        if not feats:
            raise FeatureSpecError(f"{source or 'feature spec'}: no features")
        names = [f.name for f in feats]
        if len(set(names)) != len(names):
            raise FeatureSpecError(f"{source or 'feature spec'}: feature names repeat: {names}")
        pairing = d.get("pairing") or {"by": "stamp"}
        by = pairing.get("by", "stamp") if isinstance(pairing, Mapping) else str(pairing)
        if by != "stamp":
            raise FeatureSpecError(f"pairing by {by!r} is not supported (stamp)")
        es = d.get("expert_state")
        ep = d.get("episodes")
        spec = cls(
            name=str(d.get("name", Path(source).stem if source else "spec")),
            perception_topic=p_topic,
            perception_type=p_type,
            perception_stamp=p_stamp,
            features=feats,
            action=action,
            pairing="stamp",
            expert_state_topic=str(es["topic"]) if isinstance(es, Mapping) and es.get("topic") else None,
            episode_topic=str(ep["topic"]) if isinstance(ep, Mapping) and ep.get("topic") else None,
            description=str(d.get("description", "")),
            version=int(d.get("version", 1)),
            source=source,
        )
        object.__setattr__(spec, "_getters", tuple(f.field.getter() for f in feats))
        return spec

    def to_dict(self) -> dict[str, Any]:
        """The spec as plain data (what a spec file holds; stored with trained models)."""
        d: dict[str, Any] = {
            "name": self.name,
            "description": self.description,
            "version": self.version,
            "perception": {
                "topic": self.perception_topic,
                "type": self.perception_type,
                "stamp": self.perception_stamp.text,
            },
            "features": [f.to_dict() for f in self.features],
            "action": self.action.to_dict(),
            "pairing": {"by": self.pairing},
        }
        if self.expert_state_topic:
            d["expert_state"] = {"topic": self.expert_state_topic}
        if self.episode_topic:
            d["episodes"] = {"topic": self.episode_topic}
        return d

    # description
    @property
    def feature_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features)

    @property
    def x_cards(self) -> tuple[int, ...]:
        return tuple(f.card for f in self.features)

    @property
    def action_names(self) -> tuple[str, ...]:
        return self.action.names

    @property
    def n_actions(self) -> int:
        return len(self.action.names)

    def validate(self, store: Any = None) -> None:
        """Check every field path against the types (bag typestore or Jazzy); UnknownFeatureError if not."""
        for f in self.features:
            kind, desc = _resolve(f.field, self.perception_type, store, f"feature {f.name!r}")
            if kind != "BASE" or desc[0] in ("string", "wstring"):
                if f.rule != "values":
                    raise UnknownFeatureError(
                        f"feature {f.name!r}: field {f.field.text!r} of {self.perception_type} is not a number"
                    )
        _check_stamp(self.perception_stamp, self.perception_type, store, "perception stamp")
        a = self.action
        _check_stamp(a.stamp, a.type, store, "action stamp")
        for label, fp in (("action x", a.x), ("action y", a.y), ("action field", a.field)):
            if fp is not None:
                _resolve(fp, a.type, store, label)

    # per message
    def raw_features(self, msg: Any) -> tuple[Any, ...]:
        """The raw field values of the features (before discretisation)."""
        return tuple(g(msg) for g in self._getters)

    def features_from_msg(self, msg: Any) -> tuple[int, ...]:
        """x_t of one perception message (decoded: rclpy or rosbags objects alike)."""
        return tuple(f.discretize(v) for f, v in zip(self.features, self.raw_features(msg)))

    def features_from_raw(self, rows: Sequence[Sequence[Any]]) -> np.ndarray:
        """Vectorised discretisation of many raw rows, shape (T, F)."""
        if not rows:
            return np.zeros((0, len(self.features)), dtype=np.int64)
        cols = list(zip(*rows))
        return np.stack([f.discretize_column(c) for f, c in zip(self.features, cols)], axis=1)

    def action_raw(self, msg: Any) -> Any:
        """The raw value(s) the action rule reads: (vx, vy) for planar_twist, the field for discrete."""
        a = self.action
        if a.rule == "planar_twist":
            assert a.x is not None and a.y is not None
            return (float(a.x.getter()(msg)), float(a.y.getter()(msg)))
        assert a.field is not None
        return a.field.getter()(msg)

    def action_from_msg(self, msg: Any) -> int:
        """y_t of one action message, as an index into :attr:`action_names`."""
        return int(self.actions_from_raw([self.action_raw(msg)])[0])

    def actions_from_raw(self, raws: Sequence[Any]) -> np.ndarray:
        a = self.action
        if not raws:
            return np.zeros(0, dtype=np.int64)
        if a.rule == "planar_twist":
            v = np.asarray(raws, dtype=np.float64).reshape(-1, 2)
            ids = planar_actions(v[:, 0], v[:, 1])
            remap = np.array([a.names.index(n) for n in ACTIONS], dtype=np.int64)
            return remap[ids]
        out = np.empty(len(raws), dtype=np.int64)
        mapping = dict(a.mapping)
        for i, r in enumerate(raws):
            if mapping:
                key = r if r in mapping else (str(r) if str(r) in mapping else None)
                if key is None:
                    raise FeatureSpecError(f"action value {r!r} is not in the mapping {list(mapping)}")
                out[i] = a.names.index(mapping[key])
            else:
                try:
                    k = int(r)
                except (TypeError, ValueError):
                    raise FeatureSpecError(f"action value {r!r} is not an action index") from None
                if not 0 <= k < len(a.names):
                    raise FeatureSpecError(f"action value {k} outside 0..{len(a.names) - 1}")
                out[i] = k
        return out

    def perception_reader(self, store: Any) -> Callable[[bytes], tuple[int, tuple[Any, ...]]]:
        """``raw CDR -> (stamp_ns, raw feature values)``, reading only those fields where possible."""
        paths = [self.perception_stamp.steps, *(f.field.steps for f in self.features)]
        fast = compile_field_reader(store, self.perception_type, paths)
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

    def action_reader(self, store: Any) -> Callable[[bytes], tuple[int, Any]]:
        """``raw CDR -> (stamp_ns, raw action value)`` (see :meth:`action_raw`), fields only where possible."""
        a = self.action
        fields = [a.x, a.y] if a.rule == "planar_twist" else [a.field]
        fast = compile_field_reader(store, a.type, [a.stamp.steps, *(f.steps for f in fields if f is not None)])
        if fast is not None:
            if a.rule == "planar_twist":

                def read(data: bytes) -> tuple[int, Any]:
                    st, vx, vy = fast(data)
                    return int(st), (float(vx), float(vy))

                return read

            def read_one(data: bytes) -> tuple[int, Any]:
                st, v = fast(data)
                return int(st), v

            return read_one
        deser, typ = store.deserialize_cdr, a.type

        def read_full(data: bytes) -> tuple[int, Any]:
            msg = deser(data, typ)
            return self.action_stamp_ns(msg), self.action_raw(msg)

        return read_full

    def perception_stamp_ns(self, msg: Any) -> int:
        return stamp_value_ns(self.perception_stamp.getter()(msg))

    def action_stamp_ns(self, msg: Any) -> int:
        return stamp_value_ns(self.action.stamp.getter()(msg))


def _resolve(fp: FieldPath, type_name: str, store: Any, label: str) -> tuple[str, Any]:
    try:
        return fp.resolve(type_name, store)
    except UnknownFeatureError as exc:
        raise UnknownFeatureError(f"{label}: {exc}") from None


def _check_stamp(fp: FieldPath, type_name: str, store: Any, label: str) -> None:
    kind, desc = _resolve(fp, type_name, store, label)
    ok = (kind == "NAME" and desc == "builtin_interfaces/msg/Time") or (
        kind == "BASE" and desc[0] in ("int64", "uint64", "int32", "uint32")
    )
    if not ok:
        raise UnknownFeatureError(f"{label}: field {fp.text!r} of {type_name} is not a Time or an integer of ns")


def default_spec() -> FeatureSpec:
    """The built-in spec reproducing the paper (cached)."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = FeatureSpec.load("default")
    return _DEFAULT


_DEFAULT: FeatureSpec | None = None

"""Action rules of a feature spec: how command messages become action indices, and back (control mode).

Why both directions in one place: the learner in control mode must publish a command for the action it
picked, and that command has to be the one the rule would map back to the same action. Rules:

* ``planar_twist``: the paper's 5 vacuum actions from a planar velocity (``threshold``, default 0.5);
* ``discrete``: the action is an integer (or a value mapped by ``mapping``) field;
* ``bins``: per-axis bins of continuous command fields (``axes``) and a table of user-named actions, each a
  set of bins per axis; the first action whose bins hold the command wins, a command in no action's bins
  (or NaN) is "out of bins" (index -1: an error, or a counted drop when lenient);
* ``kmeans``: ``k`` clusters of the command fields learned from the data (seeded, fields scaled by their
  standard deviation), stored in the spec (``centers``) so a model file carries them.

:meth:`ActionSpec.command_for` is the inverse map: field path -> value of the action's command (the planar
unit velocity, the mapped raw value, the bin's mean command learned by :meth:`ActionSpec.fit` or an explicit
``command``, or the cluster's centre).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from lfo_learner.bag.msgdefs import normalize_type
from lfo_learner.data.errors import FeatureSpecError, UnfittedSpecError
from lfo_learner.data.fieldpath import FieldPath
from lfo_msgs_py.contract import ACTION_DELTAS, ACTIONS, STAND

RULES = ("planar_twist", "discrete", "bins", "kmeans")
V2_RULES = ("bins", "kmeans")


def planar_actions(vx: np.ndarray, vy: np.ndarray, threshold: float = 0.5) -> np.ndarray:
    """Vectorised :func:`lfo_msgs_py.codecs.action_from_velocity` (contract action ids)."""
    vx, vy = np.asarray(vx, dtype=np.float64), np.asarray(vy, dtype=np.float64)
    ax, ay = np.abs(vx), np.abs(vy)
    horiz = np.where(vx > 0, _RIGHT, _LEFT)
    vert = np.where(vy > 0, _UP, _DOWN)
    out = np.where(ax >= ay, horiz, vert)
    return np.where((ax < threshold) & (ay < threshold), STAND, out).astype(np.int64)


_RIGHT, _LEFT = ACTION_DELTAS.index((1, 0)), ACTION_DELTAS.index((-1, 0))
_UP, _DOWN = ACTION_DELTAS.index((0, 1)), ACTION_DELTAS.index((0, -1))


@dataclass(frozen=True)
class Axis:
    """One command field cut into bins: bin i holds ``edges[i-1] <= v < edges[i]``."""

    name: str
    field: FieldPath
    edges: tuple[float, ...]
    labels: tuple[str, ...]

    def bin_of(self, v: np.ndarray) -> np.ndarray:
        return np.searchsorted(np.asarray(self.edges), v, side="right")

    def interval(self, bins: frozenset[int]) -> tuple[float, float]:
        lo, hi = min(bins), max(bins)
        e = (-np.inf, *self.edges, np.inf)
        return float(e[lo]), float(e[hi + 1])


@dataclass(frozen=True)
class ActionSpec:
    """Where the action comes from (topic, type, time source) and how it becomes an action index."""

    topic: str
    type: str
    stamp: FieldPath | None  # None: the bag's log time (headerless types such as geometry_msgs/Twist)
    rule: str
    names: tuple[str, ...]
    x: FieldPath | None = None
    y: FieldPath | None = None
    threshold: float = 0.5
    field: FieldPath | None = None
    mapping: tuple[tuple[Any, str], ...] = ()
    axes: tuple[Axis, ...] = ()
    table: tuple[tuple[frozenset[int] | None, ...], ...] = ()  # per action, per axis: allowed bins (None: any)
    commands: tuple[tuple[float, ...] | None, ...] = ()  # per action: command per field (bins), or None
    kfields: tuple[FieldPath, ...] = ()
    k: int = 0
    seed: int = 0
    centers: tuple[tuple[float, ...], ...] = ()
    scale: tuple[float, ...] = ()

    # --- construction -----------------------------------------------------------------------------------
    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ActionSpec:
        if not isinstance(d, Mapping):
            raise FeatureSpecError(f"action must be a mapping, not {d!r}")
        try:
            topic, type_ = str(d["topic"]), normalize_type(str(d["type"]))
            stamp = _time_source(d)
            rule = str(d.get("rule", "planar_twist"))
        except (KeyError, TypeError, AttributeError) as exc:
            raise FeatureSpecError(f"action needs topic and type: {exc}") from None
        except FeatureSpecError:
            raise
        except Exception as exc:  # normalize_type's UnknownTypeError
            raise FeatureSpecError(f"action: {exc}") from None
        base = {"topic": topic, "type": type_, "stamp": stamp, "rule": rule}
        if rule == "bins":
            return cls._bins(d, base)
        if rule == "kmeans":
            return cls._kmeans(d, base)
        names = tuple(str(n) for n in d.get("names", ACTIONS))
        _check_names(names)
        if rule == "planar_twist":
            if sorted(names) != sorted(ACTIONS):
                raise FeatureSpecError(f"planar_twist produces the actions {list(ACTIONS)}; names are {list(names)}")
            try:
                threshold = float(d.get("threshold", 0.5))
            except (TypeError, ValueError):
                raise FeatureSpecError(f"planar_twist threshold must be a number: {d.get('threshold')!r}") from None
            if not threshold > 0:
                raise FeatureSpecError(f"planar_twist threshold must be > 0, not {threshold}")
            return cls(**base, names=names, x=FieldPath.parse(d.get("x", "twist.linear.x")),
                       y=FieldPath.parse(d.get("y", "twist.linear.y")), threshold=threshold)
        if rule == "discrete":
            if "field" not in d:
                raise FeatureSpecError("discrete action rule needs 'field'")
            mapping = d.get("mapping") or {}
            if not isinstance(mapping, Mapping):
                raise FeatureSpecError("action mapping must be a dict raw value -> action name")
            bad = [v for v in mapping.values() if v not in names]
            if bad:
                raise FeatureSpecError(f"action mapping names {bad} are not in names {list(names)}")
            return cls(**base, names=names, field=FieldPath.parse(d["field"]), mapping=tuple(mapping.items()))
        raise FeatureSpecError(f"unknown action rule {rule!r} ({', '.join(RULES)})")

    @classmethod
    def _bins(cls, d: Mapping[str, Any], base: dict[str, Any]) -> ActionSpec:
        axes_d, acts_d = d.get("axes"), d.get("actions")
        if not isinstance(axes_d, Sequence) or not axes_d or not isinstance(acts_d, Sequence) or len(acts_d) < 2:
            raise FeatureSpecError("bins action rule needs 'axes' (a list) and 'actions' (a list of 2 or more)")
        axes = []
        for a in axes_d:
            if not isinstance(a, Mapping) or "name" not in a or "field" not in a or "bins" not in a:
                raise FeatureSpecError(f"an action axis needs name, field and bins: {a!r}")
            name = str(a["name"])
            try:
                edges = tuple(float(b) for b in a["bins"])
            except (TypeError, ValueError):
                raise FeatureSpecError(f"action axis {name!r}: bins must be numbers") from None
            if not edges or any(b2 <= b1 for b1, b2 in zip(edges, edges[1:])):
                raise FeatureSpecError(f"action axis {name!r}: bins must be a non-empty increasing list")
            labels = tuple(str(x) for x in a.get("labels", [str(i) for i in range(len(edges) + 1)]))
            if len(labels) != len(edges) + 1 or len(set(labels)) != len(labels):
                raise FeatureSpecError(f"action axis {name!r}: labels must be {len(edges) + 1} distinct names")
            axes.append(Axis(name, FieldPath.parse(a["field"]), edges, labels))
        axis_names = [a.name for a in axes]
        if len(set(axis_names)) != len(axis_names):
            raise FeatureSpecError(f"action axis names repeat: {axis_names}")
        names, table, commands = [], [], []
        for act in acts_d:
            if not isinstance(act, Mapping) or "name" not in act:
                raise FeatureSpecError(f"an action of a bins rule needs a name: {act!r}")
            name = str(act["name"])
            unknown = [k for k in act if k not in ("name", "command", *axis_names)]
            if unknown:
                raise FeatureSpecError(f"action {name!r}: {unknown} are not axes ({', '.join(axis_names)})")
            row = []
            for ax in axes:
                row.append(None if ax.name not in act else _bin_set(ax, act[ax.name], name))
            names.append(name)
            table.append(tuple(row))
            commands.append(_command(act.get("command"), axes, name))
        _check_names(tuple(names))
        if "names" in d and [str(n) for n in d["names"]] != names:
            raise FeatureSpecError(f"action names {list(d['names'])} differ from the bins actions {names}")
        return cls(**base, names=tuple(names), axes=tuple(axes), table=tuple(table), commands=tuple(commands))

    @classmethod
    def _kmeans(cls, d: Mapping[str, Any], base: dict[str, Any]) -> ActionSpec:
        fields = d.get("fields")
        if not isinstance(fields, Sequence) or isinstance(fields, str) or not fields:
            raise FeatureSpecError("kmeans action rule needs 'fields' (a list of command field paths)")
        kfields = tuple(FieldPath.parse(f) for f in fields)
        try:
            k, seed = int(d.get("k", 0)), int(d.get("seed", 0))
        except (TypeError, ValueError):
            raise FeatureSpecError("kmeans k and seed must be integers") from None
        if k < 2:
            raise FeatureSpecError(f"kmeans needs k >= 2 clusters, not {k}")
        names = tuple(str(n) for n in d.get("names", [f"c{i}" for i in range(k)]))
        if len(names) != k:
            raise FeatureSpecError(f"kmeans: {len(names)} names for k={k} clusters")
        _check_names(names)
        centers: tuple[tuple[float, ...], ...] = ()
        scale: tuple[float, ...] = ()
        if d.get("centers") is not None:
            try:
                centers = tuple(tuple(float(v) for v in c) for c in d["centers"])
                scale = tuple(float(v) for v in d.get("scale", [1.0] * len(kfields)))
            except (TypeError, ValueError):
                raise FeatureSpecError("kmeans centers must be a list of k lists of numbers") from None
            if len(centers) != k or any(len(c) != len(kfields) for c in centers) or len(scale) != len(kfields):
                raise FeatureSpecError(f"kmeans centers must be {k} lists of {len(kfields)} numbers (and scale)")
        return cls(**base, names=names, kfields=kfields, k=k, seed=seed, centers=centers, scale=scale)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"topic": self.topic, "type": self.type,
                             "stamp" if self.stamp is not None else "time":
                                 self.stamp.text if self.stamp is not None else "log",
                             "rule": self.rule}
        if self.rule == "planar_twist":
            assert self.x is not None and self.y is not None
            d["x"], d["y"] = self.x.text, self.y.text
            if self.threshold != 0.5:
                d["threshold"] = self.threshold
        elif self.rule == "discrete":
            assert self.field is not None
            d["field"] = self.field.text
            if self.mapping:
                d["mapping"] = dict(self.mapping)
        elif self.rule == "bins":
            d["axes"] = [{"name": a.name, "field": a.field.text, "bins": list(a.edges), "labels": list(a.labels)}
                         for a in self.axes]
            acts = []
            for name, row, cmd in zip(self.names, self.table, self.commands):
                act: dict[str, Any] = {"name": name}
                for ax, bins in zip(self.axes, row):
                    if bins is not None:
                        act[ax.name] = [ax.labels[b] for b in sorted(bins)]
                if cmd is not None:
                    act["command"] = {a.field.text: v for a, v in zip(self.axes, cmd)}
                acts.append(act)
            d["actions"] = acts
        else:
            d["fields"] = [f.text for f in self.kfields]
            d["k"], d["seed"] = self.k, self.seed
            if self.centers:
                d["centers"] = [list(c) for c in self.centers]
                d["scale"] = list(self.scale)
        d["names"] = list(self.names)
        return d

    # --- reading ----------------------------------------------------------------------------------------
    @property
    def fields(self) -> tuple[FieldPath, ...]:
        """The command fields the rule reads, in the order of a raw value tuple."""
        if self.rule == "planar_twist":
            assert self.x is not None and self.y is not None
            return (self.x, self.y)
        if self.rule == "discrete":
            assert self.field is not None
            return (self.field,)
        if self.rule == "bins":
            return tuple(a.field for a in self.axes)
        return self.kfields

    @property
    def needs_fit(self) -> bool:
        return self.rule == "kmeans" and not self.centers

    @property
    def learns_commands(self) -> bool:
        """True if an action's command (control mode) is still to be learned from the data: a ``bins`` action
        without an explicit ``command:`` gets the mean command of its demonstrations (:meth:`fit`). Not needed to
        read a bag, so not part of :attr:`needs_fit`; training fits it (else control mode would command the
        bins' edges, e.g. 0.01 m/s forward)."""
        return self.rule == "bins" and any(c is None for c in self.commands)

    def planar_index(self, vx: float, vy: float) -> int:
        """:meth:`indices` of one planar command (``planar_twist``), without numpy (the per-message path)."""
        ax, ay, t = abs(vx), abs(vy), self.threshold
        if ax < t and ay < t:
            return self._planar_remap[STAND]
        if ax >= ay:
            return self._planar_remap[_RIGHT if vx > 0 else _LEFT]
        return self._planar_remap[_UP if vy > 0 else _DOWN]

    @property
    def _planar_remap(self) -> tuple[int, ...]:
        remap = self.__dict__.get("_remap_cache")
        if remap is None:
            remap = tuple(self.names.index(n) for n in ACTIONS)
            object.__setattr__(self, "_remap_cache", remap)
        return remap

    def indices(self, raws: Sequence[Any]) -> np.ndarray:
        """Action index per raw value tuple; -1 where a ``bins`` command falls in no action (or is NaN)."""
        if not len(raws):
            return np.zeros(0, dtype=np.int64)
        if self.rule == "planar_twist":
            v = np.asarray(raws, dtype=np.float64).reshape(-1, 2)
            ids = planar_actions(v[:, 0], v[:, 1], self.threshold)
            remap = np.array([self.names.index(n) for n in ACTIONS], dtype=np.int64)
            return remap[ids]
        if self.rule == "bins":
            v = np.asarray(raws, dtype=np.float64).reshape(-1, len(self.axes))
            joint = np.zeros(len(v), dtype=np.int64)
            for i, a in enumerate(self.axes):
                joint = joint * (len(a.edges) + 1) + a.bin_of(v[:, i])
            out = self._joint_table()[joint]
            out[np.isnan(v).any(axis=1)] = -1
            return out
        if self.rule == "kmeans":
            if not self.centers:
                raise UnfittedSpecError("kmeans action clusters are not learned yet: fit the spec on data first")
            v = np.asarray(raws, dtype=np.float64).reshape(-1, len(self.kfields)) / np.asarray(self.scale)
            c = np.asarray(self.centers) / np.asarray(self.scale)
            dist = ((v[:, None, :] - c[None, :, :]) ** 2).sum(axis=2)
            out = dist.argmin(axis=1).astype(np.int64)
            out[np.isnan(v).any(axis=1)] = -1
            return out
        return self._discrete(raws)

    def _joint_table(self) -> np.ndarray:
        """Action per joint bin (mixed radix over the axes, first axis most significant); -1: no action."""
        cached = self.__dict__.get("_table_cache")
        if cached is not None:
            return cached
        shape = [len(a.edges) + 1 for a in self.axes]
        grid = np.stack(np.unravel_index(np.arange(int(np.prod(shape))), shape), axis=1)
        table = np.full(len(grid), -1, dtype=np.int64)
        for k in range(len(self.names) - 1, -1, -1):  # first matching action wins
            ok = np.ones(len(grid), dtype=bool)
            for i, allowed in enumerate(self.table[k]):
                if allowed is not None:
                    ok &= np.isin(grid[:, i], list(allowed))
            table[ok] = k
        object.__setattr__(self, "_table_cache", table)
        return table

    def _discrete(self, raws: Sequence[Any]) -> np.ndarray:
        out = np.empty(len(raws), dtype=np.int64)
        mapping = dict(self.mapping)
        for i, r in enumerate(raws):
            r = r[0] if isinstance(r, tuple) else r
            if mapping:
                key = r if r in mapping else (str(r) if str(r) in mapping else None)
                if key is None:
                    raise FeatureSpecError(f"action value {r!r} is not in the mapping {list(mapping)}")
                out[i] = self.names.index(mapping[key])
            else:
                try:
                    k = int(r)
                except (TypeError, ValueError):
                    raise FeatureSpecError(f"action value {r!r} is not an action index") from None
                if not 0 <= k < len(self.names):
                    raise FeatureSpecError(f"action value {k} outside 0..{len(self.names) - 1}")
                out[i] = k
        return out

    # --- learning and the inverse map -------------------------------------------------------------------
    def fit(self, raws: Sequence[Any]) -> ActionSpec:
        """A copy with what is learned from command values: k-means centres, bins' mean commands."""
        if self.rule == "kmeans" and not self.centers:
            v = np.asarray(raws, dtype=np.float64).reshape(-1, len(self.kfields))
            v = v[~np.isnan(v).any(axis=1)]
            if len(v) < self.k:
                raise UnfittedSpecError(f"kmeans needs at least k={self.k} commands to learn from, got {len(v)}")
            scale = v.std(axis=0)
            scale[scale <= 0] = 1.0
            centers = kmeans(v / scale, self.k, self.seed) * scale
            order = np.lexsort(centers.T[::-1])  # deterministic cluster order: by the first field, then next
            return replace(self, centers=tuple(tuple(float(x) for x in centers[i]) for i in order),
                           scale=tuple(float(s) for s in scale))
        if self.rule == "bins" and any(c is None for c in self.commands) and len(raws):
            v = np.asarray(raws, dtype=np.float64).reshape(-1, len(self.axes))
            idx = self.indices(v)
            cmds = list(self.commands)
            for k, c in enumerate(cmds):
                if c is None and (idx == k).any():
                    cmds[k] = tuple(float(x) for x in v[idx == k].mean(axis=0))
            return replace(self, commands=tuple(cmds))
        return self

    def command_for(self, action: int) -> dict[str, float]:
        """The command of an action: field path -> value (see the module docstring)."""
        if not 0 <= action < len(self.names):
            raise FeatureSpecError(f"action index {action} outside 0..{len(self.names) - 1}")
        name = self.names[action]
        if self.rule == "planar_twist":
            assert self.x is not None and self.y is not None
            dx, dy = ACTION_DELTAS[ACTIONS.index(name)]
            return {self.x.text: float(dx), self.y.text: float(dy)}
        if self.rule == "discrete":
            assert self.field is not None
            for raw, n in self.mapping:
                if n == name:
                    return {self.field.text: raw}
            return {self.field.text: action}
        if self.rule == "kmeans":
            if not self.centers:
                raise UnfittedSpecError("kmeans action clusters are not learned yet: fit the spec on data first")
            return {f.text: v for f, v in zip(self.kfields, self.centers[action])}
        cmd = self.commands[action]
        if cmd is not None:
            return {a.field.text: v for a, v in zip(self.axes, cmd)}
        out = {}
        for ax, allowed in zip(self.axes, self.table[action]):
            lo, hi = (-np.inf, np.inf) if allowed is None else ax.interval(allowed)
            if lo <= 0.0 < hi:
                val = 0.0
            elif np.isfinite(lo) and np.isfinite(hi):
                val = (lo + hi) / 2
            else:
                val = lo if np.isfinite(lo) else hi
            out[ax.field.text] = float(val)
        return out


def kmeans(v: np.ndarray, k: int, seed: int, iters: int = 100) -> np.ndarray:
    """Lloyd's k-means with k-means++ seeding from ``np.random.default_rng(seed)``: deterministic."""
    rng = np.random.default_rng(seed)
    centers = [v[rng.integers(len(v))]]
    for _ in range(1, k):
        d2 = np.min([((v - c) ** 2).sum(axis=1) for c in centers], axis=0)
        total = d2.sum()
        centers.append(v[rng.integers(len(v))] if total <= 0 else v[rng.choice(len(v), p=d2 / total)])
    c = np.array(centers, dtype=np.float64)
    for _ in range(iters):
        lab = ((v[:, None, :] - c[None]) ** 2).sum(axis=2).argmin(axis=1)
        new = np.array([v[lab == j].mean(axis=0) if (lab == j).any() else c[j] for j in range(k)])
        if np.allclose(new, c):
            break
        c = new
    return c


def _time_source(d: Mapping[str, Any]) -> FieldPath | None:
    """``time: log`` (the bag's log / receive time) or a stamp field path (``stamp:`` or ``time:``)."""
    t = d.get("time", d.get("stamp", "header.stamp"))
    if t == "log":
        return None
    return FieldPath.parse(t)


def _check_names(names: tuple[str, ...]) -> None:
    if len(set(names)) != len(names) or len(names) < 2:
        raise FeatureSpecError(f"action names must be at least 2 distinct names: {list(names)}")


def _bin_set(ax: Axis, v: Any, action: str) -> frozenset[int]:
    vals = v if isinstance(v, list | tuple) else [v]
    out = set()
    for x in vals:
        if isinstance(x, int) and not isinstance(x, bool) and 0 <= x < len(ax.labels):
            out.add(x)
        elif str(x) in ax.labels:
            out.add(ax.labels.index(str(x)))
        else:
            raise FeatureSpecError(f"action {action!r}: {x!r} is not a bin of axis {ax.name!r} {list(ax.labels)}")
    return frozenset(out)


def _command(c: Any, axes: Sequence[Axis], action: str) -> tuple[float, ...] | None:
    if c is None:
        return None
    if not isinstance(c, Mapping):
        raise FeatureSpecError(f"action {action!r}: command must map field paths to values")
    by_field = {a.field.text: a for a in axes}
    bad = [k for k in c if k not in by_field]
    if bad:
        raise FeatureSpecError(f"action {action!r}: command fields {bad} are not axes' fields {list(by_field)}")
    try:
        return tuple(float(c.get(a.field.text, 0.0)) for a in axes)
    except (TypeError, ValueError):
        raise FeatureSpecError(f"action {action!r}: command values must be numbers") from None


__all__ = ["RULES", "ActionSpec", "Axis", "kmeans", "planar_actions"]

"""Derived features: a logical combination of a step's message features, computed after they are discretised.

Why: a log-linear CPT (``--cpt features``, and the shared emission part) adds one weight per feature value, so
it cannot say "adjacent *and not* dirt", the world's own rule for a blocked move. With the paper's perception
the vacuum's "dirt next to me" then reads as the sum of "a wall next to me" and "dirt in view", and the wall's
weight cancels the dirt's: on development maps the learned STR shuttles beside dirt it should take. A derived
``{name: right_blocked, all: [right_near], none: [right_dirt]}`` hands the model the conjunction, and a feature
marked ``helper: true`` is read by derived features but left out of x_t, so that "dirt next to me" shares its
weights with "dirt in view" (``feature_specs/vacuum_blocked.yaml``; ``docs/feature_cpts.md``, "Blocked").

x_t's message part is the message features that are not helpers, in the spec's order, then the derived
features; episode and history features follow it. Offline (the bag loader) and online (the learner node's
stepper, the closed loop) derive from the same discretised row, through :func:`derive_rows` and
:func:`row_deriver`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from lfo_learner.data.errors import FeatureSpecError

_KEYS = {"name", "all", "none"}


@dataclass(frozen=True)
class Derived:
    """``name`` is 1 where every feature in ``all`` is non-zero and none in ``none`` is (binary)."""

    name: str
    all_of: tuple[str, ...]
    none_of: tuple[str, ...]

    card: int = 2

    @classmethod
    def from_dict(cls, d: Any) -> Derived:
        if not isinstance(d, Mapping) or not isinstance(d.get("name"), str) or not d["name"]:
            raise FeatureSpecError(f"a derived feature needs a name and all/none lists of features: {d!r}")
        name = d["name"]
        extra = sorted(map(str, set(d) - _KEYS))
        if extra:
            raise FeatureSpecError(f"derived feature {name!r}: unknown keys {', '.join(extra)} (use name, all, none)")
        lists = []
        for key in ("all", "none"):
            v = d.get(key, [])
            if isinstance(v, str):
                v = [v]
            if not isinstance(v, (list, tuple)) or not all(isinstance(n, str) and n for n in v):
                raise FeatureSpecError(f"derived feature {name!r}: {key} must be a list of feature names, "
                                       f"not {v!r}")
            lists.append(tuple(v))
        all_of, none_of = lists
        if not all_of and not none_of:
            raise FeatureSpecError(f"derived feature {name!r}: all and none are both empty")
        both = sorted(set(all_of) & set(none_of))
        if both:
            raise FeatureSpecError(f"derived feature {name!r}: {', '.join(both)} in both all and none")
        if len(set(all_of)) != len(all_of) or len(set(none_of)) != len(none_of):
            raise FeatureSpecError(f"derived feature {name!r}: a feature repeats in all or none")
        return cls(name, all_of, none_of)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name}
        if self.all_of:
            d["all"] = list(self.all_of)
        if self.none_of:
            d["none"] = list(self.none_of)
        return d

    @property
    def inputs(self) -> tuple[str, ...]:
        return (*self.all_of, *self.none_of)


def check_derived(derived: Sequence[Derived], message_features: Sequence[str], helpers: Sequence[str],
                  learned: Sequence[str]) -> None:
    """Refuse inputs that are not message features or whose bins are learned (their values change when the
    bins are fitted or chosen), and helpers no derived feature reads (they would be computed for nothing)."""
    for dv in derived:
        for f in dv.inputs:
            if f not in message_features:
                raise FeatureSpecError(f"derived feature {dv.name!r} names {f!r}, which is not a message feature")
            if f in learned:
                raise FeatureSpecError(f"derived feature {dv.name!r} names {f!r}, whose bins are learned (use a "
                                       "threshold, values or fixed edges)")
    read = {f for dv in derived for f in dv.inputs}
    unread = [h for h in helpers if h not in read]
    if unread:
        raise FeatureSpecError(f"helper features {unread} are read by no derived feature (a helper is left out of "
                               "x_t)")


def _plan(derived: Sequence[Derived], names: Sequence[str], helper: Sequence[bool]
          ) -> tuple[list[int], list[tuple[list[int], list[int]]]]:
    """(columns kept, per derived feature its all/none columns) of a message-feature row."""
    index = {n: i for i, n in enumerate(names)}
    keep = [i for i, h in enumerate(helper) if not h]
    return keep, [([index[n] for n in dv.all_of], [index[n] for n in dv.none_of]) for dv in derived]


def derive_rows(x: np.ndarray, derived: Sequence[Derived], names: Sequence[str],
                helper: Sequence[bool]) -> np.ndarray:
    """(T, F_msg) discretised message features -> (T, kept + derived): x_t's message part."""
    x = np.asarray(x, dtype=np.int64)
    keep, cols = _plan(derived, names, helper)
    out = [x[:, keep]]
    for all_c, none_c in cols:
        on = np.ones(len(x), dtype=bool)
        for c in all_c:
            on &= x[:, c] != 0
        for c in none_c:
            on &= x[:, c] == 0
        out.append(on.astype(np.int64)[:, None])
    return np.ascontiguousarray(np.hstack(out))


def row_deriver(derived: Sequence[Derived], names: Sequence[str],
                helper: Sequence[bool]) -> Callable[[tuple[int, ...]], tuple[int, ...]]:
    """The per-step form of :func:`derive_rows` (plain Python: one row costs less than a numpy call)."""
    keep, cols = _plan(derived, names, helper)

    def derive(x: tuple[int, ...]) -> tuple[int, ...]:
        return (*[x[i] for i in keep],
                *[int(all(x[c] for c in a) and not any(x[c] for c in n)) for a, n in cols])

    return derive


__all__ = ["Derived", "check_derived", "derive_rows", "row_deriver"]

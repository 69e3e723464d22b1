"""Field paths into messages: ``twist.linear.x``, ``ranges[0]``, and slices ``ranges[350:10]`` (wrapping).

Why a module of its own: feature rules, action rules and the aligner's time sources all name message fields
the same way, and each path is checked against the message type's definition (from the bag, or rosbags'
Jazzy typestore) so a misspelt name fails at load time naming the field, not deep inside a loop.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from lfo_learner.bag.msgdefs import jazzy_typestore, normalize_type
from lfo_learner.data.errors import FeatureSpecError, UnknownFeatureError
from lfo_msgs_py.codecs import NS

_PATH_TOKEN = re.compile(r"\.?([A-Za-z_][A-Za-z0-9_]*)|\[(-?\d+)\]|\[(-?\d*):(-?\d*)\]")


@dataclass(frozen=True)
class FieldPath:
    """A path into a message: attribute names and integer indices, optionally ending in a slice ``[a:b]``."""

    text: str
    steps: tuple[str | int, ...]
    slice: tuple[int | None, int | None] | None = None  # [start:stop] of the array the steps lead to

    @classmethod
    def parse(cls, text: str) -> FieldPath:
        if not isinstance(text, str) or not text.strip():
            raise FeatureSpecError(f"field path must be a non-empty string, not {text!r}")
        s = text.strip()
        steps: list[str | int] = []
        sl: tuple[int | None, int | None] | None = None
        pos = 0
        while pos < len(s):
            m = _PATH_TOKEN.match(s, pos)
            if (not m or (pos == 0 and s.startswith(".")) or (m.group(1) and pos > 0 and s[pos] != ".")
                    or sl is not None):
                raise FeatureSpecError(
                    f"bad field path {text!r} near {s[pos:]!r} (use a.b.c, x[0], and a slice x[a:b] only last)"
                )
            if m.group(1) is not None:
                steps.append(m.group(1))
            elif m.group(2) is not None:
                steps.append(int(m.group(2)))
            else:
                a, b = m.group(3), m.group(4)
                sl = (int(a) if a else None, int(b) if b else None)
            pos = m.end()
        if not steps or not isinstance(steps[0], str):
            raise FeatureSpecError(f"field path {text!r} must start with a field name")
        return cls(s, tuple(steps), sl)

    @property
    def is_slice(self) -> bool:
        return self.slice is not None

    def getter(self) -> Callable[[Any], Any]:
        """A fast accessor (for a slice path: the whole array; slicing is the reduction's job)."""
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

    def parent_getter(self) -> Callable[[Any], Any]:
        """Accessor of the message holding the path's last field (where ``range_min``/``range_max`` live)."""
        return FieldPath(self.text, self.steps[:-1] or (), None).getter() if len(self.steps) > 1 else (lambda m: m)

    def resolve(self, type_name: str, store: Any = None) -> tuple[str, Any]:
        """Walk the type definition; returns (leaf kind, leaf desc). UnknownFeatureError if a step is wrong.

        For a slice path the leaf is the array's element, and the array must hold numbers.
        """
        store = store if store is not None else jazzy_typestore()
        t = normalize_type(type_name)
        if t not in store.fielddefs:
            raise UnknownFeatureError(f"type {t} is unknown, cannot check field {self.text!r}")
        desc: Any = ("NAME", t)
        where = t
        for st in self.steps:
            kind = _kind(desc)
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
        if self.slice is not None:
            if _kind(desc) not in ("ARRAY", "SEQUENCE"):
                raise UnknownFeatureError(f"field {self.text!r}: {where} is not an array, cannot slice it")
            desc = desc[1][0]
            if _kind(desc) != "BASE" or desc[1][0] in ("string", "wstring", "bool"):
                raise UnknownFeatureError(f"field {self.text!r}: {where} is not an array of numbers")
        return _kind(desc), desc[1]

    def holder_type(self, type_name: str, store: Any = None) -> str | None:
        """The type of the message holding the path's last field (``type_name`` itself for a top-level
        field); None if that is not a message or the path does not resolve."""
        store = store if store is not None else jazzy_typestore()
        if len(self.steps) <= 1:
            return normalize_type(type_name)
        try:
            kind, desc = FieldPath(self.text, self.steps[:-1], None).resolve(type_name, store)
        except UnknownFeatureError:
            return None
        return desc if kind == "NAME" else None

    def sibling_numbers(self, type_name: str, names: tuple[str, ...], store: Any = None) -> bool:
        """True if the message holding the path's last field has numeric fields ``names`` (range limits)."""
        store = store if store is not None else jazzy_typestore()
        t = self.holder_type(type_name, store)
        if t is None or t not in store.fielddefs:
            return False
        fields = dict(store.fielddefs[t][1])
        return all(n in fields and _kind(fields[n]) == "BASE" and fields[n][1][0].startswith("float") for n in names)


def _kind(desc: Any) -> str:
    return desc[0] if isinstance(desc[0], str) else desc[0].name


def stamp_value_ns(v: Any) -> int:
    """A stamp field's value in ns: a builtin_interfaces/Time (sec, nanosec) or an integer of ns."""
    if hasattr(v, "sec"):
        return int(v.sec) * NS + int(v.nanosec)
    if isinstance(v, np.ndarray):
        raise UnknownFeatureError("a stamp field must be a Time or an integer, not an array")
    return int(v)


__all__ = ["FieldPath", "stamp_value_ns"]

"""How a spec makes steps: perception sources (topic, time source, maximum age) and the pairing rule.

Why explicit: real robots publish each sensor and the command at their own rates with no shared stamps, so
"a step" has to be defined by the spec, not by the bag. ``pairing.by: stamp`` (version 1, the vacuum world)
pairs a perception and an action that carry the same stamp. ``pairing.by: time`` (version 2) runs a step
clock (one step per message of a topic, or a fixed period); each step takes, per perception source, the
latest message at the step's time (no older than ``max_age``), and as its action the command in force over
the step ``[t, t_next)`` (``select: last`` or ``first`` command in that window; ``fallback: hold`` takes the
command in force at ``t`` when none arrived in the window, no older than ``action.max_age``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from lfo_learner.bag.msgdefs import normalize_type
from lfo_learner.data.errors import FeatureSpecError
from lfo_learner.data.fieldpath import FieldPath
from lfo_msgs_py.codecs import NS

STALE_POLICIES = ("drop", "hold", "error")
SELECTS = ("last", "first")
FALLBACKS = ("none", "hold")


def seconds_ns(v: Any, what: str) -> int:
    try:
        s = float(v)
    except (TypeError, ValueError):
        raise FeatureSpecError(f"{what} must be a number of seconds, not {v!r}") from None
    if not s > 0:
        raise FeatureSpecError(f"{what} must be > 0 seconds, not {s}")
    return int(round(s * NS))


@dataclass(frozen=True)
class Source:
    """One perception topic: its type, time source (a stamp field, or None for the log time), max age."""

    topic: str
    type: str
    stamp: FieldPath | None
    max_age_ns: int | None = None

    @classmethod
    def from_dict(cls, d: Any) -> Source:
        if not isinstance(d, Mapping) or "topic" not in d or "type" not in d:
            raise FeatureSpecError(f"a perception source needs topic and type: {d!r}")
        try:
            type_ = normalize_type(str(d["type"]))
        except Exception as exc:  # noqa: BLE001 - UnknownTypeError of a malformed name
            raise FeatureSpecError(f"perception {d['topic']}: {exc}") from None
        t = d.get("time", d.get("stamp", "header.stamp"))
        stamp = None if t == "log" else FieldPath.parse(t)
        age = d.get("max_age")
        return cls(str(d["topic"]), type_, stamp,
                   None if age is None else seconds_ns(age, f"perception {d['topic']} max_age"))

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"topic": self.topic, "type": self.type}
        if self.stamp is None:
            d["time"] = "log"
        else:
            d["stamp"] = self.stamp.text
        if self.max_age_ns is not None:
            d["max_age"] = self.max_age_ns / NS
        return d


@dataclass(frozen=True)
class Pairing:
    """The step rule (see the module docstring)."""

    by: str = "stamp"  # "stamp" | "time"
    clock_topic: str | None = None  # one step per message of this topic ...
    period_ns: int | None = None  # ... or every period (with a clock topic: caps the step's window)
    stale: str = "drop"
    select: str = "last"
    fallback: str = "none"
    action_max_age_ns: int | None = None

    @classmethod
    def from_dict(cls, d: Any, first_topic: str) -> Pairing:
        if d is None:
            return cls()
        if not isinstance(d, Mapping):
            d = {"by": str(d)}
        by = str(d.get("by", "stamp"))
        if by == "stamp":
            extra = [k for k in d if k != "by"]
            if extra:
                raise FeatureSpecError(f"pairing by stamp takes no {extra} (those are for pairing by time)")
            return cls()
        if by != "time":
            raise FeatureSpecError(f"pairing by {by!r} is not supported (stamp, time)")
        clock = d.get("clock") or {"topic": first_topic}
        if not isinstance(clock, Mapping) or not ("topic" in clock or "period" in clock):
            raise FeatureSpecError("pairing.clock needs 'topic' (one step per message) or 'period' (seconds)")
        period = None if clock.get("period") is None else seconds_ns(clock["period"], "pairing.clock.period")
        stale = str(d.get("stale", "drop"))
        if stale not in STALE_POLICIES:
            raise FeatureSpecError(f"pairing.stale {stale!r} is not one of {', '.join(STALE_POLICIES)}")
        act = d.get("action") or {}
        if not isinstance(act, Mapping):
            raise FeatureSpecError("pairing.action must be a mapping (select, fallback, max_age)")
        select, fallback = str(act.get("select", "last")), str(act.get("fallback", "none"))
        if select not in SELECTS:
            raise FeatureSpecError(f"pairing.action.select {select!r} is not one of {', '.join(SELECTS)}")
        if fallback not in FALLBACKS:
            raise FeatureSpecError(f"pairing.action.fallback {fallback!r} is not one of {', '.join(FALLBACKS)}")
        age = act.get("max_age")
        return cls("time", str(clock["topic"]) if clock.get("topic") else None, period, stale, select, fallback,
                   None if age is None else seconds_ns(age, "pairing.action.max_age"))

    def to_dict(self) -> dict[str, Any]:
        if self.by == "stamp":
            return {"by": "stamp"}
        clock: dict[str, Any] = {}
        if self.clock_topic:
            clock["topic"] = self.clock_topic
        if self.period_ns is not None:
            clock["period"] = self.period_ns / NS
        act: dict[str, Any] = {"select": self.select, "fallback": self.fallback}
        if self.action_max_age_ns is not None:
            act["max_age"] = self.action_max_age_ns / NS
        return {"by": "time", "clock": clock, "stale": self.stale, "action": act}


__all__ = ["FALLBACKS", "SELECTS", "STALE_POLICIES", "Pairing", "Source", "seconds_ns"]

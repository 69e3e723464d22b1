"""The episode description announced on ``/lfo/episode``: one typed definition, with its stamp arithmetic.

Why one definition: the expert, the recorder, the learner, the bag reader and the dataset all need to know
which steps belong to an episode. Before this module each parsed the JSON itself and three of them disagreed
on where an episode ends. Now every one of them decodes an :class:`Episode` and asks it.

Steps and stamps: step ``t`` (0-based) of an episode is stamped ``start_stamp_ns + t * step_period``; the
episode *holds* a stamp when the stamp's nearest step is one of its ``steps`` steps and not before its start,
i.e. ``start_stamp_ns <= stamp < end_stamp_ns`` with ``end_stamp_ns`` half a period after the last step.
The half period is margin for rounding: stamps are integers computed from a float period, so the first
stamp of the next episode may land a nanosecond before ``start + steps * period``.

The JSON form (``std_msgs/String``, compact, sorted keys) is the wire and bag format; unknown keys are kept in
:attr:`Episode.extra` and written back, so other worlds can add their own fields.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any

NS = 1_000_000_000

#: The keys every description must have (the stamp arithmetic needs them).
_REQUIRED = ("start_stamp_ns", "steps", "step_period")


class EpisodeError(ValueError):
    """A description that is not a valid episode (not JSON, a missing key, a value of the wrong type)."""


@dataclass(frozen=True)
class Episode:
    """One episode of a session: where it runs, who drives, and which stamps are its steps."""

    start_stamp_ns: int
    steps: int
    step_period: float
    id: str = ""
    index: int = 0
    map: str = ""
    map_text: str = ""
    expert: str = ""
    seed: int = 0
    start: tuple[int, ...] | None = None
    vacuum_size: int = 1
    extra: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if self.steps < 0:
            raise EpisodeError(f"episode {self.id!r}: steps = {self.steps} is negative")
        if not self.step_period > 0:
            raise EpisodeError(f"episode {self.id!r}: step_period = {self.step_period} is not positive")

    # --- stamp arithmetic -------------------------------------------------------------------------------
    @property
    def period_ns(self) -> float:
        """The step period in nanoseconds (a float: periods need not be whole nanoseconds)."""
        return self.step_period * NS

    @property
    def end_stamp_ns(self) -> int:
        """First stamp after the episode (exclusive): half a period after its last step's stamp."""
        return self.start_stamp_ns + max(int(round((self.steps - 0.5) * self.period_ns)), 1)

    def stamp_ns(self, t: int) -> int:
        """Stamp of step ``t`` (0-based)."""
        return self.start_stamp_ns + int(round(t * self.period_ns))

    def step_of(self, stamp_ns: int) -> int:
        """The (0-based) step nearest to a stamp; may be negative or ``>= steps`` for stamps outside."""
        return int(round((int(stamp_ns) - self.start_stamp_ns) / self.period_ns))

    def holds(self, stamp_ns: int) -> bool:
        """True if the stamp is one of this episode's steps (see the module docstring)."""
        return self.start_stamp_ns <= int(stamp_ns) < self.end_stamp_ns

    # --- wire form --------------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the wire form (unknown keys of a decoded description included)."""
        out: dict[str, Any] = dict(self.extra)
        for f in fields(self):
            if f.name != "extra":
                v = getattr(self, f.name)
                out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), separators=(",", ":"), sort_keys=True)

    @classmethod
    def from_dict(cls, obj: Mapping[str, Any]) -> Episode:
        """Decode a description; :class:`EpisodeError` names what is missing or malformed."""
        if not isinstance(obj, Mapping):
            raise EpisodeError(f"an episode description is a JSON object, not {type(obj).__name__}")
        missing = [k for k in _REQUIRED if obj.get(k) is None]
        if missing:
            raise EpisodeError(f"episode description lacks {', '.join(missing)}")
        known = {f.name for f in fields(cls)} - {"extra"}
        try:
            start = obj.get("start")
            return cls(
                start_stamp_ns=_int(obj["start_stamp_ns"]),
                steps=_int(obj["steps"]),
                step_period=float(obj["step_period"]),
                id=str(obj.get("id", "")),
                index=_int(obj.get("index", 0)),
                map=str(obj.get("map", "")),
                map_text=str(obj.get("map_text", "")),
                expert=str(obj.get("expert", "")),
                seed=_int(obj.get("seed", 0)),
                start=None if start is None else tuple(_int(v) for v in start),
                vacuum_size=_int(obj.get("vacuum_size", 1)),
                extra={k: v for k, v in obj.items() if k not in known},
            )
        except (TypeError, ValueError) as exc:
            if isinstance(exc, EpisodeError):
                raise
            raise EpisodeError(f"malformed episode description: {exc}") from None

    @classmethod
    def from_json(cls, text: str) -> Episode:
        try:
            obj = json.loads(text)
        except (TypeError, ValueError) as exc:
            raise EpisodeError(f"episode description is not JSON: {exc}") from None
        return cls.from_dict(obj)


def _int(v: Any) -> int:
    """An integer from JSON (ints, or floats without a fraction); bools and other types are refused."""
    if isinstance(v, bool) or not isinstance(v, int | float | str):
        raise EpisodeError(f"{v!r} is not an integer")
    if isinstance(v, int):
        return v
    if isinstance(v, str) and v.strip().lstrip("-").isdigit():
        return int(v)
    f = float(v)
    if f != int(f):
        raise EpisodeError(f"{v!r} is not an integer")
    return int(f)


#: The fields ``lfo bag info`` shows of each episode (the long ``map_text`` left out).
SUMMARY_FIELDS: tuple[str, ...] = ("id", "index", "map", "expert", "seed", "steps", "step_period", "start_stamp_ns")


def order_key(obj: Mapping[str, Any]) -> tuple[int, int]:
    """Session order of a raw description (start stamp, then index); undecodable ones sort first."""
    try:
        ep = Episode.from_dict(obj)
    except EpisodeError:
        try:
            return 0, _int(obj.get("index", 0)) if isinstance(obj, Mapping) else 0
        except EpisodeError:
            return 0, 0
    return ep.start_stamp_ns, ep.index


__all__ = ["NS", "SUMMARY_FIELDS", "Episode", "EpisodeError", "order_key"]

"""Registry of the differential-drive demonstrators, separate from the vacuum experts' (other actions, world).

Why separate: a demonstrator here decides from a lidar scan over four motion actions, a vacuum expert from
grid perceptions over five moves; one name space would let ``make_expert("patrol")`` build something the vacuum
simulator cannot drive. Names are looked up case-insensitively; add your own with :func:`register_demonstrator`
(a subclass of :class:`~lfo_sim.diffdrive.demonstrators.Demonstrator`).
"""

from __future__ import annotations

from typing import Any

from lfo_sim.diffdrive.demonstrators import AlternatingTurner, Demonstrator, Patrol, Reactive, WallFollower

#: name (lower case) -> class; the built-ins first, memory-driven ones before the reactive baseline.
DEMONSTRATORS: dict[str, type[Demonstrator]] = {c.name: c for c in (AlternatingTurner, WallFollower, Patrol,
                                                                    Reactive)}
BUILTIN_DEMONSTRATORS: tuple[str, ...] = tuple(DEMONSTRATORS)


def register_demonstrator(name: str, cls: type[Demonstrator], replace: bool = False) -> None:
    """Make ``cls`` available as ``name`` (case-insensitive); re-registering a name needs ``replace=True``."""
    if not (isinstance(cls, type) and issubclass(cls, Demonstrator)):
        raise TypeError(f"demonstrator {name!r}: {cls!r} is not a subclass of "
                        f"lfo_sim.diffdrive.demonstrators.Demonstrator")
    key = str(name).strip().lower()
    if not key:
        raise ValueError("demonstrator name is empty")
    if key in DEMONSTRATORS and DEMONSTRATORS[key] is not cls and not replace:
        raise ValueError(f"demonstrator {key!r} is already registered; pass replace=True to override")
    DEMONSTRATORS[key] = cls


def demonstrator_names() -> list[str]:
    """Registered names, built-ins first."""
    return list(DEMONSTRATORS)


def demonstrator_class(name: str) -> type[Demonstrator]:
    """The class registered as ``name`` (case-insensitive); ValueError listing the valid names."""
    try:
        return DEMONSTRATORS[str(name).strip().lower()]
    except KeyError:
        raise ValueError(f"unknown demonstrator {name!r}; valid: {', '.join(DEMONSTRATORS)}") from None


def make_demonstrator(name: str, seed: int = 0, **params: Any) -> Demonstrator:
    """A new demonstrator by name; unknown parameters raise ValueError."""
    return demonstrator_class(name)(seed=seed, **params)

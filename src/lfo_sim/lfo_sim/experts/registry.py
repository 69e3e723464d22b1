"""Expert registry: the five paper experts by name, plus user plug-ins.

Writing a plug-in expert::

    # mypkg/experts.py
    import numpy as np
    from lfo_sim.experts.base import ONE_HOT, Expert
    from lfo_msgs_py.contract import STAND

    class Lazy(Expert):
        name = "LAZY"                  # registry name (looked up case-insensitively)
        PARAMS = {"patience": 3}       # the only keyword parameters accepted, with defaults (self.params)

        def _reset(self, spec):        # new episode (self.rng is already reseeded with [seed, episode_index])
            self.waited = 0
        def distribution(self, obs):   # P(action | state, obs), shape (5,); no side effects
            return ONE_HOT[STAND]
        def update(self, obs, action): # advance the state with the action actually taken (any action)
            self.waited += 1
        def state(self):               # small JSON-able true state
            return {"waited": self.waited}

Then make it known by one of:

* ``register_expert("LAZY", Lazy)`` in code;
* the environment variable ``LFO_EXPERTS="mypkg.experts:Lazy,otherpkg.mod:Cls"``;
* an entry point in the group ``lfo_sim.experts`` of an installed distribution, e.g. in ``setup.py``:
  ``entry_points={"lfo_sim.experts": ["LAZY = mypkg.experts:Lazy"]}``.

Plug-ins are discovered lazily on the first lookup (and again whenever ``LFO_EXPERTS`` changes). A broken
``LFO_EXPERTS`` entry is an error (it was asked for explicitly); a broken entry point only warns, so one bad
installed package does not stop the built-in experts from working.
"""

from __future__ import annotations

import importlib
import os
import warnings
from importlib.metadata import entry_points
from typing import Any

from lfo_sim.experts.base import Expert
from lfo_sim.experts.explorer import SmartExplorer
from lfo_sim.experts.fixed_sequence import FixedSequence
from lfo_sim.experts.smart_random import SmartRandom
from lfo_sim.experts.straight_line import SmartStraightLine
from lfo_sim.experts.zigzag import ZigZag

ENV_VAR = "LFO_EXPERTS"
ENTRY_POINT_GROUP = "lfo_sim.experts"

#: name (upper case) -> class. The five of the paper, in its order, then plug-ins.
EXPERTS: dict[str, type[Expert]] = {c.name: c for c in (SmartRandom, SmartStraightLine, ZigZag, FixedSequence,
                                                       SmartExplorer)}
BUILTIN_EXPERTS: tuple[str, ...] = tuple(EXPERTS)
_loaded_env: str | None = None
_loaded_entry_points = False


def register_expert(name: str, cls: type[Expert], replace: bool = False) -> None:
    """Make ``cls`` available as ``name`` (case-insensitive). Re-registering a name needs ``replace=True``."""
    if not (isinstance(cls, type) and issubclass(cls, Expert)):
        raise TypeError(f"expert {name!r}: {cls!r} is not a subclass of lfo_sim.experts.base.Expert")
    key = str(name).strip().upper()
    if not key:
        raise ValueError("expert name is empty")
    if key in EXPERTS and EXPERTS[key] is not cls and not replace:
        raise ValueError(f"expert {key!r} is already registered ({EXPERTS[key].__module__}."
                         f"{EXPERTS[key].__qualname__}); pass replace=True to override")
    EXPERTS[key] = cls


def _import(spec: str) -> type:
    mod, sep, attr = spec.partition(":")
    if not sep or not mod or not attr:
        raise ValueError(f"{ENV_VAR} entry {spec!r} is not of the form 'module:Class'")
    obj: Any = importlib.import_module(mod.strip())
    for part in attr.strip().split("."):
        obj = getattr(obj, part)
    return obj


def load_plugins(refresh: bool = False) -> None:
    """Discover plug-ins from ``LFO_EXPERTS`` and the ``lfo_sim.experts`` entry points.

    Idempotent: entry points are scanned once and ``LFO_EXPERTS`` again only when its value changed, unless
    ``refresh`` (e.g. after installing a package in the running process).
    """
    global _loaded_env, _loaded_entry_points
    if refresh:
        _loaded_env, _loaded_entry_points = None, False
    if not _loaded_entry_points:
        _loaded_entry_points = True
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            try:
                cls = ep.load()
                register_expert(getattr(cls, "name", "") or ep.name, cls)
            except Exception as exc:  # noqa: BLE001 - a broken third-party plug-in must not break the built-ins
                warnings.warn(f"lfo_sim: cannot load expert entry point {ep.name!r} ({ep.value}): {exc}",
                              RuntimeWarning, stacklevel=2)
    env = os.environ.get(ENV_VAR, "")
    if env == _loaded_env:
        return
    for item in (s.strip() for s in env.split(",")):
        if not item:
            continue
        try:
            cls = _import(item)
        except (ImportError, AttributeError) as exc:
            raise ValueError(f"{ENV_VAR}: cannot import {item!r}: {exc}") from None
        register_expert(getattr(cls, "name", "") or item.rpartition(":")[2], cls, replace=True)
    _loaded_env = env


def expert_names() -> list[str]:
    """Registered expert names (built-ins first, in the paper's order)."""
    load_plugins()
    return list(EXPERTS)


def expert_class(name: str) -> type[Expert]:
    """The class registered as ``name`` (case-insensitive); ValueError listing the valid names."""
    load_plugins()
    key = str(name).strip().upper()
    try:
        return EXPERTS[key]
    except KeyError:
        raise ValueError(f"unknown expert {name!r}; valid: {', '.join(n.lower() for n in EXPERTS)}") from None


def make_expert(name: str, seed: int = 0, **params: Any) -> Expert:
    """A new expert by name (``rnd str zz seq exp`` or a plug-in); unknown parameters raise ValueError."""
    return expert_class(name)(seed=seed, **params)

"""The one way lfo turns a ROS type name (``pkg/msg/Name``) into its Python message class.

Why here: the simulator, the recorder, the player and the learner all pick message types at run time (from
the contract, a bag, or a feature spec). One loader gives them the same accepted spellings and the same
one-line error for a type that is not installed. It imports the generated package lazily, so importing
this module needs no ROS environment.
"""

from __future__ import annotations

import importlib
from typing import Any


class MessageTypeError(LookupError):
    """A type name that is malformed, or whose package is not installed here."""


def split_type(type_name: str) -> tuple[str, str, str]:
    """``("pkg", "msg", "Name")`` of ``pkg/msg/Name`` (``pkg/Name`` is read as a message)."""
    parts = str(type_name).strip().split("/")
    if len(parts) == 2:
        parts = [parts[0], "msg", parts[1]]
    if len(parts) != 3 or not all(p.isidentifier() for p in parts) or parts[1] not in ("msg", "srv", "action"):
        raise MessageTypeError(f"{type_name!r} is not a ROS type name of the form pkg/msg/Name")
    return parts[0], parts[1], parts[2]


def load_message_type(type_name: str) -> Any:
    """The Python class of a ROS message type; :class:`MessageTypeError` if it is not installed."""
    pkg, kind, name = split_type(type_name)
    try:
        module = importlib.import_module(f"{pkg}.{kind}")
        return getattr(module, name)
    except (ImportError, AttributeError):
        raise MessageTypeError(f"message type {pkg}/{kind}/{name} is not installed here") from None


__all__ = ["MessageTypeError", "load_message_type", "split_type"]

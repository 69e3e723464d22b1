"""Model kinds by name: what ``lfo train --model NAME`` and model files refer to.

Classes are imported on first use, so listing the kinds costs nothing and a kind whose module cannot be
imported (e.g. the DBN module missing) only fails when it is asked for, with a message naming the cause.
Aliases fix a hyper-parameter: ``bnk2`` is ``bnk`` with k = 2, ``nnk2`` is ``nnk`` with k = 2.
"""

from __future__ import annotations

import importlib
import inspect
from collections.abc import Iterator, Mapping
from typing import Any

from lfo_learner.errors import ModelConfigError, ModelUnavailableError, UnknownModelKindError
from lfo_learner.models.base import Model

#: kind -> (module, class name). The DBN classes are looked up by their ``kind`` attribute instead of a name.
_SPECS: dict[str, tuple[str, str | None]] = {
    "bn": ("lfo_learner.models.window", "BNModel"),
    "bnk": ("lfo_learner.models.window", "BNkModel"),
    "nn": ("lfo_learner.models.mlp", "NNModel"),
    "nnk": ("lfo_learner.models.mlp", "NNkModel"),
    "gru": ("lfo_learner.models.gru", "GRUModel"),
    "oracle": ("lfo_learner.models.oracle", "OracleModel"),
    "lfodbn": ("lfo_learner.models.dbn", None),
    "iohmm": ("lfo_learner.models.dbn", None),
}

#: alias -> (kind, fixed hyper-parameters)
ALIASES: dict[str, tuple[str, dict[str, Any]]] = {
    "bnk2": ("bnk", {"k": 2}),
    "nnk2": ("nnk", {"k": 2}),
}


def _load_class(kind: str) -> type[Model]:
    module_name, cls_name = _SPECS[kind]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ModelUnavailableError(
            f"model kind {kind!r} needs {module_name}, which cannot be imported: {exc}"
        ) from exc
    if cls_name is not None:
        return getattr(module, cls_name)
    for obj in vars(module).values():
        if inspect.isclass(obj) and issubclass(obj, Model) and getattr(obj, "kind", None) == kind:
            return obj
    raise ModelUnavailableError(f"{module_name} defines no Model subclass with kind = {kind!r}")


def _unknown(kind: Any) -> UnknownModelKindError:
    return UnknownModelKindError(f"unknown model kind {kind!r}; known kinds: {', '.join(model_kinds())}")


class _ModelKinds(Mapping):
    """Read-only mapping kind/alias -> class that imports each class when it is first looked up."""

    def __init__(self) -> None:
        self._cache: dict[str, type[Model]] = {}

    def __getitem__(self, kind: str) -> type[Model]:
        base = ALIASES[kind][0] if kind in ALIASES else kind
        if base not in _SPECS:
            raise _unknown(kind)
        if base not in self._cache:
            self._cache[base] = _load_class(base)
        return self._cache[base]

    def __contains__(self, kind: object) -> bool:
        return kind in _SPECS or kind in ALIASES

    def get(self, kind: str, default: Any = None) -> Any:
        return self[kind] if kind in self else default

    def __iter__(self) -> Iterator[str]:
        return iter(model_kinds())

    def __len__(self) -> int:
        return len(_SPECS) + len(ALIASES)


#: Every model kind and alias -> its class (lazily imported).
MODEL_KINDS: Mapping[str, type[Model]] = _ModelKinds()


def model_kinds() -> tuple[str, ...]:
    """All kind names and aliases, in a stable order (base kinds first)."""
    return tuple(_SPECS) + tuple(ALIASES)


def resolve_kind(kind: str) -> tuple[str, dict[str, Any]]:
    """(base kind, fixed hyper-parameters) of a kind or alias."""
    if kind in ALIASES:
        base, fixed = ALIASES[kind]
        return base, dict(fixed)
    if kind in _SPECS:
        return kind, {}
    raise _unknown(kind)


def model_params(kind: str) -> dict[str, Any]:
    """Hyper-parameters a kind takes, with their defaults (``get_params`` of a default instance; aliases:
    without the ones they fix)."""
    base, fixed = resolve_kind(kind)
    return {name: v for name, v in MODEL_KINDS[base]().get_params(deep=False).items() if name not in fixed}


def make_model(kind: str, **config: Any) -> Model:
    """A new, unfitted model of ``kind`` (or alias) with hyper-parameters ``config``.

    Raises :class:`UnknownModelKindError` for unknown kinds and :class:`ModelConfigError` for parameters the
    kind does not take or values out of range.
    """
    base, fixed = resolve_kind(kind)
    cls = MODEL_KINDS[base]
    accepted = model_params(base)
    for name, value in fixed.items():
        if name in config and config[name] != value:
            raise ModelConfigError(f"{kind!r} fixes {name}={value!r}; use kind {base!r} for {name}={config[name]!r}")
    unknown = sorted(set(config) - set(accepted))
    if unknown:
        allowed = ", ".join(p for p in accepted if p not in fixed) or "none"
        raise ModelConfigError(f"model kind {kind!r} takes no parameter {', '.join(unknown)}; it takes: {allowed}")
    model = cls().set_params(**{**config, **fixed})
    model._validate()
    return model

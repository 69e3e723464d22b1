"""Model files: one ``.npz`` (numpy's zip of ``.npy`` arrays), never pickle.

The archive holds the model's fitted arrays under their own names plus ``__meta__``, a uint8 array with
UTF-8 JSON::

    {"format": "lfo-model", "format_version": 1, "kind": "bnk", "config": {...},
     "x_cards": [2, ...], "n_actions": 5, "feature_names": [...], "action_names": [...], "history_columns": 0,
     "feature_spec": {...} | null, "metadata": {...}, "arrays": ["prior_counts", ...]}

``feature_spec`` is whatever describes how perceptions were extracted from the bags (so ``lfo eval`` and the
learner node extract the same features); ``metadata`` carries provenance (training bags, date, lfo version,
fit statistics). Loading uses ``np.load(allow_pickle=False)`` and checks everything before building the
model, so a damaged or foreign file fails with a typed :class:`~lfo_learner.errors.ModelFileError` that says
what to do, never with a numpy/zipfile traceback.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from lfo_learner.errors import (
    LfoLearnerError,
    ModelArraysError,
    ModelFileCorruptError,
    ModelFileError,
    ModelFileKindError,
    ModelFileNotFoundError,
    ModelFormatVersionError,
    NotAModelFileError,
    UnsafeModelFileError,
)
from lfo_learner.models.base import Model, to_json_value
from lfo_learner.models.registry import make_model, resolve_kind

FORMAT = "lfo-model"
FORMAT_VERSION = 1
#: Format versions this code reads.
SUPPORTED_FORMAT_VERSIONS: tuple[int, ...] = (1,)
META_KEY = "__meta__"
_ZIP_MAGIC = b"PK\x03\x04"


def lfo_version() -> str:
    """Version of the installed lfo_learner package ("unknown" when run from a source tree)."""
    try:
        from importlib.metadata import PackageNotFoundError, version

        return version("lfo_learner")
    except (ImportError, PackageNotFoundError):
        return "unknown"


def _model_description(model: Model) -> dict[str, Any]:
    x_cards = getattr(model, "x_cards_", None)
    n_actions = getattr(model, "n_actions_", None)
    return {
        "x_cards": None if x_cards is None else [int(c) for c in x_cards],
        "n_actions": None if n_actions is None else int(n_actions),
        "feature_names": [str(n) for n in getattr(model, "feature_names_", ()) or ()],
        "action_names": [str(n) for n in getattr(model, "action_names_", ()) or ()],
        "history_columns": int(getattr(model, "history_columns_", 0)),
    }


def save_model(
    model: Model, path: str | os.PathLike, *, feature_spec: dict | None = None, metadata: dict | None = None
) -> Path:
    """Write a fitted model to ``path`` (exactly that name; ``.npz`` is the convention). Returns the path.

    ``metadata`` is stored as given, completed with ``saved_at`` (UTC, ISO 8601), ``lfo_version`` and the
    model's ``fit_stats_`` unless the caller set those keys. The write is atomic (temp file + rename), so a
    crash never leaves a half-written model under the final name.
    """
    path = Path(path)
    kind = getattr(model, "kind", "")
    resolve_kind(kind)  # an unregistered kind could never be loaded again
    problems = table_problems(model)
    if problems:
        raise ValueError(f"refusing to save a model whose tables are broken: {'; '.join(problems)}")
    arrays = {str(k): np.asarray(v) for k, v in model.get_arrays().items()}
    for name, arr in arrays.items():
        if name == META_KEY or name.startswith("__"):
            raise ValueError(f"array name {name!r} is reserved")
        if arr.dtype.kind not in "biuf":
            raise ValueError(f"array {name!r} has dtype {arr.dtype}; model files hold numeric arrays only")
    meta_data = dict(metadata or {})
    meta_data.setdefault("saved_at", _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"))
    meta_data.setdefault("lfo_version", lfo_version())
    if getattr(model, "fit_stats_", None) is not None:
        meta_data.setdefault("fit_stats", model.fit_stats_)
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "config": to_json_value(model.get_config()),
        **_model_description(model),
        "feature_spec": to_json_value(feature_spec),
        "metadata": to_json_value(meta_data),
        "arrays": sorted(arrays),
    }
    blob = np.frombuffer(json.dumps(meta, allow_nan=False).encode("utf-8"), dtype=np.uint8)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez_compressed(fh, **{META_KEY: blob}, **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


#: Probability tables of the EM models (attribute, axis whose entries sum to 1): checked when loaded and saved.
_DISTRIBUTIONS = (("start_", 0), ("trans_table_", -1), ("trans_backoff_", -1), ("emit_table_", -2),
                  ("emit_backoff_", 0))


def table_problems(model: Model) -> list[str]:
    """What is wrong with a fitted model's numbers: non-finite values anywhere, and probability tables that
    are negative or do not sum to 1 (an all-NaN emission table once gave ln(1/5) per step and loaded fine)."""
    problems = []
    for name, arr in model.get_arrays().items():
        a = np.asarray(arr)
        if "histor" in name or "score" in name:  # fit diagnostics (NaN pads unequal histories): not parameters
            continue
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            problems.append(f"array {name!r} holds {int((~np.isfinite(a)).sum())} non-finite value(s)")
    for attr, axis in _DISTRIBUTIONS:
        table = getattr(model, attr, None)
        if table is None:
            continue
        t = np.asarray(table, dtype=float)
        if t.size == 0 or not np.isfinite(t).all():
            continue  # reported above (or an empty table of a model with no such context)
        if (t < 0).any():
            problems.append(f"{attr.rstrip('_')} has negative probabilities")
        elif not np.allclose(t.sum(axis=axis), 1.0, atol=1e-6):
            problems.append(f"{attr.rstrip('_')} is not normalised (its distributions sum to "
                            f"{float(t.sum(axis=axis).min()):.4g}..{float(t.sum(axis=axis).max()):.4g}, not 1)")
    return problems


def _read_archive(path: Path) -> dict[str, np.ndarray]:
    """All arrays of the npz, read eagerly so every CRC is checked here; typed errors for every failure."""
    if not path.exists():
        raise ModelFileNotFoundError(path, "no such file: check the path (lfo train writes models with -o PATH)")
    if not path.is_file():
        raise ModelFileNotFoundError(path, "not a regular file: give the path of a model file, not a directory")
    with open(path, "rb") as fh:
        head = fh.read(4)
    if head != _ZIP_MAGIC:
        raise ModelFileCorruptError(
            path, "not an npz archive (model files are written by `lfo train` / save_model); wrong file?"
        )
    try:
        # our own handle: np.load leaks the file it opened when the zip directory is unreadable
        with open(path, "rb") as fh, np.load(fh, allow_pickle=False) as npz:
            return {name: npz[name] for name in npz.files}
    except ValueError as exc:
        if "pickle" in str(exc).lower() or "object" in str(exc).lower():
            raise UnsafeModelFileError(
                path, "holds pickled (object) arrays, which lfo model files never contain; refusing to load it"
            ) from exc
        raise ModelFileCorruptError(path, f"damaged npz archive ({exc}); re-train or copy the file again") from exc
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, KeyError, RuntimeError) as exc:
        raise ModelFileCorruptError(
            path, f"truncated or corrupted archive ({type(exc).__name__}: {exc}); re-train or copy the file again"
        ) from exc


def _read_meta(path: Path, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    raw = arrays.pop(META_KEY, None)
    if raw is None:
        raise NotAModelFileError(path, "an npz archive without lfo model metadata (__meta__): not an lfo model file")
    try:
        if raw.dtype != np.uint8 or raw.ndim != 1:
            raise ValueError(f"__meta__ has dtype {raw.dtype}, shape {raw.shape}")
        meta = json.loads(raw.tobytes().decode("utf-8"))
    except (ValueError, UnicodeDecodeError) as exc:
        raise NotAModelFileError(path, f"unreadable model metadata ({exc}): not an lfo model file") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise NotAModelFileError(path, f"metadata format is not {FORMAT!r}: not an lfo model file")
    version = meta.get("format_version")
    if version not in SUPPORTED_FORMAT_VERSIONS:
        newer = isinstance(version, int) and version > max(SUPPORTED_FORMAT_VERSIONS)
        hint = "upgrade lfo to read it" if newer else "re-train the model with this lfo"
        raise ModelFormatVersionError(
            path,
            f"model format_version {version!r}; this lfo reads version(s) "
            f"{', '.join(map(str, SUPPORTED_FORMAT_VERSIONS))}: {hint}",
        )
    for key, typ in (("kind", str), ("config", dict), ("arrays", list)):
        if not isinstance(meta.get(key), typ):
            raise NotAModelFileError(path, f"model metadata lacks a valid {key!r}: damaged or foreign file")
    return meta


def _with_legacy_params(kind: str, config: dict[str, Any]) -> dict[str, Any]:
    """``config`` completed with the values that files written before a hyper-parameter existed meant.

    Why: a new hyper-parameter's class default may differ from the old behaviour (LfODBN's ``cpt`` default
    is the recommended one, while every older file holds a tabular model), so a missing key must not take
    the new default. A kind lists these in ``_legacy_params``; the format version need not change."""
    from lfo_learner.models.registry import MODEL_KINDS

    try:
        legacy = getattr(MODEL_KINDS[resolve_kind(kind)[0]], "_legacy_params", {})
    except LfoLearnerError:
        return config  # make_model reports the unknown kind
    return {**legacy, **config}


def load_model(path: str | os.PathLike) -> tuple[Model, dict[str, Any]]:
    """Read a model file; returns (fitted model, info) where info is the file's metadata dict."""
    path = Path(path)
    arrays = _read_archive(path)
    meta = _read_meta(path, arrays)
    kind = meta["kind"]
    try:
        model = make_model(kind, **_with_legacy_params(kind, meta["config"]))
    except LfoLearnerError as exc:
        if isinstance(exc, ModelFileError):
            raise
        raise ModelFileKindError(
            path, f"{exc} (the file was written by lfo {meta.get('metadata', {}).get('lfo_version', '?')})"
        ) from exc
    listed = set(meta["arrays"])
    missing, extra = sorted(listed - set(arrays)), sorted(set(arrays) - listed)
    if missing or extra:
        raise ModelArraysError(
            path, f"arrays missing {missing} / unexpected {extra} compared with the metadata: damaged file"
        )
    for name, arr in arrays.items():
        if arr.dtype.kind not in "biuf":
            raise ModelArraysError(path, f"array {name!r} has non-numeric dtype {arr.dtype}: damaged or foreign file")
    x_cards, n_actions = meta.get("x_cards"), meta.get("n_actions")
    if x_cards is not None:
        model.x_cards_ = tuple(int(c) for c in x_cards)
    if n_actions is not None:
        model.n_actions_ = int(n_actions)
    model.feature_names_ = tuple(meta.get("feature_names") or ())
    model.action_names_ = tuple(meta.get("action_names") or ())
    hist = meta.get("history_columns") or 0  # files from before history features have none
    if isinstance(hist, bool) or not isinstance(hist, int) or not 0 <= hist <= len(getattr(model, "x_cards_", ())):
        raise ModelArraysError(path, f"history_columns {hist!r} does not fit the model's features: damaged file")
    model.history_columns_ = hist
    try:
        model.set_arrays(arrays)
    except (ValueError, KeyError, TypeError, IndexError) as exc:
        raise ModelArraysError(
            path, f"arrays do not fit a {kind!r} model with config {meta['config']}: {exc}; damaged file?"
        ) from exc
    problems = table_problems(model)
    if problems:
        raise ModelArraysError(path, "; ".join(problems) + ": a damaged or hand-edited file, re-train it")
    stats = meta.get("metadata", {}).get("fit_stats") if isinstance(meta.get("metadata"), dict) else None
    if stats is not None and getattr(model, "fit_stats_", None) is None:
        try:
            model.fit_stats_ = stats
        except AttributeError:
            pass
    return model, meta

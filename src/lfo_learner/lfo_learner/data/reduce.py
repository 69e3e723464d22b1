"""Reductions of an array slice to one number: ``min(ranges[350:10])`` and friends, for real range sensors.

Why a module of its own: a 360-beam scan is useless as 360 features, and the way a sector of beams becomes
one number has to treat a real sensor's special values the same way everywhere (offline loading works on a
matrix of many scans at once, the learner node on one scan: both clean with :func:`clean_rows` and reduce
with :func:`reduce_clean` or :func:`corridor_clean`, the single-scan path with a one-row matrix, so they agree
bit for bit).

Special values, when range limits are known (``limits: auto`` on a type with sibling ``range_min`` and
``range_max`` fields such as ``sensor_msgs/LaserScan``, or ``limits: [lo, hi]``), following REP 117:

* ``+inf`` (no return, beyond range) and finite values above ``hi`` count as ``hi``;
* ``-inf`` (object closer than the sensor can measure) counts as ``lo``;
* finite values below ``lo``, including the 0 many drivers write for "no return", are no return: ``hi``;
* ``NaN`` (an erroneous reading) is ignored; a slice with nothing but NaN reduces to ``hi`` (nothing seen).

Without limits (``limits: none``, or a type without range fields) values are taken as they are, NaN is
ignored and an all-NaN slice reduces to NaN.

``corridor`` (``half_width: w``) is the distance ahead to the nearest return inside the strip ``|y| < w`` that
driving straight sweeps: over the slice's beams at bearing ``a = angle_min + i * angle_increment`` (the
message's own geometry, as ``sensor_msgs/LaserScan`` has it), the smallest ``r cos(a)`` of the returns with
``cos(a) > 0``, ``r >= 0`` and ``|r sin(a)| < w``. Why: what a robot will hit is a corridor, not a sector (a
sector is too narrow near and too wide far), and controllers decide on it. A no-return beam (``hi`` after
cleaning, or not finite without limits), a negative value and NaN hit nothing; ``-inf`` (too close to measure)
is ``lo`` after cleaning, a hit; a clear corridor reduces to ``hi`` (``inf`` without limits).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from lfo_learner.data.errors import FeatureSpecError, UnknownFeatureError

REDUCTIONS = ("min", "max", "mean", "median", "percentile", "corridor")
#: The fields a ``corridor`` reduction reads beside the array: the bearing of beam i is angle_min + i * angle_increment.
ANGLE_FIELDS = ("angle_min", "angle_increment")


def slice_indices(start: int | None, stop: int | None, n: int, text: str = "") -> np.ndarray:
    """Indices of ``[start:stop]`` over an array of length ``n``; ``start > stop`` wraps around the end.

    ``ranges[350:10]`` on 360 beams is 350..359 then 0..9 (a sector across the scan's seam). Negative
    bounds count from the end. Bounds outside ``0..n`` raise UnknownFeatureError.
    """
    a = 0 if start is None else (start + n if start < 0 else start)
    b = n if stop is None else (stop + n if stop < 0 else stop)
    if not (0 <= a <= n and 0 <= b <= n):
        raise UnknownFeatureError(f"field {text!r}: slice [{start}:{stop}] out of range for an array of {n}")
    if a < b:
        return np.arange(a, b)
    if a > b:
        return np.concatenate([np.arange(a, n), np.arange(0, b)])
    raise UnknownFeatureError(f"field {text!r}: slice [{start}:{stop}] is empty for an array of {n}")


@dataclass(frozen=True)
class Reduction:
    """How a slice becomes one number: ``how`` of :data:`REDUCTIONS`, ``q`` for ``percentile``, ``limits``,
    ``half_width`` (m) for ``corridor``."""

    how: str
    q: float = 50.0
    limits: str | tuple[float, float] = "auto"  # "auto" | "none" | (lo, hi)
    half_width: float = 0.0

    @classmethod
    def from_dict(cls, name: str, how: object, q: object = None, limits: object = "auto",
                  half_width: object = None) -> Reduction:
        how = str(how)
        if how not in REDUCTIONS:
            raise FeatureSpecError(f"feature {name!r}: unknown reduce {how!r} (use {', '.join(REDUCTIONS)})")
        qv = 50.0
        if how == "percentile":
            try:
                qv = float(q)  # type: ignore[arg-type]
            except (TypeError, ValueError):
                raise FeatureSpecError(f"feature {name!r}: reduce percentile needs 'percentile: 0..100'") from None
            if not 0.0 <= qv <= 100.0:
                raise FeatureSpecError(f"feature {name!r}: percentile {qv} is not in 0..100")
        hw = 0.0
        if how == "corridor":
            if isinstance(half_width, bool) or not isinstance(half_width, (int, float)):
                raise FeatureSpecError(f"feature {name!r}: reduce corridor needs 'half_width: metres > 0', "
                                       f"got {half_width!r}")
            hw = float(half_width)
            if not 0.0 < hw < float("inf"):
                raise FeatureSpecError(f"feature {name!r}: half_width must be a positive number, got {hw}")
        elif half_width is not None:
            raise FeatureSpecError(f"feature {name!r}: half_width is for reduce corridor only")
        lim: str | tuple[float, float]
        if limits in (None, "none", "auto"):
            lim = "none" if limits in (None, "none") else "auto"
        else:
            try:
                lo, hi = (float(v) for v in limits)  # type: ignore[union-attr]
            except (TypeError, ValueError):
                raise FeatureSpecError(f"feature {name!r}: limits must be auto, none or [lo, hi]") from None
            if not lo < hi:
                raise FeatureSpecError(f"feature {name!r}: limits [lo, hi] need lo < hi")
            lim = (lo, hi)
        return cls(how, qv, lim, hw)

    def to_dict(self) -> dict[str, object]:
        d: dict[str, object] = {"reduce": self.how}
        if self.how == "percentile":
            d["percentile"] = self.q
        if self.how == "corridor":
            d["half_width"] = self.half_width
        if self.limits != "auto":
            d["limits"] = self.limits if isinstance(self.limits, str) else list(self.limits)
        return d


def clean_rows(mat: np.ndarray, lo: np.ndarray | None, hi: np.ndarray | None) -> np.ndarray:
    """Special values of whole rows replaced as the module says (float64; NaN stays NaN, to be ignored).

    Elementwise, so cleaning a whole scan once and slicing it after equals slicing first.
    """
    v = np.asarray(mat, dtype=np.float64)
    if lo is None or hi is None:
        return v
    lo_ = np.asarray(lo, dtype=np.float64)[:, None]
    hi_ = np.asarray(hi, dtype=np.float64)[:, None]
    too_close = np.isneginf(v)
    with np.errstate(invalid="ignore"):
        v = np.where(v < lo_, hi_, v)  # below range (0 = no return): nothing there
        v = np.where(too_close, lo_, v)
        return np.where(v > hi_, hi_, v)  # +inf and beyond range count as the range


def reduce_clean(v: np.ndarray, idx: np.ndarray, red: Reduction, empty_value: np.ndarray) -> np.ndarray:
    """One value per row of cleaned ``v[:, idx]``, NaN ignored; ``empty_value`` where all are NaN."""
    v = v[:, idx]
    nan = np.isnan(v)
    empty = nan.all(axis=1) if v.shape[1] else np.ones(len(v), dtype=bool)
    how = red.how
    if how == "min":
        out = np.where(nan, np.inf, v).min(axis=1, initial=np.inf)
    elif how == "max":
        out = np.where(nan, -np.inf, v).max(axis=1, initial=-np.inf)
    elif how == "mean":
        cnt = (~nan).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            # cumsum adds in beam order whatever the number of rows (sum() may pair differently)
            total = np.cumsum(np.where(nan, 0.0, v), axis=1)[:, -1] if v.shape[1] else np.zeros(len(v))
            out = total / cnt
    else:
        q = 50.0 if how == "median" else red.q
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            out = np.nanpercentile(v, q, axis=1) if v.shape[1] else np.full(len(v), np.nan)
    return np.where(empty, empty_value, out)


def corridor_clean(v: np.ndarray, idx: np.ndarray, angle_min: np.ndarray, angle_increment: np.ndarray,
                   half_width: float, hi: np.ndarray | None) -> np.ndarray:
    """The corridor distance (module docstring) per row of cleaned ``v[:, idx]``; per-row beam geometry.

    A beam at bearing a hits the strip when ``r >= 0`` and ``r |sin a| < w`` with ``cos a > 0``, i.e. when
    ``0 <= r < w / |sin a|``: one threshold per beam, computed once per distinct (angle_min, angle_increment)
    (a sensor's geometry rarely changes), so a matrix of scans costs two comparisons and a product per beam.
    """
    geometry = np.stack([np.asarray(angle_min, dtype=np.float64), np.asarray(angle_increment, dtype=np.float64)], 1)
    if len(geometry) and (geometry == geometry[0]).all():
        distinct, which = geometry[:1], None
    else:
        distinct, which = np.unique(geometry, axis=0, return_inverse=True)
    a = distinct[:, :1] + distinct[:, 1:] * idx
    cos = np.cos(a)
    with np.errstate(divide="ignore"):
        reach = np.where(cos > 0, half_width / np.abs(np.sin(a)), 0.0)  # r below it is inside the strip
    if which is None:  # one geometry: the beams behind the robot never hit, leave them out
        ahead = reach[0] > 0
        idx, cos, reach = idx[ahead], cos[:, ahead], reach[:, ahead]
    else:
        which = which.reshape(-1)
        cos, reach = cos[which], reach[which]
    r = v[:, idx]
    clear = np.full(len(v), np.inf) if hi is None else np.asarray(hi, dtype=np.float64)
    # a return inside the strip; NaN and no-return beams (>= clear: hi after cleaning, inf without limits) never
    with np.errstate(invalid="ignore"):
        hit = (r >= 0) & (r < reach) & (r < clear[:, None])
        out = np.min(r * cos, axis=1, where=hit, initial=np.inf)
    return np.minimum(out, clear)


def reduce_rows(
    mat: np.ndarray, idx: np.ndarray, red: Reduction, lo: np.ndarray | None, hi: np.ndarray | None
) -> np.ndarray:
    """One value per row of ``mat[:, idx]`` (float64), special values handled as the module says.

    ``lo``/``hi`` are per-row range limits (None: no limits). Not for ``corridor``, which needs the geometry
    (:func:`corridor_clean`).
    """
    empty_value = np.asarray(hi, dtype=np.float64) if lo is not None and hi is not None else np.full(len(mat), np.nan)
    return reduce_clean(clean_rows(mat, lo, hi), idx, red, empty_value)


__all__ = ["ANGLE_FIELDS", "REDUCTIONS", "Reduction", "clean_rows", "corridor_clean", "reduce_clean", "reduce_rows",
           "slice_indices"]

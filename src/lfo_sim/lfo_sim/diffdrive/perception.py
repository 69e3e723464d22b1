"""What a demonstrator receives (a LaserScan-like :class:`Scan`, an :class:`Odometry`), and readings of a scan.

Why the scan carries its own geometry (``angle_min``, ``angle_increment``, ranges limits) as a
``sensor_msgs/LaserScan`` does: a demonstrator node builds the same :class:`Observation` from the messages it
receives, with no knowledge of the simulator's configuration, and decides exactly as the pure core does.

Readings of 0.0 are invalid (dropout or closer than ``range_min``, see :mod:`lfo_sim.diffdrive.lidar`) and are
ignored by every reading below; ``inf`` (no return) counts as very far.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np


@dataclass(frozen=True, eq=False)
class Scan:
    """One published scan: ranges (float32) and the LaserScan fields needed to read them; ``time`` in seconds."""

    ranges: np.ndarray
    angle_min: float = 0.0
    angle_increment: float = 2.0 * math.pi / 360
    range_min: float = 0.12
    range_max: float = 3.5
    time: float = 0.0


@dataclass(frozen=True)
class Odometry:
    """One odometry reading: pose (x, y, heading) in the room frame and twist (v, w) in the robot frame."""

    pose: tuple[float, float, float]
    twist: tuple[float, float]
    time: float = 0.0


@dataclass(frozen=True, eq=False)
class Observation:
    """What a demonstrator decides on at a command tick: the latest scan and odometry, and the time now."""

    scan: Scan
    odom: Odometry
    time: float = 0.0


def _f32(v: float) -> float:
    return float(np.float32(v))


def as_received(scan: Scan, odom: Odometry) -> tuple[Scan, Odometry]:
    """The scan and odometry exactly as a node receives them from ``sensor_msgs/LaserScan`` and
    ``nav_msgs/Odometry``: the scan's geometry fields are float32 there, the heading travels as a quaternion.

    Why: a demonstrator node decides on what it received; the pure core decides on this, so both decide on
    bit-identical numbers and a DDS run equals the core run decision for decision.
    """
    s = Scan(scan.ranges, _f32(scan.angle_min), _f32(scan.angle_increment), _f32(scan.range_min),
             _f32(scan.range_max), scan.time)
    th = odom.pose[2]
    heading = 2.0 * math.atan2(math.sin(th / 2.0), math.cos(th / 2.0))  # = lfo_msgs_py.codecs round trip
    return s, Odometry((odom.pose[0], odom.pose[1], heading), odom.twist, odom.time)


@lru_cache(maxsize=16)
def _trig(n: int, angle_min: float, increment: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    ang = angle_min + np.arange(n) * increment
    deg = np.degrees(np.arctan2(np.sin(ang), np.cos(ang)))  # in (-180, 180]
    for a in (np.cos(ang), np.sin(ang), deg):
        a.setflags(write=False)
    return np.cos(ang), np.sin(ang), deg


def _valid(scan: Scan) -> tuple[np.ndarray, np.ndarray]:
    r = np.asarray(scan.ranges, dtype=np.float64)
    return r, r >= scan.range_min  # 0.0 (invalid) and NaN fail; inf passes


def front_distance(scan: Scan, half_width: float) -> float:
    """Distance ahead to the nearest return inside the corridor ``|y| < half_width`` swept by driving straight.

    ``inf`` when the corridor is clear to ``range_max``. Why a corridor and not a sector: it is what the body
    will actually hit, whatever the range (a sector is too narrow near and too wide far).
    """
    r, ok = _valid(scan)
    c, s, _ = _trig(len(r), float(scan.angle_min), float(scan.angle_increment))
    fin = ok & np.isfinite(r)
    with np.errstate(invalid="ignore"):
        x, y = r * c, r * s
    hit = fin & (x > 0) & (np.abs(y) < half_width)
    return float(x[hit].min()) if hit.any() else math.inf


def free_bearings(scan: Scan, half_width: float, distance: float) -> np.ndarray:
    """The beam bearings (degrees, in (-180, 180]) along which the corridor ``|y| < half_width`` is free of
    returns closer than ``distance``: the headings the robot could drive off in after turning in place.
    """
    r, ok = _valid(scan)
    c, s, deg = _trig(len(r), float(scan.angle_min), float(scan.angle_increment))
    fin = ok & np.isfinite(r)
    x, y = r[fin] * c[fin], r[fin] * s[fin]  # the returns, robot frame
    # Row j: the returns in the frame of beam j (x' along the beam).
    xr = np.outer(c, x) + np.outer(s, y)
    yr = -np.outer(s, x) + np.outer(c, y)
    blocked = ((xr > 0) & (xr < distance) & (np.abs(yr) < half_width)).any(axis=1)
    return deg[~blocked]


def _sector(scan: Scan, lo_deg: float, hi_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    r, ok = _valid(scan)
    _, _, deg = _trig(len(r), float(scan.angle_min), float(scan.angle_increment))
    return r, ok, (deg >= lo_deg) & (deg <= hi_deg)


def sector_min(scan: Scan, lo_deg: float, hi_deg: float) -> float:
    """Nearest valid return with bearing in ``[lo_deg, hi_deg]`` (degrees, robot frame, in (-180, 180]).

    0.0 when every reading of the sector is invalid (the body is against something there, or all dropped out).
    """
    r, ok, sel = _sector(scan, lo_deg, hi_deg)
    m = ok & sel
    return float(r[m].min()) if m.any() else 0.0


def sector_openness(scan: Scan, lo_deg: float, hi_deg: float) -> float:
    """Mean valid range in the sector, ``inf`` counted as ``range_max``: how open that side is (0.0 if none)."""
    r, ok, sel = _sector(scan, lo_deg, hi_deg)
    m = ok & sel
    return float(np.minimum(r[m], scan.range_max).mean()) if m.any() else 0.0

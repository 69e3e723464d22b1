"""A 360-beam 2-D lidar (LDS-01-like): exact vectorised ray casting against room segments, then seeded noise.

Why one numpy expression over (beams x segments): a scan is 360 rays against a few tens of segments; solving all
ray/segment intersections at once costs tens of microseconds, so the pure core simulates far faster than real
time without a compiled extension.

What a reading means (``sensor_msgs/LaserScan`` conventions, REP 117 where the LDS-01 allows):

* a finite value in ``[range_min, range_max]``: a return at that range (true range + Gaussian noise);
* ``inf``: no return within ``range_max`` (the true range is beyond it, or the noisy one is);
* ``0.0``: an invalid reading, as the LDS-01 driver reports it: a **dropout** (probability ``dropout_prob`` per
  beam and scan, independent) or a return closer than ``range_min``. Consumers must treat 0 as "unknown".

The scan is taken instantaneously at the tick's pose (a real LDS sweeps during 0.2 s; at 0.22 m/s that skew is
under 5 cm and is ignored). Beam ``i`` points at ``angle_min + i * angle_increment`` in the robot frame
(counter-clockwise from the heading).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class LidarConfig:
    """Scan geometry and noise; the defaults are the brief's TurtleBot3 LDS-01 figures."""

    beams: int = 360
    angle_min: float = 0.0
    range_min: float = 0.12
    range_max: float = 3.5
    noise_std: float = 0.01
    dropout_prob: float = 0.01

    def __post_init__(self) -> None:
        if not (isinstance(self.beams, int) and self.beams >= 1):
            raise ValueError(f"lidar beams must be a positive integer, got {self.beams!r}")
        if not (0 <= self.range_min < self.range_max < math.inf):
            raise ValueError(f"lidar needs 0 <= range_min < range_max < inf, got {self.range_min}, {self.range_max}")
        if not (self.noise_std >= 0 and math.isfinite(self.noise_std)):
            raise ValueError(f"lidar noise_std must be >= 0, got {self.noise_std}")
        if not (0 <= self.dropout_prob <= 1):
            raise ValueError(f"lidar dropout_prob must be in [0, 1], got {self.dropout_prob}")

    @property
    def angle_increment(self) -> float:
        return 2.0 * math.pi / self.beams

    @property
    def angle_max(self) -> float:
        """The angle of the last beam (LaserScan ``angle_max``)."""
        return self.angle_min + (self.beams - 1) * self.angle_increment

    @property
    def angles(self) -> np.ndarray:
        """Beam angles in the robot frame, (beams,)."""
        return self.angle_min + np.arange(self.beams) * self.angle_increment


class Lidar:
    """Ray caster for one room's segments (:meth:`true_ranges`) plus the sensor model (:meth:`measure`)."""

    def __init__(self, segments: np.ndarray, config: LidarConfig | None = None):
        self.config = config or LidarConfig()
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self._a = seg[:, 0:2].copy()
        self._e = seg[:, 2:4] - seg[:, 0:2]
        self._angles = self.config.angles

    def true_ranges(self, pose: tuple[float, float, float]) -> np.ndarray:
        """Distance along each beam to the first segment (``inf`` when none), float64 (beams,), noise-free."""
        x, y, th = pose
        ang = self._angles + th
        dx, dy = np.cos(ang)[:, None], np.sin(ang)[:, None]  # (B, 1)
        ex, ey = self._e[:, 0], self._e[:, 1]  # (S,)
        apx, apy = self._a[:, 0] - x, self._a[:, 1] - y  # (S,)
        denom = dx * ey - dy * ex  # (B, S): cross(d, e)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / denom
            t = (apx * ey - apy * ex) * inv  # distance along the ray
            u = (apx * dy - apy * dx) * inv  # position along the segment
        ok = (t > 1e-12) & (u >= -1e-9) & (u <= 1.0 + 1e-9)
        return np.where(ok, t, np.inf).min(axis=1)

    def measure(self, true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Published ranges (float32) from true ranges; always draws ``2 * beams`` numbers from ``rng``.

        Drawing the same amount whatever the noise settings keeps every later draw aligned, so changing the
        noise level changes only the readings.
        """
        c = self.config
        noise = rng.standard_normal(true.shape[0]) * c.noise_std
        drop = rng.random(true.shape[0]) < c.dropout_prob
        with np.errstate(invalid="ignore"):
            r = true + noise
        out = np.where(r > c.range_max, np.inf, r)
        out = np.where(~np.isfinite(true), np.inf, out)
        out = np.where((out < c.range_min) | drop, 0.0, out)
        return out.astype(np.float32)

    def scan(self, pose: tuple[float, float, float], rng: np.random.Generator) -> np.ndarray:
        """One published scan at ``pose``."""
        return self.measure(self.true_ranges(pose), rng)

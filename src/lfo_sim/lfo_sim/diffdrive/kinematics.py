"""Unicycle kinematics of a differential-drive robot, and motion stopped at contact.

Why exact arc integration: a constant (v, w) over a tick moves a unicycle along a circular arc, so integrating
the arc in closed form makes the pose independent of how finely time is sliced (a full turn at constant command
comes back to its start exactly) and the DDS simulator reproduces the pure core bit for bit.

Collisions: the robot is a disc. A tick whose motion would bring the disc closer to an obstacle than its radius
is cut at contact (the largest free fraction of the arc, found by bisection) and counted as a bump; rotation in
place never collides. A tick is only checked when it could collide at all (the start clearance minus the radius
is less than the arc length), so free driving costs one distance query per tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lfo_sim.diffdrive.geometry import clearance

Pose = tuple[float, float, float]


@dataclass(frozen=True)
class RobotConfig:
    """The robot body and its velocity limits (defaults: TurtleBot3 Burger)."""

    radius: float = 0.105
    max_linear: float = 0.22
    max_angular: float = 2.84

    def __post_init__(self) -> None:
        for k in ("radius", "max_linear", "max_angular"):
            v = getattr(self, k)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"robot {k} must be a positive number, got {v!r}")

    def clip(self, v: float, w: float) -> tuple[float, float]:
        """The command the base executes: each component saturated at its limit (non-finite -> 0)."""
        v = float(v) if math.isfinite(v) else 0.0
        w = float(w) if math.isfinite(w) else 0.0
        return (min(max(v, -self.max_linear), self.max_linear), min(max(w, -self.max_angular), self.max_angular))


def wrap(a: float) -> float:
    """Angle wrapped to (-pi, pi]."""
    r = math.atan2(math.sin(a), math.cos(a))
    return math.pi if r == -math.pi else r


def integrate(pose: Pose, v: float, w: float, dt: float) -> Pose:
    """The pose after moving with constant (v, w) for ``dt`` seconds (exact unicycle arc)."""
    x, y, th = pose
    dth = w * dt
    if abs(dth) < 1e-9:
        # Straight (second-order term keeps it smooth as w -> 0).
        c, s = math.cos(th + 0.5 * dth), math.sin(th + 0.5 * dth)
        return x + v * dt * c, y + v * dt * s, wrap(th + dth)
    r = v / w
    return (x + r * (math.sin(th + dth) - math.sin(th)), y - r * (math.cos(th + dth) - math.cos(th)),
            wrap(th + dth))


@dataclass(frozen=True)
class Motion:
    """The outcome of one tick: the new pose, the average velocity achieved over it, whether it bumped."""

    pose: Pose
    v: float
    w: float
    bumped: bool
    fraction: float  # of the arc actually travelled (1.0 when free)


def move(pose: Pose, v: float, w: float, dt: float, segments: np.ndarray, radius: float,
         iterations: int = 30) -> Motion:
    """Move the disc along the arc of (v, w) for ``dt``, stopping at contact (module docstring).

    ``pose`` must be free (clearance >= radius); the result is free too. On a bump the whole motion stops at
    contact (heading included), and the velocities reported are the tick's averages (command x fraction).
    """
    length = abs(v) * dt
    if length == 0.0:
        return Motion(integrate(pose, 0.0, w, dt), 0.0, w, False, 1.0)
    c0 = clearance((pose[0], pose[1]), segments)
    if c0 - radius > length:
        return Motion(integrate(pose, v, w, dt), v, w, False, 1.0)
    # Near an obstacle: sample the arc (steps << radius, so no obstacle fits between samples), then bisect.
    n = max(2, int(math.ceil(length / (0.25 * radius))) + 1)
    fr = np.linspace(0.0, 1.0, n)[1:]
    pts = np.array([integrate(pose, v, w, dt * f)[:2] for f in fr])
    hit = np.flatnonzero(clearance(pts, segments) < radius)
    if hit.size == 0:
        return Motion(integrate(pose, v, w, dt), v, w, False, 1.0)
    lo = 0.0 if hit[0] == 0 else float(fr[hit[0] - 1])
    hi = float(fr[hit[0]])
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        p = integrate(pose, v, w, dt * mid)
        if clearance((p[0], p[1]), segments) < radius:
            hi = mid
        else:
            lo = mid
    return Motion(integrate(pose, v, w, dt * lo), v * lo, w * lo, True, lo)

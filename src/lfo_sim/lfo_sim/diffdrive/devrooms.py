"""Development rooms: seeded random robot-world rooms, for choosing configurations without the test rooms.

Why: a configuration for the robot world chosen on the five built-in rooms would be chosen on the rooms its
table is reported on. Development rooms come from the same family (3-6 m rectangles at 0.1 m, a border wall,
up to two box obstacles inside a rectangular patrol loop of four waypoints, the start near the lower-left
waypoint), are never one of the built-in rooms, and every draw is reproducible from its seed. Each is a
valid :class:`~lfo_sim.diffdrive.rooms.RoomSpec` (the robot fits at the start and the waypoints, and every
patrol leg is clear), and :func:`write_room` saves it as a room file that the simulator's ``room`` parameter
and ``lfo dataset record --maps`` take as a path.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from lfo_sim.diffdrive.rooms import RoomError, RoomSpec, format_room

RESOLUTION = 0.1
_SIDE = (30, 61)  # interior + border, cells: 3.0-6.0 m
_MARGIN = 5  # cells between the border and the patrol loop


def development_room(seed: int, attempts: int = 500) -> RoomSpec:
    """One random room (see the module docstring); RuntimeError if no draw of ``attempts`` is valid."""
    rng = np.random.default_rng([int(seed), 31])
    for _ in range(attempts):
        nx, ny = (int(v) for v in rng.integers(*_SIDE, size=2))
        occ = np.zeros((nx, ny), dtype=bool)
        occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
        x1 = _MARGIN + int(rng.integers(0, 4))
        y1 = _MARGIN + int(rng.integers(0, 4))
        x2 = nx - 1 - _MARGIN - int(rng.integers(0, 4))
        y2 = ny - 1 - _MARGIN - int(rng.integers(0, 4))
        if x2 - x1 < 10 or y2 - y1 < 10:
            continue
        for _box in range(int(rng.integers(0, 3))):  # boxes inside the loop (as the built-ins' pillars)
            w, h = (int(v) for v in rng.integers(3, 9, size=2))
            lo_x, hi_x, lo_y, hi_y = x1 + 3, x2 - 3 - w, y1 + 3, y2 - 3 - h
            if hi_x <= lo_x or hi_y <= lo_y:
                continue
            bx, by = int(rng.integers(lo_x, hi_x)), int(rng.integers(lo_y, hi_y))
            occ[bx:bx + w, by:by + h] = True
        waypoints = ((x1, y1), (x2, y1), (x2, y2), (x1, y2))  # counter-clockwise from the lower left
        start = (x1 - 1, y1 - 1)
        try:
            return RoomSpec(f"dev-{seed}", RESOLUTION, occ, start, float(rng.integers(0, 4)) * 90.0, waypoints,
                            description="development room (seeded; never a test room)")
        except RoomError:
            continue
    raise RuntimeError(f"no valid development room for seed {seed} in {attempts} draws")


def development_rooms(n: int, seed: int = 0) -> list[RoomSpec]:
    """``n`` development rooms, reproducible from ``seed``."""
    return [development_room(int(seed) * 1000 + k) for k in range(int(n))]


def write_room(spec: RoomSpec, directory: str | os.PathLike) -> Path:
    """Save a room as ``<directory>/<name>.txt`` (the room file format); returns the path."""
    path = Path(directory) / f"{spec.name}.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(format_room(spec))
    return path

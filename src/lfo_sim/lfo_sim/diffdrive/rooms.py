"""Rooms of the differential-drive world: the :class:`RoomSpec` value, its text format, and where rooms are found.

Why an ASCII occupancy grid at a stated resolution (as the vacuum maps, see ``lfo_sim/maps.py``): a room is
drawn and edited by hand, diffs in git, and travels verbatim inside a recording, so a bag says exactly which room
produced it. The format (also in ``diffdrive/README.md``)::

    name: box-3x3
    resolution: 0.1
    heading: 90
    description: a 3 m x 3 m room with one pillar
    ################################
    #..............................#
    #....2..................3......#
    ...
    #..S...........................#
    ################################

* Header: ``key: value`` lines (``name``, ``resolution`` in metres per cell (required), ``heading`` the start
  heading in degrees counter-clockwise from +x (default 0), ``credit``, ``description``); lines starting with
  ``;`` and blank lines are ignored; unknown keys are an error.
* Grid: top row first, every row the same length, the border drawn with ``#``. ``#`` occupied, ``.`` free,
  ``S`` the robot's start (its centre at the cell's centre), ``1`` .. ``9`` patrol waypoints (cell centres),
  visited in ascending order and then from ``1`` again; they must be numbered 1..n without gaps.

Frame (REP 103): x right, y up, in metres; the origin is the lower-left corner of the drawn grid (border
included), so the character in grid column c (0-based) of the row r from the bottom covers
``[c*res, (c+1)*res] x [r*res, (r+1)*res]``.

Checks at load (a room that passes works with every demonstrator): the start and every waypoint leave the robot
disc (radius :data:`ROBOT_RADIUS`) clear of obstacles, and each patrol leg (start -> 1 -> 2 -> ... -> n -> 1) is
a straight line with at least :data:`LEG_MARGIN` of extra clearance, so ``patrol`` needs no path planner.

Lookup (:func:`load_room`): a path to a file; else a name, searched first in the directories of ``LFO_ROOM_PATH``
(``os.pathsep``-separated, in order; a file there may override a built-in name), then among the built-in rooms
in ``diffdrive/rooms/``.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lfo_sim.catalog import Catalog
from lfo_sim.diffdrive.geometry import clearance, grid_segments, path_clearance
from lfo_sim.maps import MapError

#: Environment variable listing extra room directories.
ROOM_PATH_ENV = "LFO_ROOM_PATH"
#: Directory of the built-in rooms (package data).
BUILTIN_DIR = Path(__file__).resolve().parent / "rooms"
ROOM_SUFFIX = ".txt"
_CATALOG = Catalog(ROOM_PATH_ENV, BUILTIN_DIR, ROOM_SUFFIX)
#: Radius of the robot disc the room is checked against (TurtleBot3 Burger footprint).
ROBOT_RADIUS = 0.105
#: Extra clearance along patrol legs (room for heading wobble of a discrete-action controller).
LEG_MARGIN = 0.05

OCCUPIED = "#"
FREE = "."
START = "S"
WAYPOINTS = "123456789"
LEGEND = {OCCUPIED: "occupied", FREE: "free", START: "start", **{d: f"waypoint {d}" for d in WAYPOINTS}}
HEADER_KEYS = ("name", "resolution", "heading", "credit", "description")
_HEADER_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:\s?(.*)$")


class RoomError(MapError):
    """A room that cannot be loaded; the message starts with ``file:line:column:`` when the place is known."""


@dataclass(frozen=True, eq=False)
class RoomSpec:
    """An immutable room (frame in the module docstring).

    ``occupied[i, j]`` is the cell of column i, row j from the bottom (border included); ``start_cell`` and
    ``waypoint_cells`` are grid cells, ``start`` = (x, y, heading) and ``waypoints`` their metric form.
    ``segments`` (S, 4) are the obstacle boundaries used for ray casting and collisions.
    """

    name: str
    resolution: float
    occupied: np.ndarray
    start_cell: tuple[int, int]
    heading_deg: float = 0.0
    waypoint_cells: tuple[tuple[int, int], ...] = ()
    source: str = ""
    credit: str = ""
    description: str = ""
    segments: np.ndarray = field(init=False, repr=False, default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        occ = np.array(self.occupied, dtype=bool, copy=True)
        occ.setflags(write=False)
        object.__setattr__(self, "occupied", occ)
        object.__setattr__(self, "resolution", float(self.resolution))
        object.__setattr__(self, "heading_deg", float(self.heading_deg))
        object.__setattr__(self, "start_cell", (int(self.start_cell[0]), int(self.start_cell[1])))
        object.__setattr__(self, "waypoint_cells", tuple((int(x), int(y)) for x, y in self.waypoint_cells))
        if not (self.resolution > 0 and math.isfinite(self.resolution)):
            raise RoomError(f"room {self.name!r}: resolution must be a positive number of metres, got "
                            f"{self.resolution}")
        if not math.isfinite(self.heading_deg):
            raise RoomError(f"room {self.name!r}: heading must be a finite number of degrees")
        nx, ny = occ.shape
        if nx < 3 or ny < 3:
            raise RoomError(f"room {self.name!r}: grid is {nx}x{ny}; with its border it needs at least 3x3")
        if not (occ[0, :].all() and occ[-1, :].all() and occ[:, 0].all() and occ[:, -1].all()):
            raise RoomError(f"room {self.name!r}: the border of the grid must be occupied (a closed room)")
        object.__setattr__(self, "segments", grid_segments(occ, self.resolution))
        for label, cell in [("start", self.start_cell)] + [(f"waypoint {k + 1}", c)
                                                           for k, c in enumerate(self.waypoint_cells)]:
            i, j = cell
            if not (0 <= i < nx and 0 <= j < ny) or occ[i, j]:
                raise RoomError(f"room {self.name!r}: {label} {cell} is not a free cell")
            c = clearance(self.cell_centre(cell), self.segments)
            if c < ROBOT_RADIUS:
                raise RoomError(f"room {self.name!r}: {label} at {self.cell_centre(cell)} is {c:.3f} m from an "
                                f"obstacle; the robot (radius {ROBOT_RADIUS} m) does not fit")
        legs = [self.start_cell, *self.waypoint_cells, *self.waypoint_cells[:1]]
        names = ["start"] + [f"waypoint {k + 1}" for k in range(len(self.waypoint_cells))] + ["waypoint 1"]
        for k in range(len(legs) - 1):
            if legs[k] == legs[k + 1]:
                continue
            c = path_clearance(self.cell_centre(legs[k]), self.cell_centre(legs[k + 1]), self.segments)
            if c < ROBOT_RADIUS + LEG_MARGIN:
                raise RoomError(f"room {self.name!r}: the straight patrol leg {names[k]} -> {names[k + 1]} passes "
                                f"{c:.3f} m from an obstacle (needs {ROBOT_RADIUS + LEG_MARGIN:.3f} m)")

    @property
    def shape(self) -> tuple[int, int]:
        """(columns, rows) of the grid, border included."""
        return self.occupied.shape  # type: ignore[return-value]

    @property
    def size_m(self) -> tuple[float, float]:
        """Width and height of the drawn grid in metres (border included)."""
        nx, ny = self.shape
        return nx * self.resolution, ny * self.resolution

    def cell_centre(self, cell: tuple[int, int]) -> tuple[float, float]:
        return ((cell[0] + 0.5) * self.resolution, (cell[1] + 0.5) * self.resolution)

    @property
    def start(self) -> tuple[float, float, float]:
        """The start pose (x, y, heading in radians, wrapped to (-pi, pi])."""
        x, y = self.cell_centre(self.start_cell)
        return x, y, wrap_angle(math.radians(self.heading_deg))

    @property
    def waypoints(self) -> tuple[tuple[float, float], ...]:
        return tuple(self.cell_centre(c) for c in self.waypoint_cells)

    def _key(self) -> tuple:
        return (self.name, self.resolution, self.occupied.shape, self.occupied.tobytes(), self.start_cell,
                self.heading_deg, self.waypoint_cells, self.credit, self.description)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, RoomSpec):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


def wrap_angle(a: float) -> float:
    """``a`` wrapped to (-pi, pi]."""
    w = math.atan2(math.sin(a), math.cos(a))
    return math.pi if w == -math.pi else w


# --- text format -------------------------------------------------------------------------------------------
def _number(header: dict[str, tuple[str, int]], key: str, where: str, default: float | None) -> float:
    if key not in header:
        if default is None:
            raise RoomError(f"missing header '{key}: <number>'", where, 1, 1)
        return default
    text, ln = header[key]
    try:
        value = float(text)
    except ValueError:
        raise RoomError(f"{key} must be a number, got {text!r}", where, ln, 1) from None
    if not math.isfinite(value):
        raise RoomError(f"{key} must be finite, got {text!r}", where, ln, 1)
    return value


def parse_room(text: str, name: str, source: str = "") -> RoomSpec:
    """Parse the text format (module docstring); ``source`` names the file in error messages and the spec."""
    where = source or f"<room {name}>"
    header: dict[str, tuple[str, int]] = {}
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        raw = lines[i].strip()
        if not raw or raw.startswith(";"):
            i += 1
            continue
        m = _HEADER_RE.match(raw)
        if m is None:
            break
        key = m.group(1).lower()
        if key not in HEADER_KEYS:
            raise RoomError(f"unknown header key {key!r} (known: {', '.join(HEADER_KEYS)})", where, i + 1, 1)
        if key in header:
            raise RoomError(f"header key {key!r} given twice", where, i + 1, 1)
        header[key] = (m.group(2).strip(), i + 1)
        i += 1
    grid: list[tuple[int, str]] = []
    for j in range(i, len(lines)):
        row = lines[j].rstrip()
        if row:
            grid.append((j + 1, row))
        elif grid and any(lines[k].strip() for k in range(j, len(lines))):
            raise RoomError("blank line inside the grid", where, j + 1, 1)
    if not grid:
        raise RoomError("no grid found after the header", where, len(lines) or None)
    resolution = _number(header, "resolution", where, None)
    if resolution <= 0:
        raise RoomError(f"resolution must be > 0 metres per cell, got {resolution}", where, header["resolution"][1], 1)
    heading = _number(header, "heading", where, 0.0)

    ncols, nrows = len(grid[0][1]), len(grid)
    occ = np.zeros((ncols, nrows), dtype=bool)
    start: tuple[int, int] | None = None
    marks: dict[int, tuple[int, int, int, int]] = {}  # waypoint number -> (i, j, line, col)
    for r, (ln, row) in enumerate(grid):
        if len(row) != ncols:
            raise RoomError(f"ragged rows: this row has {len(row)} columns, the first row has {ncols}", where, ln,
                            min(len(row), ncols) + 1)
        jy = nrows - 1 - r
        for c, ch in enumerate(row):
            if ch not in LEGEND:
                raise RoomError(f"unknown character {ch!r} (legend: '{OCCUPIED}' occupied, '{FREE}' free, "
                                f"'{START}' start, '1'..'9' waypoints)", where, ln, c + 1)
            edge = r in (0, nrows - 1) or c in (0, ncols - 1)
            if edge and ch != OCCUPIED:
                raise RoomError(f"missing border: expected '{OCCUPIED}' on the edge of the grid, found {ch!r}",
                                where, ln, c + 1)
            if ch == OCCUPIED:
                occ[c, jy] = True
            elif ch == START:
                if start is not None:
                    raise RoomError(f"a second start '{START}' (one only)", where, ln, c + 1)
                start = (c, jy)
            elif ch in WAYPOINTS:
                k = int(ch)
                if k in marks:
                    raise RoomError(f"waypoint {k} drawn twice", where, ln, c + 1)
                marks[k] = (c, jy, ln, c + 1)
    if ncols < 3 or nrows < 3:
        raise RoomError(f"grid is {ncols}x{nrows}; with its border it needs at least 3x3", where, grid[0][0], 1)
    if start is None:
        raise RoomError(f"no start: mark the robot's start cell with '{START}'", where, grid[0][0], 1)
    for k in range(1, len(marks) + 1):
        if k not in marks:
            raise RoomError(f"waypoints must be numbered 1..{len(marks)} without gaps; {k} is missing", where,
                            grid[0][0], 1)
    return RoomSpec(name=name, resolution=resolution, occupied=occ, start_cell=start, heading_deg=heading,
                    waypoint_cells=tuple(marks[k][:2] for k in sorted(marks)), source=source,
                    credit=header.get("credit", ("", 0))[0], description=header.get("description", ("", 0))[0])


def format_room(spec: RoomSpec) -> str:
    """The text of a room; ``parse_room(format_room(s), s.name) == s``."""
    out = [f"name: {spec.name}", f"resolution: {spec.resolution:g}", f"heading: {spec.heading_deg:g}"]
    if spec.credit:
        out.append(f"credit: {spec.credit}")
    if spec.description:
        out.append(f"description: {spec.description}")
    marks = {spec.start_cell: START, **{c: WAYPOINTS[k] for k, c in enumerate(spec.waypoint_cells)}}
    nx, ny = spec.shape
    for j in range(ny - 1, -1, -1):
        out.append("".join(OCCUPIED if spec.occupied[i, j] else marks.get((i, j), FREE) for i in range(nx)))
    return "\n".join(out) + "\n"


# --- lookup ------------------------------------------------------------------------------------------------
def room_names() -> list[str]:
    """Names :func:`load_room` accepts: the built-ins plus every ``*.txt`` in ``LFO_ROOM_PATH``, naturally sorted."""
    return _CATALOG.names()


def builtin_room_names() -> list[str]:
    """The rooms shipped with lfo_sim, naturally sorted."""
    return _CATALOG.builtin_names()


def read_room_file(path: str | os.PathLike) -> RoomSpec:
    """Load one room file; its name is the file stem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise RoomError(f"cannot read room file: {getattr(exc, 'strerror', None) or exc}", str(p)) from None
    return parse_room(text, _CATALOG.name_of(p), str(p))


def load_room(name_or_path: str | os.PathLike) -> RoomSpec:
    """A room by name (LFO_ROOM_PATH, then built-in) or by file path; unknown names list the valid ones."""
    if isinstance(name_or_path, os.PathLike) or os.path.isfile(str(name_or_path)):
        return read_room_file(name_or_path)
    name = str(name_or_path)
    found = _CATALOG.index().get(name)
    if found is not None:
        return read_room_file(found)
    if _CATALOG.looks_like_path(name):
        raise RoomError(f"no such room file: {name}")
    extra = _CATALOG.searched()
    raise RoomError(f"unknown room {name!r}{extra}; valid names: {', '.join(room_names())}")

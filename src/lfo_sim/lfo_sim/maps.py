"""Vacuum-world maps: the :class:`MapSpec` value, its ASCII file format, and where map files are found.

Why a text format of our own: a map must be readable and editable by hand, diffable in git, and carried
verbatim inside a recording (the ``/lfo/episode`` JSON has a ``map_text`` field), so that a bag says exactly
which world produced it. The format (also in ``maps/README.md``)::

    name: 8x8
    vacuum_size: 1
    credit: converted from the LfODSRepository VacuumCleaner maps, GPL-3.0, by S. Ontañón
    ##########
    #V.......#
    #........#
    ...
    ##########

* Header: ``key: value`` lines (keys ``name``, ``vacuum_size``, ``credit``, ``description``); lines starting
  with ``;`` and blank lines are ignored. All keys are optional; ``vacuum_size`` is checked if given.
* Grid: the rest of the file, top row first, every row the same length, border drawn (all ``#``).
  ``#`` wall/obstacle, ``.`` free, ``*`` dirt, ``V`` the vacuum at start (every cell it covers: a
  ``vacuum_size`` x ``vacuum_size`` square). Dirt under the start square is not representable: it would be
  cleaned before the first perception.

Coordinates (REP 103): x grows to the right, y grows UP, so the first grid row is the highest y. Cell (0, 0) is
the lower-left *interior* cell; the border lies outside ``0..width-1`` x ``0..height-1``. A vacuum position
is the (x, y) of the lower-left cell it covers.

Lookup (:func:`load_map`): a path to a file; else a name, searched first in the directories of the
``LFO_MAP_PATH`` environment variable (``os.pathsep``-separated, in order: drop ``mymap.txt`` into one of them
and ``load_map("mymap")`` finds it; a file there may also override a built-in name), then among the built-in
maps shipped in ``lfo_sim/maps/``.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lfo_sim.catalog import Catalog

#: Environment variable listing extra map directories.
MAP_PATH_ENV = "LFO_MAP_PATH"
#: Directory of the built-in maps (shipped as package data).
BUILTIN_DIR = Path(__file__).resolve().parent / "maps"
MAP_SUFFIX = ".txt"
_CATALOG = Catalog(MAP_PATH_ENV, BUILTIN_DIR, MAP_SUFFIX)

WALL = "#"
FREE = "."
DIRT = "*"
VACUUM = "V"
LEGEND = {WALL: "wall/obstacle", FREE: "free", DIRT: "dirt", VACUUM: "vacuum start"}
HEADER_KEYS = ("name", "vacuum_size", "credit", "description")
_HEADER_RE = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)\s*:\s?(.*)$")


class MapError(ValueError):
    """A map that cannot be loaded; the message starts with ``file:line:column:`` when the place is known."""

    def __init__(self, message: str, source: str = "", line: int | None = None, col: int | None = None):
        where = source or ""
        if line is not None:
            where = f"{where}:{line}" if where else f"line {line}"
            if col is not None:
                where += f":{col}"
        super().__init__(f"{where}: {message}" if where else message)
        self.source, self.line, self.col = source, line, col


@dataclass(frozen=True, eq=False)
class MapSpec:
    """An immutable vacuum-world map (see the module docstring for the coordinate frame).

    ``obstacle[x, y]`` is True for interior obstacle cells (the border wall is implicit, outside the array);
    ``dirt`` holds the dirt cells at start; ``start`` the vacuum's lower-left cell. ``source`` is the file the
    map was read from ("" if built in memory); ``credit`` and ``description`` are free text from the header.
    Equality and hashing ignore ``source`` (the same map read from two places is the same map).
    """

    name: str
    width: int
    height: int
    obstacle: np.ndarray
    dirt: frozenset
    start: tuple[int, int]
    vacuum_size: int = 1
    source: str = ""
    credit: str = ""
    description: str = ""

    def __post_init__(self) -> None:
        obst = np.array(self.obstacle, dtype=bool, copy=True)
        if obst.shape != (self.width, self.height):
            raise MapError(f"map {self.name!r}: obstacle shape {obst.shape} != (width, height) "
                           f"({self.width}, {self.height})")
        if self.width < 1 or self.height < 1:
            raise MapError(f"map {self.name!r}: empty interior {self.width}x{self.height}")
        obst.setflags(write=False)
        object.__setattr__(self, "obstacle", obst)
        object.__setattr__(self, "dirt", frozenset((int(x), int(y)) for x, y in self.dirt))
        object.__setattr__(self, "start", (int(self.start[0]), int(self.start[1])))
        s = int(self.vacuum_size)
        object.__setattr__(self, "vacuum_size", s)
        if s < 1:
            raise MapError(f"map {self.name!r}: vacuum_size must be >= 1, got {s}")
        for x, y in self.dirt:
            if not (0 <= x < self.width and 0 <= y < self.height):
                raise MapError(f"map {self.name!r}: dirt {(x, y)} outside the {self.width}x{self.height} interior")
            if obst[x, y]:
                raise MapError(f"map {self.name!r}: dirt {(x, y)} lies on an obstacle")
        cells = self.cells_at(self.start)
        for x, y in cells:
            if not (0 <= x < self.width and 0 <= y < self.height):
                raise MapError(f"map {self.name!r}: vacuum at {self.start} (size {s}) leaves the interior")
            if obst[x, y]:
                raise MapError(f"map {self.name!r}: vacuum at {self.start} overlaps the obstacle at {(x, y)}")
        under = self.dirt.intersection(cells)
        if under:
            raise MapError(f"map {self.name!r}: dirt {sorted(under)} lies under the vacuum's start square")

    def cells_at(self, pos: tuple[int, int]) -> list[tuple[int, int]]:
        """The cells the vacuum covers when its lower-left cell is ``pos``."""
        x0, y0 = pos
        s = self.vacuum_size
        return [(x0 + i, y0 + j) for j in range(s) for i in range(s)]

    def _key(self) -> tuple:
        return (self.name, self.width, self.height, self.obstacle.tobytes(), self.dirt, self.start,
                self.vacuum_size, self.credit, self.description)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MapSpec):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())


# --- text format -------------------------------------------------------------------------------------------
def parse_map(text: str, name: str, source: str = "") -> MapSpec:
    """Parse the ASCII format (module docstring). ``source`` names the file in error messages and the spec.

    The ``name`` argument is the map's name (for files: the file stem, so ``load_map(name)`` finds it again);
    a ``name:`` header line is documentation only.
    """
    where = source or f"<map {name}>"
    header: dict[str, str] = {}
    grid: list[tuple[int, str]] = []  # (1-based line number, row text)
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
        key, value = m.group(1).lower(), m.group(2).strip()
        if key not in HEADER_KEYS:
            raise MapError(f"unknown header key {key!r} (known: {', '.join(HEADER_KEYS)})", where, i + 1, 1)
        if key in header:
            raise MapError(f"header key {key!r} given twice", where, i + 1, 1)
        header[key] = value
        i += 1
    for j in range(i, len(lines)):
        row = lines[j].rstrip()
        if row:
            grid.append((j + 1, row))
        elif grid and any(lines[k].strip() for k in range(j, len(lines))):
            raise MapError("blank line inside the grid", where, j + 1, 1)
    if not grid:
        raise MapError("no grid found after the header", where, len(lines) or None)

    ncols = len(grid[0][1])
    for ln, row in grid:
        for c, ch in enumerate(row):
            if ch not in LEGEND:
                legend = ", ".join(f"'{k}' {v}" for k, v in LEGEND.items())
                raise MapError(f"unknown character {ch!r} (legend: {legend})", where, ln, c + 1)
        if len(row) != ncols:
            raise MapError(f"ragged rows: this row has {len(row)} columns, the first row has {ncols}", where, ln,
                           min(len(row), ncols) + 1)
    if len(grid) < 3 or ncols < 3:
        raise MapError(f"grid is {ncols}x{len(grid)}; with its border it needs at least 3x3", where, grid[0][0], 1)
    for r, (ln, row) in enumerate(grid):
        cols = range(ncols) if r in (0, len(grid) - 1) else (0, ncols - 1)
        for c in cols:
            if row[c] != WALL:
                raise MapError(f"missing border: expected '{WALL}' on the edge of the grid, found {row[c]!r}",
                               where, ln, c + 1)

    width, height = ncols - 2, len(grid) - 2
    obstacle = np.zeros((width, height), dtype=bool)
    dirt: set[tuple[int, int]] = set()
    vac: list[tuple[int, int, int, int]] = []  # (x, y, line, col)
    for r in range(1, len(grid) - 1):
        ln, row = grid[r]
        y = height - r  # first interior row is the top one (highest y)
        for c in range(1, ncols - 1):
            ch, x = row[c], c - 1
            if ch == WALL:
                obstacle[x, y] = True
            elif ch == DIRT:
                dirt.add((x, y))
            elif ch == VACUUM:
                vac.append((x, y, ln, c + 1))
    if not vac:
        raise MapError(f"no vacuum: mark its start cells with '{VACUUM}'", where, grid[0][0], 1)

    xs = [v[0] for v in vac]
    ys = [v[1] for v in vac]
    x0, y0 = min(xs), min(ys)
    bw, bh = max(xs) - x0 + 1, max(ys) - y0 + 1
    if "vacuum_size" in header:
        try:
            size = int(header["vacuum_size"])
        except ValueError:
            raise MapError(f"vacuum_size must be an integer, got {header['vacuum_size']!r}", where) from None
        if size < 1:
            raise MapError(f"vacuum_size must be >= 1, got {size}", where)
    else:
        size = max(bw, bh)
    # The top-left 'V' (first in reading order) anchors the expected square.
    _, _, ln0, col0 = vac[0]
    if bw > size or bh > size:
        far = max(vac, key=lambda v: (abs(v[0] - vac[0][0]), abs(v[1] - vac[0][1])))
        raise MapError(f"vacuum is not a {size}x{size} square: its '{VACUUM}' cells span {bw}x{bh}", where,
                       far[2], far[3])
    # Every cell of the size x size square below-right of the top-left 'V' must be 'V'.
    top_y = max(ys)
    x_left = min(xs)
    vset = {(v[0], v[1]) for v in vac}
    for j in range(size):
        for k in range(size):
            x, y = x_left + k, top_y - j
            r = height - y
            ln, col = (grid[r][0], x + 2) if 1 <= r <= height and 0 <= x < width else (ln0, col0)
            if not (0 <= x < width and 0 <= y < height):
                raise MapError(f"vacuum is not a {size}x{size} square: it would leave the interior", where, ln0, col0)
            if (x, y) in vset:
                continue
            ch = grid[r][1][x + 1]
            if ch == WALL:
                raise MapError(f"vacuum ({size}x{size}) overlaps an obstacle here", where, ln, col)
            what = (f"vacuum is not a {size}x{size} square" if "vacuum_size" in header else
                    f"the '{VACUUM}' cells do not form a square ({len(vac)} cells spanning {bw}x{bh})")
            raise MapError(f"{what}: expected '{VACUUM}' here, found {ch!r}", where, ln, col)
    start = (x_left, top_y - size + 1)
    return MapSpec(name=name, width=width, height=height, obstacle=obstacle, dirt=frozenset(dirt), start=start,
                   vacuum_size=size, source=source, credit=header.get("credit", ""),
                   description=header.get("description", ""))


def format_map(spec: MapSpec) -> str:
    """The ASCII text of a map; ``parse_map(format_map(s), s.name) == s``."""
    out = [f"name: {spec.name}", f"vacuum_size: {spec.vacuum_size}"]
    if spec.credit:
        out.append(f"credit: {spec.credit}")
    if spec.description:
        out.append(f"description: {spec.description}")
    vac = set(spec.cells_at(spec.start))
    out.append(WALL * (spec.width + 2))
    for y in range(spec.height - 1, -1, -1):
        row = [WALL]
        for x in range(spec.width):
            if spec.obstacle[x, y]:
                row.append(WALL)
            elif (x, y) in vac:
                row.append(VACUUM)
            elif (x, y) in spec.dirt:
                row.append(DIRT)
            else:
                row.append(FREE)
        row.append(WALL)
        out.append("".join(row))
    out.append(WALL * (spec.width + 2))
    return "\n".join(out) + "\n"


# --- lookup ------------------------------------------------------------------------------------------------
def map_names() -> list[str]:
    """Names :func:`load_map` accepts: the built-ins plus every ``*.txt`` in ``LFO_MAP_PATH``, naturally sorted."""
    return _CATALOG.names()


def builtin_map_names() -> list[str]:
    """The seven maps shipped with lfo_sim (the paper's maps), naturally sorted."""
    return _CATALOG.builtin_names()


def read_map_file(path: str | os.PathLike) -> MapSpec:
    """Load one map file; its name is the file stem."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise MapError(f"cannot read map file: {exc.strerror or exc}", str(p)) from None
    return parse_map(text, _CATALOG.name_of(p), str(p))


def load_map(name_or_path: str | os.PathLike) -> MapSpec:
    """A map by name (LFO_MAP_PATH, then built-in) or by file path; unknown names list the valid ones."""
    if isinstance(name_or_path, os.PathLike) or os.path.isfile(str(name_or_path)):
        return read_map_file(name_or_path)
    name = str(name_or_path)
    found = _CATALOG.index().get(name)
    if found is not None:
        return read_map_file(found)
    if _CATALOG.looks_like_path(name):
        raise MapError(f"no such map file: {name}")
    extra = _CATALOG.searched()
    raise MapError(f"unknown map {name!r}{extra}; valid names: {', '.join(map_names())}")

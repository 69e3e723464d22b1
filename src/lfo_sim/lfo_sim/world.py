"""The vacuum world: deterministic grid dynamics and the 4-beam perception of the paper (pure Python, no rclpy).

Frame and positions as in :mod:`lfo_sim.maps` (REP 103, y up; a position is the vacuum's lower-left cell).

Dynamics (:meth:`World.step`): the action's displacement (``ACTION_DELTAS``) is applied if the vacuum's whole
square fits on free interior cells at the target; otherwise the vacuum stays (the action is still the one
attempted, as the paper says: "the effect is equivalent to the stand still action"). After the move, every dirt
cell under the vacuum is removed; :meth:`World.reset` also cleans under the start square.

Perception (:meth:`World.perceive`), one value per beam in the contract's order (right, up, left, down): the ray
of a vacuum of size s in a direction is the band of s cells directly in front of that side, stepped one
row/column at a time. The first band holding anything non-empty (a wall/obstacle cell or a dirt cell) decides:
``distance`` = how many bands from the vacuum to it, that band included (1 = adjacent), ``dirt`` = whether it is
dirt. If that band holds both dirt and an obstacle, the obstacle wins: the vacuum can never enter that band, so
the dirt is not "straight ahead" for it. The border counts as obstacle. The paper's 8 binary features are then
(sees dirt, is adjacent) per beam, exactly :func:`lfo_msgs_py.codecs.scan_features` of the published scan.

Speed: the static part (obstacle distance of every position, legal moves) is precomputed once per map in a
:class:`MapView`; a step touches only tuples, sets and the few remaining dirt cells (no numpy).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

from lfo_msgs_py.contract import ACTION_DELTAS, BEAM_ACTION, N_ACTIONS
from lfo_sim.maps import MapSpec

Pos = tuple[int, int]
#: Beam index of each moving action (inverse of ``BEAM_ACTION``); STAND has none.
ACTION_BEAM: dict[int, int] = {a: b for b, a in enumerate(BEAM_ACTION)}
#: Unit step (dx, dy) of each beam.
BEAM_DELTAS: tuple[Pos, ...] = tuple(ACTION_DELTAS[a] for a in BEAM_ACTION)
_FAR = 1 << 30


@dataclass(frozen=True, slots=True)
class Perception:
    """What the vacuum perceives at one step, per beam (right, up, left, down)."""

    distances: tuple[int, int, int, int]
    dirt: tuple[bool, bool, bool, bool]

    @property
    def features(self) -> tuple[int, ...]:
        """The paper's 8 binary features: per beam "sees dirt", then "is adjacent" (as ``scan_features``)."""
        d, t = self.distances, self.dirt
        return (int(t[0]), int(d[0] <= 1), int(t[1]), int(d[1] <= 1),
                int(t[2]), int(d[2] <= 1), int(t[3]), int(d[3] <= 1))

    def blocked(self, action: int) -> bool:
        """True if moving with ``action`` would bump into a wall/obstacle now (STAND is never blocked)."""
        b = ACTION_BEAM.get(action)
        return b is not None and self.distances[b] <= 1 and not self.dirt[b]

    @classmethod
    def from_scan(cls, ranges, intensities) -> Perception:
        """Rebuild a perception from a decoded ``/lfo/scan`` (ranges in cells, intensity >= 0.5 = dirt)."""
        return cls(tuple(int(round(r)) for r in ranges), tuple(float(i) >= 0.5 for i in intensities))


class StepResult(NamedTuple):
    """Effect of one :meth:`World.step`."""

    moved: bool  # the position changed
    cleaned: int  # dirt cells removed by this step


class MapView:
    """Static, read-only knowledge of a map: legal positions and moves, wall distances, reachability.

    This is what a privileged expert (EXP) may know besides its perception and position; it holds nothing
    that changes during an episode, so an expert node can rebuild it from the episode's ``map_text`` alone.
    Get one with :meth:`MapView.of` (cached per map).
    """

    def __init__(self, spec: MapSpec):
        self.spec = spec
        self.width, self.height, self.vacuum_size = spec.width, spec.height, spec.vacuum_size
        w, h, s = spec.width, spec.height, spec.vacuum_size
        obst = spec.obstacle.tolist()  # obst[x][y]

        def cell_blocked(x: int, y: int) -> bool:
            return not (0 <= x < w and 0 <= y < h) or obst[x][y]

        def band_blocked(pos: Pos, beam: int, k: int) -> bool:
            x, y = pos
            if beam == 0:
                return any(cell_blocked(x + s - 1 + k, y + j) for j in range(s))
            if beam == 1:
                return any(cell_blocked(x + i, y + s - 1 + k) for i in range(s))
            if beam == 2:
                return any(cell_blocked(x - k, y + j) for j in range(s))
            return any(cell_blocked(x + i, y - k) for i in range(s))

        free = [(x, y) for y in range(h - s + 1) for x in range(w - s + 1)
                if not any(obst[x + i][y + j] for i in range(s) for j in range(s))]
        self.free_positions: frozenset[Pos] = frozenset(free)
        #: Sorted (row-major, bottom row first) free positions; index = bit in compact position-set encodings.
        self.position_list: tuple[Pos, ...] = tuple(sorted(free, key=lambda p: (p[1], p[0])))
        self.position_index: dict[Pos, int] = {p: i for i, p in enumerate(self.position_list)}
        walls: dict[Pos, tuple[int, int, int, int]] = {}
        for p in free:
            dists = []
            for beam in range(4):
                k = 1
                while not band_blocked(p, beam, k):
                    k += 1
                dists.append(k)
            walls[p] = tuple(dists)
        self.wall_distances: dict[Pos, tuple[int, int, int, int]] = walls
        self._moves: dict[Pos, tuple[Pos, ...]] = {}
        for p in free:
            row = []
            for a in range(N_ACTIONS):
                dx, dy = ACTION_DELTAS[a]
                q = (p[0] + dx, p[1] + dy)
                row.append(q if q in self.free_positions else p)
            self._moves[p] = tuple(row)
        #: Largest distance any beam can report on this map (an empty room, vacuum against one wall).
        self.range_max: int = max(w, h) - s + 1
        self.reachable_positions: frozenset[Pos] = self.reachable_from(spec.start)
        self.occupied_rows_bottom_up: tuple[tuple[bool, ...], ...] = tuple(
            tuple(bool(obst[x][y]) for x in range(w)) for y in range(h))

    @staticmethod
    def of(spec: MapSpec) -> MapView:
        """The (cached) view of a map."""
        return _view(spec)

    def is_free(self, pos: Pos) -> bool:
        """Can the vacuum occupy ``pos``?"""
        return pos in self.free_positions

    def move(self, pos: Pos, action: int) -> Pos:
        """Where the vacuum ends up when it tries ``action`` from free position ``pos``."""
        return self._moves[pos][action]

    def moves(self, pos: Pos) -> tuple[Pos, ...]:
        """Result of each of the 5 actions from ``pos`` (index = action id)."""
        return self._moves[pos]

    def reachable_from(self, pos: Pos) -> frozenset[Pos]:
        """All positions reachable from ``pos`` by moves (``pos`` included)."""
        seen = {pos}
        todo = deque([pos])
        while todo:
            p = todo.popleft()
            for q in self._moves[p]:
                if q not in seen:
                    seen.add(q)
                    todo.append(q)
        return frozenset(seen)


@lru_cache(maxsize=64)
def _view(spec: MapSpec) -> MapView:
    return MapView(spec)


@dataclass(frozen=True, slots=True)
class Observation:
    """Everything an expert is given at a step: the perception, its own position, and the static map.

    A learner only ever sees ``perception`` (and the actions); ``position`` and ``view`` are privileged
    knowledge that only experts like EXP use.
    """

    perception: Perception
    position: Pos
    view: MapView

    @property
    def distances(self) -> tuple[int, int, int, int]:
        return self.perception.distances

    @property
    def dirt(self) -> tuple[bool, bool, bool, bool]:
        return self.perception.dirt


class World:
    """One vacuum-world episode state: position and remaining dirt (see the module docstring)."""

    def __init__(self, spec: MapSpec):
        self.spec = spec
        self.view = MapView.of(spec)
        if spec.start not in self.view.free_positions:  # MapSpec validates this; keep the invariant explicit
            raise ValueError(f"map {spec.name!r}: start {spec.start} is not a free position")
        self._s = spec.vacuum_size
        self._moves = self.view._moves
        self._walls = self.view.wall_distances
        self.reset()

    # --- state -----------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the map's start: vacuum at ``spec.start``, all dirt back, then clean under the vacuum."""
        self._pos: Pos = self.spec.start
        self._dirt: set[Pos] = set(self.spec.dirt)
        self._pcache: dict[Pos, Perception] = {}
        self._clean()

    @property
    def position(self) -> Pos:
        """The vacuum's lower-left covered cell."""
        return self._pos

    @property
    def centre(self) -> tuple[float, float]:
        """The vacuum's centre in map coordinates (cells = metres), for ``/lfo/pose``."""
        h = self._s / 2
        return (self._pos[0] + h, self._pos[1] + h)

    @property
    def dirt(self) -> frozenset[Pos]:
        """Remaining dirt cells."""
        return frozenset(self._dirt)

    @property
    def dirt_total(self) -> int:
        return len(self.spec.dirt)

    @property
    def range_max(self) -> int:
        """Largest distance :meth:`perceive` can report on this map."""
        return self.view.range_max

    # --- dynamics --------------------------------------------------------------------------------------------
    def step(self, action: int) -> StepResult:
        """Try ``action`` (an id of ``lfo_msgs_py.contract.ACTIONS``), then clean under the vacuum."""
        try:
            new = self._moves[self._pos][action]
        except (IndexError, TypeError):
            raise ValueError(f"action {action!r} is not one of 0..{N_ACTIONS - 1}") from None
        if action < 0:
            raise ValueError(f"action {action!r} is not one of 0..{N_ACTIONS - 1}")
        moved = new != self._pos
        self._pos = new
        return StepResult(moved, self._clean() if self._dirt else 0)

    def _clean(self) -> int:
        x, y = self._pos
        s = self._s
        if s == 1:
            if self._pos in self._dirt:
                self._dirt.discard(self._pos)
                self._pcache.clear()
                return 1
            return 0
        hit = [d for d in self._dirt if x <= d[0] < x + s and y <= d[1] < y + s]
        if hit:
            self._dirt.difference_update(hit)
            self._pcache.clear()
        return len(hit)

    # --- perception ------------------------------------------------------------------------------------------
    def perceive(self) -> Perception:
        """The 4-beam perception at the current position (see the module docstring)."""
        pos = self._pos
        p = self._pcache.get(pos)
        if p is not None:
            return p
        r, u, lt, d = self._walls[pos]
        dr = du = dl = dd = _FAR
        x, y = pos
        s = self._s
        for cx, cy in self._dirt:
            if y <= cy < y + s:
                if cx >= x + s:
                    k = cx - x - s + 1
                    if k < dr:
                        dr = k
                elif cx < x:
                    k = x - cx
                    if k < dl:
                        dl = k
            elif x <= cx < x + s:
                if cy >= y + s:
                    k = cy - y - s + 1
                    if k < du:
                        du = k
                elif cy < y:
                    k = y - cy
                    if k < dd:
                        dd = k
        # strict <: a band holding both dirt and obstacle reads as obstacle
        p = Perception((dr if dr < r else r, du if du < u else u, dl if dl < lt else lt, dd if dd < d else d),
                       (dr < r, du < u, dl < lt, dd < d))
        self._pcache[pos] = p
        return p

    def observation(self) -> Observation:
        """Perception + position + the static map view (for experts)."""
        return Observation(self.perceive(), self._pos, self.view)

    # --- map queries -----------------------------------------------------------------------------------------
    def occupied_rows_bottom_up(self) -> tuple[tuple[bool, ...], ...]:
        """Interior obstacle flags, row 0 = lowest y, for ``encode_occupancy(width, height, rows, ...)``."""
        return self.view.occupied_rows_bottom_up

    def free_positions(self) -> frozenset[Pos]:
        """Every position the vacuum's square fits in."""
        return self.view.free_positions

    def reachable_positions(self) -> frozenset[Pos]:
        """Every position reachable from the start by moves."""
        return self.view.reachable_positions

"""2-D geometry of rooms: obstacle boundaries as line segments, and a disc's clearance to them.

Why segments rather than the occupancy grid itself: ray casting and the disc's distance to walls are then exact
(no marching step), vectorise over all beams and segments at once with numpy, and cost O(segments), which merging
collinear cell edges keeps small (tens of segments for a furnished room).
"""

from __future__ import annotations

import numpy as np


def grid_segments(occupied: np.ndarray, resolution: float) -> np.ndarray:
    """The boundary between occupied and free cells as merged segments, shape (S, 4): x0, y0, x1, y1 in metres.

    ``occupied[i, j]`` covers ``[i*res, (i+1)*res] x [j*res, (j+1)*res]`` (x right, y up). Only edges between an
    occupied and a free cell are kept (the outside of a closed room is never seen); runs of collinear edges are
    merged into one segment.
    """
    occ = np.asarray(occupied, dtype=bool)
    nx, ny = occ.shape
    padded = np.ones((nx + 2, ny + 2), dtype=bool)  # outside counts as occupied: no edge toward it
    padded[1:-1, 1:-1] = occ
    segs: list[tuple[float, float, float, float]] = []
    # Vertical edges at x = i (between column i-1 and i), for i in 0..nx.
    left, right = padded[:-1, 1:-1], padded[1:, 1:-1]  # shape (nx+1, ny)
    vert = left != right
    for i in range(nx + 1):
        segs.extend((i, j0, i, j1) for j0, j1 in _runs(vert[i]))
    # Horizontal edges at y = j (between row j-1 and j), for j in 0..ny.
    below, above = padded[1:-1, :-1], padded[1:-1, 1:]  # shape (nx, ny+1)
    horiz = below != above
    for j in range(ny + 1):
        segs.extend((i0, j, i1, j) for i0, i1 in _runs(horiz[:, j]))
    out = np.array(segs, dtype=np.float64).reshape(-1, 4) * float(resolution)
    out.setflags(write=False)
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) index pairs of the runs of True in a 1-D mask (end exclusive)."""
    m = np.concatenate(([False], np.asarray(mask, dtype=bool), [False]))
    d = np.flatnonzero(m[1:] != m[:-1])
    return list(zip(d[0::2].tolist(), d[1::2].tolist()))


def clearance(points: np.ndarray, segments: np.ndarray) -> np.ndarray:
    """Distance from each point (N, 2) (or one point (2,)) to the nearest segment; returns (N,) or a float."""
    p = np.asarray(points, dtype=np.float64)
    single = p.ndim == 1
    p = p.reshape(-1, 2)
    a = segments[:, 0:2]
    e = segments[:, 2:4] - a  # (S, 2)
    ee = np.einsum("ij,ij->i", e, e)  # (S,), > 0 for real segments
    ap = p[:, None, :] - a[None, :, :]  # (N, S, 2)
    u = np.clip(np.einsum("nsk,sk->ns", ap, e) / ee, 0.0, 1.0)
    d = ap - u[..., None] * e[None, :, :]
    dist = np.sqrt(np.einsum("nsk,nsk->ns", d, d).min(axis=1))
    return float(dist[0]) if single else dist


def path_clearance(start: tuple[float, float], end: tuple[float, float], segments: np.ndarray,
                   step: float = 0.01) -> float:
    """Smallest clearance of a point moving straight from ``start`` to ``end`` (sampled every ``step`` metres)."""
    s, e = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    n = max(2, int(np.ceil(np.linalg.norm(e - s) / step)) + 1)
    f = np.linspace(0.0, 1.0, n)[:, None]
    return float(clearance(s + f * (e - s), segments).min())

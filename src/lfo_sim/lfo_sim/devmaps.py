"""Development maps: seeded random vacuum-world maps, for choosing configurations without the test maps.

Why: ZZ and SEQ are deterministic, so re-recording the seven paper maps with other seeds gives the very same
traces; a configuration chosen on them would be chosen on the test data. Development maps are drawn from
the same family (8x8 or 32x32 interiors, a few obstacles, a few dirt cells, a 1x1 or 2x2 vacuum), never
equal to a test map, and every draw is reproducible from its seed.
"""

from __future__ import annotations

import numpy as np

from lfo_sim.maps import MapSpec
from lfo_sim.world import World


def development_map(seed: int, size: int = 8, vacuum_size: int | None = None, obstacles: float = 0.12,
                    dirt: int = 4) -> MapSpec:
    """One random map: ``size`` x ``size`` interior, obstacle cells with density ``obstacles``, ``dirt`` cells.

    The start and the dirt lie in the part reachable from the start, so every map can be cleaned.
    """
    rng = np.random.default_rng([int(seed), int(size), 7])
    vs = int(vacuum_size if vacuum_size is not None else (2 if size >= 32 else 1))
    for _attempt in range(100):
        obst = rng.random((size, size)) < obstacles
        free = [(x, y) for x in range(size - vs + 1) for y in range(size - vs + 1)
                if not obst[x:x + vs, y:y + vs].any()]
        if not free:
            continue
        start = free[int(rng.integers(len(free)))]
        probe = MapSpec(f"dev-{size}-{seed}", size, size, obst, frozenset(), start, vs)
        reach = sorted(World(probe).reachable_positions())
        cells = sorted({c for p in reach for c in probe.cells_at(p)} - set(probe.cells_at(start)))
        if len(reach) < max(6, size * size // 4) or len(cells) < dirt:
            continue
        picks = rng.choice(len(cells), size=dirt, replace=False)
        return MapSpec(probe.name, size, size, obst, frozenset(cells[int(i)] for i in picks), start, vs,
                       description="development map (seeded; never a test map)")
    raise RuntimeError(f"no usable development map for seed {seed}, size {size}")


def development_maps(n: int, seed: int = 0, sizes: tuple[int, ...] = (8, 8, 8, 8, 8, 32)) -> list[MapSpec]:
    """``n`` development maps cycling through ``sizes`` (mostly 8x8, as the paper's set)."""
    return [development_map(seed * 1000 + i, sizes[i % len(sizes)]) for i in range(int(n))]


__all__ = ["development_map", "development_maps"]

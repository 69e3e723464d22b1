"""The plan of a simulator session, as plain data: which episodes, on which maps, with which stamps.

Pure Python (no rclpy), shared by the simulator node and by tests that replay a session in the core, so
that a run over DDS and a run of :func:`lfo_sim.episode.run_episode` start from the very same description.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from lfo_msgs_py.codecs import step_stamp_ns
from lfo_msgs_py.episode import Episode
from lfo_sim.maps import MapSpec, format_map, load_map
from lfo_sim.world import World


@dataclass(frozen=True)
class EpisodePlan:
    """One episode of a session: its map (start already chosen), stamps and the :class:`Episode` it is announced
    with."""

    index: int
    spec: MapSpec
    steps: int
    first_step: int  # session-wide step number of this episode's step 0 (stamps never repeat)
    step_period: float
    description: Episode

    def stamp_ns(self, t: int) -> int:
        """Stamp of step t (0-based) of this episode."""
        return step_stamp_ns(self.first_step + t, self.step_period)


def parse_map_list(value: str | list[str]) -> list[str]:
    """``"8x8,8x8-2"`` or ``["8x8", "8x8-2"]`` to a list of map names/paths (empty entries dropped)."""
    items = value.split(",") if isinstance(value, str) else list(value)
    names = [s.strip() for s in items if s.strip()]
    if not names:
        raise ValueError("no map given")
    return names


def plan_session(
    maps: list[str],
    *,
    episodes: int,
    steps: int,
    seed: int,
    step_period: float,
    expert: str = "unknown",
    random_start: bool = False,
) -> list[EpisodePlan]:
    """Episodes cycle through ``maps``; with ``random_start`` each start is drawn (seeded) from free cells."""
    specs = [load_map(m) for m in maps]
    rng = np.random.default_rng(seed)
    plans: list[EpisodePlan] = []
    for i in range(episodes):
        spec = specs[i % len(specs)]
        if random_start:
            free = sorted(World(spec).reachable_positions())
            spec = dataclasses.replace(spec, start=tuple(free[int(rng.integers(len(free)))]))
        first = 1 + i * steps
        desc = episode_description(spec, expert, seed, i, steps, step_period, first)
        plans.append(EpisodePlan(i, spec, steps, first, step_period, desc))
    return plans


def episode_description(spec: MapSpec, expert: str, seed: int, index: int, steps: int, step_period: float,
                        first_step: int = 1) -> Episode:
    """What the simulator announces on /lfo/episode for an episode on ``spec`` (one definition: the session
    plans and the closed loop's :meth:`lfo_sim.closed_loop.GridEnv.episode` both build it here)."""
    return Episode(
        id=f"{expert}-{spec.name}-{seed}-{index}",
        index=index,
        map=spec.name,
        map_text=format_map(spec),
        expert=expert,
        seed=seed,
        steps=steps,
        step_period=step_period,
        start=tuple(spec.start),
        vacuum_size=spec.vacuum_size,
        start_stamp_ns=step_stamp_ns(first_step, step_period),
    )

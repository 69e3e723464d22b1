"""The vacuum world as a closed-loop environment: a controller outside lfo_sim drives, the expert shadows it.

Why this exists: to measure how a learned model *performs* (not only how it predicts), it must drive the
world itself, thousands of times, faster than DDS allows. The learner package never imports the simulator,
so it finds this class through the ``lfo.worlds`` entry-point group (``grid = lfo_sim.closed_loop:GridEnv``)
and talks to it in messages, exactly as the learner node talks to the simulator node:

* :meth:`GridEnv.observe` gives the step's messages by topic (the ``/lfo/scan`` the simulator would publish);
* :meth:`GridEnv.step` takes the command message (``/lfo/cmd_vel``), advances the world and the expert;
* :meth:`GridEnv.expert_probs` is the expert's distribution at the current step, its state updated with the
  actions actually executed (its update rule already follows any action): the *teacher's* view, used for
  the ``agreement`` metric and for teacher mode's labels;
* :meth:`GridEnv.summary` gives the task metrics (dirt cleaned, steps to clean all, cells covered, path).

Order of a step is the simulator's (:func:`lfo_sim.episode.run_episode`): observe, decide, step.

The robot world's environment, :class:`~lfo_sim.diffdrive.env.DiffDriveEnv` (``diffdrive``), has the same
interface (one step = one control tick) and is re-exported here.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from lfo_msgs_py import codecs
from lfo_msgs_py import contract as C
from lfo_sim.diffdrive.env import DiffDriveEnv
from lfo_sim.episode import EpisodeRecord, EpisodeSummary, run_episode
from lfo_sim.experts.registry import make_expert
from lfo_sim.maps import MapSpec, builtin_map_names, load_map
from lfo_sim.world import World


class GridEnv:
    """One closed-loop episode of the vacuum world (see the module docstring)."""

    world_name = "grid"
    action_names: tuple[str, ...] = C.ACTIONS
    step_period = 0.1  # s: the simulator's default, which the stamps and the episode description follow

    def __init__(self, map_name: str | MapSpec, expert: str, *, seed: int = 0, episode_index: int = 0,
                 start: tuple[int, int] | None = None, expert_params: dict[str, Any] | None = None) -> None:
        spec = map_name if isinstance(map_name, MapSpec) else load_map(map_name)
        if start is not None:
            spec = dataclasses.replace(spec, start=(int(start[0]), int(start[1])))
        self.spec = spec
        self.expert_name = expert
        self.seed = int(seed)
        self.episode_index = int(episode_index)
        self._expert_params = dict(expert_params or {})
        self.world = World(spec)
        self.expert = make_expert(expert, seed=self.seed, **self._expert_params)
        self.expert.reset(spec, self.episode_index)
        self.t = 0
        self.positions: list[tuple[int, int]] = [self.world.position]
        self.moved = 0
        self._covered = set(spec.cells_at(spec.start))
        self._steps_to_clean: int | None = 0 if not self.world.dirt else None
        self.actions: list[int] = []
        self.states: list[dict] = []

    @staticmethod
    def maps() -> list[str]:
        """The built-in maps (the paper's seven)."""
        return builtin_map_names()

    @staticmethod
    def development_maps(count: int, seed: int = 0) -> list[MapSpec]:
        """``count`` seeded development maps (:mod:`lfo_sim.devmaps`, never a test map): 8x8 and 32x32 mixed
        as in the paper's seven (5 : 2), for choosing configurations without the test maps."""
        from lfo_sim.devmaps import development_maps

        return development_maps(count, seed, sizes=(8,) * 5 + (32, 32))

    def episode(self, steps: int = 0) -> dict[str, Any]:
        """The episode's description as the simulator would announce it on /lfo/episode for a run of ``steps``
        (the JSON form): what a spec's episode features read (e.g. ``vacuum_size``)."""
        from lfo_sim.session import episode_description

        return episode_description(self.spec, self.expert_name, self.seed, self.episode_index, int(steps),
                                   self.step_period).to_dict()

    # --- one step --------------------------------------------------------------------------------------------
    def observe(self) -> dict[str, Any]:
        """The messages of the current step, by contract topic (what the learner node would receive)."""
        p = self.world.perceive()
        stamp = codecs.step_stamp_ns(self.t + 1, self.step_period)
        return {C.TOPIC_SCAN: codecs.encode_scan(p.distances, p.dirt, stamp, self.world.range_max)}

    def expert_probs(self) -> np.ndarray:
        """The expert's action distribution now (contract action order), its state following executed actions."""
        return np.asarray(self.expert.distribution(self.world.observation()), dtype=float)

    def expert_state(self) -> dict:
        return self.expert.state()

    def step(self, command: Any) -> None:
        """Execute a command message (``TwistStamped`` of the contract), updating the world and the expert."""
        _stamp, action = codecs.decode_action(command)
        self.step_action(action)

    def step_action(self, action: int) -> None:
        """Execute an action id (contract order): the expert's state follows it, then the world moves."""
        obs = self.world.observation()
        self.states.append(self.expert.state())
        self.expert.update(obs, int(action))
        self._move(int(action))

    def expert_step(self) -> tuple[int, np.ndarray]:
        """Let the expert itself act (as in a demonstration: its own seeded draw); (action, its distribution)."""
        obs = self.world.observation()
        self.states.append(self.expert.state())
        action, probs = self.expert.act(obs)
        self._move(action)
        return action, np.asarray(probs, dtype=float)

    def _move(self, action: int) -> None:
        moved, _cleaned = self.world.step(action)
        self.t += 1
        self.actions.append(action)
        if moved:
            self.moved += 1
            self._covered.update(self.spec.cells_at(self.world.position))
        self.positions.append(self.world.position)
        if self._steps_to_clean is None and not self.world.dirt:
            self._steps_to_clean = self.t

    # --- results ---------------------------------------------------------------------------------------------
    def summary(self) -> EpisodeSummary:
        return EpisodeSummary(steps=self.t, dirt_total=self.world.dirt_total,
                              dirt_cleaned=self.world.dirt_total - len(self.world.dirt), path_length=self.moved,
                              cells_covered=len(self._covered), steps_to_clean=self._steps_to_clean)

    def expert_run(self, steps: int) -> EpisodeRecord:
        """The expert's own run from the same start (same seed and episode index), for comparison."""
        expert = make_expert(self.expert_name, seed=self.seed, **self._expert_params)
        return run_episode(self.spec, expert, steps, self.episode_index)

    @staticmethod
    def task_metrics(summary: EpisodeSummary) -> dict[str, Any]:
        """The task metrics of the closed-loop report."""
        return {"dirt_cleaned": summary.dirt_cleaned, "dirt_total": summary.dirt_total,
                "steps_to_clean": summary.steps_to_clean, "cells_covered": summary.cells_covered,
                "path_length": summary.path_length}


__all__ = ["DiffDriveEnv", "GridEnv"]

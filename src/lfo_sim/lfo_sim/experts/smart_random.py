"""RND, SmartRandom: "executes random actions, except if it sees dirt in one of the four directions, in which
case it will move straight for it" (paper, section 5).

Random = uniform over all 5 actions (stand included). Dirt in several directions: the nearest, ties uniform
(:func:`nearest_dirt_actions`). Memoryless: its state is empty, which is why every learner can learn it and
still predicts only the Oracle's share of it.
"""

from __future__ import annotations

import numpy as np

from lfo_sim.experts.base import UNIFORM, Expert, nearest_dirt_actions, uniform_over
from lfo_sim.maps import MapSpec
from lfo_sim.world import Observation


class SmartRandom(Expert):
    name = "RND"

    def _reset(self, spec: MapSpec) -> None:
        pass

    def distribution(self, obs: Observation) -> np.ndarray:
        seek = nearest_dirt_actions(obs.perception)
        return uniform_over(seek) if seek else UNIFORM

    def update(self, obs: Observation, action: int) -> None:
        pass

    def state(self) -> dict:
        return {}

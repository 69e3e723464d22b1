"""STR, SmartStraightLine: "picks a direction at random and moves in a straight line until collision. Then, it
repeats its behavior. But if it sees dirt in one of the four directions, it will move straight for it."

State: the current direction (None before the first pick). Per step:

1. dirt visible -> straight for the nearest (ties uniform);
2. else, if there is no direction yet or the cell ahead in it is a wall/obstacle (perceived distance 1, no
   dirt) -> pick a new direction uniformly among the moves that are not blocked now (stand if all four are);
3. else keep going.

Update: the direction becomes the move actually taken (so after chasing dirt it carries on that way);
``stand`` leaves it unchanged. A pick therefore never wastes a step bumping into the wall it just hit.
"""

from __future__ import annotations

import numpy as np

from lfo_msgs_py.contract import STAND
from lfo_sim.experts.base import MOVES, ONE_HOT, Expert, action_name, nearest_dirt_actions, uniform_over
from lfo_sim.maps import MapSpec
from lfo_sim.world import Observation


class SmartStraightLine(Expert):
    name = "STR"

    def _reset(self, spec: MapSpec) -> None:
        self.direction: int | None = None

    def distribution(self, obs: Observation) -> np.ndarray:
        p = obs.perception
        seek = nearest_dirt_actions(p)
        if seek:
            return uniform_over(seek)
        if self.direction is not None and not p.blocked(self.direction):
            return ONE_HOT[self.direction]
        open_moves = [a for a in MOVES if not p.blocked(a)]
        return uniform_over(open_moves) if open_moves else ONE_HOT[STAND]

    def update(self, obs: Observation, action: int) -> None:
        if action != STAND:
            self.direction = int(action)

    def state(self) -> dict:
        return {"direction": action_name(self.direction)}

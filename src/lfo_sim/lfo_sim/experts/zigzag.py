"""ZZ, ZigZag: "moves to the right, until colliding, then moves down and starts moving to the left until
colliding. When it cannot go down any further, it repeats the behavior, but going up, and so on."

A deterministic boustrophedon. State: the horizontal sweep direction ``h`` (right/left), the vertical direction
``v`` (down/up) and ``shift`` = vertical steps still to make in the current row change. A row change is
``vacuum_size`` steps, so a 2x2 vacuum sweeps each band of rows once. Per step ("blocked" = the cell ahead is a
wall/obstacle, from the perception):

1. shifting (``shift > 0``): go ``v`` if not blocked (shift - 1); if blocked, the shift ends early, go on to 2;
2. sweeping: go ``h`` if not blocked;
3. collision: flip ``h``; if ``v`` is blocked, flip ``v`` (the bottom/top was reached: now go the other way);
   go ``v`` if not blocked and start a shift of ``vacuum_size`` (this step included);
4. boxed in vertically: go the new ``h`` if possible, else stand.

Parameters: ``start_direction`` (first sweep; "right" as in the paper, the authors' code started "left") and
``start_vertical`` ("down", as in the paper). It does not seek dirt (the paper gives it no such rule).

Update with the planned action applies the planned state change; with any other action (a learner in control)
a horizontal move becomes the sweep direction (shift over), a vertical one the vertical direction (one step of
a shift done), and stand changes nothing.
"""

from __future__ import annotations

import numpy as np

from lfo_msgs_py.contract import DOWN, LEFT, RIGHT, STAND, UP
from lfo_sim.experts.base import ONE_HOT, Expert, action_name
from lfo_sim.maps import MapSpec
from lfo_sim.world import Observation

_OPPOSITE = {LEFT: RIGHT, RIGHT: LEFT, UP: DOWN, DOWN: UP}
_NAMES = {"right": RIGHT, "left": LEFT, "up": UP, "down": DOWN}


class ZigZag(Expert):
    name = "ZZ"
    PARAMS = {"start_direction": "right", "start_vertical": "down"}

    def __init__(self, seed: int = 0, **params):
        super().__init__(seed, **params)
        h, v = str(self.params["start_direction"]).lower(), str(self.params["start_vertical"]).lower()
        if h not in ("right", "left"):
            raise ValueError(f"ZZ: start_direction must be 'right' or 'left', got {self.params['start_direction']!r}")
        if v not in ("down", "up"):
            raise ValueError(f"ZZ: start_vertical must be 'down' or 'up', got {self.params['start_vertical']!r}")
        self.params.update(start_direction=h, start_vertical=v)
        self._h0, self._v0 = _NAMES[h], _NAMES[v]
        self.h, self.v, self.shift, self._size = self._h0, self._v0, 0, 1

    def _reset(self, spec: MapSpec) -> None:
        self.h, self.v, self.shift = self._h0, self._v0, 0
        self._size = spec.vacuum_size

    def _plan(self, obs: Observation) -> tuple[int, tuple[int, int, int]]:
        """(action, state after it) of the rule in the module docstring."""
        p = obs.perception
        h, v, shift = self.h, self.v, self.shift
        if shift > 0 and not p.blocked(v):
            return v, (h, v, shift - 1)
        if not p.blocked(h):
            return h, (h, v, 0)
        h = _OPPOSITE[h]
        if p.blocked(v):
            v = _OPPOSITE[v]
        if not p.blocked(v):
            return v, (h, v, self._size - 1)
        if not p.blocked(h):
            return h, (h, v, 0)
        return STAND, (h, v, 0)

    def distribution(self, obs: Observation) -> np.ndarray:
        return ONE_HOT[self._plan(obs)[0]]

    def update(self, obs: Observation, action: int) -> None:
        planned, nxt = self._plan(obs)
        if action == planned:
            self.h, self.v, self.shift = nxt
        elif action in (LEFT, RIGHT):
            self.h, self.shift = int(action), 0
        elif action in (UP, DOWN):
            self.v, self.shift = int(action), max(self.shift - 1, 0)

    def state(self) -> dict:
        return {"h": action_name(self.h), "v": action_name(self.v), "shift": self.shift}

"""SEQ, FixedSequence: "always repeats the same, fixed, sequence of actions (15 actions long). Once the sequence
is over, it restarts from scratch."

The paper says 15 actions, the authors' code used 20: ``sequence_length`` (default 15) is a parameter. The
sequence is NOT drawn from the expert's seed: every trace (all maps, all seeds) must repeat the same one for the
behaviour to be learnable across traces. :func:`fixed_sequence` derives it from a documented, version-proof
generator (SHA-256 of ``"lfo-seq:{length}:{counter}"``, first byte mod 5, counter = 0, 1, ...; candidates that
are a repetition of a shorter block are skipped so the period is exactly ``length``). ``sequence=[...]`` (action
ids or names) gives one explicitly. The state is the index in the sequence, a clock that advances whatever
action was taken; no perception is used.
"""

from __future__ import annotations

import hashlib

import numpy as np

from lfo_msgs_py.contract import ACTIONS, N_ACTIONS
from lfo_sim.experts.base import ONE_HOT, Expert
from lfo_sim.maps import MapSpec
from lfo_sim.world import Observation

SEQUENCE_TAG = "lfo-seq"


def _primitive(seq: list[int]) -> bool:
    """True if ``seq`` is not a repetition of a shorter block (its period is its length)."""
    n = len(seq)
    return all(seq != seq[:d] * (n // d) for d in range(1, n) if n % d == 0)


def fixed_sequence(length: int = 15) -> tuple[int, ...]:
    """The canonical fixed sequence of ``length`` action ids (module docstring)."""
    if length < 1:
        raise ValueError(f"sequence_length must be >= 1, got {length}")
    counter = 0
    while True:
        seq = []
        for _ in range(length):
            digest = hashlib.sha256(f"{SEQUENCE_TAG}:{length}:{counter}".encode()).digest()
            seq.append(digest[0] % N_ACTIONS)
            counter += 1
        if _primitive(seq):
            return tuple(seq)


class FixedSequence(Expert):
    name = "SEQ"
    PARAMS = {"sequence_length": 15, "sequence": None}

    def __init__(self, seed: int = 0, **params):
        super().__init__(seed, **params)
        given = self.params["sequence"]
        if given is not None:
            seq = []
            for a in given:
                if isinstance(a, str):
                    if a.lower() not in ACTIONS:
                        raise ValueError(f"SEQ: unknown action {a!r} in sequence; actions: {', '.join(ACTIONS)}")
                    seq.append(ACTIONS.index(a.lower()))
                elif isinstance(a, int | np.integer) and 0 <= int(a) < N_ACTIONS:
                    seq.append(int(a))
                else:
                    raise ValueError(f"SEQ: sequence entries must be action ids 0..{N_ACTIONS - 1} or names, got {a!r}")
            if not seq:
                raise ValueError("SEQ: the sequence is empty")
            if "sequence_length" in params and int(params["sequence_length"]) != len(seq):
                raise ValueError(f"SEQ: sequence_length={params['sequence_length']} but the sequence has {len(seq)}")
            self.sequence = tuple(seq)
            self.params["sequence_length"] = len(seq)
        else:
            self.sequence = fixed_sequence(int(self.params["sequence_length"]))
        self.params["sequence"] = [ACTIONS[a] for a in self.sequence]
        self.index = 0

    def _reset(self, spec: MapSpec) -> None:
        self.index = 0

    def distribution(self, obs: Observation) -> np.ndarray:
        return ONE_HOT[self.sequence[self.index]]

    def update(self, obs: Observation, action: int) -> None:
        self.index = (self.index + 1) % len(self.sequence)

    def state(self) -> dict:
        return {"index": self.index}

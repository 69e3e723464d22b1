"""Metrics beyond step accuracy: where memory decides, and whether the learned hidden state is the expert's.

Pure Python/numpy. Every metric filters each trace exactly as ``lfo eval`` and the learner node do
(predict from x_t and the past, then condition on y_t).

* **Change points**: steps whose action differs from the previous step's action (the first step of a trace
  is not one). A memoryless model that keeps doing what it did scores well over all steps and badly here;
  these are the steps where the expert's memory decides.
* **State recovery** (traces with the expert's recorded state): the learned state at step t is the argmax of
  the belief over C_t given x_t and the past; the true state is the expert's recorded internal state. The
  *mapping accuracy* is that of the best many-to-one map from learned to true states (each learned state
  maps to the true state it co-occurs with most), and the *mutual information* is I(learned; true) in bits.
  True states are the state's fields with few distinct values (at most ``max_values``, e.g. ZZ's horizontal
  and vertical direction, SEQ's index); fields such as positions or visited-cell bitsets, which take
  thousands of values, are left out unless named in ``keys`` — the report says which fields were used.
"""

from __future__ import annotations

import json
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from lfo_learner.data.traces import Trace
from lfo_learner.models.base import Model


@dataclass
class Filtered:
    """What filtering a trace gives per step: predicted distributions and beliefs (None without hidden state)."""

    probs: np.ndarray  # (T, A)
    belief: np.ndarray | None  # (T, K)


def filter_trace(model: Model, trace: Trace) -> Filtered:
    """Predicted distributions and the belief over C_t after x_t (before y_t), for every step of a trace."""
    f = model.make_filter()
    f.reset()
    probs = np.empty((len(trace), trace.n_actions))
    beliefs: list[np.ndarray] = []
    for t in range(len(trace)):
        probs[t] = f.predict(trace.x[t])
        b = f.belief
        if b is not None:
            beliefs.append(np.array(b, dtype=float))
        f.update(int(trace.y[t]))
    return Filtered(probs, np.asarray(beliefs) if len(beliefs) == len(trace) and beliefs else None)


def change_point_mask(y: np.ndarray) -> np.ndarray:
    """True at steps whose action differs from the previous step's (never at step 0)."""
    y = np.asarray(y)
    mask = np.zeros(len(y), dtype=bool)
    mask[1:] = y[1:] != y[:-1]
    return mask


def change_point_accuracy(predicted: Sequence[np.ndarray], actual: Sequence[np.ndarray]) -> tuple[float, int]:
    """(accuracy in percent, number of change points) pooled over traces; NaN accuracy if there are none."""
    hits = n = 0
    for p, y in zip(predicted, actual):
        m = change_point_mask(y)
        hits += int((np.asarray(p)[m] == np.asarray(y)[m]).sum())
        n += int(m.sum())
    return (100.0 * hits / n if n else float("nan")), n


@dataclass
class StateRecovery:
    """How well argmax-belief states recover the expert's true state (see the module docstring)."""

    mapping_accuracy: float  # percent
    mutual_information_bits: float
    true_entropy_bits: float
    steps: int
    keys: list[str]
    joint: np.ndarray  # (n_true, K) counts
    true_labels: list[str]
    mapping: dict[int, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"mapping_accuracy": self.mapping_accuracy, "mutual_information_bits": self.mutual_information_bits,
                "true_entropy_bits": self.true_entropy_bits, "steps": self.steps, "state_keys": self.keys,
                "true_states": len(self.true_labels)}


def memory_keys(states: Sequence[dict], max_values: int = 32) -> list[str]:
    """The state fields with at most ``max_values`` distinct values over the data (the expert's memory)."""
    values: dict[str, set] = {}
    for s in states:
        for k, v in s.items():
            values.setdefault(k, set()).add(json.dumps(v, sort_keys=True))
    return sorted(k for k, vs in values.items() if 1 < len(vs) <= max_values)


def state_recovery(learned: Sequence[np.ndarray], states: Sequence[Sequence[dict]], n_states: int,
                   keys: Sequence[str] | None = None, max_values: int = 32) -> StateRecovery | None:
    """State recovery from per-trace argmax-belief states and the recorded true states (None if no data)."""
    flat_states = [s.get("state", s) if isinstance(s, dict) else {} for tr in states for s in tr]
    flat_learned = np.concatenate([np.asarray(x, dtype=np.int64) for x in learned]) if learned else np.zeros(0)
    if not flat_states or len(flat_states) != len(flat_learned):
        return None
    use = list(keys) if keys else memory_keys(flat_states, max_values)
    labels = [json.dumps({k: s.get(k) for k in use}, sort_keys=True) for s in flat_states]
    true_labels = [lab for lab, _ in Counter(labels).most_common()]
    index = {lab: i for i, lab in enumerate(true_labels)}
    joint = np.zeros((len(true_labels), max(int(n_states), int(flat_learned.max()) + 1)), dtype=np.int64)
    np.add.at(joint, (np.array([index[lab] for lab in labels]), flat_learned), 1)
    n = int(joint.sum())
    mapping = {int(c): true_labels[int(np.argmax(joint[:, c]))] for c in range(joint.shape[1]) if joint[:, c].any()}
    acc = 100.0 * float(joint.max(axis=0).sum()) / n
    p = joint / n
    pt, pl = p.sum(axis=1, keepdims=True), p.sum(axis=0, keepdims=True)
    nz = p > 0
    mi = float((p[nz] * np.log2(p[nz] / (pt @ pl)[nz])).sum())
    ht = float(-(pt[pt > 0] * np.log2(pt[pt > 0])).sum())
    return StateRecovery(acc, max(mi, 0.0), ht, n, use, joint, true_labels, mapping)


__all__ = ["Filtered", "StateRecovery", "change_point_accuracy", "change_point_mask", "filter_trace",
           "memory_keys", "state_recovery"]

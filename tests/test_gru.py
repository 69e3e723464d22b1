"""The GRU baseline needs to carry a hidden state, not just read x_t and y_{t-1}.

Why these tests: a GRU whose hidden state never reaches the prediction (a wrong gate order in the numpy
filter, stored segment states dropped, the head reading the input) still learns every reactive or
"repeat the last action" behaviour, because y_{t-1} is one of its inputs. A period-4 action pattern under
noise perceptions separates the two: after the three "0" actions only a counter says whether "1" comes next,
so a model with a one-step window is held at 75 % while a working GRU reaches ~100 %.
"""

from __future__ import annotations

import numpy as np
import pytest

from lfo_learner.data.traces import Trace
from lfo_learner.models.base import evaluate
from lfo_learner.models.gru import GRUModel, gru_available
from lfo_learner.models.window import BNkModel

pytestmark = pytest.mark.skipif(not gru_available(), reason="PyTorch not installed (pip install torch==2.13.0)")

A = 3
CARDS = (2, 2, 3)
PATTERN = (0, 0, 0, 1)


def counting_trace(seed: int, T: int = 400) -> Trace:
    """Actions cycle 0 0 0 1 from a random phase; the perceptions are irrelevant noise."""
    rng = np.random.default_rng(seed)
    x = np.stack([rng.integers(0, c, T) for c in CARDS], axis=1)
    phase = int(rng.integers(len(PATTERN)))
    y = np.asarray([PATTERN[(phase + t) % len(PATTERN)] for t in range(T)])
    return Trace(x=x, y=y, x_cards=CARDS, n_actions=A)


TRAIN = [counting_trace(s) for s in range(4)]
TEST = [counting_trace(100 + s) for s in range(2)]


def test_a_one_step_window_cannot_count():
    """The task's premise: x_t and y_{t-1} alone leave the step after "0" ambiguous (at most 75 % + noise fit)."""
    acc = evaluate(BNkModel(k=2).fit(TRAIN), TEST).accuracy
    assert acc < 80.0


def test_gru_learns_to_count_with_its_hidden_state():
    model = GRUModel(hidden=16, epochs=150, seed=0).fit(TRAIN)
    assert evaluate(model, TEST).accuracy > 97.0


def test_gru_default_fit_is_deterministic_and_leaves_torch_settings_alone():
    import torch

    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    a = GRUModel(hidden=8, epochs=20, seed=3).fit(TRAIN)
    b = GRUModel(hidden=8, epochs=20, seed=3).fit(TRAIN)
    for name, arr in a.get_arrays().items():
        np.testing.assert_array_equal(arr, b.get_arrays()[name])
    assert torch.get_num_threads() == threads
    assert torch.are_deterministic_algorithms_enabled() == deterministic
    assert a.fit_stats_["epochs"] == 20

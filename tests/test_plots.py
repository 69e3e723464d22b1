"""The belief plot keeps to the states that hold the belief when a model has many (restarts x components)."""

from __future__ import annotations

import re

import numpy as np

from lfo_learner.tools.plots import belief_heatmap, shown_states


def test_a_large_belief_shows_the_states_with_the_highest_peak_in_index_order(tmp_path) -> None:
    rng = np.random.default_rng(0)
    b = rng.dirichlet(np.full(144, 0.05), size=50) * 0.1
    b[:, [5, 77, 140]] += np.array([0.3, 0.3, 0.3])  # three states that clearly hold the belief
    b /= b.sum(axis=1, keepdims=True)
    rows = shown_states(b, 8)
    assert len(rows) == 8 and list(rows) == sorted(rows) and {5, 77, 140} <= set(rows.tolist())
    np.testing.assert_array_equal(shown_states(b[:, :6], 8), np.arange(6))  # few states: all of them
    path = belief_heatmap(b, rng.integers(0, 5, 50), rng.integers(0, 5, 50), list("abcde"), tmp_path / "b.png",
                          max_rows=8)
    assert path.exists() and path.stat().st_size > 1000


def test_the_terminal_monitor_shows_the_most_probable_states_of_a_large_belief() -> None:
    from rich.console import Console

    from lfo_learner.tools.monitor_view import BELIEF_ROWS, MonitorState, render

    state = MonitorState()
    belief = [0.0] * 144
    belief[3], belief[120] = 0.7, 0.3
    state.on_scan(100)
    state.on_predicted(100, 1)
    state.on_actual(100, 1)
    state.on_belief(100, belief)
    console = Console(record=True, width=120)
    console.print(render(state))
    text = console.export_text()
    assert f"({BELIEF_ROWS} of 144 states: the most probable)" in text
    assert "c3 " in text and "0.70" in text and "c120" in text and "0.30" in text
    assert len(re.findall(r"\bc\d+\s", text)) == BELIEF_ROWS

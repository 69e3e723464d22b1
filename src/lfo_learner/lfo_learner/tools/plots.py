"""Plots where a picture says more: the learned memory at work, accuracy per expert, EM curves.

matplotlib with the non-interactive Agg backend (no display needed); every function writes one PNG.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: str | Path) -> Path:
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def shown_states(belief: np.ndarray, max_rows: int) -> np.ndarray:
    """The states a belief plot shows: all of them, or the ``max_rows`` with the highest peak, in index order."""
    b = np.asarray(belief, dtype=float)
    n = b.shape[1] if b.ndim == 2 else 0
    if n <= max_rows:
        return np.arange(n)
    if not len(b):  # no step yet: no peak to rank by
        return np.arange(max_rows)
    return np.sort(np.argsort(-b.max(axis=0), kind="stable")[:max_rows])


def belief_heatmap(belief: np.ndarray, actual: Sequence[int] | None, predicted: Sequence[int] | None,
                   action_names: Sequence[str], path: str | Path, title: str = "", max_steps: int = 300,
                   max_rows: int = 32) -> Path:
    """Belief over C_t (rows = states, columns = steps) above the actual and predicted actions.

    A model with more than ``max_rows`` states (restarts and trace-cluster components multiply |C|) shows the
    ``max_rows`` states with the highest peak belief over the plotted steps, in index order, labelled by index:
    the others hold almost no mass, and one row per state would make the picture unreadable."""
    plt = _plt()
    b = np.asarray(belief, dtype=float)[:max_steps]
    T, n_all = b.shape if b.ndim == 2 else (0, 0)
    rows = shown_states(b, max_rows)
    if n_all > max_rows:
        title = f"{title or 'belief over the hidden state'} ({max_rows} of {n_all} states: highest peak belief)"
    n_states = len(rows)
    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(12, 2.2 + 0.25 * n_states), sharex=True,
                                   gridspec_kw={"height_ratios": [max(n_states, 2), 2.5]})
    im = ax0.imshow(b[:, rows].T, aspect="auto", interpolation="nearest", cmap="viridis", vmin=0, vmax=1)
    ax0.set_ylabel("hidden state c")
    ax0.set_yticks(range(n_states))
    ax0.set_yticklabels([str(int(r)) for r in rows])
    fig.colorbar(im, ax=ax0, fraction=0.02, pad=0.01, label="p(C_t = c)")
    steps = np.arange(T)
    if actual is not None:
        ax1.scatter(steps, np.asarray(actual)[:T], s=12, marker="s", label="expert", color="tab:blue")
    if predicted is not None:
        ax1.scatter(steps, np.asarray(predicted)[:T], s=6, marker="o", label="predicted", color="tab:orange")
    ax1.set_yticks(range(len(action_names)))
    ax1.set_yticklabels(action_names)
    ax1.set_xlabel("step")
    ax1.legend(loc="upper right", fontsize=7, ncol=2)
    ax0.set_title(title or "belief over the hidden state, with actions")
    return _save(plt, fig, path)


def accuracy_bars(table: Mapping[str, Mapping[str, float]], path: str | Path, title: str = "",
                  ylabel: str = "actions predicted correctly (%)") -> Path:
    """Grouped bars: rows of ``table`` (experts) x columns (models), accuracy (or ``ylabel``) in percent."""
    plt = _plt()
    rows = [r for r in table if r != "Avg"] + (["Avg"] if "Avg" in table else [])
    cols = list(next(iter(table.values())).keys()) if table else []
    fig, ax = plt.subplots(figsize=(11, 4))
    width = 0.8 / max(len(cols), 1)
    for j, c in enumerate(cols):
        vals = [table[r].get(c, np.nan) for r in rows]
        ax.bar(np.arange(len(rows)) + j * width, vals, width, label=c)
    ax.set_xticks(np.arange(len(rows)) + 0.4 - width / 2)
    ax.set_xticklabels(rows)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 100)
    # below the tick labels, however many lines they take
    lines = max((str(r).count("\n") + 1 for r in rows), default=1)
    ax.legend(ncol=len(cols), fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.06 - 0.06 * lines))
    ax.set_title(title)
    return _save(plt, fig, path)


def loglik_curves(curves: Mapping[str, Sequence[Sequence[float]]], path: str | Path, title: str = "") -> Path:
    """EM (penalised) log-likelihood per iteration, one panel per label, one line per restart."""
    plt = _plt()
    n = max(len(curves), 1)
    fig, axes = plt.subplots(1, n, figsize=(3.2 * n, 3), squeeze=False)
    for ax, (label, runs) in zip(axes[0], curves.items()):
        for run in runs:
            ax.plot(np.arange(1, len(run) + 1), run, lw=1)
        ax.set_title(label, fontsize=9)
        ax.set_xlabel("EM iteration")
    axes[0][0].set_ylabel("log-likelihood per step")
    fig.suptitle(title)
    return _save(plt, fig, path)


def state_recovery_map(joint: np.ndarray, true_labels: Sequence[str], path: str | Path, title: str = "",
                       max_rows: int = 24) -> Path:
    """Which learned state holds which piece of the expert's memory: p(true state | learned state).

    Columns are the learned states (argmax of the belief), rows the expert's true states (most frequent first);
    each column sums to 1, and the column header gives how many steps the learned state was the argmax.
    """
    plt = _plt()
    j = np.asarray(joint, dtype=float)[:max_rows]
    used = np.nonzero(np.asarray(joint).sum(axis=0) > 0)[0]
    j = j[:, used]
    cond = j / np.maximum(np.asarray(joint, dtype=float)[:, used].sum(axis=0, keepdims=True), 1.0)
    fig, ax = plt.subplots(figsize=(1.2 + 0.45 * len(used), 1.5 + 0.32 * len(j)))
    im = ax.imshow(cond, aspect="auto", interpolation="nearest", cmap="magma", vmin=0, vmax=1)
    ax.set_xticks(range(len(used)))
    ax.set_xticklabels([f"c{c}\n{int(np.asarray(joint)[:, c].sum())}" for c in used], fontsize=7)
    ax.set_yticks(range(len(j)))
    ax.set_yticklabels([_short_label(t) for t in true_labels[:max_rows]], fontsize=7)
    ax.set_xlabel("learned state (steps as argmax)")
    ax.set_ylabel("expert's true state")
    fig.colorbar(im, ax=ax, fraction=0.03, pad=0.02, label="p(true | learned)")
    ax.set_title(title or "state recovery")
    return _save(plt, fig, path)


def _short_label(label: str) -> str:
    """A JSON state label as ``k=v`` pairs (compact, for tick labels)."""
    import json

    try:
        obj = json.loads(label)
    except ValueError:
        return label
    if isinstance(obj, dict):
        return ", ".join(f"{k}={v}" for k, v in obj.items())
    return str(obj)

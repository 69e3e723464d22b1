"""Supervised bins: a continuous feature's edges chosen from the demonstrations, so a bin boundary sits where
the demonstrator's decisions change, not where a person guessed or where the data's quantiles happen to fall.

Why: a memory model predicts "keep doing what you did" well from its own state; what it needs from the
perception is *when* to change, and a boundary a few centimetres from the range at which the demonstrator
turns leaves the turn onset unpredictable from the bins (lfo issue 10: on the robot world LfODBN got fewer
change points right than the memoryless BN). A spec asks for it with ``bins: {quantiles: q, supervised: K}``:

1. the q - 1 quantile edges over the feature's values are the *candidates* (:func:`~lfo_learner.data.dataset.fit_spec`,
   unsupervised, as for plain learned bins); traces are read with them (feature values 0..q-1);
2. :func:`select_bins` keeps K - 1 of them per feature, greedily, each time the one that most lowers the
   empirical conditional entropy H(Y_t | bin, Y_{t-1}) over the labelled steps (the previous *executed*
   action: what the demonstrator reacts to). Conditioning on Y_{t-1} scores a cut by what it says about the
   action *changing*, which is what a model with memory cannot get from its state; on the development rooms
   it beat the plain H(Y_t | bin) on change points (docs/feature_cpts.md, "Supervised bins");
3. :func:`recode` maps the candidate-level values to the chosen bins (a chosen bin is a union of adjacent
   candidate bins, so this equals reading the raw values with the chosen edges, as a test checks).

The result is a spec with plain ``bins: [...]`` edges, stored with the model like any fitted spec. Only
training steps choose the edges: :func:`~lfo_learner.learning.training.train_from_bags` on the bags it learns
from (``lfo train``), and leave-one-out experiments per fold on the training traces (:func:`fold_bins`);
:func:`~lfo_learner.data.dataset.load_traces` leaves traces on the candidate edges. The candidates
themselves are quantiles of the perception values of every bag the experiment reads, the held-out one's
included: unsupervised, as for plain learned bins, and never its actions. Pure numpy.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from lfo_learner.data.errors import UnfittedSpecError
from lfo_learner.data.spec import FeatureSpec
from lfo_learner.data.traces import Trace

__all__ = ["select_bins", "recode", "fold_bins", "conditional_entropy"]


def conditional_entropy(keys: np.ndarray, y: np.ndarray, n_actions: int) -> float:
    """Plug-in H(Y | key) in nats, times the number of steps (so gains add across steps)."""
    _, k = np.unique(keys, return_inverse=True)
    counts = np.zeros((int(k.max()) + 1 if len(k) else 0, int(n_actions)))
    np.add.at(counts, (k, y), 1.0)
    return _entropy_of_counts(counts)


def _steps(traces: Sequence[Trace]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, y, previous executed action) over every step but each trace's first (it has no previous action)."""
    xs, ys, prev = [], [], []
    for tr in traces:
        if len(tr) < 2:
            continue
        xs.append(tr.x[1:])
        ys.append(tr.y[1:])
        prev.append(tr.executed_actions()[:-1])
    if not xs:
        raise UnfittedSpecError("supervised bins need labelled traces of at least 2 steps to choose their edges")
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(prev)


def _entropy_of_counts(counts: np.ndarray) -> float:
    """H(Y | row) times the steps, from counts of (row..., y) with y on the last axis."""
    c = counts.reshape(-1, counts.shape[-1])
    n = c.sum(axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        logp = np.where(c > 0, np.log(c / np.maximum(n, 1.0)), 0.0)
    return float(-(c * logp).sum())


def _choose_cuts(values: np.ndarray, n_values: int, candidates: Sequence[int], y: np.ndarray, prev: np.ndarray,
                 n_actions: int, n_cuts: int) -> list[int]:
    """Greedy forward selection of cut positions (a cut c sends candidate values >= c up one bin). The steps
    are counted once per (candidate value, previous action, action); a cut set's score sums those counts."""
    A = int(n_actions)
    table = np.zeros((int(n_values), A, A))
    np.add.at(table, (values, prev, y), 1.0)
    fine = np.arange(int(n_values))
    chosen: list[int] = []
    for _ in range(min(n_cuts, len(candidates))):
        best, best_c = np.inf, None
        for c in candidates:
            if c in chosen:
                continue
            cuts = sorted([*chosen, c])
            grouped = np.zeros((len(cuts) + 1, A, A))
            np.add.at(grouped, np.searchsorted(cuts, fine, side="right"), table)
            h = _entropy_of_counts(grouped)
            if h < best - 1e-9:  # ties: the lower cut (candidates are in increasing order)
                best, best_c = h, c
        chosen.append(int(best_c))
    return sorted(chosen)


def select_bins(spec: FeatureSpec, traces: Sequence[Trace]) -> FeatureSpec:
    """``spec`` with every supervised feature's edges chosen on ``traces`` (read with ``spec``'s candidate
    edges); ``spec`` itself if it has no supervised bins. Candidate edges of equal value are one candidate."""
    if not spec.needs_selection:
        return spec
    if any(f.needs_fit for f in spec.features):
        raise UnfittedSpecError("supervised bins choose among fitted quantile edges: fit the spec first (fit_spec)")
    x, y, prev = _steps(traces)
    feats = list(spec.features)
    for i, f in enumerate(feats):
        if not f.needs_selection:
            continue
        edges = np.asarray(f.bins, dtype=np.float64)
        # cut c (1-based) is edge c - 1; of equal edges keep the first (the candidate bin between is empty)
        cands = [c for c in range(1, len(edges) + 1) if c == 1 or edges[c - 1] > edges[c - 2]]
        cuts = _choose_cuts(x[:, spec.x_column(i)], len(edges) + 1, cands, y, prev, spec.n_actions, f.supervised - 1)
        feats[i] = dataclasses.replace(f, bins=tuple(float(edges[c - 1]) for c in cuts), quantiles=0, supervised=0)
    return spec.learned(features=tuple(feats))


def recode(traces: Sequence[Trace], candidate: FeatureSpec, chosen: FeatureSpec) -> list[Trace]:
    """Traces read with ``candidate``'s edges, as if read with ``chosen``'s (from :func:`select_bins`)."""
    maps = []
    for fc, fs in zip(candidate.features, chosen.features):
        if fc.needs_selection and not fs.needs_selection:
            # a chosen edge is candidate edge c - 1 (the first of equal ones): candidate values >= c go above it
            cand = np.asarray(fc.bins, dtype=np.float64)
            maps.append(np.searchsorted(cand, np.asarray(fs.bins, dtype=np.float64), side="left") + 1)
        else:
            maps.append(None)
    if all(m is None for m in maps):
        return list(traces)
    fitted = chosen.to_dict()
    out = []
    for tr in traces:
        x = tr.x.copy()
        for i, cuts in enumerate(maps):
            if cuts is not None:
                c = chosen.x_column(i)
                x[:, c] = np.searchsorted(cuts, tr.x[:, c], side="right")
        out.append(dataclasses.replace(tr, x=x, x_cards=chosen.x_cards, meta={**tr.meta, "fitted_spec": fitted}))
    return out


def fold_bins(spec: FeatureSpec, train: Sequence[Trace], test: Sequence[Trace]) -> tuple[FeatureSpec, list[Trace],
                                                                                        list[Trace]]:
    """One fold (or, with no ``test``, one training set): edges chosen on ``train`` only, both sides recoded."""
    chosen = select_bins(spec, train)
    return chosen, recode(train, spec, chosen), recode(test, spec, chosen)

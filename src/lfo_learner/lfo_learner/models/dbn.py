"""LfODBN and IOHMM (the paper's assumption 3): a discrete hidden internal state C_t, learned by MAP-EM.

Model, per step t of an episode (X perception, C hidden state with ``n_states`` values, Y action)::

    p(C_1)                                   start_
    p(C_t | C_{t-1}, X_t, Y_{t-1})           LfODBN  (IOHMM: p(C_t | C_{t-1}, X_t), no action feedback)
    p(Y_t | C_t, X_t)

X is used as its joint value (:meth:`Trace.x_index`), but tables are kept only for the contexts the
training traces contain (a context is x for the emission, (x, y_{t-1}) for the LfODBN transition): the
paper's 8 bits give 256 perception values, of which an expert shows 20-50. Every other context uses the
*back-off* distribution, p(Y | C) resp. p(C' | C, Y_{t-1}) (IOHMM: p(C' | C)), so unseen perceptions online
give a sensible prediction instead of 0/0.

Prior and objective (why the EM trace is monotone). Each context table theta_{c,x} = p(. | c, x) gets a
penalty pulling it toward the back-off phi_c, which is itself a parameter learned jointly::

    J(theta, phi) = log p(y | x; theta) - alpha * sum_{c, x in S} KL(phi_c || theta_{c,x})
                    + eps * sum_{all rows} sum_k log theta_k

S is the set of contexts present in the training traces (fixed: X and Y are observed), alpha is
``emit_prior`` / ``trans_prior``, eps ``pseudo_count`` (a fixed symmetric Dirichlet(1 + eps) on every row,
including p(C_1)). exp(alpha * sum_k phi_k log theta_k) is the Dirichlet(1 + alpha phi) kernel, so this is
MAP with a Dirichlet prior whose mean phi is fitted too (a hierarchical prior; the -KL form adds an entropy
term on phi that keeps the maximisation closed-form). EM maximises J exactly by block coordinates:

* E-step: expected counts n under the current parameters (exact forward-backward).
* theta-step: theta_{c,x} proportional to n_{c,x} + alpha phi_c + eps (the exact maximiser given phi).
* phi-step: phi_c proportional to exp(mean_{x in S} log theta_{c,x}) (the exact maximiser given theta).

Each step cannot decrease Q(theta | theta_old) + penalty, hence (generalised EM) J never decreases: the
recorded ``loglik_history_`` is J per iteration, and the tests check it is monotone. With alpha = eps = 0
this is plain maximum-likelihood EM (the paper's setting); the back-off is then the pooled ML estimate,
which only serves contexts absent from training and so does not enter J.

Why restarts and the init: EM started from uniform CPTs stays there (every state is the same), and
from random CPTs it rarely discovers memory that must persist over many steps (the zig-zag expert's
vertical direction: credit "diffuses" as in Bengio & Frasconi's IOHMM analysis). ``init="history"``
therefore labels each step by its last d *distinct* actions (runs collapsed, "RRRDD" -> (R, D)), gives
the K most frequent labels a state each, softens the labelling (30 % random) and starts EM from the
M-step of those soft counts; restart r uses d = ``history_depths[r % len]``. A negative d labels by the last
|d| actions as they are, runs kept ("RRRDD" -> R, D, D for d = -3): what a clock needs, such as SEQ's position
in its sequence, where "after one D" and "after two D" are different states that collapsed labels merge (on
the development maps, a d = -3 restart in place of d = 1 took SEQ from 87-93 % to 100 %, the others unchanged;
docs/feature_cpts.md). ``init="random"`` draws
random transition rows per back-off group and per context and random emission rows mixed with the
empirical p(Y | X). The restart with the highest final J is kept (``restart_histories_`` holds every
curve). ``n_states="auto"`` picks |C| from ``state_candidates`` by held-out log-likelihood within the
training traces (a third of the traces held out, or the last quarter of a single trace).

Unseen contexts (``unseen``): ``"backoff"`` uses phi; ``"nearest"`` (default) averages the tables of the
training contexts whose perception differs in the fewest features (same y_{t-1} for transitions), since
a new map mostly shows a known perception with one more bit set. It only changes predictions on
contexts absent from training, so it does not enter J.

Feature CPTs (``cpt``, lfo issue 10). ``"tabular"`` is all of the above. ``"features"`` makes both conditionals
log-linear in the perception's features, p(Y | C=c, x) = softmax(W_c . phi(x) + U_{c,x}) and
p(C' | C=i, x, y_{t-1}) = softmax(V_{i,y} . phi(x) + U_{i,x,y}) (phi: one-hot per feature value, optionally
pairs; U: an L2-penalised residual per context seen in training), see :mod:`lfo_learner.models.feature_cpt`;
``"emission"`` does so for the emission only and keeps the tabular back-off transition. The E-step is
unchanged: each iteration computes the tables of the observed contexts from the weights and gathers them as
above, and an unseen context's row is computed from its features (``unseen`` does not apply). The M-step is
a weighted logistic regression on the expected counts by a few warm-started L-BFGS steps that never
decrease Q, so EM is a generalised EM and J = log p(y | x) - L2 penalty (+ the start's pseudo-count term,
+ the tabular transition's prior for ``"emission"``) is monotone, as the tests check. The E-step itself is
one injectable call (:meth:`DBNModel._fit_em`, ``estep=``) for distributed runs.

Data sources (lfo issue 14). EM reads the data only through a *source*: the context keys (a union), the
empirical p(Y | X) and the history init's counts, the E-step and the final log-likelihood (sums over traces).
:meth:`DBNModel.fit` uses a :class:`LocalSource` (one shard of flattened traces in this process);
:meth:`DBNModel.fit_source` takes any other, e.g. :class:`lfo_learner.learning.cluster.ClusterSource` whose
shards live on Dask workers, and gives the same fit up to floating-point summation order. Hence the history
init's random softening is drawn per trace from (random_state, restart, the trace's global index) rather than
from one stream over all steps, and restarts and ``"auto"`` candidates are separate fits the source may run
in parallel.

Restarts as a mixture (``combine="mixture"``, the LfODBN default): instead of keeping only the restart
with the highest J, the R restarts are returned as one model with C = (restart, state): start weights 1/R,
block-diagonal transitions (no switching between restarts), emissions side by side. It is exactly the
Bayesian model average of the restarts: the filter's mass on block r is p(restart r | past of this trace),
so a test trace "chooses" the restart that explains it, online. Same arrays, same filter, R x |C| states
(``n_states_``); the EM histories are still per restart (``loglik_history_`` = the best one, monotone), but
``score`` is the mixture's. ``combine="best"`` keeps the single best restart (IOHMM default).
``init_modes`` > 1 (off by default) gives each trace a random block of states in the history init.

Trace clusters (``trace_clusters`` = k >= 2; the class default is off, the recommended setting uses 6): after the
restarts, the training traces are clustered (k-means on each trace's histogram of its last two actions, then
rounds of reassigning every trace to the cluster model that explains it best), one more model is fitted per
cluster, and their blocks join the mixture: the model and its k components each get start weight 1 / (k + 1).
With no more traces than k, every trace is a cluster of its own (no k-means): k-means with k = 2 put the one
2x2-vacuum trace of a development fold with the five 1x1 ones, and a component of its own kept its memory. A
test trace then finds, online, the component of the traces it behaves like (an 8x8 map where EXP stops after ~50
steps, or a 32x32 map it explores all run; a vacuum that shifts one row or two). Still the same arrays and filter
arithmetic; a component's row for a context it never saw is its own unseen row. ``trace_cluster_init="split"``
starts the clusters from the traces the model explains worst instead of k-means. A controller drives with
:meth:`DBNModel.control_filter`, the model's own block only (``control_states_`` states, stored in the file): when
the learner's own actions weigh the components, one that explains its slips gains the belief, and on development
maps it drove worse. It needs the traces' pieces and scores as sources (:meth:`LocalSource.subset`,
:meth:`LocalSource.trace_scores`), which a cluster source answers too.

Episode cache (``episode_cache`` = beta > 0; off by default, the recommended setting uses beta 2 over the last
``episode_cache_order`` = 8 actions): the prediction, not the model. Where the run has met the same perception
(without a spec's history features) after the same last executed actions before, the predicted distribution
becomes the Dirichlet posterior of the expert's actions there in this run with the model's prediction as prior
(:class:`EpisodeCache`). The filter and :meth:`DBNModel.predict_proba_trace` apply it alike; EM never sees it;
a controller's filter has none.

Defaults: chosen on leave-one-map-out runs over a *development* set of 28 random-rectangle maps (4 groups
of 7: five 8..16-cell maps with a 1x1 vacuum and two 20..32-cell maps with a 2x2 vacuum, 1000 steps per
expert, an expert seed per map), never on the evaluation maps: |C| = 16, 50 iterations, 3 restarts
combined as a mixture; LfODBN alpha = 3 / 3 with the history init, IOHMM alpha = 10 / 10 with the random
init, best restart (without Y_{t-1} in the transition the IOHMM needs more sharing). The class default is
``cpt="tabular"``; the recommended LfODBN setting (:data:`lfo_learner.learning.training.DEFAULTS`) uses the
feature emission (``cpt="emission"``), chosen on development maps (docs/feature_cpts.md). :func:`paper_config`
gives the paper's setting (the one definition: ``lfo train --setting paper`` and the paper setting of
``lfo experiment table1`` read it too).
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Sequence

import numpy as np
from sklearn.base import clone

from lfo_learner.data.traces import Trace
from lfo_learner.errors import ModelConfigError, TraceMismatchError
from lfo_learner.models import feature_cpt
from lfo_learner.models import inference as fb
from lfo_learner.models.base import (
    Filter,
    Model,
    Progress,
    TraceModelMixin,
    check_positive_float,
    check_positive_int,
)
from lfo_learner.models.tables import lookup

__all__ = ["DBNModel", "IOHMM", "DBNFilter", "paper_config", "CPT_KINDS", "CPT_STATE_WEIGHTS"]

#: The E-step of :meth:`DBNModel._fit_em`: params -> (loglik, start counts, transition counts, emission counts).
EStep = Callable[[dict[str, Any]], tuple[float, np.ndarray, np.ndarray, np.ndarray]]

#: Parameterisations of the two conditionals (hyper-parameter ``cpt``).
CPT_KINDS: tuple[str, ...] = ("tabular", "features", "emission")
#: Whether a feature CPT's rows weigh the features per hidden state (hyper-parameter ``cpt_state_weights``).
CPT_STATE_WEIGHTS: tuple[str, ...] = ("features", "bias")
#: How trace clusters start (``trace_cluster_init``): k-means on action histograms, or split off the worst-fit traces.
TRACE_CLUSTER_INITS: tuple[str, ...] = ("kmeans", "split")
#: L-BFGS iterations of one feature-CPT M-step (warm-started; the first, from zero weights, gets more).
_LBFGS_ITER = 3
_LBFGS_ITER_INIT = 50
#: Pseudo-counts per row with which a random tabular start is turned into feature weights.
_INIT_ROW_COUNT = 10.0

#: Hyper-parameters of the paper's runs (|C| = 4, 20 EM iterations, one start, plain ML CPTs), for LfODBN and
#: IOHMM alike. ``combine`` is left at each class's default: with one restart there is nothing to combine.
PAPER_CONFIG: dict[str, Any] = {
    "n_states": 4,
    "n_iter": 20,
    "tol": 0.0,
    "n_restarts": 1,
    "emit_prior": 0.0,
    "trans_prior": 0.0,
    "pseudo_count": 0.0,
    "init": "random",
    "unseen": "backoff",
    "cpt": "tabular",
}


def paper_config() -> dict[str, Any]:
    """Keyword arguments reproducing the paper's setting (for ``DBNModel(**paper_config())`` or ``IOHMM``)."""
    return dict(PAPER_CONFIG)


#: Steps per call of the history init's soft-count kernel (bounds its (steps, K) scratch array).
_INIT_CHUNK = 1 << 16


@dataclass
class _Data:
    """Traces flattened for the kernels: per step y and the two context keys. Also EM's *shard*: every
    computation EM needs from the data is a method here whose result reduces across shards (a union of
    context keys, a sum of counts), so a cluster holds one ``_Data`` per bag group on each worker and the
    client never sees a step (:mod:`lfo_learner.learning.cluster`); locally there is one.

    ``index`` is each trace's position in the fit's global trace order: the history init's per-trace random
    draws are seeded by it, so they do not depend on how the traces are sharded.
    """

    offsets: np.ndarray  # (n_traces + 1,)
    y: np.ndarray  # (N,)
    tkey: np.ndarray  # (N,) transition context key x * A' + y_{t-1}; -1 at trace starts
    ekey: np.ndarray  # (N,) emission context key = joint x
    n_fb: int  # A' = number of back-off groups of the transition (n_actions, or 1 for IOHMM)
    index: np.ndarray | None = None  # (n_traces,) global trace index; None = 0, 1, ...
    tctx: np.ndarray | None = field(default=None, repr=False)  # per step: index into the bound tkeys
    ectx: np.ndarray | None = field(default=None, repr=False)
    _hist: dict[int, np.ndarray] = field(default_factory=dict, repr=False)  # history keys per depth (init)

    def __post_init__(self) -> None:
        if self.index is None:
            self.index = np.arange(len(self.offsets) - 1, dtype=np.int64)

    @property
    def n_steps(self) -> int:
        return int(self.offsets[-1])

    @property
    def n_traces(self) -> int:
        return len(self.offsets) - 1

    @property
    def nbytes(self) -> int:
        """Bytes held (what a worker keeps in memory for this shard), history-init scratch included."""
        arrays = [self.offsets, self.y, self.tkey, self.ekey, self.index, self.tctx, self.ectx, *self._hist.values()]
        return int(sum(a.nbytes for a in arrays if a is not None))

    def __sizeof__(self) -> int:  # what Dask's memory accounting sees
        return self.nbytes + 200

    # --- the per-shard parts of EM (each sums or unions across shards) -------------------------------------
    def context_keys(self) -> tuple[np.ndarray, np.ndarray]:
        """Sorted unique transition / emission context keys of these steps (the union over shards is EM's)."""
        return np.unique(self.tkey[self.tkey >= 0]), np.unique(self.ekey)

    def bind(self, tkeys: np.ndarray, ekeys: np.ndarray) -> None:
        """Per step, the index of its context in the (global, sorted) key arrays: what the kernels read."""
        mask = self.tkey >= 0
        tctx = np.full(len(self.tkey), -1, dtype=np.int64)
        tctx[mask] = np.searchsorted(tkeys, self.tkey[mask])
        self.tctx, self.ectx = tctx, np.searchsorted(ekeys, self.ekey).astype(np.int64)

    def action_counts(self, n_ectx: int, n_actions: int) -> np.ndarray:
        """(n_ectx, A) counts of each action per emission context (for the empirical p(Y | X) of the init)."""
        out = np.zeros((n_ectx, n_actions))
        np.add.at(out, (self.ectx, self.y), 1.0)
        return out

    def history_keys(self, depth: int, n_actions: int) -> np.ndarray:
        if depth not in self._hist:
            self._hist[depth] = _history_keys(self, depth, n_actions)
        return self._hist[depth]

    def history_key_counts(self, depth: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
        """Unique history keys of these steps with their counts (summed across shards by key)."""
        return np.unique(self.history_keys(depth, n_actions), return_counts=True)

    def init_counts(
        self,
        depth: int,
        n_actions: int,
        keys: np.ndarray,
        state_of: np.ndarray,
        K: int,
        noise: float,
        modes: int,
        seed: Sequence[int],
        n_tctx: int,
        n_ectx: int,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Soft counts of the history init (see :meth:`DBNModel._fit_restart`): each step's state is
        ``state_of`` of its history key (``keys`` sorted, global), softened by ``noise`` x a Dirichlet draw;
        with ``modes`` > 1 each trace also draws a block of states. The random draws of trace ``index[k]``
        come from ``default_rng([*seed, index[k]])``: the same whichever shard holds the trace."""
        hard = np.asarray(state_of, dtype=np.int64)[np.searchsorted(keys, self.history_keys(depth, n_actions))]
        ks = K // modes if modes > 1 else K
        eye = np.eye(K)
        cs, ct, ce = np.zeros(K), np.zeros((n_tctx, K, K)), np.zeros((n_ectx, n_actions, K))
        k0 = 0
        while k0 < self.n_traces:
            k1 = k0 + 1
            while k1 < self.n_traces and self.offsets[k1 + 1] - self.offsets[k0] <= _INIT_CHUNK:
                k1 += 1
            s0, s1 = int(self.offsets[k0]), int(self.offsets[k1])
            gam = np.empty((s1 - s0, K))
            for k in range(k0, k1):
                a, b = int(self.offsets[k]) - s0, int(self.offsets[k + 1]) - s0
                rng = np.random.default_rng([*(int(v) for v in seed), int(self.index[k])])
                lab = hard[s0 + a : s0 + b] + (int(rng.integers(0, modes)) * ks if modes > 1 else 0)
                gam[a:b] = (1 - noise) * eye[lab] + noise * rng.dirichlet(np.ones(K), size=b - a)
            sl = slice(s0, s1)
            c = fb.soft_counts(gam, self.tctx[sl], self.ectx[sl], self.y[sl], self.offsets[k0 : k1 + 1] - s0,
                               n_tctx, n_ectx, n_actions)
            cs, ct, ce = cs + c[0], ct + c[1], ce + c[2]
            k0 = k1
        return cs, ct, ce

    def estep(self, start: np.ndarray, trans: np.ndarray, emit: np.ndarray) -> tuple[float, Any, Any, Any]:
        """(log p(y | x), start, transition, emission expected counts) of these traces (sums over traces)."""
        ll, cs, ct, ce, _ = fb.batch_estep(start, trans, emit, self.tctx, self.ectx, self.y, self.offsets)
        return ll, cs, ct, ce

    def loglik(self, start: np.ndarray, trans: np.ndarray, emit: np.ndarray) -> float:
        return float(fb.batch_loglik(start, trans, emit, self.tctx, self.ectx, self.y, self.offsets).sum())

    def score(self, model: DBNModel) -> float:
        """Total log p(y | x) under a fitted model (its unseen-context tables included): :meth:`DBNModel.score`."""
        return float(self.trace_scores(model)[2].sum())

    def trace_scores(self, model: DBNModel) -> tuple[str, np.ndarray, np.ndarray, np.ndarray]:
        """Per trace: ("scores", global index, log p(y | x) under ``model``, steps); shards' results concatenate
        (``_reduce``), so one round scores every trace of a cluster source."""
        trans, emit, tctx, ectx = model._tables_for(self)
        ll = np.asarray(fb.batch_loglik(model.start_, trans, emit, tctx, ectx, self.y, self.offsets), dtype=float)
        return ("scores", np.asarray(self.index, dtype=np.int64), ll, np.diff(self.offsets).astype(np.int64))

    def select(self, rows: Sequence[tuple[int, int, int, int]]) -> _Data:
        """A new shard of trace pieces ``(trace k, start, stop, new global index)`` in that order; a piece
        starts a trace (its first step has no transition context), as :func:`_flatten` of sliced traces."""
        parts, lengths = [], []
        for k, a, b, _ in rows:
            s = int(self.offsets[k])
            parts.append((s + int(a), s + int(b)))
            lengths.append(int(b) - int(a))
        offsets = np.concatenate([[0], np.cumsum(np.asarray(lengths, dtype=np.int64))]).astype(np.int64)
        take = np.concatenate([np.arange(a, b) for a, b in parts]) if parts else np.zeros(0, dtype=np.int64)
        tkey = self.tkey[take]
        first = offsets[:-1][np.asarray(lengths, dtype=np.int64) > 0]
        tkey[first] = -1
        index = np.array([r[3] for r in rows], dtype=np.int64)
        return _Data(offsets=offsets, y=self.y[take], tkey=tkey, ekey=self.ekey[take], n_fb=self.n_fb, index=index)

    def release(self) -> None:
        """Drop the history-init scratch (kept only while the restarts start)."""
        self._hist.clear()


def _flatten(traces: Sequence[Trace], n_fb: int, first_index: int = 0) -> _Data:
    lengths = np.array([len(tr) for tr in traces], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    if len(traces):
        x = np.concatenate([tr.x_index() for tr in traces]).astype(np.int64)
        y = np.concatenate([tr.y for tr in traces]).astype(np.int64)
        done = np.concatenate([tr.executed_actions() for tr in traces]).astype(np.int64)
    else:
        x = y = done = np.zeros(0, dtype=np.int64)
    # teacher mode: the emission observes the label y_t, the transition is keyed by the action that was
    # executed at t-1 (what moved the world and the expert's state); both are y in a demonstration
    yprev = np.empty_like(y)
    if len(y):
        yprev[1:] = done[:-1]
    first = offsets[:-1][lengths > 0]
    yprev[first] = 0
    tkey = x * n_fb + (yprev if n_fb > 1 else 0)
    tkey[first] = -1
    index = np.arange(first_index, first_index + len(traces), dtype=np.int64)
    return _Data(offsets=offsets, y=y, tkey=tkey, ekey=x.copy(), n_fb=n_fb, index=index)


class LocalSource:
    """EM's data source for traces in this process: one :class:`_Data` shard (what :meth:`DBNModel.fit` uses).

    The source interface is what :meth:`DBNModel._fit_em` asks of the data, every answer a reduction over
    shards; :class:`lfo_learner.learning.cluster.ClusterSource` answers the same calls from workers.
    ``estep`` optionally replaces the E-step (and the final log-likelihood) by an injected call.
    """

    #: Restarts and |C| candidates run one after the other (numba is single-threaded here).
    parallel = False

    def __init__(self, data: _Data, estep: EStep | None = None, *, x_cards: Sequence[int] = (),
                 n_actions: int = 0, feature_names: Sequence[str] = (), action_names: Sequence[str] = (),
                 history_columns: int = 0) -> None:
        self.data = data
        self.n_fb = data.n_fb
        self._estep = estep
        self.x_cards, self.n_actions = tuple(x_cards), int(n_actions)
        self.feature_names, self.action_names = tuple(feature_names), tuple(action_names)
        self.history_columns = int(history_columns)

    @property
    def n_steps(self) -> int:
        return self.data.n_steps

    @property
    def n_traces(self) -> int:
        return self.data.n_traces

    def contexts(self) -> tuple[np.ndarray, np.ndarray]:
        tkeys, ekeys = self.data.context_keys()
        self.data.bind(tkeys, ekeys)
        return tkeys, ekeys

    def action_counts(self, n_ectx: int, n_actions: int) -> np.ndarray:
        return self.data.action_counts(n_ectx, n_actions)

    def history_key_counts(self, depth: int, n_actions: int) -> tuple[np.ndarray, np.ndarray]:
        return self.data.history_key_counts(depth, n_actions)

    def init_counts(self, *args: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self.data.init_counts(*args)

    def estep(self, params: dict[str, Any]) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        if self._estep is not None:
            return self._estep(params)
        return self.data.estep(params["start"], params["trans"], params["emit"])

    def loglik(self, params: dict[str, Any]) -> float:
        if self._estep is not None:
            return float(self._estep(params)[0])
        return self.data.loglik(params["start"], params["trans"], params["emit"])

    def subset(self, rows: Sequence[tuple[int, int, int | None]]) -> LocalSource:
        """Trace pieces ``(trace, start, stop or None)``, renumbered 0, 1, ... in that order."""
        off = self.data.offsets
        full = [(k, a, int(off[k + 1] - off[k]) if b is None else b, n) for n, (k, a, b) in enumerate(rows)]
        return LocalSource(self.data.select(full), x_cards=self.x_cards, n_actions=self.n_actions,
                           feature_names=self.feature_names, action_names=self.action_names,
                           history_columns=self.history_columns)

    def score(self, model: DBNModel) -> float:
        return self.data.score(model)

    def trace_scores(self, model: DBNModel) -> tuple[np.ndarray, np.ndarray]:
        """(log p(y | x) per trace, steps per trace) under ``model``, in trace order."""
        return ordered_scores(self.data.trace_scores(model), self.n_traces)

    def map(self, fn: Callable[[Any], Any], items: Sequence[Any]) -> list[Any]:
        return [fn(x) for x in items]

    def release(self) -> None:
        self.data.release()


def ordered_scores(part: tuple[str, np.ndarray, np.ndarray, np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
    """(log-likelihoods, steps) of traces 0..n-1 from a (reduced) :meth:`_Data.trace_scores` result."""
    _tag, index, ll, steps = part
    out_ll, out_steps = np.full(n, np.nan), np.zeros(n, dtype=np.int64)
    out_ll[index], out_steps[index] = ll, steps
    if np.isnan(out_ll).any():
        raise RuntimeError(f"trace scores cover {len(index)} of {n} traces")
    return out_ll, out_steps


def _normalize(a: np.ndarray, axis: int) -> np.ndarray:
    return a / a.sum(axis=axis, keepdims=True)


def _sub_progress(progress: Progress | None, lo: float, hi: float, prefix: str = "") -> Progress | None:
    if progress is None:
        return None
    return lambda msg, frac: progress(prefix + msg, lo + (hi - lo) * float(min(max(frac, 0.0), 1.0)))


class EpisodeCache:
    """The episode's own record of what the expert did, as a correction of the model's prediction.

    Key: the step's joint perception and the last ``order`` executed actions of the episode (fewer at its
    start). Where the key has come before in this episode, with counts n(a) of the actions the expert then
    took, the prediction is the posterior mean of a Dirichlet whose prior is the model's own prediction p with
    weight ``beta``: (n(a) + beta p(a)) / (sum n + beta). Unseen keys keep p unchanged.

    Why: a behaviour repeats its decisions within a run (ZZ's row changes, a loop the vacuum is caught in),
    and a model fitted on other maps can be wrong at such a decision in the same way every time (ZZ after the
    first of a 2x2 vacuum's two steps down; a map's own trap). The run itself then says what the expert does
    there. It changes only the prediction, never the belief over C_t, and only where the expert's actions are
    observed: a controller's filter has none (it would learn from its own actions).

    The key leaves out a spec's history features (the last features of x_t, ``key_divisor`` = the product of
    their cardinalities: the joint index is mixed radix, feature 0 most significant). They are computed from
    the run so far, such as the cells covered, so they differ between two passes of one decision, which the
    cache is there to recognise (development maps, seeds 1-4: ZZ 99.04 % keyed with them, 99.26 % without).
    """

    def __init__(self, beta: float, order: int, n_actions: int, key_divisor: int = 1) -> None:
        self.beta, self.order, self.n_actions = float(beta), int(order), int(n_actions)
        self.key_divisor = int(key_divisor)
        self.counts: dict[tuple, np.ndarray] = {}
        self._hist: tuple[int, ...] = ()
        self._key: tuple | None = None

    def predict(self, xi: int, p: np.ndarray) -> np.ndarray:
        self._key = (int(xi) // self.key_divisor, self._hist)
        n = self.counts.get(self._key)
        if n is None:
            return p
        return (n + self.beta * p) / (n.sum() + self.beta)

    def update(self, y: int, executed: int, count: bool = True) -> None:
        """The expert's action ``y`` at the predicted step (the label), and the action that was executed;
        ``count=False``: ``y`` is a stand-in, not the expert's (the step's history still moves on)."""
        if self._key is None:
            raise RuntimeError("update() called before predict() for this step")
        if count:
            n = self.counts.get(self._key)
            if n is None:
                n = self.counts[self._key] = np.zeros(self.n_actions)
            n[int(y)] += 1.0
        self._hist = (self._hist + (int(executed),))[-self.order:] if self.order else ()
        self._key = None


def apply_episode_cache(p: np.ndarray, trace: Trace, beta: float, order: int, key_divisor: int = 1) -> np.ndarray:
    """:class:`EpisodeCache` over one trace's predictions ``p`` (T, A), step by step as the filter does it."""
    cache = EpisodeCache(beta, order, p.shape[1], key_divisor)
    out = np.empty_like(p)
    xi = trace.x_index().tolist()
    ys, done = trace.y.tolist(), trace.executed_actions().tolist()
    for t in range(len(p)):
        out[t] = cache.predict(xi[t], p[t])
        cache.update(ys[t], done[t])
    return out


class DBNFilter(Filter):
    """Online belief over C_t: ``predict(x_t)`` -> p(Y_t | x_t, o_<t), ``update(y_t)`` conditions on y_t.

    Per step: one context lookup (dict), the belief times the transition (block by block where the mixture's
    transitions are block-diagonal, as with restarts and components: 11 µs a step at |C| = 384 against 67 µs
    for the dense K x K product), one A x K product: the same arithmetic as the forward pass
    (:meth:`DBNModel.predict_proba_trace` equals it).
    Contexts absent from training get the model's unseen-context tables, computed once and cached.
    ``belief`` is p(C_t | x_t, o_<t) after :meth:`predict` and p(C_t | o_<=t) after :meth:`update`.
    """

    def __init__(self, model: DBNModel, control: bool = False) -> None:
        self._m = model
        # control: only the model's own block (its first control_states_ states) starts with mass; the
        # transitions are block-diagonal, so the trace-cluster components then never gain belief
        n = int(model.control_states_)
        if control and n < len(model.start_):
            start = np.zeros_like(model.start_)
            start[:n] = model.start_[:n] / model.start_[:n].sum()
            self._start = start
        else:
            self._start = model.start_
        self._n_fb = int(model.trans_backoff_.shape[0])
        self._trans = {int(k): model.trans_table_[i] for i, k in enumerate(model.trans_keys_)}
        # the mixture's transitions are block-diagonal (restarts, components): the belief moves block by block
        self._block = _diagonal_block_size(model.trans_backoff_)
        self._tblocks: dict[int, np.ndarray | None] = {}
        self._emit = {int(k): model.emit_table_[i] for i, k in enumerate(model.emit_keys_)}
        self._cards = tuple(int(c) for c in model.x_cards_)
        # the episode cache (prediction only; a controller never learns from its own actions, see EpisodeCache)
        self._cache_cfg = None if control else model._cache_config()
        self.reset()

    def _x_index(self, x) -> int:
        """The joint context index of one perception, in plain ints (``encode_x`` of one row, per step)."""
        vals = x.reshape(-1).tolist() if isinstance(x, np.ndarray) else list(x)
        if len(vals) != len(self._cards):
            self._m._check_x(np.asarray(vals))  # raises with the model's message
        xi = 0
        for v, c in zip(vals, self._cards):
            v = int(v)
            if not 0 <= v < c:
                self._m._check_x(np.asarray(vals))
            xi = xi * c + v
        return xi

    def reset(self) -> None:
        self._post: np.ndarray | None = None
        self._prior: np.ndarray | None = None
        self._E: np.ndarray | None = None
        self._yprev = 0
        self._belief: np.ndarray | None = None
        cfg = self._cache_cfg
        self._cache = None if cfg is None else EpisodeCache(cfg[0], cfg[1], self._m.n_actions_, cfg[2])

    def predict(self, x: np.ndarray) -> np.ndarray:
        m = self._m
        xi = self._x_index(x)
        if self._post is None:
            prior = self._start
        else:
            key = xi * self._n_fb + (self._yprev if self._n_fb > 1 else 0)
            if key not in self._tblocks:
                T = self._trans.get(key)
                if T is None:
                    T = self._trans[key] = m.unseen_trans(key)
                self._tblocks[key] = _diagonal_blocks(T, self._block)  # None: one dense block
            TB = self._tblocks[key]
            if TB is None:
                prior = self._post @ self._trans[key]
            else:
                prior = np.matmul(self._post.reshape(-1, 1, self._block), TB).reshape(-1)
        E = self._emit.get(xi)
        if E is None:
            E = self._emit[xi] = m.unseen_emit(xi)
        p = E @ prior
        s = p.sum()
        p = p / s if s > 0 else np.full(len(p), 1.0 / len(p))
        self._prior, self._E, self._belief = prior, E, prior
        if self._cache is not None:
            p = self._cache.predict(xi, p)
        return p

    def update(self, y: int, executed: int | None = None) -> None:
        """Condition on the step's action ``y``; ``executed`` (teacher mode): the action that was executed
        when ``y`` is the expert's label, which keys the next transition (the emission still observes ``y``)."""
        self._update(y, executed, observed=True)

    def update_stand_in(self, y: int) -> None:
        """As :meth:`update`, but the episode cache does not count ``y`` as the expert's action (the run's
        history still moves on)."""
        self._update(y, None, observed=False)

    def _update(self, y: int, executed: int | None, observed: bool) -> None:
        if self._E is None or self._prior is None:
            raise RuntimeError("update() called before predict() for this step")
        y = int(y)
        if not 0 <= y < self._m.n_actions_:
            raise TraceMismatchError(f"action {y} outside 0..{self._m.n_actions_ - 1}")
        post = self._prior * self._E[y]
        s = post.sum()
        self._post = post / s if s > 0 else self._prior  # impossible action: keep the predicted belief
        self._yprev = y if executed is None else int(executed)
        if self._cache is not None:
            self._cache.update(y, self._yprev, count=observed)
        self._E = None
        self._belief = self._post

    @property
    def belief(self) -> np.ndarray | None:
        return None if self._belief is None else self._belief.copy()


class DBNModel(TraceModelMixin, Model):
    """LfODBN (``action_feedback=True``) or IOHMM (False) learned by MAP-EM with back-off smoothing.

    Parameters
    ----------
    n_states:
        |C|, or ``"auto"`` to choose from ``state_candidates`` by held-out log-likelihood.
    action_feedback:
        Whether C_t depends on Y_{t-1} (LfODBN) or not (IOHMM).
    n_iter, tol:
        EM iterations per restart; stop early when J improves by less than ``tol`` nats per step.
    n_restarts:
        Random starts; the one with the highest final penalised log-likelihood J is kept.
    random_state:
        Seed of every random choice (inits, the held-out split of ``"auto"``).
    emit_prior, trans_prior:
        Back-off strengths alpha (pseudo-counts toward p(Y | C), resp. p(C' | C, Y_{t-1})); 0 = none.
    pseudo_count:
        eps, a symmetric Dirichlet pseudo-count on every CPT row (keeps all probabilities > 0).
    init, history_depths:
        ``"history"`` or ``"random"`` starting points (module docstring); uniform starts are never used.
        ``history_depths``: per restart (cyclically), d > 0 labels steps by their last d distinct actions,
        d < 0 by their last |d| actions with repeats kept, d = 0 gives every step one label.
    unseen:
        ``"nearest"`` or ``"backoff"``: tables for contexts absent from training (module docstring).
    state_candidates:
        Values tried by ``n_states="auto"``.
    init_modes:
        > 1: the history init also splits the states into that many blocks, one random block per trace.
    combine:
        ``"mixture"`` (all restarts as one block-diagonal model, their Bayesian average) or ``"best"``.
    trace_clusters:
        k >= 2: add k components fitted on clusters of the training traces (module docstring); 0 = off.
    trace_cluster_init:
        how the clusters start: ``"kmeans"`` (on each trace's histogram of its last two actions) or ``"split"``
        (every trace in one cluster, the k - 1 traces this model explains worst per step one each). With as
        many clusters as traces or more, every trace gets a component of its own (no clustering).
    trace_cluster_iter:
        EM iterations of each trace-cluster component (None: ``n_iter``). A component fitted on one trace
        costs about as much per iteration as one fitted on all of them (the M-step's cost is per context,
        not per step), and on development maps 25 iterations predicted as well as 50.
    max_table_mb:
        a cap on the merged model's transition tables (dense, block-diagonal: n_contexts x |C|^2 x 8 bytes, so
        each component adds to every context's table). After the model's own fit, the trace clusters are
        reduced (fewer k-means clusters, or none) until the tables fit; ``fit_stats_["trace_clusters"]`` says
        how many were fitted. Why: six components take a ZZ fold's tables from 22 to 88 MB and a robot fold's
        (665 contexts) from 196 to 441 MB; a robot with many long bags would otherwise need gigabytes.
    cpt:
        ``"tabular"`` (one row per observed context, back-off priors) or ``"features"`` (log-linear rows over
        the perception's features, :mod:`lfo_learner.models.feature_cpt`; the priors ``emit_prior`` /
        ``trans_prior`` and ``unseen`` then do not apply: an unseen context's row is computed from its features).
    cpt_l2, cpt_context_l2:
        ``"features"`` only: L2 strength on the feature weights, and on the per-context residuals (None = no
        residual, rows are functions of the features alone).
    cpt_pairs:
        ``"features"`` only: add one-hots of every pair of features to phi(x) (interactions).
    cpt_shared:
        feature CPTs only: every row also gets weights shared by all the rows of its group (all hidden
        states), so a rule of the perception learned in some states applies in the others
        (:mod:`lfo_learner.models.feature_cpt`).
    cpt_state_weights:
        feature CPTs with ``cpt_shared`` only: ``"features"`` (each hidden state's rows weigh the features with
        weights of their own, on top of the shared ones) or ``"bias"`` (a state's rows have a bias per output
        only; the perception acts through the shared weights and the per-context residuals). Why "bias": a
        state then says which open move it prefers and the perception's rules ("a blocked move is never
        taken") hold in every state, which drove STR better on development maps (docs/feature_cpts.md,
        "A bias per state").
    tabular_component:
        ``cpt="emission"`` only (ignored otherwise, as the feature options are by tabular CPTs): a component
        with tabular CPTs (this configuration's |C| per restart; its emission rows for unseen perceptions are
        its back-off rows, carried as log weights; transitions of unseen contexts follow this model's
        ``unseen`` rule, as for every block), fitted on every training trace, joins the online mixture with
        an equal share of the start, as trace-cluster components do (and, like them, it takes no part in
        :meth:`control_filter`). Why: the two parameterisations fail in different places. On a development
        map the log-linear rows could not say "stand" at the resting perception of a map explored to the
        end (the expert stood there 900 of 1000 steps: 6 % accuracy), which the tabular rows learned from
        the steps at that perception; the filter's posterior over components moves to the one that explains
        the trace so far.

    Fitted: ``n_states_``, ``start_`` (K,), ``trans_keys_`` / ``trans_table_`` (n_ctx, K, K) with
    ``trans_table_[n, i, j] = p(C_t=j | C_{t-1}=i, ctx n)``, ``trans_backoff_`` (A', K, K), ``emit_keys_`` /
    ``emit_table_`` (n_x_seen, A, K) with ``emit_table_[n, a, c] = p(Y=a | C=c, x n)``, ``emit_backoff_``
    (A, K), ``loglik_history_`` (J per iteration of the kept restart, last entry = the returned
    parameters), ``data_loglik_history_`` (log p(y | x) alone), ``restart_histories_``, ``restart_scores_``,
    ``best_restart_``, ``state_scores_`` ({K: held-out log-likelihood per step}, only for ``"auto"``); with
    feature CPTs also ``emit_weights_`` (1, K, A, D) and, for ``cpt="features"``, ``trans_weights_``
    (R, A', K/R, K/R, D), one block per restart of the mixture (D = the width of phi(x)).
    """

    kind = "lfodbn"
    _fitted_attributes = ("x_cards_", "n_actions_", "emit_table_")
    #: Hyper-parameters added after model format 1, with the value a file written before them meant.
    _legacy_params: dict[str, Any] = {"cpt": "tabular", "cpt_shared": False, "cpt_state_weights": "features",
                                     "trace_clusters": 0,
                                     "trace_cluster_init": "kmeans", "trace_cluster_iter": None,
                                     "tabular_component": False, "episode_cache": None,
                                     "episode_cache_order": 3}

    def __init__(
        self,
        n_states: int | str = 16,
        action_feedback: bool = True,
        n_iter: int = 50,
        tol: float = 1e-5,
        n_restarts: int = 3,
        random_state: int = 0,
        emit_prior: float = 3.0,
        trans_prior: float = 3.0,
        pseudo_count: float = 0.01,
        init: str = "history",
        history_depths: Sequence[int] = (1, 2, 3),
        unseen: str = "nearest",
        state_candidates: Sequence[int] = (2, 4, 8, 12, 16),
        init_modes: int = 1,
        combine: str = "mixture",
        cpt: str = "tabular",
        cpt_l2: float = 1.0,
        cpt_context_l2: float | None = 1.0,
        cpt_pairs: bool = False,
        cpt_shared: bool = False,
        cpt_state_weights: str = "features",
        trace_clusters: int = 0,
        trace_cluster_init: str = "kmeans",
        trace_cluster_iter: int | None = None,
        tabular_component: bool = False,
        max_table_mb: float = 1024.0,
        episode_cache: float | None = None,
        episode_cache_order: int = 3,
    ) -> None:
        self.n_states = n_states
        self.action_feedback = action_feedback
        self.n_iter = n_iter
        self.tol = tol
        self.n_restarts = n_restarts
        self.random_state = random_state
        self.emit_prior = emit_prior
        self.trans_prior = trans_prior
        self.pseudo_count = pseudo_count
        self.init = init
        self.history_depths = history_depths
        self.unseen = unseen
        self.state_candidates = state_candidates
        self.init_modes = init_modes
        self.combine = combine
        self.cpt = cpt
        self.cpt_l2 = cpt_l2
        self.cpt_context_l2 = cpt_context_l2
        self.cpt_pairs = cpt_pairs
        self.cpt_shared = cpt_shared
        self.cpt_state_weights = cpt_state_weights
        self.trace_clusters = trace_clusters
        self.trace_cluster_init = trace_cluster_init
        self.trace_cluster_iter = trace_cluster_iter
        self.tabular_component = tabular_component
        self.max_table_mb = max_table_mb
        self.episode_cache = episode_cache
        self.episode_cache_order = episode_cache_order

    # --- config --------------------------------------------------------------------------------------------
    def _validate(self) -> None:
        if self.n_states != "auto":
            check_positive_int("n_states", self.n_states)
        cands = list(self.state_candidates)
        if not cands:
            raise ModelConfigError("state_candidates must not be empty")
        for c in cands:
            check_positive_int("state_candidates[i]", c)
        if not isinstance(self.action_feedback, (bool, np.bool_)):
            raise ModelConfigError(f"action_feedback must be a bool, got {self.action_feedback!r}")
        check_positive_int("n_iter", self.n_iter, minimum=0)
        check_positive_int("n_restarts", self.n_restarts)
        check_positive_int("init_modes", self.init_modes)
        if self.combine not in ("best", "mixture"):
            raise ModelConfigError(f"combine must be 'best' or 'mixture', got {self.combine!r}")
        check_positive_int("random_state", self.random_state, minimum=0)
        check_positive_float("tol", self.tol, allow_zero=True)
        check_positive_float("emit_prior", self.emit_prior, allow_zero=True)
        check_positive_float("trans_prior", self.trans_prior, allow_zero=True)
        check_positive_float("pseudo_count", self.pseudo_count, allow_zero=True)
        if self.init not in ("history", "random"):
            raise ModelConfigError(f"init must be 'history' or 'random', got {self.init!r}")
        if not list(self.history_depths):
            raise ModelConfigError("history_depths must not be empty")
        for d in self.history_depths:
            if not isinstance(d, int | np.integer) or isinstance(d, bool):
                raise ModelConfigError(f"history_depths entries must be integers, got {d!r}")
        if self.unseen not in ("nearest", "backoff"):
            raise ModelConfigError(f"unseen must be 'nearest' or 'backoff', got {self.unseen!r}")
        if self.cpt not in CPT_KINDS:
            raise ModelConfigError(f"cpt must be one of {', '.join(CPT_KINDS)}, got {self.cpt!r}")
        check_positive_float("cpt_l2", self.cpt_l2)
        if self.cpt_context_l2 is not None:
            check_positive_float("cpt_context_l2", self.cpt_context_l2)
        for name in ("cpt_pairs", "cpt_shared"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ModelConfigError(f"{name} must be a bool, got {getattr(self, name)!r}")
        if self.cpt_state_weights not in CPT_STATE_WEIGHTS:
            raise ModelConfigError(f"cpt_state_weights must be one of {', '.join(CPT_STATE_WEIGHTS)}, "
                                   f"got {self.cpt_state_weights!r}")
        if self.cpt_state_weights == "bias" and not (self._features and self.cpt_shared):
            raise ModelConfigError("cpt_state_weights='bias' needs feature CPTs (cpt 'features' or 'emission') "
                                   "with cpt_shared: the rows would ignore the perception")
        if (isinstance(self.trace_clusters, (bool, np.bool_)) or not isinstance(self.trace_clusters, (int, np.integer))
                or self.trace_clusters < 0 or self.trace_clusters == 1):
            raise ModelConfigError(f"trace_clusters must be 0 (off) or an integer >= 2, got {self.trace_clusters!r}")
        if self.trace_cluster_iter is not None:
            check_positive_int("trace_cluster_iter", self.trace_cluster_iter)
        check_positive_float("max_table_mb", self.max_table_mb)
        if self.episode_cache is not None:
            check_positive_float("episode_cache", self.episode_cache)
        check_positive_int("episode_cache_order", self.episode_cache_order, minimum=0)
        if not isinstance(self.tabular_component, (bool, np.bool_)):
            raise ModelConfigError(f"tabular_component must be a bool, got {self.tabular_component!r}")
        if self.trace_cluster_init not in TRACE_CLUSTER_INITS:
            raise ModelConfigError(f"trace_cluster_init must be one of {', '.join(TRACE_CLUSTER_INITS)}, "
                                   f"got {self.trace_cluster_init!r}")

    @property
    def _features(self) -> bool:
        """Whether the emission is log-linear in the features (``cpt`` "features" or "emission")."""
        return self.cpt != "tabular"

    @property
    def _feature_trans(self) -> bool:
        """Whether the transition is log-linear too (``cpt="features"``); else tabular with back-off."""
        return self.cpt == "features"

    @property
    def _n_fb(self) -> int:
        return int(self.n_actions_) if self.action_feedback else 1

    # --- fit -----------------------------------------------------------------------------------------------
    def fit(self, traces: Sequence[Trace], progress: Progress | None = None) -> DBNModel:
        self._validate()
        traces = list(traces)
        self._record_traces(traces)
        return self._fit_source(LocalSource(_flatten(traces, self._n_fb)), progress)

    def fit_source(self, source: Any, progress: Progress | None = None) -> DBNModel:
        """Fit on an EM data source instead of traces in memory, e.g. a
        :class:`lfo_learner.learning.cluster.ClusterSource` whose shards live on Dask workers. The source
        answers the calls of :class:`LocalSource` (each a reduction over its shards) and carries the traces'
        ``x_cards``, ``n_actions``, ``feature_names``, ``action_names``, ``history_columns`` and its ``n_fb``;
        the result equals :meth:`fit` on the same traces in the source's order, to floating-point summation
        order."""
        self._validate()
        self.x_cards_, self.n_actions_ = tuple(int(c) for c in source.x_cards), int(source.n_actions)
        self.feature_names_, self.action_names_ = tuple(source.feature_names), tuple(source.action_names)
        self.history_columns_ = int(source.history_columns)
        if int(source.n_fb) != self._n_fb:
            raise ModelConfigError(f"the data source was built with {source.n_fb} transition groups, this "
                                   f"{self.kind} needs {self._n_fb}")
        return self._fit_source(source, progress)

    def _fit_source(self, source: Any, progress: Progress | None) -> DBNModel:
        t0 = time.perf_counter()
        if source.n_steps == 0:
            raise ValueError("the traces hold no steps")
        if source.parallel:
            progress = _monotone(progress)
        self.state_scores_: dict[int, float] = {}
        fit_progress = progress
        if self.n_states == "auto":
            K = self._select_n_states(source, _sub_progress(progress, 0.0, 0.5, "select |C|: "))
            fit_progress = _sub_progress(progress, 0.5, 1.0)
        else:
            K = int(self.n_states)
        k = int(self.trace_clusters)
        clusters = k >= 2 and source.n_traces >= 2
        tabular = bool(self.tabular_component) and self.cpt == "emission"
        # progress shares: the main fit, the trace clusters, the tabular component (its fit is about a quarter)
        shares = np.cumsum([0.0, 1.0, 1.0 if clusters else 0.0, 0.25 if tabular else 0.0])
        shares /= shares[-1]
        with _single_blas_thread(self._features):
            self._fit_em(source, K, _sub_progress(fit_progress, shares[0], shares[1]))
            comps: list[DBNModel] = []
            fits = self._affordable_clusters(k, int(source.n_traces), tabular) if clusters else 0
            if clusters and fits < min(k, int(source.n_traces)) and fit_progress is not None:
                fit_progress(f"trace clusters: {fits} of {k} fit in max_table_mb={self.max_table_mb:g}",
                             float(shares[1]))
            if fits:
                comps += self._trace_clusters(source, K, fits, _sub_progress(fit_progress, shares[1], shares[2],
                                                                             "trace clusters: "))
            else:
                self.trace_cluster_labels_ = np.zeros(0, dtype=np.int64)
            n_clusters = len(comps)
            if tabular:
                if fit_progress is not None:
                    fit_progress("tabular component", float(shares[2]))
                comps.append(self._component(source, [(i, 0, None) for i in range(int(source.n_traces))], K,
                                             cpt="tabular", unseen="backoff", tabular_component=False,
                                             cpt_state_weights="features"))
            self._merge_components(comps)
        self.fit_stats_ = {
            "n_traces": source.n_traces,
            "n_steps": source.n_steps,
            "n_states": int(self.n_states_),
            "n_trans_contexts": int(len(self.trans_keys_)),
            "n_emit_contexts": int(len(self.emit_keys_)),
            "trace_clusters": int(n_clusters),
            "iterations": int(len(self.loglik_history_) - 1),
            "penalised_loglik": float(self.loglik_history_[-1]),
            "loglik": float(self.data_loglik_history_[-1]),
            "state_scores": {str(k): v for k, v in self.state_scores_.items()},
            "fit_seconds": time.perf_counter() - t0,
        }
        if progress is not None:
            per_step = self.data_loglik_history_[-1] / source.n_steps
            progress(f"done: |C|={self.n_states_}, loglik/step {per_step:.4f}", 1.0)
        return self

    def _affordable_clusters(self, k: int, n: int, tabular: bool) -> int:
        """The most trace-cluster components, at most min(k, n), whose merged transition tables (this model's
        contexts, |C| = its own states x the blocks, dense) take at most ``max_table_mb``; 0 if fewer than 2."""
        Kb, ctx = int(self.n_states_), int(len(self.trans_keys_))

        def mb(c: int) -> float:
            return ctx * float(Kb * (1 + c + int(tabular))) ** 2 * 8 / 1e6

        c = min(int(k), int(n))
        while c >= 2 and mb(c) > float(self.max_table_mb):
            c -= 1
        return c if c >= 2 else 0

    def _trace_clusters(self, source: Any, K: int, k: int, progress: Progress | None,
                        rounds: int = 3) -> list[DBNModel]:
        """Fit one component per cluster of the training traces, for :meth:`_merge_components` (module docstring).

        Clusters: k-means (seeded, :func:`_kmeans`) on each trace's normalised histogram of its depth -2
        history keys (its last two actions), or the split start (``trace_cluster_init``), then up to ``rounds``
        fits, each followed by reassigning every trace to the component with the highest log-likelihood of it
        (stopping when nothing moves). Each component is this model's configuration without clusters, with the
        same |C| per restart."""
        n = int(source.n_traces)
        A = int(self.n_actions_)
        if k >= n:
            # as many clusters as traces: one component per trace, nothing to cluster or reassign (a trace's
            # own component explains it best). The online mixture then asks "which demonstration is this one
            # like", which keeps a mode that a single trace shows (ZZ's 2x2 vacuum among 1x1 ones)
            self.trace_cluster_labels_ = np.arange(n, dtype=np.int64)
            comps = []
            for i in range(n):
                if progress is not None:
                    progress(f"trace {i + 1}/{n}", i / n)
                comps.append(self._component(source, [(i, 0, None)], K, **self._cluster_changes()))
            return comps
        if self.trace_cluster_init == "split":
            # every trace in cluster 0, and the k - 1 traces this model explains worst (per step) seed one
            # cluster each: a mode that few traces show is what the pooled fit gets wrong
            ll0, steps = source.trace_scores(self)
            labels = np.zeros(n, dtype=np.int64)
            for c, i in enumerate(np.argsort(ll0 / np.maximum(steps, 1), kind="stable")[:k - 1], start=1):
                labels[i] = c
        else:
            sig = []
            for i in range(n):  # one piece at a time: a piece is a copy of its trace
                piece = source.subset([(i, 0, None)])
                try:
                    sig.append(piece.history_key_counts(-2, A))
                finally:
                    piece.release()
            keys = np.unique(np.concatenate([kk for kk, _ in sig]))
            X = np.zeros((n, len(keys)))
            for i, (kk, cc) in enumerate(sig):
                X[i, np.searchsorted(keys, kk)] = cc / max(float(np.sum(cc)), 1.0)
            labels = _kmeans(X, k, np.random.default_rng([int(self.random_state), 3]))
        comps: list[DBNModel | None] = []
        for rnd in range(int(rounds)):
            comps = []
            for c in range(k):
                rows = [(i, 0, None) for i in range(n) if labels[i] == c]
                if progress is not None:
                    progress(f"round {rnd + 1}, cluster {c + 1}/{k} ({len(rows)} traces)", (rnd * k + c) / (rounds * k))
                comps.append(self._component(source, rows, K, **self._cluster_changes()) if rows else None)
            # one scoring round per component over every trace (not one per trace: a round trip on a cluster)
            ll = np.stack([source.trace_scores(m)[0] if m is not None else np.full(n, -np.inf) for m in comps], axis=1)
            new = ll.argmax(axis=1)
            if np.array_equal(new, labels):
                break
            labels = new
        self.trace_cluster_labels_ = np.asarray(labels, dtype=np.int64)
        return [m for m in comps if m is not None]

    def _cluster_changes(self) -> dict[str, Any]:
        """What a trace-cluster component changes in this configuration besides :meth:`_component`'s."""
        return {} if self.trace_cluster_iter is None else {"n_iter": int(self.trace_cluster_iter)}

    def _component(self, source: Any, rows: list[tuple[int, int, int | None]], K: int, **changes: Any) -> DBNModel:
        """This configuration (no clusters, no tabular component, |C| = K per restart, and ``changes``) fitted
        on the trace pieces ``rows``."""
        m = clone(self).set_params(**{"n_states": int(K), "trace_clusters": 0, "tabular_component": False,
                                      **changes})
        m.x_cards_, m.n_actions_ = self.x_cards_, self.n_actions_
        m.feature_names_, m.action_names_ = self.feature_names_, self.action_names_
        m.history_columns_ = self.history_columns_
        sub = source.subset(rows)
        try:
            m._fit_em(sub, int(K), None)
        finally:
            sub.release()
        return m

    def _merge_components(self, comps: list[DBNModel]) -> None:
        """Append ``comps``' blocks to this fitted model: start weight 1 / (len(comps) + 1) per model, a
        component's tables at this model's context keys (its own unseen rows where it never saw one)."""
        if not comps:
            return
        models = [self, *comps]
        w = 1.0 / len(models)
        self.control_states_ = int(self.n_states_)
        parts = [(self.trans_table_, self.emit_table_)]
        parts += [m._context_tables(self.trans_keys_, self.emit_keys_) for m in comps]
        # every part has this configuration's |C| (components are fitted with it), so the blocks are equal
        self.trans_table_ = _block_diag([tr for tr, _em in parts])
        self.trans_backoff_ = _block_diag([m.trans_backoff_ for m in models])
        self.emit_table_ = np.ascontiguousarray(np.concatenate([em for _tr, em in parts], axis=2))
        self.emit_backoff_ = np.ascontiguousarray(np.concatenate([m.emit_backoff_ for m in models], axis=1))
        self.start_ = np.concatenate([w * m.start_ for m in models])
        if self._features:
            D = self.emit_weights_.shape[-1]
            self.emit_weights_ = np.concatenate([_emission_weights(m, D) for m in models], axis=1)
            if self.trans_weights_ is not None:
                self.trans_weights_ = np.concatenate([m.trans_weights_ for m in models], axis=0)
        self.n_states_ = int(sum(m.n_states_ for m in models))

    def _select_n_states(self, source: Any, progress: Progress | None) -> int:
        """|C| with the best held-out log-likelihood per step (ties: the smaller |C|). The candidates are
        separate fits (in parallel on a cluster source) on the same split of the traces."""
        rng = np.random.default_rng([int(self.random_state), 1])
        if source.n_traces >= 2:
            order = rng.permutation(source.n_traces)
            n_hold = max(1, source.n_traces // 3)
            held_rows = [(int(i), 0, None) for i in order[:n_hold]]
            train_rows = [(int(i), 0, None) for i in order[n_hold:]]
        else:
            T = source.n_steps
            cut = max(1, int(round(0.75 * T)))
            train_rows, held_rows = [(0, 0, cut)], [(0, cut, T)]
        train, held = source.subset(train_rows), source.subset(held_rows)
        n_held = max(1, held.n_steps)
        cands = sorted({int(c) for c in self.state_candidates})

        def score(nk: tuple[int, int]) -> float:
            n, k = nk
            sub = _sub_progress(progress, n / len(cands), (n + 1) / len(cands), f"|C|={k}: ")
            m = clone(self).set_params(n_states=k)
            m.x_cards_, m.n_actions_ = self.x_cards_, self.n_actions_
            m.feature_names_, m.action_names_ = self.feature_names_, self.action_names_
            m.history_columns_ = self.history_columns_
            with _single_blas_thread(m._features):
                m._fit_em(train, k, sub)
            return held.score(m) / n_held

        scores = source.map(score, list(enumerate(cands)))
        for s in (train, held):
            s.release()
        best_k, best_score = cands[0], -np.inf
        for k, sc in zip(cands, scores):
            self.state_scores_[k] = float(sc)
            if sc > best_score + 1e-9:
                best_k, best_score = k, sc
        return best_k

    def _contexts(self, data: _Data) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Context keys present in the data and each step's context index (-1 at trace starts)."""
        tkeys, ekeys = data.context_keys()
        data.bind(tkeys, ekeys)
        return tkeys, data.tctx, ekeys, data.ectx

    def _fit_em(self, data: _Data | Any, K: int, progress: Progress | None, estep: EStep | None = None) -> None:
        """EM with restarts over ``data`` (flattened traces, or an EM data source); sets the fitted attributes.

        Everything EM reads from the data goes through the source (:class:`LocalSource` wraps a ``_Data``):
        the context keys (a union), the empirical p(Y | X) and the history init's counts (sums), the E-step
        and the final log-likelihood (sums), so the data can be sharded across machines. The restarts are
        separate fits, run by ``source.map`` (one after the other locally, in parallel on a cluster).

        ``estep`` (with a ``_Data``) replaces the E-step: ``estep(params) -> (loglik, start_cnt, trans_cnt,
        emit_cnt)`` where ``params["start"]`` (K,), ``params["trans"]`` (n_tctx, K, K) and ``params["emit"]``
        (n_ectx, A, K) are the current tables for the contexts of :meth:`_contexts` (``data``'s sorted context
        keys, in that order), ``loglik`` is the total log p(y | x) under them and the counts are the expected
        counts shaped like the tables (sums over traces: shards simply add). It must not modify ``params``.
        """
        source = LocalSource(data, estep) if isinstance(data, _Data) else data
        A, G = int(self.n_actions_), self._n_fb
        tkeys, ekeys = source.contexts()
        tgroup = (tkeys % G).astype(np.int64)
        if self._features:
            self._phi_e = feature_cpt.design(ekeys, self.x_cards_, bool(self.cpt_pairs))
            self._phi_t = feature_cpt.design(tkeys // G, self.x_cards_, bool(self.cpt_pairs))
        # empirical p(Y | X) over the seen x values, used by the init
        emp = _normalize(1.0 + source.action_counts(len(ekeys), A), 1)
        seeds = np.random.SeedSequence([int(self.random_state), 0]).spawn(int(self.n_restarts))
        depths = [int(d) for d in self.history_depths]
        hist_counts: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        if self.init == "history":
            for r in range(len(seeds)):
                d = depths[r % len(depths)]
                if d not in hist_counts:
                    hist_counts[d] = source.history_key_counts(d, A)
        ctx = _RestartContext(source, K, A, G, tgroup, emp, hist_counts, len(tkeys), len(ekeys),
                              _RestartProgress(progress, len(seeds), int(self.n_iter)))
        results = source.map(lambda r: self._fit_restart(ctx, r, seeds[r]), list(range(len(seeds))))
        source.release()
        best = None
        self.restart_histories_: list[np.ndarray] = []
        self.restart_scores_: list[float] = []
        kept: list[dict[str, Any]] = []
        for r, (hist, dhist, params) in enumerate(results):
            self.restart_histories_.append(np.asarray(hist))
            self.restart_scores_.append(float(hist[-1]))
            kept.append(params)
            if best is None or hist[-1] > best[0]:
                best = (hist[-1], r, params, hist, dhist)
        _, r_best, params, hist, dhist = best
        if self.combine == "mixture" and len(kept) > 1:
            params = _mixture(kept)
            K = len(params["start"])
        self.best_restart_ = int(r_best)
        self.loglik_history_ = np.asarray(hist)
        self.data_loglik_history_ = np.asarray(dhist)
        self.n_states_ = int(K)
        self.control_states_ = int(K)  # every state (trace-cluster components, added later, are not)
        self.start_ = params["start"]
        self.trans_keys_, self.emit_keys_ = tkeys.astype(np.int64), ekeys.astype(np.int64)
        self.trans_table_, self.trans_backoff_ = params["trans"], params["phiT"]
        self.emit_table_, self.emit_backoff_ = params["emit"], params["phiE"]
        if self._features:
            self.emit_weights_, self.trans_weights_ = _feature_weights(params)
            del self._phi_e, self._phi_t

    def _fit_restart(self, ctx: _RestartContext, r: int, seed: np.random.SeedSequence) -> tuple[list, list, dict]:
        """One restart: init, EM iterations, J of the returned parameters -> (J history, log p history, params).

        The history init labels each step by its history key: the K most frequent keys (counts summed over
        the shards) get a state each in an order drawn from the restart's generator, rarer keys a random state;
        each trace's softening draws come from its own generator, seeded by (random_state, restart, global
        trace index), so the counts do not depend on the sharding."""
        src, K, A, G, tgroup = ctx.source, ctx.K, ctx.A, ctx.G, ctx.tgroup
        rng = np.random.default_rng(seed)
        params = self._init_params(rng, K, A, G, tgroup, ctx.emp)
        if self.init == "history":
            depth = int(list(self.history_depths)[r % len(self.history_depths)])
            keys, cnt = ctx.hist_counts[depth]
            modes = max(1, min(int(self.init_modes), K))
            state_of = _state_of(cnt, K // modes if modes > 1 else K, rng)
            cs0, ct0, ce0 = src.init_counts(depth, A, keys, state_of, K, 0.3, modes, (int(self.random_state), 2, r),
                                            ctx.n_tctx, ctx.n_ectx)
            self._m_step(params, cs0, ct0, ce0, tgroup, _LBFGS_ITER_INIT)
        elif self._features:
            # the random tables as pseudo-counts: feature weights that start near them
            ce0 = _INIT_ROW_COUNT * params["emit"]
            ct0 = _INIT_ROW_COUNT * params["trans"]
            self._m_step(params, _INIT_ROW_COUNT * params["start"], ct0, ce0, tgroup, _LBFGS_ITER_INIT)
        hist, dhist = [], []
        n_steps = max(src.n_steps, 1)
        pen = self._penalty(params, tgroup)
        for it in range(int(self.n_iter)):
            ll, cs, ct, ce = src.estep(params)
            J = ll + pen
            hist.append(J)
            dhist.append(ll)
            pen = self._m_step(params, cs, ct, ce, tgroup)
            ctx.progress.iteration(r, it, J / n_steps)
            if it > 0 and hist[-1] - hist[-2] < float(self.tol) * n_steps:
                break
        ctx.progress.finished(r)
        # J of the parameters actually returned (one M-step after the last E-step)
        ll = src.loglik(params)
        hist.append(ll + pen)
        dhist.append(ll)
        return hist, dhist, params

    def _init_params(
        self, rng: np.random.Generator, K: int, A: int, G: int, tgroup: np.ndarray, emp: np.ndarray
    ) -> dict[str, np.ndarray]:
        """Random, never-uniform starting CPTs (see the module docstring)."""
        n_t, n_e = len(tgroup), len(emp)
        start = 0.5 / K + 0.5 * rng.dirichlet(np.ones(K))
        phiT = rng.dirichlet(np.ones(K), size=(G, K))
        trans = 0.5 * phiT[tgroup] + 0.5 * rng.dirichlet(np.ones(K), size=(n_t, K))
        noise = rng.dirichlet(np.ones(A), size=(n_e, K)).transpose(0, 2, 1)  # (n_e, A, K)
        emit = 0.5 * emp[:, :, None] + 0.5 * noise
        params = {"start": start, "trans": trans, "emit": emit, "phiT": phiT, "phiE": rng.dirichlet(np.ones(A), K).T}
        self._phi_step(params, tgroup)
        if self._features:
            D = self._phi_e.shape[1]
            residual = self.cpt_context_l2 is not None
            shared = bool(self.cpt_shared)
            params["fe"] = feature_cpt.LogLinearCPT.zeros(1, K, A, D, n_e, residual, shared)
            if self._feature_trans:
                params["ft"] = feature_cpt.LogLinearCPT.zeros(G, K, K, D, n_t, residual, shared)
        return params

    @staticmethod
    def _phi_step(params: dict[str, np.ndarray], tgroup: np.ndarray) -> None:
        """phi = normalised geometric mean of the context tables (exact maximiser of J given theta), by the
        M-step's own kernel. Emission tables are passed as (context, state, action), as in :meth:`_m_step`."""
        n_e = len(params["emit"])
        phi_e = fb.phi_step(params["emit"].transpose(0, 2, 1), np.zeros(n_e, dtype=np.int64), params["phiE"].T[None])
        params["phiE"] = np.ascontiguousarray(phi_e[0].T)
        params["phiT"] = fb.phi_step(params["trans"], tgroup, params["phiT"])

    def _m_step(
        self,
        params: dict[str, Any],
        cs: np.ndarray,
        ct: np.ndarray,
        ce: np.ndarray,
        tgroup: np.ndarray,
        lbfgs_iter: int = _LBFGS_ITER,
    ) -> float:
        """M-step in place (tabular: MAP theta-step then phi-step per CPT; features: warm-started L-BFGS steps
        kept only if they improve, i.e. generalised EM); returns the log prior of the result."""
        eps, a_e, a_t = float(self.pseudo_count), float(self.emit_prior), float(self.trans_prior)
        K = len(cs)
        s = cs + eps
        params["start"] = s / s.sum() if s.sum() > 0 else np.full(K, 1.0 / K)
        pen = eps * float(np.log(params["start"]).sum()) if eps > 0 else 0.0
        if self._features:
            return pen + self._feature_m_step(params, ct, ce, tgroup, lbfgs_iter)
        # emission: distributions over actions; one back-off group
        theta, phi, pe = fb.map_table(
            ce.transpose(0, 2, 1), np.zeros(len(ce), dtype=np.int64), params["phiE"].T[None], a_e, eps
        )
        params["emit"] = np.ascontiguousarray(theta.transpose(0, 2, 1))
        params["phiE"] = np.ascontiguousarray(phi[0].T)
        theta, phi, pt = fb.map_table(ct, tgroup, params["phiT"], a_t, eps)
        params["trans"], params["phiT"] = theta, phi
        return pen + pe + pt

    def _feature_m_step(
        self, params: dict[str, Any], ct: np.ndarray, ce: np.ndarray, tgroup: np.ndarray, lbfgs_iter: int
    ) -> float:
        """Weighted logistic regressions of both CPTs on the expected counts; refreshes the context tables."""
        l2, l2c = float(self.cpt_l2), float(self.cpt_context_l2 or 0.0)
        n_e = len(ce)
        e_group = np.zeros(n_e, dtype=np.int64)
        own = self.cpt_state_weights == "features"
        fe, _ = feature_cpt.m_step(params["fe"], ce.transpose(0, 2, 1), self._phi_e, e_group, l2, l2c, lbfgs_iter,
                                   row_features=own)
        params["fe"] = fe
        pen = feature_cpt.penalty(fe, l2, l2c)
        if self._feature_trans:
            ft, _ = feature_cpt.m_step(params["ft"], ct, self._phi_t, tgroup, l2, l2c, lbfgs_iter,
                                       row_features=own)
            params["ft"] = ft
            pen += feature_cpt.penalty(ft, l2, l2c)
        else:
            eps, a_t = float(self.pseudo_count), float(self.trans_prior)
            theta, phi, pt = fb.map_table(ct, tgroup, params["phiT"], a_t, eps)
            params["trans"], params["phiT"] = theta, phi
            pen += pt
        self._feature_tables(params, tgroup)
        return pen

    def _feature_tables(self, params: dict[str, Any], tgroup: np.ndarray) -> None:
        """The observed contexts' tables (what the E-step gathers) from the feature weights; the back-off
        arrays (kept for the file layout) are the contexts' mean rows."""
        n_e = len(self._phi_e)
        emit = feature_cpt.rows(params["fe"], self._phi_e, np.zeros(n_e, dtype=np.int64))  # (n_e, K, A)
        params["emit"] = np.ascontiguousarray(emit.transpose(0, 2, 1))
        params["phiE"] = _normalize(params["emit"].mean(axis=0), 0) if n_e else params["phiE"]
        if not self._feature_trans:
            return
        params["trans"] = np.ascontiguousarray(feature_cpt.rows(params["ft"], self._phi_t, tgroup))
        G = len(params["phiT"])
        for g in range(G):
            sel = tgroup == g
            if sel.any():
                params["phiT"][g] = _normalize(params["trans"][sel].mean(axis=0), 1)

    def _penalty(self, params: dict[str, Any], tgroup: np.ndarray) -> float:
        """log prior part of J (see the module docstring), by the kernel the M-step uses; 0 for plain ML."""
        eps, a_e, a_t = float(self.pseudo_count), float(self.emit_prior), float(self.trans_prior)
        pen = eps * float(np.log(params["start"]).sum()) if eps > 0 else 0.0
        if self._features:
            l2, l2c = float(self.cpt_l2), float(self.cpt_context_l2 or 0.0)
            pen += feature_cpt.penalty(params["fe"], l2, l2c)
            if self._feature_trans:
                return pen + feature_cpt.penalty(params["ft"], l2, l2c)
            return pen + fb.log_prior(params["trans"], tgroup, params["phiT"], float(self.trans_prior), eps)
        n_e = len(params["emit"])
        pen += fb.log_prior(
            params["emit"].transpose(0, 2, 1), np.zeros(n_e, dtype=np.int64), params["phiE"].T[None], a_e, eps
        )
        return pen + fb.log_prior(params["trans"], tgroup, params["phiT"], a_t, eps)

    # --- inference on new traces -----------------------------------------------------------------------------
    def _tables_for(self, data: _Data) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-step context tables for arbitrary traces: the fitted table where seen, the unseen row otherwise."""
        mask = data.tkey >= 0
        tk, tinv = np.unique(data.tkey[mask], return_inverse=True)
        tctx = np.full(len(data.tkey), -1, dtype=np.int64)
        tctx[mask] = tinv.reshape(-1)
        ek, einv = np.unique(data.ekey, return_inverse=True)
        trans, emit = self._context_tables(tk, ek)
        if not len(tk):  # no transition at all (one-step traces): a placeholder table the kernels index never
            trans = self.trans_backoff_[:1].copy()
        return trans, emit, tctx, einv.reshape(-1).astype(np.int64)

    def _context_tables(self, tkeys: np.ndarray, ekeys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """This model's tables at transition context keys ``tkeys`` (n, K, K) and perceptions ``ekeys``
        (m, A, K): the fitted row where training saw the context, its unseen row elsewhere."""
        K, A = int(self.n_states_), int(self.n_actions_)
        trans = np.empty((len(tkeys), K, K))
        found, pos = lookup(self.trans_keys_, tkeys)
        trans[found] = self.trans_table_[pos[found]]
        for n in np.nonzero(~found)[0]:
            trans[n] = self.unseen_trans(int(tkeys[n]))
        emit = np.empty((len(ekeys), A, K))
        found, pos = lookup(self.emit_keys_, ekeys)
        emit[found] = self.emit_table_[pos[found]]
        for n in np.nonzero(~found)[0]:
            emit[n] = self.unseen_emit(int(ekeys[n]))
        return trans, emit

    def _nearest(self, x: int, cand_x: np.ndarray) -> np.ndarray:
        """Indices of the candidates whose perception differs from x in the fewest features."""
        cards = self.x_cards_
        fx = np.array(np.unravel_index(x, cards))
        fc = np.array(np.unravel_index(cand_x, cards))
        d = (fc != fx[:, None]).sum(axis=0)
        return np.nonzero(d == d.min())[0]

    def unseen_emit(self, x: int) -> np.ndarray:
        """p(Y | C, x) (A, K) for a perception absent from training: see ``unseen`` in the class docstring
        (feature CPTs: the row computed from x's features)."""
        if self._features:
            phi = feature_cpt.design(np.array([x]), self.x_cards_, bool(self.cpt_pairs))
            cpt = feature_cpt.LogLinearCPT(self.emit_weights_, None)
            return np.ascontiguousarray(feature_cpt.rows(cpt, phi, np.zeros(1, dtype=np.int64))[0].T)
        if self.unseen != "nearest" or not len(self.emit_keys_):
            return self.emit_backoff_
        idx = self._nearest(x, self.emit_keys_)
        return self.emit_table_[idx].mean(axis=0)

    def unseen_trans(self, key: int) -> np.ndarray:
        """Transition matrix (K, K) for a context key x * A' + y_{t-1} absent from training."""
        G = self._n_fb
        x, yp = divmod(key, G)
        if self._feature_trans:
            phi = feature_cpt.design(np.array([x]), self.x_cards_, bool(self.cpt_pairs))
            grp = np.array([yp], dtype=np.int64)
            blocks = [feature_cpt.rows(feature_cpt.LogLinearCPT(W, None), phi, grp)[0] for W in self.trans_weights_]
            return _block_diag(blocks)
        sel = np.nonzero(self.trans_keys_ % G == yp)[0]
        if self.unseen != "nearest" or not len(sel):
            return self.trans_backoff_[yp]
        idx = sel[self._nearest(x, self.trans_keys_[sel] // G)]
        return self.trans_table_[idx].mean(axis=0)

    def _prepared(self, traces: Sequence[Trace]) -> tuple[_Data, tuple]:
        self._check_fitted()
        for tr in traces:
            self._check_trace(tr)
        data = _flatten(list(traces), self._n_fb)
        trans, emit, tctx, ectx = self._tables_for(data)
        return data, (self.start_, trans, emit, tctx, ectx, data.y, data.offsets)

    def score(self, traces: Sequence[Trace]) -> float:
        """Total log p(y | x) of the traces = sum_t log p(y_t | x_t, o_<t) (the filter's log-likelihood, with
        the episode cache where it is on; EM's objective and its internal choices never include the cache)."""
        if not len(traces):
            return 0.0
        if self._cache_config() is not None:
            return float(sum(np.log(np.maximum(self.predict_proba_trace(t)[np.arange(len(t)), t.y], 1e-300)).sum()
                             for t in traces))
        _, args = self._prepared(traces)
        return float(fb.batch_loglik(*args).sum())

    def predict_proba_trace(self, trace: Trace) -> np.ndarray:
        """p(Y_t | x_t, o_<t) for every step, by the compiled forward pass, then the episode cache where it is on
        (equals stepping the filter)."""
        _, args = self._prepared([trace])
        p = fb.batch_predict(*args)
        cfg = self._cache_config()
        return p if cfg is None else apply_episode_cache(p, trace, *cfg)

    def _cache_config(self) -> tuple[float, int, int] | None:
        """(beta, order, key divisor) of the episode cache (:class:`EpisodeCache`), or None where it is off."""
        beta = self.episode_cache
        if beta is None:
            return None
        h = int(self.history_columns_)
        divisor = int(np.prod(self.x_cards_[len(self.x_cards_) - h:])) if h else 1
        return float(beta), int(self.episode_cache_order), divisor

    def step_matrices(self, trace: Trace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The input-dependent HMM of one trace: (start (K,), A (T, K, K), B (T, K)); A[0] is unused."""
        data, (start, trans, emit, tctx, ectx, y, _) = self._prepared([trace])
        K = self.n_states_
        A = np.empty((len(y), K, K))
        A[0:1] = np.eye(K)
        A[1:] = trans[tctx[1:]]
        B = emit[ectx, y, :]
        return start, A, B

    def posterior(self, trace: Trace) -> np.ndarray:
        """p(C_t | whole trace), (T, K) (smoothing, for analysis)."""
        if len(trace) == 0:
            return np.zeros((0, self.n_states_))
        return fb.forward_backward(*self.step_matrices(trace))[1]

    def decode(self, trace: Trace, method: str = "viterbi") -> np.ndarray:
        """Hidden state per step: the most probable path (``"viterbi"``) or per-step argmax (``"posterior"``)."""
        if method == "viterbi":
            if len(trace) == 0:
                return np.zeros(0, dtype=np.int64)
            return fb.viterbi(*self.step_matrices(trace))[0]
        if method == "posterior":
            return np.argmax(self.posterior(trace), axis=1).astype(np.int64)
        raise ValueError(f"method must be 'viterbi' or 'posterior', got {method!r}")

    def make_filter(self) -> DBNFilter:
        self._check_fitted()
        return DBNFilter(self)

    def control_filter(self) -> DBNFilter:
        """The filter a controller drives with: this model's own block only, without its trace-cluster
        components (on development maps they predict the expert better from its actions, but when the
        learner's own actions weigh them, a component that explains its slips gains the belief and the
        learner drives worse: docs/feature_cpts.md), and without the episode cache (:class:`EpisodeCache`: it
        would learn from the controller's own actions). Without either, the same as :meth:`make_filter`."""
        self._check_fitted()
        return DBNFilter(self, control=True)

    # --- known parameters (synthetic data, tests) -------------------------------------------------------------
    @classmethod
    def from_params(
        cls, start: np.ndarray, trans: np.ndarray, emit: np.ndarray, x_cards: Sequence[int], **config: Any
    ) -> DBNModel:
        """A fitted model with given dense CPTs: ``trans`` (K, n_x, A', K) = p(C_t | C_{t-1}, x, y_{t-1})
        (A' = 1 for IOHMM), ``emit`` (K, n_x, A) = p(Y | C, x). Every context counts as seen."""
        trans = np.asarray(trans, dtype=np.float64)
        emit = np.asarray(emit, dtype=np.float64)
        K, n_x, G, _ = trans.shape
        A = emit.shape[2]
        config.setdefault("action_feedback", G > 1)
        if config.get("cpt", "tabular") != "tabular":
            raise ModelConfigError("from_params builds tabular models (dense CPTs); pass cpt='tabular'")
        config["cpt"] = "tabular"
        m = cls(n_states=K, **config)
        if bool(m.action_feedback) != (G > 1) or (G > 1 and G != A):
            raise ModelConfigError(f"trans has {G} action groups; expected {A} (LfODBN) or 1 (IOHMM)")
        m.x_cards_ = tuple(int(c) for c in x_cards)
        if int(np.prod(m.x_cards_)) != n_x:
            raise ModelConfigError(f"x_cards {m.x_cards_} do not give {n_x} perception values")
        m.n_actions_, m.feature_names_, m.action_names_ = int(A), (), ()
        m.n_states_ = m.control_states_ = int(K)
        m.start_ = np.asarray(start, dtype=np.float64)
        m.trans_keys_ = np.arange(n_x * G, dtype=np.int64)
        m.trans_table_ = np.ascontiguousarray(trans.transpose(1, 2, 0, 3).reshape(n_x * G, K, K))
        m.trans_backoff_ = _normalize(trans.mean(axis=1).transpose(1, 0, 2), 2)
        m.emit_keys_ = np.arange(n_x, dtype=np.int64)
        m.emit_table_ = np.ascontiguousarray(emit.transpose(1, 2, 0))
        m.emit_backoff_ = _normalize(emit.mean(axis=1).T, 0)
        m.loglik_history_ = m.data_loglik_history_ = np.zeros(0)
        m.restart_histories_, m.restart_scores_, m.best_restart_, m.state_scores_ = [], [], 0, {}
        m.fit_stats_ = {"from_params": True}
        return m

    def dense_trans(self) -> np.ndarray:
        """p(C_t | C_{t-1}, x, y_{t-1}) as a dense (K, n_x, A', K) array; contexts absent from training hold
        what the filter uses for them (:meth:`unseen_trans`)."""
        self._check_fitted()
        K, G, n_x = self.n_states_, self._n_fb, int(np.prod(self.x_cards_))
        out = np.empty((n_x * G, K, K))
        found, pos = lookup(self.trans_keys_, np.arange(n_x * G))
        out[found] = self.trans_table_[pos[found]]
        for key in np.nonzero(~found)[0]:
            out[key] = self.unseen_trans(int(key))
        return out.reshape(n_x, G, K, K).transpose(2, 0, 1, 3).copy()

    def dense_emit(self) -> np.ndarray:
        """p(Y | C, x) as a dense (K, n_x, A) array; unseen perceptions hold :meth:`unseen_emit`."""
        self._check_fitted()
        n_x = int(np.prod(self.x_cards_))
        out = np.empty((n_x,) + self.emit_backoff_.shape)
        found, pos = lookup(self.emit_keys_, np.arange(n_x))
        out[found] = self.emit_table_[pos[found]]
        for x in np.nonzero(~found)[0]:
            out[x] = self.unseen_emit(int(x))
        return out.transpose(2, 0, 1).copy()

    # --- persistence ---------------------------------------------------------------------------------------
    def get_arrays(self) -> dict[str, np.ndarray]:
        self._check_fitted()
        hists = self.restart_histories_
        width = max((len(h) for h in hists), default=0)
        padded = np.full((len(hists), width), np.nan)
        for i, h in enumerate(hists):
            padded[i, : len(h)] = h
        cands = np.array(sorted(self.state_scores_), dtype=np.int64)
        return {
            "x_cards": np.asarray(self.x_cards_, dtype=np.int64),
            "n_actions": np.asarray(self.n_actions_, dtype=np.int64),
            "n_states": np.asarray(self.n_states_, dtype=np.int64),
            "start": self.start_,
            "control_states": np.asarray(self.control_states_, dtype=np.int64),
            "trans_keys": self.trans_keys_,
            "trans_table": self.trans_table_,
            "trans_backoff": self.trans_backoff_,
            "emit_keys": self.emit_keys_,
            "emit_table": self.emit_table_,
            "emit_backoff": self.emit_backoff_,
            "loglik_history": np.asarray(self.loglik_history_, dtype=np.float64),
            "data_loglik_history": np.asarray(self.data_loglik_history_, dtype=np.float64),
            "restart_histories": padded,
            "restart_scores": np.asarray(self.restart_scores_, dtype=np.float64),
            "best_restart": np.asarray(self.best_restart_, dtype=np.int64),
            "state_candidates_scored": cands,
            "state_scores": np.array([self.state_scores_[int(k)] for k in cands], dtype=np.float64),
            **(
                {"emit_weights": self.emit_weights_}
                | ({"trans_weights": self.trans_weights_} if self._feature_trans else {})
                if self._features
                else {}
            ),
        }

    def set_arrays(self, arrays: dict[str, np.ndarray]) -> None:
        """Restore a fitted model; ``x_cards_`` / ``n_actions_`` come from the arrays when not already set."""
        self._validate()
        need = {"start", "trans_keys", "trans_table", "trans_backoff", "emit_keys", "emit_table", "emit_backoff"}
        missing = need - set(arrays)
        if missing:
            raise ValueError(f"missing arrays {sorted(missing)} for {self.kind}")
        if getattr(self, "x_cards_", None) is None:
            if "x_cards" not in arrays or "n_actions" not in arrays:
                raise ValueError("x_cards / n_actions are neither set on the model nor in the arrays")
            self.x_cards_ = tuple(int(c) for c in np.asarray(arrays["x_cards"]).reshape(-1))
            self.n_actions_ = int(np.asarray(arrays["n_actions"]))
            self.feature_names_, self.action_names_ = (), ()
        start = np.asarray(arrays["start"], dtype=np.float64)
        K, A, G = len(start), int(self.n_actions_), self._n_fb
        tk, tt = np.asarray(arrays["trans_keys"], dtype=np.int64), np.asarray(arrays["trans_table"], dtype=np.float64)
        tb = np.asarray(arrays["trans_backoff"], dtype=np.float64)
        ek, et = np.asarray(arrays["emit_keys"], dtype=np.int64), np.asarray(arrays["emit_table"], dtype=np.float64)
        eb = np.asarray(arrays["emit_backoff"], dtype=np.float64)
        if tt.shape != (len(tk), K, K) or tb.shape != (G, K, K) or et.shape != (len(ek), A, K) or eb.shape != (A, K):
            raise ValueError(
                f"inconsistent shapes: start {start.shape}, trans {tk.shape}/{tt.shape}/{tb.shape}, "
                f"emit {ek.shape}/{et.shape}/{eb.shape} for {A} actions, {G} transition groups"
            )
        n_x = int(np.prod(self.x_cards_))
        for name, keys, limit in (("trans_keys", tk, n_x * G), ("emit_keys", ek, n_x)):
            if len(keys) and ((np.diff(keys) <= 0).any() or keys[0] < 0 or keys[-1] >= limit):
                raise ValueError(f"{name} are not sorted, unique and in range")
        for name, arr in (("start", start), ("trans_table", tt), ("trans_backoff", tb)):
            if len(arr) and (not np.isfinite(arr).all() or (arr < 0).any()):
                raise ValueError(f"{name} holds invalid probabilities")
        if self._features:
            self.emit_weights_, self.trans_weights_ = self._checked_weights(arrays, K, A, G)
        ctrl = int(np.asarray(arrays["control_states"])) if "control_states" in arrays else self._base_states(K)
        if not 1 <= ctrl <= K or not start[:ctrl].sum() > 0:
            raise ValueError(f"control_states {ctrl} outside 1..{K} or without start mass")
        self.n_states_ = K
        self.control_states_ = ctrl
        self.start_ = start
        self.trans_keys_, self.trans_table_, self.trans_backoff_ = tk, np.ascontiguousarray(tt), tb
        self.emit_keys_, self.emit_table_, self.emit_backoff_ = ek, np.ascontiguousarray(et), eb
        self.loglik_history_ = np.asarray(arrays.get("loglik_history", np.zeros(0)), dtype=np.float64)
        self.data_loglik_history_ = np.asarray(arrays.get("data_loglik_history", np.zeros(0)), dtype=np.float64)
        padded = np.asarray(arrays.get("restart_histories", np.zeros((0, 0))), dtype=np.float64)
        rows = padded.reshape(len(padded), -1) if padded.size else np.zeros((0, 0))
        self.restart_histories_ = [row[~np.isnan(row)] for row in rows]
        self.restart_scores_ = [float(v) for v in np.asarray(arrays.get("restart_scores", np.zeros(0)))]
        self.best_restart_ = int(np.asarray(arrays.get("best_restart", 0)))
        cands = np.asarray(arrays.get("state_candidates_scored", np.zeros(0, dtype=np.int64)))
        scores = np.asarray(arrays.get("state_scores", np.zeros(0)))
        self.state_scores_ = {int(k): float(v) for k, v in zip(cands, scores)}


    def _base_states(self, K: int) -> int:
        """The model's own block in a file written before ``control_states`` was stored: with trace clusters and
        a fixed |C|, the components follow a block of |C| x restarts (mixture) states; otherwise every state."""
        if int(self.trace_clusters) >= 2 and not isinstance(self.n_states, str):
            base = int(self.n_states) * (int(self.n_restarts) if self.combine == "mixture" else 1)
            if 0 < base < K and K % base == 0:
                return base
        return K

    def _checked_weights(
        self, arrays: dict[str, np.ndarray], K: int, A: int, G: int
    ) -> tuple[np.ndarray, np.ndarray | None]:
        """The feature weights of a file, checked against |C|, the actions and the design width."""
        D = feature_cpt.design_width(self.x_cards_, bool(self.cpt_pairs))
        if "emit_weights" not in arrays:
            raise ValueError("a feature-CPT model needs the array emit_weights")
        ew = np.asarray(arrays["emit_weights"], dtype=np.float64)
        if ew.shape != (1, K, A, D) or not np.isfinite(ew).all():
            raise ValueError(f"emit_weights of shape {ew.shape} do not fit (1, {K}, {A}, {D})")
        if not self._feature_trans:
            return ew, None
        if "trans_weights" not in arrays:
            raise ValueError("a feature-CPT model needs the array trans_weights")
        tw = np.asarray(arrays["trans_weights"], dtype=np.float64)
        R = tw.shape[0] if tw.ndim == 5 else 0
        if R < 1 or K % R or tw.shape[1:] != (G, K // R, K // R, D) or not np.isfinite(tw).all():
            raise ValueError(f"trans_weights of shape {tw.shape} do not fit |C| = {K}, {G} groups, {D} columns")
        return ew, tw


class IOHMM(
    DBNModel,
    fixed={"action_feedback": False},
    defaults={"emit_prior": 10.0, "trans_prior": 10.0, "init": "random", "combine": "best"},
):
    """The IOHMM simplification: p(C_t | C_{t-1}, X_t), no dependence on the previous action.

    DBNModel's parameters without ``action_feedback`` (fixed False), with its own defaults: alpha = 10 / 10
    (without Y_{t-1} in the transition it needs more sharing), the random init, the best restart.
    """

    kind = "iohmm"


#: The paper's name for the full model.
LfODBN = DBNModel


# --- helpers -----------------------------------------------------------------------------------------------
@contextmanager
def _single_blas_thread(enabled: bool) -> Iterator[None]:
    """One BLAS thread while the feature M-step runs: its matrices are small (tens of rows), so threads only
    add synchronisation, and on a loaded machine they made the fit ~8x slower."""
    if not enabled:
        yield
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(1):
        yield


def _kmeans(X: np.ndarray, k: int, rng: np.random.Generator, n_init: int = 10, iters: int = 100) -> np.ndarray:
    """Labels (n,) of k-means on the rows of X: k-means++ starts drawn from ``rng``, Lloyd iterations, the
    lowest within-cluster sum of squares over ``n_init`` starts (why not scikit-learn: its result depends on
    its thread count; this one only on the seed)."""
    n = len(X)
    k = min(int(k), n)
    best, best_cost = np.zeros(n, dtype=np.int64), np.inf
    for _ in range(int(n_init)):
        centres = [X[int(rng.integers(n))]]
        for _c in range(1, k):
            d2 = np.min([((X - c) ** 2).sum(axis=1) for c in centres], axis=0)
            tot = float(d2.sum())
            centres.append(X[int(rng.choice(n, p=d2 / tot))] if tot > 0 else X[int(rng.integers(n))])
        C = np.array(centres)
        lab = np.zeros(n, dtype=np.int64)
        for _it in range(int(iters)):
            d = ((X[:, None, :] - C[None]) ** 2).sum(axis=2)
            new = d.argmin(axis=1)
            for c in range(k):
                if np.any(new == c):
                    C[c] = X[new == c].mean(axis=0)
            if _it and np.array_equal(new, lab):
                break
            lab = new
        cost = float(((X - C[lab]) ** 2).sum())
        if cost < best_cost - 1e-12:
            best, best_cost = lab.copy(), cost
    return best


def _emission_weights(m: DBNModel, D: int) -> np.ndarray:
    """A component's emission weights (1, K, A, D); a tabular one (unseen perceptions on its back-off rows)
    as the constant column log(back-off), whose softmax is that row, so the merged unseen rows stay exact."""
    if m._features:
        return m.emit_weights_
    W = np.zeros((1, m.n_states_, m.n_actions_, D))
    W[0, :, :, 0] = np.log(np.maximum(m.emit_backoff_.T, 1e-300))
    return W


def _diagonal_block_size(mats: np.ndarray) -> int:
    """The smallest b (a proper divisor of K) for which every (K, K) matrix of ``mats`` (..., K, K) is zero
    outside its b x b diagonal blocks, or 0 if there is none (one dense block)."""
    K = int(mats.shape[-1])
    for b in range(1, K):
        if K % b == 0 and _diagonal_blocks(mats, b) is not None:
            return b
    return 0


def _diagonal_blocks(T: np.ndarray, b: int) -> np.ndarray | None:
    """The diagonal b x b blocks of T (..., K, K) as (..., K / b, b, b), or None when b is 0 or T has a
    nonzero entry outside them (then the product with the blocks would not be the product with T)."""
    if not b:
        return None
    K = int(T.shape[-1])
    B = K // b
    block_of = np.arange(K) // b
    if np.count_nonzero(T[..., block_of[:, None] != block_of[None, :]]):
        return None
    idx = np.arange(B)
    blocks = T.reshape(T.shape[:-2] + (B, b, B, b))[..., idx, :, idx, :]  # (B, ..., b, b): advanced indices lead
    return np.ascontiguousarray(np.moveaxis(blocks, 0, -3))


def _block_diag(mats: list[np.ndarray]) -> np.ndarray:
    """Block-diagonal stack over the last two axes of same-shaped (..., K, K) arrays."""
    K = mats[0].shape[-1]
    out = np.zeros(mats[0].shape[:-2] + (K * len(mats), K * len(mats)))
    for r, m in enumerate(mats):
        out[..., r * K : (r + 1) * K, r * K : (r + 1) * K] = m
    return out


def _mixture(kept: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """The restarts as one model: C = (restart r, state), equal prior weight per restart, no switching.

    This is exactly the Bayesian model average of the restarts (the filter's belief over the block of r is
    the posterior weight of restart r given the past), expressed in the same CPT layout."""
    R = len(kept)
    out: dict[str, Any] = {
        "start": np.concatenate([p["start"] / R for p in kept]),
        "trans": _block_diag([p["trans"] for p in kept]),
        "phiT": _block_diag([p["phiT"] for p in kept]),
        "emit": np.ascontiguousarray(np.concatenate([p["emit"] for p in kept], axis=-1)),
        "phiE": np.ascontiguousarray(np.concatenate([p["phiE"] for p in kept], axis=-1)),
    }
    if "fe" in kept[0]:
        out["emit_weights"] = np.concatenate([p["fe"].folded() for p in kept], axis=1)
    if "ft" in kept[0]:
        out["trans_weights"] = np.stack([p["ft"].folded() for p in kept])
    return out


def _feature_weights(params: dict[str, Any]) -> tuple[np.ndarray, np.ndarray | None]:
    """(emission weights (1, K_total, A, D), transition weights (R, G, K, K, D)) of one restart or a mixture:
    what an unseen context's rows are computed from."""
    if "emit_weights" in params:
        return params["emit_weights"], params.get("trans_weights")
    return params["fe"].folded(), (params["ft"].folded()[None] if "ft" in params else None)



def _history_keys(data: _Data, depth: int, n_actions: int) -> np.ndarray:
    """Per step, a key of the last ``depth`` distinct actions before it (repeats collapsed: "RRRDD" -> R, D);
    for a negative ``depth``, of the last ``-depth`` actions with repeats kept ("RRRDD", -3 -> R, D, D).

    Digits are action + 1 in base n_actions + 1: the keys' order (hence the init) is that of any valid base."""
    keys = np.zeros(data.n_steps, dtype=np.int64)
    base = int(n_actions) + 1
    y = data.y.tolist()
    plain, depth = depth < 0, abs(int(depth))
    for k in range(len(data.offsets) - 1):
        hist: list[int] = []
        for t in range(int(data.offsets[k]), int(data.offsets[k + 1])):
            key = 0
            for a in (hist[-depth:] if depth else ()):
                key = key * base + a + 1
            keys[t] = key
            if plain or not hist or hist[-1] != y[t]:
                hist.append(y[t])
    return keys


def _state_of(counts: np.ndarray, K: int, rng: np.random.Generator) -> np.ndarray:
    """The history init's state per history key (keys sorted, with their global counts): the K most frequent
    keys a state each (random order), rarer keys a random state."""
    order = np.argsort(-np.asarray(counts), kind="stable")
    state_of = np.empty(len(counts), dtype=np.int64)
    n_top = min(K, len(counts))
    state_of[order[:n_top]] = rng.permutation(K)[:n_top]
    if len(counts) > K:
        state_of[order[K:]] = rng.integers(0, K, len(counts) - K)
    return state_of


@dataclass
class _RestartContext:
    """What every restart of one :meth:`DBNModel._fit_em` shares (read-only while they run)."""

    source: Any
    K: int
    A: int
    G: int
    tgroup: np.ndarray
    emp: np.ndarray
    hist_counts: dict[int, tuple[np.ndarray, np.ndarray]]
    n_tctx: int
    n_ectx: int
    progress: _RestartProgress


class _RestartProgress:
    """Per-iteration progress of R restarts, run one after the other or in parallel threads: the fraction is
    (iterations done) / (R x n_iter), a restart stopping early counting as all its iterations."""

    def __init__(self, progress: Progress | None, n_restarts: int, n_iter: int) -> None:
        self._progress, self._R, self._n_iter = progress, n_restarts, max(n_iter, 1)
        self._done = [0] * n_restarts
        self._lock = threading.Lock()

    def iteration(self, r: int, it: int, j_per_step: float) -> None:
        if self._progress is None:
            return
        with self._lock:
            self._done[r] = it + 1
            frac = sum(self._done) / (self._R * self._n_iter)
            self._progress(f"restart {r + 1}/{self._R}, iteration {it + 1}: J/step {j_per_step:.4f}", frac)

    def finished(self, r: int) -> None:
        with self._lock:
            self._done[r] = self._n_iter


def _monotone(progress: Progress | None) -> Progress | None:
    """A thread-safe progress callback whose fraction never goes back (parallel fits report out of order)."""
    if progress is None:
        return None
    lock, last = threading.Lock(), [0.0]

    def call(msg: str, frac: float) -> None:
        with lock:
            last[0] = max(last[0], float(frac))
            progress(msg, last[0])

    return call

"""Exact inference for input-dependent HMMs: scaled forward-backward, expected counts, Viterbi (numba).

Why one kernel serves LfODBN and IOHMM: once the observed inputs are plugged in, both models are an HMM
whose transition matrix and emission vector change per step,

    A_t[i, j] = p(C_t = j | C_{t-1} = i, X_t = x_t, Y_{t-1} = y_{t-1})      (IOHMM: without Y_{t-1})
    b_t[j]    = p(Y_t = y_t | C_t = j, X_t = x_t),

so inference never needs to know which model it runs. The batched kernels receive the distinct matrices
once ("contexts": ``trans[n_ctx, K, K]``, ``emit[n_ectx, A, K]``) plus, per step, which context applies
(``tctx``, ``ectx``): nothing of size T x K x K is materialised and the expected counts are accumulated
straight into the per-context tables the M-step needs. Many traces are concatenated and delimited by
``offsets`` (trace k is steps ``offsets[k]:offsets[k+1]``), so one compiled call covers the whole data set.

Scaling (Rabiner): alpha_t is normalised to sum 1 with factor c_t = p(y_t | x_1..t, y_<t); the
log-likelihood is sum_t log c_t and beta is divided by the same factors, so gamma = alpha * beta and
xi_t(i, j) = alpha_{t-1}(i) A_t(i, j) b_t(j) beta_t(j) / c_t exactly, in O(T K^2) without logs.

The MAP M-step of :mod:`lfo_learner.models.dbn` is here too (:func:`map_table`: theta-step, phi-step and the
log prior of the result), with its phi-step and log prior also callable alone (:func:`phi_step`,
:func:`log_prior`) so that EM's starting point and its first objective value use the very same arithmetic.

Speed (``lfo bench em``): the E-step keeps every division and log off the recursions' critical path (one
reciprocal per step, shared by the forward and backward passes; the log-likelihood summed after the
forward pass), accumulates sum_t alpha_{t-1} w_t^T per transition context and multiplies by A once at the
end instead of once per step, and every log of a CPT entry goes through :func:`_log_normal`, a
vectorisable fdlibm log (the numba build here has no SVML). Results agree with the plain formulas to
~1e-15 relative; the fastmath flags below only let sums be reordered.

Numba functions are compiled on first call and cached on disk (``cache=True``) when a writable cache
location exists; when none does they are compiled per process (slower start, same results). Call
:func:`warmup` to pay the compile cost up front (benchmarks, long-running nodes).
"""

from __future__ import annotations

import warnings

import numba
import numpy as np
from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic

__all__ = [
    "forward_backward",
    "viterbi",
    "batch_estep",
    "batch_loglik",
    "batch_predict",
    "soft_counts",
    "map_table",
    "phi_step",
    "log_prior",
    "warmup",
]

#: Replaces a zero normaliser (data impossible under the model, only reachable with zero CPT entries):
#: keeps the recursions finite; the log-likelihood then reports log(_TINY) for that step.
_TINY = 1e-300


#: Contractions and reassociation only (lets the K-loops vectorise); no "finite math" assumptions (log(0)
#: = -inf and the zero guards keep working) and no reciprocal approximation (x / tiny must not become
#: x * inf).
_FASTMATH = {"contract", "reassoc", "nsz"}


@intrinsic
def _f64_bits(typingctx, x):
    """The IEEE-754 bits of a float64 as an int64 (a bitcast: no instruction)."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _bits_f64(typingctx, i):
    """The float64 whose IEEE-754 bits are the int64 ``i``."""
    if i != types.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


#: fdlibm's log constants (e_log.c): ln 2 split in two, and the minimax polynomial of log((1+s)/(1-s)).
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_LG1, _LG2, _LG3 = 6.666666666666735130e-01, 3.999999999940941908e-01, 2.857142874366239149e-01
_LG4, _LG5 = 2.222219843214978396e-01, 1.818357216161805012e-01
_LG6, _LG7 = 1.531383769920937332e-01, 1.479819860511658591e-01


@numba.njit(cache=True, nogil=True)
def _log_normal(x):
    """log(x) for a positive, normal (>= 2.2250738585072014e-308), finite x, by fdlibm's algorithm.

    Why not ``np.log``: a libm call per element keeps LLVM from vectorising the loops that take the log of
    every CPT entry (the M-step's log prior and phi-step, the log-likelihood); this branch-free form
    vectorises (the trans M-step at |C| = 16 runs twice as fast). fdlibm bounds its error by 1 ulp; against
    numpy's log it differs by at most 2 ulp (4.5e-16 relative, checked on 3e6 values over [1e-300, 2]).
    Compiled without fastmath (and not inlined at numba's level, which would give it the caller's flags):
    its evaluation order is part of its accuracy. Subnormals, 0, inf and nan are the caller's to exclude.
    """
    hx = _f64_bits(x) >> 32
    lx = _f64_bits(x) & 0xFFFFFFFF
    hx += 0x3FF00000 - 0x3FE6A09E  # x = 2^k (1 + f) with sqrt(2)/2 < 1 + f < sqrt(2)
    k = (hx >> 20) - 0x3FF
    hx = (hx & 0x000FFFFF) + 0x3FE6A09E
    f = _bits_f64((hx << 32) | lx) - 1.0
    hfsq = 0.5 * f * f
    s = f / (2.0 + f)
    z = s * s
    w = z * z
    t1 = w * (_LG2 + w * (_LG4 + w * _LG6))
    t2 = z * (_LG1 + w * (_LG3 + w * (_LG5 + w * _LG7)))
    dk = float(k)
    return s * (hfsq + (t2 + t1)) + dk * _LN2_LO - hfsq + f + dk * _LN2_HI


def _jit(fn):
    """``numba.njit`` with an on-disk cache when possible, a per-process compile otherwise."""
    opts = {"nogil": True, "error_model": "numpy", "fastmath": _FASTMATH}
    try:
        return numba.njit(cache=True, **opts)(fn)
    except RuntimeError as exc:  # no writable cache locator (read-only install tree and no user cache)
        warnings.warn(f"numba cache unavailable ({exc}); compiling per process", RuntimeWarning, stacklevel=2)
        return numba.njit(cache=False, **opts)(fn)


# --- single sequence, explicit per-step matrices (reference path, decoding, tests) -------------------------
@_jit
def _fb_single(start, A, B):
    T, K = B.shape
    alpha = np.empty((T, K))
    scale = np.empty(T)
    prior = np.empty(K)
    ll = 0.0
    for t in range(T):
        if t == 0:
            for j in range(K):
                prior[j] = start[j]
        else:
            for j in range(K):
                prior[j] = 0.0
            for i in range(K):
                ai = alpha[t - 1, i]
                if ai != 0.0:
                    for j in range(K):
                        prior[j] += ai * A[t, i, j]
        s = 0.0
        for j in range(K):
            alpha[t, j] = prior[j] * B[t, j]
            s += alpha[t, j]
        if not s > _TINY:  # observation impossible in every reachable state: it carries no information
            ll += np.log(_TINY)
            s = -1.0  # flag for the backward pass: this step's likelihood is a constant
            for j in range(K):
                alpha[t, j] = prior[j]
        else:
            for j in range(K):
                alpha[t, j] /= s
            ll += np.log(s)
        scale[t] = s
    gamma = np.empty((T, K))
    xi = np.zeros((max(T - 1, 0), K, K))
    beta = np.ones(K)
    nbeta = np.empty(K)
    w = np.empty(K)
    for t in range(T - 1, -1, -1):
        g = 0.0
        for j in range(K):
            gamma[t, j] = alpha[t, j] * beta[j]
            g += gamma[t, j]
        if g > 0.0:
            for j in range(K):
                gamma[t, j] /= g
        if t > 0:
            for j in range(K):
                w[j] = beta[j] if scale[t] < 0.0 else B[t, j] * beta[j] / scale[t]
            for i in range(K):
                acc = 0.0
                ai = alpha[t - 1, i]
                for j in range(K):
                    v = A[t, i, j] * w[j]
                    acc += v
                    xi[t - 1, i, j] = ai * v
                nbeta[i] = acc
            for i in range(K):
                beta[i] = nbeta[i]
    return ll, gamma, xi


def forward_backward(start: np.ndarray, A: np.ndarray, B: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Log-likelihood, posteriors gamma (T, K) and pairwise posteriors xi (T-1, K, K) of one sequence.

    ``start`` (K,) is p(C_1); ``A[t]`` (K, K) the transition into step t (``A[0]`` is ignored);
    ``B[t, j]`` the likelihood of step t's observation in state j. ``xi[t-1, i, j] = p(C_{t-1}=i, C_t=j | data)``.
    """
    start = np.ascontiguousarray(start, dtype=np.float64)
    A = np.ascontiguousarray(A, dtype=np.float64)
    B = np.ascontiguousarray(B, dtype=np.float64)
    if B.ndim != 2 or A.shape != (B.shape[0], B.shape[1], B.shape[1]) or start.shape != (B.shape[1],):
        raise ValueError(f"shapes do not match: start {start.shape}, A {A.shape}, B {B.shape}")
    ll, gamma, xi = _fb_single(start, A, B)
    return float(ll), gamma, xi


@_jit
def _viterbi_single(log_start, logA, logB):
    T, K = logB.shape
    delta = np.empty(K)
    nd = np.empty(K)
    back = np.zeros((T, K), dtype=np.int64)
    for j in range(K):
        delta[j] = log_start[j] + logB[0, j]
    for t in range(1, T):
        for j in range(K):
            best = -np.inf
            arg = 0
            for i in range(K):
                v = delta[i] + logA[t, i, j]
                if v > best:
                    best = v
                    arg = i
            nd[j] = best + logB[t, j]
            back[t, j] = arg
        for j in range(K):
            delta[j] = nd[j]
    path = np.empty(T, dtype=np.int64)
    best = -np.inf
    arg = 0
    for j in range(K):
        if delta[j] > best:
            best = delta[j]
            arg = j
    path[T - 1] = arg
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path, best


def viterbi(start: np.ndarray, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, float]:
    """Most probable hidden path (T,) and its joint log-probability log p(path, y | x). Same inputs as
    :func:`forward_backward`; ties go to the lowest state id."""
    if len(B) == 0:
        return np.zeros(0, dtype=np.int64), 0.0
    with np.errstate(divide="ignore"):
        ls, la, lb = (np.ascontiguousarray(np.log(np.asarray(a, dtype=np.float64))) for a in (start, A, B))
    path, lp = _viterbi_single(ls, la, lb)
    return path, float(lp)


# --- batched over traces, contexts instead of per-step matrices (EM) --------------------------------------
#: Up to this many hidden states the E-step is compiled for its exact |C| (see :func:`_k_tuple`).
SPECIALISE_MAX_STATES = 8


def _k_tuple(K: int) -> tuple[float, ...]:
    """What the E-step kernels take as ``kt``: a tuple of K zeros for K <= :data:`SPECIALISE_MAX_STATES`, else ().

    Why: a tuple's length is part of its numba type, so ``len(kt)`` is a compile-time constant and the
    kernel is compiled (and cached on disk) once per small K with every K-loop's trip count known. LLVM then
    unrolls and vectorises them: 70 -> 41 us per 1000-step E-step at K = 4, 94 -> 60 at K = 6. From K = 12
    up, the unrolled loops are slower than the generic ones (210 -> 248 us at K = 16), so () selects the
    generic kernel, which reads K from the tables.
    """
    return (0.0,) * K if K <= SPECIALISE_MAX_STATES else ()


@_jit
def _forward_pass(kt, start, trans, emit, tctx, ectx, y, s, e, alpha, scale, iscale, prior):
    """Scaled forward recursion of steps s..e-1 into alpha[0:e-s], scale[0:e-s] (and 1 / scale into
    ``iscale``, so that the backward pass multiplies); returns the log-likelihood.

    A step whose observation is impossible in every state (``sum prior * emit <= _TINY``) is treated as
    uninformative: the belief is the prediction, the log-likelihood is charged ``log(_TINY)``, and ``scale``
    is -1 there so the backward pass uses the same constant likelihood (every posterior row still sums to 1).
    ``kt``: :func:`_k_tuple` (K known when compiled) or () (K read from ``start``).
    """
    K = len(kt) if len(kt) > 0 else start.shape[0]
    ll = 0.0
    for t in range(s, e):
        r = t - s
        ec = ectx[t]
        yy = y[t]
        if r == 0:
            for j in range(K):
                prior[j] = start[j]
        else:
            tc = tctx[t]
            for j in range(K):
                prior[j] = 0.0
            for i in range(K):
                ai = alpha[r - 1, i]
                for j in range(K):
                    prior[j] += ai * trans[tc, i, j]
        sm = 0.0
        for j in range(K):
            v = prior[j] * emit[ec, yy, j]
            alpha[r, j] = v
            sm += v
        if not sm > _TINY:  # observation impossible under every state: keep the predicted belief
            sm = -1.0  # flag for the backward pass: the step's likelihood is a constant there
            inv = 1.0
            for j in range(K):
                alpha[r, j] = prior[j]
        else:
            inv = 1.0 / sm
            for j in range(K):
                alpha[r, j] *= inv
        scale[r] = sm
        iscale[r] = inv
    for r in range(e - s):  # the logs off the recursion's critical path (scale is -1 or in (_TINY, 1])
        ll += _log_normal(max(scale[r], _TINY))
    return ll


@_jit
def _batch_estep(kt, start, trans, emit, tctx, ectx, y, offsets, start_cnt, trans_cnt, emit_cnt, trace_ll):
    """Forward-backward of every trace, counts added into the ``*_cnt`` arrays; ``trans_cnt`` must be zero
    on entry (it holds sum_t alpha_{t-1} w_t^T until the final multiplication by ``trans``). ``kt``: as in
    :func:`_forward_pass`."""
    K = len(kt) if len(kt) > 0 else start.shape[0]
    n_tr = offsets.shape[0] - 1
    tmax = 1
    for k in range(n_tr):
        tmax = max(tmax, offsets[k + 1] - offsets[k])
    alpha = np.empty((tmax, K))
    scale = np.empty(tmax)
    iscale = np.empty(tmax)
    prior = np.empty(K)
    beta = np.empty(K)
    nbeta = np.empty(K)
    w = np.empty(K)
    total = 0.0
    for k in range(n_tr):
        s = offsets[k]
        e = offsets[k + 1]
        if e <= s:
            trace_ll[k] = 0.0
            continue
        ll = _forward_pass(kt, start, trans, emit, tctx, ectx, y, s, e, alpha, scale, iscale, prior)
        trace_ll[k] = ll
        total += ll
        for j in range(K):
            beta[j] = 1.0
        for t in range(e - 1, s - 1, -1):
            r = t - s
            ec = ectx[t]
            yy = y[t]
            g = 0.0
            for j in range(K):
                g += alpha[r, j] * beta[j]
            ig = 1.0 / g if g > _TINY else 0.0
            for j in range(K):
                emit_cnt[ec, yy, j] += alpha[r, j] * beta[j] * ig
            if r == 0:
                for j in range(K):
                    start_cnt[j] += alpha[0, j] * beta[j] * ig
            else:
                tc = tctx[t]
                if scale[r] < 0.0:  # impossible observation: constant likelihood, as in the forward pass
                    for j in range(K):
                        w[j] = beta[j]
                else:
                    inv = iscale[r]
                    for j in range(K):
                        w[j] = emit[ec, yy, j] * beta[j] * inv
                for i in range(K):  # xi_t(i, j) = alpha_{t-1}(i) A_t(i, j) w_t(j): A's factor comes at the end
                    acc = 0.0
                    ai = alpha[r - 1, i]
                    for j in range(K):
                        acc += trans[tc, i, j] * w[j]
                        trans_cnt[tc, i, j] += ai * w[j]
                    nbeta[i] = acc
                for i in range(K):
                    beta[i] = nbeta[i]
    for c in range(trans.shape[0]):  # sum_t alpha_{t-1}(i) w_t(j) over the steps of context c, times A_c(i, j)
        for i in range(K):
            for j in range(K):
                trans_cnt[c, i, j] *= trans[c, i, j]
    return total


@_jit
def _batch_loglik(start, trans, emit, tctx, ectx, y, offsets, trace_ll):
    K = start.shape[0]
    n_tr = offsets.shape[0] - 1
    tmax = 1
    for k in range(n_tr):
        tmax = max(tmax, offsets[k + 1] - offsets[k])
    alpha = np.empty((tmax, K))
    scale = np.empty(tmax)
    iscale = np.empty(tmax)
    prior = np.empty(K)
    total = 0.0
    for k in range(n_tr):
        s = offsets[k]
        e = offsets[k + 1]
        ll = 0.0
        if e > s:
            ll = _forward_pass((), start, trans, emit, tctx, ectx, y, s, e, alpha, scale, iscale, prior)
        trace_ll[k] = ll
        total += ll
    return total


@_jit
def _batch_predict(start, trans, emit, tctx, ectx, y, offsets, out):
    """out[t, a] = p(Y_t = a | x_1..t, y_<t): the filter's prediction, from the same scaled forward pass."""
    K = start.shape[0]
    n_act = emit.shape[1]
    n_tr = offsets.shape[0] - 1
    prior = np.empty(K)
    post = np.empty(K)
    for k in range(n_tr):
        for t in range(offsets[k], offsets[k + 1]):
            ec = ectx[t]
            if t == offsets[k]:
                for j in range(K):
                    prior[j] = start[j]
            else:
                tc = tctx[t]
                for j in range(K):
                    prior[j] = 0.0
                for i in range(K):
                    pi = post[i]
                    if pi != 0.0:
                        for j in range(K):
                            prior[j] += pi * trans[tc, i, j]
            tot = 0.0
            for a in range(n_act):
                v = 0.0
                for j in range(K):
                    v += emit[ec, a, j] * prior[j]
                out[t, a] = v
                tot += v
            if tot > _TINY:
                for a in range(n_act):
                    out[t, a] /= tot
            else:
                for a in range(n_act):
                    out[t, a] = 1.0 / n_act
            yy = y[t]
            sm = 0.0
            for j in range(K):
                post[j] = prior[j] * emit[ec, yy, j]
                sm += post[j]
            if sm > _TINY:
                for j in range(K):
                    post[j] /= sm
            else:  # observation impossible under every state: keep the prediction's belief
                for j in range(K):
                    post[j] = prior[j]


@_jit
def _soft_counts(gamma, tctx, ectx, y, offsets, start_cnt, trans_cnt, emit_cnt):
    K = gamma.shape[1]
    for k in range(offsets.shape[0] - 1):
        for t in range(offsets[k], offsets[k + 1]):
            for j in range(K):
                emit_cnt[ectx[t], y[t], j] += gamma[t, j]
            if t == offsets[k]:
                for j in range(K):
                    start_cnt[j] += gamma[t, j]
            else:
                tc = tctx[t]
                for i in range(K):
                    g = gamma[t - 1, i]
                    for j in range(K):
                        trans_cnt[tc, i, j] += g * gamma[t, j]


def soft_counts(
    gamma: np.ndarray,
    tctx: np.ndarray,
    ectx: np.ndarray,
    y: np.ndarray,
    offsets: np.ndarray,
    n_tctx: int,
    n_ectx: int,
    n_actions: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Counts shaped like :func:`batch_estep`'s from given per-step state weights ``gamma`` (N, K), pairs
    taken as independent (xi_t = gamma_{t-1} x gamma_t): how EM is started from an initial labelling."""
    gamma = np.ascontiguousarray(gamma, dtype=np.float64)
    K = gamma.shape[1]
    start_cnt = np.zeros(K)
    trans_cnt = np.zeros((n_tctx, K, K))
    emit_cnt = np.zeros((n_ectx, n_actions, K))
    _soft_counts(
        gamma,
        np.ascontiguousarray(tctx, dtype=np.int64),
        np.ascontiguousarray(ectx, dtype=np.int64),
        np.ascontiguousarray(y, dtype=np.int64),
        np.ascontiguousarray(offsets, dtype=np.int64),
        start_cnt,
        trans_cnt,
        emit_cnt,
    )
    return start_cnt, trans_cnt, emit_cnt


@_jit
def _log_rows(theta, logt):
    """logt = log(theta), floored at log(1e-300) so a zero entry stays finite in the sums below."""
    n, R, D = theta.shape
    bad = False
    for c in range(n):
        for r in range(R):
            for d in range(D):
                v = max(theta[c, r, d], 1e-300)
                bad |= not v <= 1.7976931348623157e308  # nan or inf: np.log's answer below
                logt[c, r, d] = _log_normal(v)
    if bad:
        for c in range(n):
            for r in range(R):
                for d in range(D):
                    logt[c, r, d] = np.log(max(theta[c, r, d], 1e-300))


@_jit
def _phi_geo_mean(logt, group, phi_new):
    """phi-step in place: per back-off group g with contexts, phi_new[g] = normalised exp(mean of their log rows);
    groups without contexts keep their value."""
    n, R, D = logt.shape
    G = phi_new.shape[0]
    logsum = np.zeros((G, R, D))
    ng = np.zeros(G)
    for c in range(n):
        g = group[c]
        ng[g] += 1.0
        for r in range(R):
            for d in range(D):
                logsum[g, r, d] += logt[c, r, d]
    for g in range(G):
        if ng[g] == 0.0:
            continue
        for r in range(R):
            mx = -np.inf
            for d in range(D):
                mx = max(mx, logsum[g, r, d] / ng[g])
            tot = 0.0
            for d in range(D):
                v = np.exp(logsum[g, r, d] / ng[g] - mx)
                phi_new[g, r, d] = v
                tot += v
            for d in range(D):
                phi_new[g, r, d] /= tot


@_jit
def _log_prior(logt, group, phi, alpha, eps):
    """eps * sum log theta - alpha * sum_contexts KL(phi_group || theta_context): the prior part of J."""
    n, R, D = logt.shape
    G = phi.shape[0]
    pen = 0.0
    if eps > 0.0:
        for c in range(n):
            for r in range(R):
                for d in range(D):
                    pen += eps * logt[c, r, d]
    if alpha > 0.0:
        plogp = np.zeros((G, R))
        for g in range(G):
            for r in range(R):
                for d in range(D):
                    pg = phi[g, r, d]
                    if pg > 0.0:
                        plogp[g, r] += pg * np.log(pg)
        for c in range(n):
            g = group[c]
            for r in range(R):
                cross = 0.0
                for d in range(D):
                    cross += phi[g, r, d] * logt[c, r, d]
                pen -= alpha * (plogp[g, r] - cross)
    return pen


@_jit
def _map_table(cnt, group, phi, alpha, eps, theta, phi_new):
    n, R, D = cnt.shape
    G = phi.shape[0]
    if alpha > 0.0:
        for g in range(G):
            for r in range(R):
                for d in range(D):
                    phi_new[g, r, d] = phi[g, r, d]
    else:  # plain ML: the back-off is the pooled estimate (serves unseen contexts only)
        pooled = np.zeros((G, R, D))
        seen = np.zeros(G, dtype=np.bool_)
        for c in range(n):
            g = group[c]
            seen[g] = True
            for r in range(R):
                for d in range(D):
                    pooled[g, r, d] += cnt[c, r, d] + eps
        for g in range(G):
            for r in range(R):
                tot = 0.0
                for d in range(D):
                    tot += pooled[g, r, d]
                for d in range(D):
                    if not seen[g]:
                        phi_new[g, r, d] = phi[g, r, d]
                    elif tot > _TINY:
                        phi_new[g, r, d] = pooled[g, r, d] / tot
                    else:
                        phi_new[g, r, d] = 1.0 / D
    # theta-step: theta proportional to n + alpha phi + eps
    for c in range(n):
        g = group[c]
        for r in range(R):
            tot = 0.0
            for d in range(D):
                v = cnt[c, r, d] + alpha * phi_new[g, r, d] + eps
                theta[c, r, d] = v
                tot += v
            if tot > _TINY:
                inv = 1.0 / tot
                for d in range(D):
                    theta[c, r, d] *= inv
            else:  # no counts (or only underflowed ones) and no pseudo-counts: the back-off
                for d in range(D):
                    theta[c, r, d] = phi_new[g, r, d]
    logt = np.empty((n, R, D))
    _log_rows(theta, logt)
    if alpha > 0.0:  # phi-step: normalised geometric mean of the group's context rows
        _phi_geo_mean(logt, group, phi_new)
    # log prior of the new (theta, phi): eps * sum log theta - alpha * sum KL(phi || theta)
    return _log_prior(logt, group, phi_new, alpha, eps)


def map_table(
    cnt: np.ndarray, group: np.ndarray, phi: np.ndarray, alpha: float, eps: float
) -> tuple[np.ndarray, np.ndarray, float]:
    """M-step of one CPT with back-off: ``cnt`` (n_ctx, R, D) expected counts (distribution over the last
    axis), ``group[n]`` the back-off row set of context n, ``phi`` (G, R, D) the current back-off.

    Returns (theta, phi_new, log prior of (theta, phi_new)): theta-step given phi, then phi-step given
    theta (the block-coordinate MAP step of :mod:`lfo_learner.models.dbn`). With ``alpha = 0`` phi_new is
    the pooled ML estimate and rows without counts take it.
    """
    cnt = np.ascontiguousarray(cnt, dtype=np.float64)
    phi = np.ascontiguousarray(phi, dtype=np.float64)
    theta = np.empty_like(cnt)
    phi_new = np.empty_like(phi)
    pen = _map_table(cnt, np.ascontiguousarray(group, dtype=np.int64), phi, float(alpha), float(eps), theta, phi_new)
    return theta, phi_new, float(pen)


def _logt(theta: np.ndarray) -> np.ndarray:
    theta = np.ascontiguousarray(theta, dtype=np.float64)
    logt = np.empty_like(theta)
    _log_rows(theta, logt)
    return logt


def phi_step(theta: np.ndarray, group: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """The phi-step of :func:`map_table` alone (how EM's starting point gets its back-off): for each group
    g with contexts, the normalised geometric mean of ``theta[group == g]`` (n_ctx, R, D); other groups keep
    ``phi`` (G, R, D). Returns the new phi."""
    phi_new = np.array(phi, dtype=np.float64, order="C")
    _phi_geo_mean(_logt(theta), np.ascontiguousarray(group, dtype=np.int64), phi_new)
    return phi_new


def log_prior(theta: np.ndarray, group: np.ndarray, phi: np.ndarray, alpha: float, eps: float) -> float:
    """Prior part of J for one CPT: ``eps * sum log theta - alpha * sum_n KL(phi[group[n]] || theta[n])``, the
    value :func:`map_table` returns for its result (same layouts)."""
    phi = np.ascontiguousarray(phi, dtype=np.float64)
    return float(_log_prior(_logt(theta), np.ascontiguousarray(group, dtype=np.int64), phi, float(alpha), float(eps)))


def _as_batch(start, trans, emit, tctx, ectx, y, offsets):
    start = np.ascontiguousarray(start, dtype=np.float64)
    trans = np.ascontiguousarray(trans, dtype=np.float64)
    emit = np.ascontiguousarray(emit, dtype=np.float64)
    tctx = np.ascontiguousarray(tctx, dtype=np.int64)
    ectx = np.ascontiguousarray(ectx, dtype=np.int64)
    y = np.ascontiguousarray(y, dtype=np.int64)
    offsets = np.ascontiguousarray(offsets, dtype=np.int64)
    K = start.shape[0]
    if trans.ndim != 3 or trans.shape[1:] != (K, K) or emit.ndim != 3 or emit.shape[2] != K:
        raise ValueError(f"shapes do not match: start {start.shape}, trans {trans.shape}, emit {emit.shape}")
    n = offsets[-1] if len(offsets) else 0
    if not (len(tctx) == len(ectx) == len(y) == n):
        raise ValueError("tctx, ectx, y must all have offsets[-1] entries")
    return start, trans, emit, tctx, ectx, y, offsets


def batch_estep(
    start: np.ndarray,
    trans: np.ndarray,
    emit: np.ndarray,
    tctx: np.ndarray,
    ectx: np.ndarray,
    y: np.ndarray,
    offsets: np.ndarray,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """E-step over many traces at once.

    ``trans`` (n_ctx, K, K): transition matrix per transition context; ``emit`` (n_ectx, A, K): p(y | c) per
    emission context. ``tctx[t]`` (ignored at trace starts) / ``ectx[t]`` pick the contexts of step t.
    Returns (total log-likelihood, expected start counts (K,), expected transition counts shaped like
    ``trans``, expected emission counts shaped like ``emit``, per-trace log-likelihoods).
    """
    start, trans, emit, tctx, ectx, y, offsets = _as_batch(start, trans, emit, tctx, ectx, y, offsets)
    start_cnt = np.zeros_like(start)
    trans_cnt = np.zeros_like(trans)
    emit_cnt = np.zeros_like(emit)
    trace_ll = np.zeros(len(offsets) - 1)
    ll = _batch_estep(_k_tuple(len(start)), start, trans, emit, tctx, ectx, y, offsets, start_cnt, trans_cnt,
                      emit_cnt, trace_ll)
    return float(ll), start_cnt, trans_cnt, emit_cnt, trace_ll


def batch_loglik(
    start: np.ndarray,
    trans: np.ndarray,
    emit: np.ndarray,
    tctx: np.ndarray,
    ectx: np.ndarray,
    y: np.ndarray,
    offsets: np.ndarray,
) -> np.ndarray:
    """Per-trace log p(y_1..T | x_1..T) (forward pass only), same inputs as :func:`batch_estep`."""
    start, trans, emit, tctx, ectx, y, offsets = _as_batch(start, trans, emit, tctx, ectx, y, offsets)
    trace_ll = np.zeros(len(offsets) - 1)
    _batch_loglik(start, trans, emit, tctx, ectx, y, offsets, trace_ll)
    return trace_ll


def batch_predict(
    start: np.ndarray,
    trans: np.ndarray,
    emit: np.ndarray,
    tctx: np.ndarray,
    ectx: np.ndarray,
    y: np.ndarray,
    offsets: np.ndarray,
) -> np.ndarray:
    """Predictive action distributions p(Y_t | x_1..t, y_<t), (N, A), same inputs as :func:`batch_estep`.

    Their log at the observed actions sums to :func:`batch_loglik` (chain rule), which the tests check.
    """
    start, trans, emit, tctx, ectx, y, offsets = _as_batch(start, trans, emit, tctx, ectx, y, offsets)
    out = np.zeros((len(y), emit.shape[1]))
    _batch_predict(start, trans, emit, tctx, ectx, y, offsets, out)
    return out


def warmup() -> None:
    """Compile (or load from the cache) every kernel on a tiny problem, so later timings exclude it (the
    E-step for K = 2 and the generic one; another K <= SPECIALISE_MAX_STATES compiles on its first use)."""
    K, T = 2, 3
    for k in (K, SPECIALISE_MAX_STATES + 1):
        trans = np.full((1, k, k), 1.0 / k)
        z = np.zeros(T, dtype=np.int64)
        batch_estep(np.full(k, 1.0 / k), trans, np.full((1, 2, k), 0.5), z, z, z, np.array([0, T], dtype=np.int64))
    start = np.full(K, 0.5)
    A = np.full((T, K, K), 0.5)
    B = np.full((T, K), 0.5)
    forward_backward(start, A, B)
    viterbi(start, A, B)
    trans = np.full((1, K, K), 0.5)
    emit = np.full((1, 2, K), 0.5)
    z = np.zeros(T, dtype=np.int64)
    off = np.array([0, T], dtype=np.int64)
    batch_estep(start, trans, emit, z, z, z, off)
    batch_loglik(start, trans, emit, z, z, z, off)
    batch_predict(start, trans, emit, z, z, z, off)
    soft_counts(np.full((T, K), 0.5), z, z, z, off, 1, 1, 2)
    for alpha in (0.0, 1.0):
        map_table(np.ones((1, K, K)), np.zeros(1, dtype=np.int64), trans, alpha, 0.1)
        log_prior(trans, np.zeros(1, dtype=np.int64), trans, alpha, 0.1)
    phi_step(trans, np.zeros(1, dtype=np.int64), trans)

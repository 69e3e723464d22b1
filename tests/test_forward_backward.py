"""Exact inference of the input-dependent HMM kernel, checked against brute-force enumeration and hmmlearn."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from lfo_learner.data.traces import Trace
from lfo_learner.models import inference as fb
from lfo_learner.models.dbn import IOHMM, DBNModel


def _random_problem(rng: np.random.Generator, T: int, K: int):
    start = rng.dirichlet(np.ones(K))
    A = rng.dirichlet(np.ones(K), size=(T, K))
    B = rng.random((T, K))
    return start, A, B


def _brute_force(start, A, B):
    """Joint probability of every hidden path: likelihood, gamma, xi, best path."""
    T, K = B.shape
    paths = list(itertools.product(range(K), repeat=T))
    probs = np.empty(len(paths))
    for n, path in enumerate(paths):
        p = start[path[0]] * B[0, path[0]]
        for t in range(1, T):
            p *= A[t, path[t - 1], path[t]] * B[t, path[t]]
        probs[n] = p
    Z = probs.sum()
    gamma = np.zeros((T, K))
    xi = np.zeros((max(T - 1, 0), K, K))
    for p, path in zip(probs, paths):
        for t in range(T):
            gamma[t, path[t]] += p / Z
        for t in range(1, T):
            xi[t - 1, path[t - 1], path[t]] += p / Z
    best = int(np.argmax(probs))
    return np.log(Z), gamma, xi, np.array(paths[best]), np.log(probs[best])


@pytest.mark.parametrize("K", [2, 3])
@pytest.mark.parametrize("T", [1, 2, 4, 6])
def test_forward_backward_equals_enumeration(K: int, T: int) -> None:
    rng = np.random.default_rng(10 * K + T)
    start, A, B = _random_problem(rng, T, K)
    ll, gamma, xi = fb.forward_backward(start, A, B)
    ll_bf, gamma_bf, xi_bf, path_bf, lp_bf = _brute_force(start, A, B)
    assert ll == pytest.approx(ll_bf, rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(gamma, gamma_bf, atol=1e-12)
    np.testing.assert_allclose(xi, xi_bf, atol=1e-12)
    path, lp = fb.viterbi(start, A, B)
    np.testing.assert_array_equal(path, path_bf)
    assert lp == pytest.approx(lp_bf, rel=1e-12)


def test_long_sequence_does_not_underflow() -> None:
    rng = np.random.default_rng(3)
    start, A, B = _random_problem(rng, 5000, 4)
    B *= 1e-3  # likelihoods that would underflow an unscaled recursion after ~100 steps
    ll, gamma, _ = fb.forward_backward(start, A, B)
    assert np.isfinite(ll) and ll < -5000 * np.log(1e3) * 0.9
    np.testing.assert_allclose(gamma.sum(axis=1), 1.0, atol=1e-12)


def _batch_problem(rng: np.random.Generator, K: int, A_act: int, lengths: list[int]):
    n_t, n_e = 4, 3
    start = rng.dirichlet(np.ones(K))
    trans = rng.dirichlet(np.ones(K), size=(n_t, K))
    emit = rng.dirichlet(np.ones(A_act), size=(n_e, K)).transpose(0, 2, 1).copy()  # (n_e, A, K)
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    N = int(offsets[-1])
    tctx = rng.integers(0, n_t, N)
    tctx[offsets[:-1]] = -1
    ectx = rng.integers(0, n_e, N)
    y = rng.integers(0, A_act, N)
    return start, trans, emit, tctx, ectx, y, offsets


def _per_step(args, k):
    start, trans, emit, tctx, ectx, y, offsets = args
    s, e = offsets[k], offsets[k + 1]
    K = len(start)
    A = np.stack([np.eye(K) if t == s else trans[tctx[t]] for t in range(s, e)])
    B = np.stack([emit[ectx[t], y[t]] for t in range(s, e)])
    return start, A, B


@pytest.mark.parametrize("K", [3, fb.SPECIALISE_MAX_STATES, fb.SPECIALISE_MAX_STATES + 1])
def test_batch_estep_equals_per_trace_counts(K: int) -> None:
    """Both E-step kernels (compiled for the exact K up to SPECIALISE_MAX_STATES, generic above) against the
    per-trace reference."""
    rng = np.random.default_rng(7)
    lengths = [5, 1, 0, 9, 3]
    args = _batch_problem(rng, K=K, A_act=4, lengths=lengths)
    start, trans, emit, tctx, ectx, y, offsets = args
    ll, cs, ct, ce, per_trace = fb.batch_estep(*args)
    want_cs, want_ct, want_ce = np.zeros_like(cs), np.zeros_like(ct), np.zeros_like(ce)
    want_ll = []
    for k in range(len(lengths)):
        s, e = offsets[k], offsets[k + 1]
        if e == s:
            want_ll.append(0.0)
            continue
        lk, gamma, xi = fb.forward_backward(*_per_step(args, k))
        want_ll.append(lk)
        want_cs += gamma[0]
        for r, t in enumerate(range(s, e)):
            want_ce[ectx[t], y[t]] += gamma[r]
            if r > 0:
                want_ct[tctx[t]] += xi[r - 1]
    np.testing.assert_allclose(per_trace, want_ll, rtol=1e-12)
    assert ll == pytest.approx(sum(want_ll), rel=1e-12)
    np.testing.assert_allclose(cs, want_cs, atol=1e-12)
    np.testing.assert_allclose(ct, want_ct, atol=1e-12)
    np.testing.assert_allclose(ce, want_ce, atol=1e-12)
    # counts are a partition of the steps: start = traces, emission = steps, transition = steps - traces
    n_nonempty = sum(1 for n in lengths if n)
    assert cs.sum() == pytest.approx(n_nonempty)
    assert ce.sum() == pytest.approx(sum(lengths))
    assert ct.sum() == pytest.approx(sum(lengths) - n_nonempty)
    np.testing.assert_allclose(fb.batch_loglik(*args), per_trace, rtol=1e-12)


def test_batch_predict_is_the_predictive_distribution() -> None:
    rng = np.random.default_rng(11)
    args = _batch_problem(rng, K=3, A_act=4, lengths=[6, 4])
    start, trans, emit, tctx, ectx, y, offsets = args
    pred = fb.batch_predict(*args)
    np.testing.assert_allclose(pred.sum(axis=1), 1.0, atol=1e-12)
    # chain rule: sum_t log p(y_t | past) = log p(y_1..T)
    per = np.add.reduceat(np.log(pred[np.arange(len(y)), y]), offsets[:-1])
    np.testing.assert_allclose(per, fb.batch_loglik(*args), rtol=1e-12)
    # and each step is a ratio of brute-force prefix likelihoods
    s0, A0, B0 = _per_step(args, 0)
    for t in range(1, 6):
        for a in range(4):
            B_alt = B0[: t + 1].copy()
            B_alt[t] = emit[ectx[t], a]
            num = _brute_force(s0, A0[: t + 1], B_alt)[0]
            den = _brute_force(s0, A0[:t], B0[:t])[0]
            assert pred[t, a] == pytest.approx(np.exp(num - den), rel=1e-10)


def test_impossible_observation_stays_finite() -> None:
    start = np.array([1.0, 0.0])
    A = np.array([np.eye(2), np.eye(2), np.eye(2)])
    B = np.array([[1.0, 0.5], [0.0, 1.0], [0.5, 0.5]])  # step 1 impossible in the only reachable state
    ll, gamma, xi = fb.forward_backward(start, A, B)
    assert np.isfinite(ll) and np.isfinite(gamma).all() and np.isfinite(xi).all()
    # the impossible step carries no information: it must not erase the steps before it from the posteriors
    np.testing.assert_allclose(gamma.sum(axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(xi.sum(axis=(1, 2)), 1.0, atol=1e-12)
    np.testing.assert_allclose(gamma, [[1.0, 0.0]] * 3, atol=1e-12)  # state 0 is the only one reachable
    np.testing.assert_allclose(xi.sum(axis=2), gamma[:-1], atol=1e-12)


def test_impossible_observation_keeps_em_counts_whole() -> None:
    """The batched E-step (what EM sums) agrees: every step contributes a whole unit of posterior mass."""
    K = 2
    start = np.array([1.0, 0.0])
    trans = np.array([np.eye(K)])
    emit = np.array([[[1.0, 0.5], [0.0, 0.5]]])  # emit[ctx, y, c]: y = 1 is impossible in state 0
    y = np.array([0, 1, 0], dtype=np.int64)
    ctx = np.zeros(3, dtype=np.int64)
    counts = fb.batch_estep(start, trans, emit, ctx, ctx, y, np.array([0, 3]))
    _ll, start_cnt, trans_cnt, emit_cnt, _per_trace = counts
    assert start_cnt.sum() == pytest.approx(1.0) and trans_cnt.sum() == pytest.approx(2.0)
    assert emit_cnt.sum() == pytest.approx(3.0)


def test_hmm_special_case_matches_hmmlearn() -> None:
    """Constant input and no action feedback: the IOHMM / LfODBN is an HMM; log-likelihoods must agree."""
    from hmmlearn.hmm import CategoricalHMM

    rng = np.random.default_rng(5)
    K, A_act = 3, 5
    start = rng.dirichlet(np.ones(K))
    transmat = rng.dirichlet(np.ones(K), size=K)
    emission = rng.dirichlet(np.ones(A_act), size=K)
    hmm = CategoricalHMM(n_components=K, n_features=A_act, init_params="", params="")
    hmm.startprob_, hmm.transmat_, hmm.emissionprob_ = start, transmat, emission
    lengths = [50, 1, 120]
    ys = rng.integers(0, A_act, sum(lengths))
    traces, pos = [], 0
    for n in lengths:
        traces.append(Trace(x=np.zeros((n, 1), dtype=np.int64), y=ys[pos : pos + n], x_cards=(1,), n_actions=A_act))
        pos += n
    want = hmm.score(ys[:, None], lengths)
    io = IOHMM.from_params(start, transmat[:, None, None, :], emission[:, None, :], x_cards=(1,))
    assert io.score(traces) == pytest.approx(want, rel=1e-10)
    # LfODBN whose transition ignores y_{t-1}: the same HMM
    trans_fb = np.repeat(transmat[:, None, None, :], A_act, axis=2)
    dbn = DBNModel.from_params(start, trans_fb, emission[:, None, :], x_cards=(1,))
    assert dbn.score(traces) == pytest.approx(want, rel=1e-10)
    # decoding agrees too (compared by path probability: this seed has two equally probable best paths)
    start_, A, B = dbn.step_matrices(traces[2])
    path_ours, lp_ours = fb.viterbi(start_, A, B)
    lp_hmm, path_hmm = hmm.decode(ys[51:, None], algorithm="viterbi")
    assert lp_ours == pytest.approx(lp_hmm, rel=1e-12)
    np.testing.assert_array_equal(path_ours, dbn.decode(traces[2], method="viterbi"))

    def path_logprob(path: np.ndarray) -> float:
        steps = np.log(A[np.arange(1, len(path)), path[:-1], path[1:]] * B[np.arange(1, len(path)), path[1:]])
        return float(np.log(start_[path[0]] * B[0, path[0]]) + steps.sum())

    assert path_logprob(path_ours) == pytest.approx(lp_hmm, rel=1e-12)
    assert path_logprob(path_hmm) == pytest.approx(lp_hmm, rel=1e-12)
    np.testing.assert_allclose(dbn.posterior(traces[0]), hmm.predict_proba(ys[:50, None]), atol=1e-10)


def test_em_iterations_learn_what_hmmlearn_learns() -> None:
    """EM *learning*, not just inference: from the same start, our E-step's expected counts normalised (the
    maximum-likelihood M-step of the paper setting) give hmmlearn's parameters after each of 5 iterations."""
    from hmmlearn.hmm import CategoricalHMM

    rng = np.random.default_rng(11)
    K, A_act = 3, 4
    start = rng.dirichlet(np.ones(K))
    trans = rng.dirichlet(np.ones(K), size=K)
    emit = rng.dirichlet(np.ones(A_act), size=K)
    lengths = [80, 40, 120]
    ys = rng.integers(0, A_act, sum(lengths))
    offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    ctx = np.zeros(len(ys), dtype=np.int64)
    hmm = CategoricalHMM(n_components=K, n_features=A_act, init_params="", params="ste", n_iter=1, tol=0.0,
                         implementation="scaling")
    hmm.startprob_, hmm.transmat_, hmm.emissionprob_ = start.copy(), trans.copy(), emit.copy()
    ours = (start.copy(), trans.copy(), emit.copy())
    for _ in range(5):
        hmm.fit(ys[:, None], lengths)
        _ll, cs, ct, ce, _ = fb.batch_estep(ours[0], ours[1][None], ours[2].T[None], ctx, ctx, ys, offsets)
        ours = (cs / cs.sum(), ct[0] / ct[0].sum(axis=1, keepdims=True), (ce[0] / ce[0].sum(axis=0)).T)
        np.testing.assert_allclose(ours[0], hmm.startprob_, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(ours[1], hmm.transmat_, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(ours[2], hmm.emissionprob_, rtol=1e-8, atol=1e-12)

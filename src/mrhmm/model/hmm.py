"""Log-space forward–backward and Viterbi for left-to-right chains without skips (numba kernels).

A *chain* is a sequence of K states that a segment of frames passes through in order: a primitive's
S states (isolated training), or the states of a whole take's primitive sequence (embedded training,
forced alignment). State k either stays (log a_kk) or moves on to k+1 (log(1 − a_kk)). Each chain
has a start distribution and end weights over its states (a labelled instance: start in the first,
leave the last at the end).

Emissions are diagonal Gaussians whose means depend on the segment's take (μ = H ξ):
    log b_s(o) = −½ Σ_d [log 2π + log u_sd + (o_d − μ_nsd)² / u_sd].

The batch kernels (``e_step``, ``e_step_sums``, ``viterbi_segments``) take every segment of a corpus at once in a CSR-like
layout (``ChainBatch``): all frames stacked in ``obs``; segment g is ``obs[seg_bounds[g]:seg_bounds[g+1]]``,
from take ``seg_take[g]``, and passes through the chain ``chain_states[chain_bounds[g]:chain_bounds[g+1]]``:

    obs          | seg 0 frames | seg 1 frames | seg 2 frames |        seg_bounds = [0, T0, T0+T1, T0+T1+T2]
    chain_states | s s s        | s s s        | s s s s s s  |        chain_bounds = [0, 3, 6, 12]

The state parameters travel together in ``StateParams``. The plain-numpy references of these kernels are in
``mrhmm._reference``, and the tests hold the two equal.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

NEG_INF = -np.inf


class ChainBatch(NamedTuple):
    """Segments of frames through left-to-right chains of states (module docstring: the CSR layout).

    obs (N, D) float64; seg_bounds (G+1,) int64; seg_take (G,) int64; chain_bounds (G+1,) int64;
    chain_states (C,) int64 state ids; chain_free_end (G,) bool: the segment may end in any state.
    """

    obs: np.ndarray
    seg_bounds: np.ndarray
    seg_take: np.ndarray
    chain_bounds: np.ndarray
    chain_states: np.ndarray
    chain_free_end: np.ndarray


class StateParams(NamedTuple):
    """State parameters as the kernels use them: means (n_takes, S, D) (μ = H ξ of each take), inverse variances
    (S, D), Gaussian constants (S,) (``gaussian_constants``), log a_ii (S,) and log(1 − a_ii) (S,)."""

    mean: np.ndarray
    ivar: np.ndarray
    logconst: np.ndarray
    log_stay: np.ndarray
    log_leave: np.ndarray


@njit(cache=True)
def _logaddexp(a: float, b: float) -> float:
    """log(eᵃ + eᵇ); when the smaller term is below e^−37 of the larger, log1p(e^d) < 1e-16 is dropped."""
    if a < b:
        a, b = b, a
    d = b - a
    if d < -37.0 or b == NEG_INF:
        return a
    return a + np.log1p(np.exp(d))


@njit(cache=True, fastmath=True)  # finite inputs only; fastmath lets the sum over dimensions vectorise
def chain_log_emissions(obs, mean, ivar, logconst, states):
    """logb (T, K) of frames obs (T, D) under chain states (K,), means (S, D), inverse variances (S, D), constants (S,).

    Four frames at a time share each load of a state's mean and inverse variance (the loop is load-bound); the
    last group repeats frame T−1 where it runs past the end and stores only the frames that exist.
    """
    T, D = obs.shape
    K = states.shape[0]
    out = np.empty((T, K))
    for k in range(K):
        s = states[k]
        mu, iv = mean[s], ivar[s]
        for t in range(0, T, 4):
            o0, o1, o2, o3 = obs[t], obs[min(t + 1, T - 1)], obs[min(t + 2, T - 1)], obs[min(t + 3, T - 1)]
            a0 = a1 = a2 = a3 = 0.0
            for d in range(D):
                x0, x1, x2, x3 = o0[d] - mu[d], o1[d] - mu[d], o2[d] - mu[d], o3[d] - mu[d]
                a0 += x0 * x0 * iv[d]
                a1 += x1 * x1 * iv[d]
                a2 += x2 * x2 * iv[d]
                a3 += x3 * x3 * iv[d]
            for j, acc in enumerate((a0, a1, a2, a3)):
                if t + j < T:
                    out[t + j, k] = logconst[s] - 0.5 * acc
    return out


@njit(cache=True)
def chain_forward_backward(logb, log_stay, log_leave, log_start, log_end):
    """State posteriors γ (T, K) and log P(O) of one chain; log P = −inf if no path fits (too few frames)."""
    T, K = logb.shape
    alpha = np.full((T, K), NEG_INF)
    beta = np.full((T, K), NEG_INF)
    for k in range(K):
        alpha[0, k] = log_start[k] + logb[0, k]
    for t in range(1, T):
        for k in range(K):
            a = alpha[t - 1, k] + log_stay[k]
            if k > 0:
                a = _logaddexp(a, alpha[t - 1, k - 1] + log_leave[k - 1])
            alpha[t, k] = a + logb[t, k]
    total = NEG_INF
    for k in range(K):
        total = _logaddexp(total, alpha[T - 1, k] + log_end[k])
        beta[T - 1, k] = log_end[k]
    gamma = np.zeros((T, K))
    if total == NEG_INF:
        return gamma, total
    for t in range(T - 2, -1, -1):
        for k in range(K):
            b = log_stay[k] + logb[t + 1, k] + beta[t + 1, k]
            if k + 1 < K:
                b = _logaddexp(b, log_leave[k] + logb[t + 1, k + 1] + beta[t + 1, k + 1])
            beta[t, k] = b
    for t in range(T):
        for k in range(K):
            v = alpha[t, k] + beta[t, k] - total
            gamma[t, k] = np.exp(v) if v > -700.0 else 0.0
    return gamma, total


@njit(cache=True)
def chain_viterbi(logb, log_stay, log_leave, log_start, log_end):
    """The best chain position per frame (T,) and its log score (−inf if no path fits)."""
    T, K = logb.shape
    delta = np.full((T, K), NEG_INF)
    back = np.zeros((T, K), dtype=np.int64)
    for k in range(K):
        delta[0, k] = log_start[k] + logb[0, k]
    for t in range(1, T):
        for k in range(K):
            best = delta[t - 1, k] + log_stay[k]
            arg = k
            if k > 0:
                alt = delta[t - 1, k - 1] + log_leave[k - 1]
                if alt > best:
                    best = alt
                    arg = k - 1
            delta[t, k] = best + logb[t, k]
            back[t, k] = arg
    path = np.zeros(T, dtype=np.int64)
    best = NEG_INF
    for k in range(K):
        v = delta[T - 1, k] + log_end[k]
        if v > best:
            best = v
            path[T - 1] = k
    if best == NEG_INF:
        return path, best
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path, best


@njit(cache=True)
def chain_transitions(states, log_stay, log_leave, free_end):
    """log stay, log leave, start and end weights (K,) of a chain of states: it starts in its first state and, unless
    ``free_end``, ends by leaving its last."""
    K = states.shape[0]
    ls = np.empty(K)
    lv = np.empty(K)
    for k in range(K):
        ls[k] = log_stay[states[k]]
        lv[k] = log_leave[states[k]]
    start = np.full(K, NEG_INF)
    start[0] = 0.0
    end = np.zeros(K) if free_end else np.full(K, NEG_INF)
    if not free_end:
        end[K - 1] = lv[K - 1]
    return ls, lv, start, end


@njit(cache=True)
def segment_posteriors(o, mean, ivar, logconst, states, log_stay, log_leave, free_end):
    """State posteriors γ (T, K) and log P of one segment o (T, D) through its chain ``states`` (K,): the emissions
    under means (S, D), then forward–backward (it starts in the first state and, unless ``free_end``, leaves the last)."""
    logb = chain_log_emissions(o, mean, ivar, logconst, states)
    return chain_forward_backward(logb, *chain_transitions(states, log_stay, log_leave, free_end))


@njit(cache=True, nogil=True)  # the GIL released: training runs chunks in threads (model.stream.chunk_passes)
def e_step(batch, params, want_sq):
    """E-step over all segments of a ChainBatch with StateParams: per (take, state) occupancies and sums.

    G_n(s) = Σ_t γ_t(s), S1_n(s) = Σ_t γ_t(s) o_t, S2_n(s) = Σ_t γ_t(s) o_t² over the frames of take n.
    Returns G (n_takes, S), S1 (n_takes, S, D), S2 (n_takes, S, D) (zeros unless want_sq), the expected
    frames of every chain position (C,) and the log-likelihood of every segment (G,).
    """
    obs, seg_bounds, seg_take, chain_bounds, chain_states, chain_free_end = batch
    mean, ivar, logconst, log_stay, log_leave = params
    n_takes, S, D = mean.shape
    G = np.zeros((n_takes, S))
    S1 = np.zeros((n_takes, S, D))
    S2 = np.zeros((n_takes, S, D))
    occ = np.zeros(chain_states.shape[0])
    ll = np.zeros(seg_bounds.shape[0] - 1)
    for g in range(seg_bounds.shape[0] - 1):
        o = obs[seg_bounds[g] : seg_bounds[g + 1]]
        states = chain_states[chain_bounds[g] : chain_bounds[g + 1]]
        n = seg_take[g]
        K = states.shape[0]
        gamma, total = segment_posteriors(o, mean[n], ivar, logconst, states, log_stay, log_leave, chain_free_end[g])
        ll[g] = total
        if total == NEG_INF:
            continue
        for k in range(K):
            s = states[k]
            for t in range(o.shape[0]):
                w = gamma[t, k]
                if w == 0.0:
                    continue
                G[n, s] += w
                occ[chain_bounds[g] + k] += w
                for d in range(D):
                    S1[n, s, d] += w * o[t, d]
                    if want_sq:
                        S2[n, s, d] += w * o[t, d] * o[t, d]
    return G, S1, S2, occ, ll


@njit(cache=True, nogil=True)  # the GIL released: training runs chunks in threads (model.stream.chunk_passes)
def e_step_sums(batch, H, xi, ivar, logconst, log_stay, log_leave, want_sq):
    """``e_step`` summed over the batch's takes as the M-step needs them, without per-take arrays:

        g(s) = Σ_n G_n(s),  A(s) = Σ_n G_n(s) ξ_n ξ_nᵀ,  B(s) = Σ_n S1_n(s) ξ_nᵀ,  Q(s) = Σ_n S2_n(s)

    with H (S, D, k) the regression matrices and xi (n_takes, k) the takes' regressors; a segment's state means
    μ_s = H_s ξ_n are formed when it is reached. Returns g (S,), A (S, k, k), B (S, D, k), Q (S, D) (zeros unless
    want_sq), the expected frames of every chain position (C,) and every segment's log-likelihood (G,). The
    per-take (n_takes, S, D) sums and means that ``e_step`` materialises (tens of MB for a chunk of 65,536 frames)
    cost as much memory traffic as the recursions; here the working set is O(model).
    """
    obs, seg_bounds, seg_take, chain_bounds, chain_states, chain_free_end = batch
    S, D, k = H.shape
    g = np.zeros(S)
    A = np.zeros((S, k, k))
    B = np.zeros((S, D, k))
    Q = np.zeros((S, D))
    occ = np.zeros(chain_states.shape[0])
    ll = np.zeros(seg_bounds.shape[0] - 1)
    mean = np.zeros((S, D))  # the rows of the segment's states, refilled for each segment
    s1 = np.zeros(D)
    s2 = np.zeros(D)
    for j in range(seg_bounds.shape[0] - 1):
        o = obs[seg_bounds[j] : seg_bounds[j + 1]]
        states = chain_states[chain_bounds[j] : chain_bounds[j + 1]]
        x = xi[seg_take[j]]
        K = states.shape[0]
        for kk in range(K):
            s = states[kk]
            for d in range(D):
                acc = 0.0
                for q in range(k):
                    acc += H[s, d, q] * x[q]
                mean[s, d] = acc
        gamma, total = segment_posteriors(o, mean, ivar, logconst, states, log_stay, log_leave, chain_free_end[j])
        ll[j] = total
        if total == NEG_INF:
            continue
        for kk in range(K):
            s = states[kk]
            gk = 0.0
            s1[:] = 0.0
            s2[:] = 0.0
            for t in range(o.shape[0]):
                w = gamma[t, kk]
                if w == 0.0:
                    continue
                gk += w
                for d in range(D):
                    s1[d] += w * o[t, d]
                    if want_sq:
                        s2[d] += w * o[t, d] * o[t, d]
            occ[chain_bounds[j] + kk] += gk
            g[s] += gk
            for a in range(k):
                for c in range(k):
                    A[s, a, c] += gk * x[a] * x[c]
            for d in range(D):
                Q[s, d] += s2[d]
                for q in range(k):
                    B[s, d, q] += s1[d] * x[q]
    return g, A, B, Q, occ, ll


def gaussian_constants(var: np.ndarray) -> np.ndarray:
    """−½ (D log 2π + log|U|) per state for diagonal variances (S, D)."""
    return -0.5 * (var.shape[1] * np.log(2 * np.pi) + np.log(var).sum(axis=1))


@njit(cache=True, nogil=True)  # the GIL released: training runs chunks in threads (model.stream.chunk_passes)
def viterbi_segments(batch, params):
    """Viterbi alignment of every segment of a ChainBatch with StateParams (each chain must end by leaving its last
    state): the chain position of every frame (N,) and every segment's best log score (−inf where no path fits)."""
    obs, seg_bounds, seg_take, chain_bounds, chain_states, _ = batch
    mean, ivar, logconst, log_stay, log_leave = params
    pos = np.zeros(obs.shape[0], dtype=np.int64)
    scores = np.zeros(seg_bounds.shape[0] - 1)
    for g in range(seg_bounds.shape[0] - 1):
        o = obs[seg_bounds[g] : seg_bounds[g + 1]]
        states = chain_states[chain_bounds[g] : chain_bounds[g + 1]]
        logb = chain_log_emissions(o, mean[seg_take[g]], ivar, logconst, states)
        path, best = chain_viterbi(logb, *chain_transitions(states, log_stay, log_leave, False))
        pos[seg_bounds[g] : seg_bounds[g + 1]] = path
        scores[g] = best
    return pos, scores


@njit(cache=True)
def hsmm_viterbi(logb, dur_mean, dur_var):
    """Best segmentation of T frames into the K chain states in order, each state k lasting d frames with a
    Gaussian duration log-density N(d; m_k, v_k) (a hidden semi-Markov model, as HTS aligns).

    Returns the chain position of every frame (T,) and the best log score (−inf if T < K).
    Durations are searched up to m_k + 5√v_k frames (at least 2 m_k).
    """
    T, K = logb.shape
    cum = np.zeros((T + 1, K))
    for k in range(K):
        for t in range(T):
            cum[t + 1, k] = cum[t, k] + logb[t, k]
    best = np.full((T + 1, K), NEG_INF)
    arg = np.zeros((T + 1, K), dtype=np.int64)
    for k in range(K):
        dmax = int(max(dur_mean[k] + 5.0 * np.sqrt(dur_var[k]), 2.0 * dur_mean[k], 2.0))
        for t in range(k + 1, T - (K - 1 - k) + 1):
            for d in range(1, min(dmax, t - k) + 1):
                prev = 0.0 if k == 0 else best[t - d, k - 1]
                if k == 0 and d != t:
                    continue
                if prev == NEG_INF:
                    continue
                diff = d - dur_mean[k]
                s = prev - 0.5 * (np.log(2 * np.pi * dur_var[k]) + diff * diff / dur_var[k]) + cum[t, k] - cum[t - d, k]
                if s > best[t, k]:
                    best[t, k] = s
                    arg[t, k] = d
    pos = np.zeros(T, dtype=np.int64)
    score = best[T, K - 1]
    if score == NEG_INF:
        return pos, score
    t = T
    for k in range(K - 1, -1, -1):
        d = arg[t, k]
        pos[t - d : t] = k
        t -= d
    return pos, score

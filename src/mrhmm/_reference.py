"""Plain-numpy references of the numba kernels: slow, short, and written to be read.

Each function here computes what a compiled kernel computes, straight from the equations, so that the
tests can hold the two equal (tests/test_reference.py) and a reader can see what the kernel does without
its performance tricks. None of this is used on a hot path.

* ``log_emissions``    ↔ ``model.hmm.chain_log_emissions``
* ``forward_backward`` ↔ ``model.hmm.chain_forward_backward``
* ``viterbi``          ↔ ``model.hmm.chain_viterbi``
* ``e_step``           ↔ ``model.hmm.e_step``
* ``e_step_sums``      ↔ ``model.hmm.e_step_sums``
* ``viterbi_segments`` ↔ ``model.hmm.viterbi_segments``
* ``hsmm_viterbi``     ↔ ``model.hmm.hsmm_viterbi``
* ``mlpg``             ↔ ``generation.mlpg.mlpg`` (any 3-tap windows, through scipy's banded solver)
* ``inverse_columns``  ↔ ``generation.mlpg.Factored.inverse_columns``
* ``schur``            ↔ ``generation.constrained._schur``
* ``frame_nullspaces`` ↔ ``generation.constrained._frame_nullspaces``
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solveh_banded

from .model.hmm import ChainBatch, StateParams, chain_transitions
from .motion.features import WINDOWS


def log_emissions(obs: np.ndarray, mean: np.ndarray, ivar: np.ndarray, logconst: np.ndarray, states: np.ndarray) -> np.ndarray:
    """log b_k(o_t) (T, K) = logconst_s − ½ Σ_d (o_td − μ_sd)² / u_sd for the chain's states s = states[k]."""
    diff = obs[:, None, :] - mean[states][None]
    return logconst[states][None] - 0.5 * np.einsum("tkd,kd->tk", diff**2, ivar[states])


def _forward(logb, log_stay, log_leave, log_start):
    """α_t(k) = log b_t(k) + log[α_{t−1}(k) a_kk + α_{t−1}(k−1) (1 − a_{k−1,k−1})], α_0 = start + b_0."""
    T, K = logb.shape
    alpha = np.full((T, K), -np.inf)
    alpha[0] = log_start + logb[0]
    for t in range(1, T):
        moved = np.concatenate([[-np.inf], alpha[t - 1, :-1] + log_leave[:-1]])
        alpha[t] = np.logaddexp(alpha[t - 1] + log_stay, moved) + logb[t]
    return alpha


def forward_backward(logb, log_stay, log_leave, log_start, log_end) -> tuple[np.ndarray, float]:
    """Posteriors γ (T, K) = exp(α + β − log P) and log P(O) of a left-to-right chain (γ = 0 if no path fits)."""
    T, K = logb.shape
    alpha = _forward(logb, log_stay, log_leave, log_start)
    beta = np.full((T, K), -np.inf)
    beta[-1] = log_end
    for t in range(T - 2, -1, -1):
        nxt = logb[t + 1] + beta[t + 1]
        beta[t] = np.logaddexp(log_stay + nxt, np.concatenate([log_leave[:-1] + nxt[1:], [-np.inf]]))
    total = float(np.logaddexp.reduce(alpha[-1] + log_end))
    if total == -np.inf:
        return np.zeros((T, K)), total
    return np.exp(alpha + beta - total), total


def viterbi(logb, log_stay, log_leave, log_start, log_end) -> tuple[np.ndarray, float]:
    """The best chain position per frame (T,) and its log score: δ_t(k) = b_t(k) + max(δ_{t−1}(k) + log a_kk,
    δ_{t−1}(k−1) + log(1 − a_{k−1,k−1})); ties stay in the same state, as the kernel does."""
    T, K = logb.shape
    delta = np.full((T, K), -np.inf)
    back = np.zeros((T, K), dtype=np.int64)
    delta[0] = log_start + logb[0]
    for t in range(1, T):
        stay = delta[t - 1] + log_stay
        move = np.concatenate([[-np.inf], delta[t - 1, :-1] + log_leave[:-1]])
        back[t] = np.where(move > stay, np.arange(K) - 1, np.arange(K))
        delta[t] = np.maximum(stay, move) + logb[t]
    final = delta[-1] + log_end
    path = np.zeros(T, dtype=np.int64)
    best = float(final.max())
    if best == -np.inf:
        return path, best
    path[-1] = int(np.argmax(final))
    for t in range(T - 1, 0, -1):
        path[t - 1] = back[t, path[t]]
    return path, best


def _segments(batch: ChainBatch):
    for g in range(len(batch.seg_take)):
        frames = slice(batch.seg_bounds[g], batch.seg_bounds[g + 1])
        chain = slice(batch.chain_bounds[g], batch.chain_bounds[g + 1])
        yield g, frames, chain, batch.chain_states[chain]


def e_step(batch: ChainBatch, params: StateParams, want_sq: bool):
    """G_n(s) = Σ γ, S1_n(s) = Σ γ o, S2_n(s) = Σ γ o² per (take, state); expected frames per chain position;
    log-likelihood per segment (see ``model.hmm.e_step``)."""
    n_takes, S, D = params.mean.shape
    G, S1, S2 = np.zeros((n_takes, S)), np.zeros((n_takes, S, D)), np.zeros((n_takes, S, D))
    occ = np.zeros(len(batch.chain_states))
    ll = np.zeros(len(batch.seg_take))
    for g, frames, chain, states in _segments(batch):
        o, n = batch.obs[frames], batch.seg_take[g]
        logb = log_emissions(o, params.mean[n], params.ivar, params.logconst, states)
        gamma, ll[g] = forward_backward(logb, *chain_transitions(states, params.log_stay, params.log_leave,
                                                                 batch.chain_free_end[g]))
        occ[chain] += gamma.sum(axis=0)
        np.add.at(G[n], states, gamma.sum(axis=0))
        np.add.at(S1[n], states, gamma.T @ o)
        if want_sq:
            np.add.at(S2[n], states, gamma.T @ o**2)
    return G, S1, S2, occ, ll


def e_step_sums(batch: ChainBatch, H: np.ndarray, xi: np.ndarray, params: StateParams, want_sq: bool):
    """g = Σ_n G_n, A = Σ_n G_n ξ_n ξ_nᵀ, B = Σ_n S1_n ξ_nᵀ, Q = Σ_n S2_n, occupancies and log-likelihoods from
    ``e_step``'s per-take sums (see ``model.hmm.e_step_sums``); params.mean must be H ξ_n per take."""
    G, S1, S2, occ, ll = e_step(batch, params, want_sq)
    return (G.sum(axis=0), np.einsum("ns,nk,nl->skl", G, xi, xi), np.einsum("nsd,nk->sdk", S1, xi), S2.sum(axis=0), occ, ll)


def viterbi_segments(batch: ChainBatch, params: StateParams) -> tuple[np.ndarray, np.ndarray]:
    """The chain position of every frame and each segment's best score (see ``model.hmm.viterbi_segments``)."""
    pos = np.zeros(len(batch.obs), dtype=np.int64)
    scores = np.zeros(len(batch.seg_take))
    for g, frames, _chain, states in _segments(batch):
        logb = log_emissions(batch.obs[frames], params.mean[batch.seg_take[g]], params.ivar, params.logconst, states)
        pos[frames], scores[g] = viterbi(logb, *chain_transitions(states, params.log_stay, params.log_leave, False))
    return pos, scores


def hsmm_viterbi(logb: np.ndarray, dur_mean: np.ndarray, dur_var: np.ndarray) -> tuple[np.ndarray, float]:
    """Best segmentation of T frames into the K states in order, state k lasting d frames with log-density
    N(d; m_k, v_k), d searched up to max(m_k + 5√v_k, 2 m_k, 2):  best[t, k] = max_d best[t−d, k−1] + log N(d) + Σ logb."""
    T, K = logb.shape
    cum = np.vstack([np.zeros(K), np.cumsum(logb, axis=0)])
    best = np.full((T + 1, K), -np.inf)
    arg = np.zeros((T + 1, K), dtype=np.int64)
    for k in range(K):
        dmax = int(max(dur_mean[k] + 5.0 * np.sqrt(dur_var[k]), 2.0 * dur_mean[k], 2.0))
        for t in range(k + 1, T - (K - 1 - k) + 1):
            d = np.arange(1, min(dmax, t - k) + 1)
            if k == 0:
                d = d[d == t]
            prev = np.zeros(len(d)) if k == 0 else best[t - d, k - 1]
            dur = -0.5 * (np.log(2 * np.pi * dur_var[k]) + (d - dur_mean[k]) ** 2 / dur_var[k])
            s = prev + dur + cum[t, k] - cum[t - d, k]
            if len(s) and np.max(s) > -np.inf:
                i = int(np.argmax(s))
                best[t, k], arg[t, k] = s[i], d[i]
    score = float(best[T, K - 1])
    if score == -np.inf:
        return np.zeros(T, dtype=np.int64), score
    durations, t = [], T  # read the best durations back from the last state to the first
    for k in range(K - 1, -1, -1):
        durations.append(int(arg[t, k]))
        t -= durations[-1]
    return np.repeat(np.arange(K), durations[::-1]), score


def banded_system(means: np.ndarray, variances: np.ndarray, windows: np.ndarray = WINDOWS) -> tuple[np.ndarray, np.ndarray]:
    """P = Wᵀ Σ⁻¹ W per dimension in scipy's upper banded form (D, 3, T), P[d, 2 − j, t] = P_d[t − j, t], and
    r = Wᵀ Σ⁻¹ μ (T, D). ``windows`` (3, 3): coefficients over frames t−1, t, t+1 of the static, Δ and Δ² features;
    a window that reaches outside [0, T) at frame t gets precision 0 there (the HTS boundary rule)."""
    T, D = means.shape[0], means.shape[1] // 3
    P = np.zeros((D, 3, T))
    r = np.zeros((T, D))
    for d in range(D):
        for w, coef in enumerate(np.asarray(windows, dtype=float)):
            taps = [(k, c) for k, c in zip((-1, 0, 1), coef) if c != 0.0]
            for t in range(T):
                if any(not 0 <= t + k < T for k, _ in taps):
                    continue  # the boundary rule
                prec = 1.0 / variances[t, w * D + d]
                for k1, c1 in taps:
                    r[t + k1, d] += c1 * prec * means[t, w * D + d]
                    for k2, c2 in taps:
                        if k2 >= k1:
                            P[d, 2 - (k2 - k1), t + k2] += c1 * c2 * prec
    return P, r


def mlpg(means: np.ndarray, variances: np.ndarray, windows: np.ndarray = WINDOWS) -> np.ndarray:
    """Static trajectory (T, D) solving (Wᵀ Σ⁻¹ W) c = Wᵀ Σ⁻¹ μ per dimension with scipy's banded Cholesky."""
    P, r = banded_system(means, variances, windows)
    return np.stack([solveh_banded(P[d], r[:, d]) for d in range(r.shape[1])], axis=1)


def inverse_columns(means: np.ndarray, variances: np.ndarray, frames: np.ndarray, dims: np.ndarray) -> np.ndarray:
    """(T, len(frames), len(dims)): entry [t, a, k] is (P_d⁻¹)[t, frames[a]] for d = dims[k], by scipy's banded solver."""
    P, _ = banded_system(means, variances)
    T = means.shape[0]
    eye = np.eye(T)[:, list(frames)]
    return np.stack([solveh_banded(P[d], eye) for d in dims], axis=2)


def schur(J: np.ndarray, col: np.ndarray, frames: np.ndarray, G: np.ndarray) -> np.ndarray:
    """S = J P⁻¹ Jᵀ (m, m) for constraint rows J (m, A) that each live at one frame: S_ij = Σ_k J_ik J_jk G[f_j, a_i, k],
    with a_i = col[i] the row's column in G (T, u, A) (``inverse_columns`` at ``frames``) and f_j = frames[col[j]]."""
    sub = G[np.asarray(frames)[col]][:, col]  # [j, i, k] = (P_k⁻¹)[f_j, f_i]
    return np.einsum("ik,jk,jik->ij", J, J, sub)


def frame_nullspaces(At: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, list[np.ndarray]]:
    """Per frame c with rows A = At[c, :counts[c]] (m, n), by numpy's SVD A = U S Vᵀ with rank r the singular values
    above 10⁻¹⁰ of the largest: A⁺ = V_r S_r⁻¹ U_rᵀ (frames, n, rows; zero beyond m) and the null space's basis
    V[:, r:] (n, n − r) per frame."""
    pinv, bases = np.zeros((len(At), At.shape[2], At.shape[1])), []
    for c, m in enumerate(counts):
        U, sv, Vt = np.linalg.svd(At[c, :m])
        r = int(np.sum(sv > 1e-10 * sv[0]))
        pinv[c, :, :m] = Vt[:r].T @ (U[:, :r] / sv[:r]).T
        bases.append(Vt[r:].T)
    return pinv, bases

"""Forward–backward and Viterbi against brute-force path enumeration, and against hmmlearn."""

import itertools

import numpy as np
import pytest
from scipy.special import logsumexp

from mrhmm.model.hmm import chain_forward_backward, chain_log_emissions, chain_viterbi, gaussian_constants


def paths(T, K):
    """All left-to-right, no-skip state paths of length T starting in state 0."""
    for steps in itertools.product([0, 1], repeat=T - 1):
        p = np.concatenate([[0], np.cumsum(steps)]).astype(int)
        if p[-1] < K:
            yield p


def brute(logb, stay, log_end):
    T, K = logb.shape
    ls, lv = np.log(stay), np.log1p(-stay)
    scores, all_paths = [], []
    for p in paths(T, K):
        s = logb[np.arange(T), p].sum() + log_end[p[-1]]
        for t in range(1, T):
            s += ls[p[t]] if p[t] == p[t - 1] else lv[p[t - 1]]
        scores.append(s)
        all_paths.append(p)
    scores = np.array(scores)
    total = logsumexp(scores)
    gamma = np.zeros((T, K))
    for s, p in zip(scores, all_paths):
        gamma[np.arange(T), p] += np.exp(s - total)
    return total, gamma, all_paths[int(np.argmax(scores))], scores.max()


@pytest.mark.parametrize("forced_end", [True, False])
@pytest.mark.parametrize("T,K", [(1, 1), (4, 3), (7, 3), (6, 4)])
def test_against_brute_force(rng, T, K, forced_end):
    logb = rng.normal(-5, 3, (T, K))
    stay = rng.uniform(0.2, 0.9, K)
    start = np.full(K, -np.inf)
    start[0] = 0.0
    end = np.full(K, -np.inf)
    if forced_end:
        end[-1] = np.log1p(-stay[-1])
    else:
        end[:] = 0.0
    total, gamma, best_path, best = brute(logb, stay, end)
    g, ll = chain_forward_backward(logb, np.log(stay), np.log1p(-stay), start, end)
    if not np.isfinite(total):
        assert ll == -np.inf
        return
    np.testing.assert_allclose(ll, total, rtol=1e-12)
    np.testing.assert_allclose(g, gamma, atol=1e-12)
    path, score = chain_viterbi(logb, np.log(stay), np.log1p(-stay), start, end)
    np.testing.assert_allclose(score, best, rtol=1e-12)
    np.testing.assert_array_equal(path, best_path)


@pytest.mark.parametrize("T", [1, 2, 5, 7, 8])
def test_log_emissions_against_scipy(rng, T):
    """Frames are scored four at a time; lengths that are not multiples of four must score every frame too."""
    from scipy.stats import multivariate_normal

    D, S = 6, 4
    mean, var = rng.normal(0, 5, (S, D)), rng.uniform(0.1, 3.0, (S, D))
    obs, states = rng.normal(0, 5, (T, D)), np.array([2, 0, 3, 0])
    ref = np.stack([multivariate_normal(mean[s], np.diag(var[s])).logpdf(obs).reshape(T) for s in states], axis=1)
    np.testing.assert_allclose(chain_log_emissions(obs, mean, 1 / var, gaussian_constants(var), states), ref, rtol=1e-12)


def test_long_chain_with_strong_emission_contrasts(rng):
    """300 frames through 21 states with log-emissions differing by hundreds of nats (embedded training's regime):
    log P equals a plain numpy log-domain forward pass, and the posteriors sum to 1 in every frame."""
    T, K = 300, 21
    logb = rng.normal(0, 300.0, (T, K)) - 2000.0
    stay = rng.uniform(0.5, 0.97, K)
    ls, lv = np.log(stay), np.log1p(-stay)
    start, end = np.r_[0.0, np.full(K - 1, -np.inf)], np.r_[np.full(K - 1, -np.inf), lv[-1]]
    alpha = start + logb[0]
    for t in range(1, T):
        alpha = logb[t] + np.logaddexp(alpha + ls, np.r_[-np.inf, alpha[:-1] + lv[:-1]])
    g, ll = chain_forward_backward(logb, ls, lv, start, end)
    np.testing.assert_allclose(ll, logsumexp(alpha + end), rtol=1e-13)
    np.testing.assert_allclose(g.sum(axis=1), 1.0, atol=1e-12)


def test_too_few_frames_has_no_path():
    logb = np.zeros((2, 3))
    stay = np.full(3, 0.5)
    start, end = np.array([0.0, -np.inf, -np.inf]), np.array([-np.inf, -np.inf, np.log(0.5)])
    _, ll = chain_forward_backward(logb, np.log(stay), np.log1p(-stay), start, end)
    assert ll == -np.inf


def test_huge_dimension_does_not_underflow(rng):
    """180-dim Gaussians: log-likelihoods in the tens of thousands, still finite, posteriors still sum to 1."""
    D, T = 180, 50
    mean = rng.normal(0, 50, (3, D))
    var = np.full((3, D), 1e-4)
    obs = mean[np.repeat([0, 1, 2], [20, 15, 15])] + rng.normal(0, 1, (T, D))
    logb = chain_log_emissions(obs, mean, 1 / var, gaussian_constants(var), np.arange(3))
    assert logb.min() < -1e6
    stay = np.full(3, 0.9)
    g, ll = chain_forward_backward(logb, np.log(stay), np.log1p(-stay), np.array([0, -np.inf, -np.inf]),
                                   np.array([-np.inf, -np.inf, np.log(0.1)]))
    assert np.isfinite(ll)
    np.testing.assert_allclose(g.sum(axis=1), 1.0)
    assert g[:20, 0].min() > 0.99 and g[-10:, 2].min() > 0.99


def test_against_hmmlearn_left_to_right(rng):
    hmm = pytest.importorskip("hmmlearn.hmm")
    K, D, T = 3, 4, 40
    means = rng.normal(0, 3, (K, D))
    var = rng.uniform(0.5, 2.0, (K, D))
    stay = np.array([0.8, 0.7, 1.0])
    trans = np.zeros((K, K))
    for k in range(K):
        trans[k, k] = stay[k]
        if k + 1 < K:
            trans[k, k + 1] = 1 - stay[k]
    ref = hmm.GaussianHMM(n_components=K, covariance_type="diag", init_params="", params="")
    ref.startprob_ = np.array([1.0, 0.0, 0.0])
    ref.transmat_ = trans
    ref.means_ = means
    ref.covars_ = var
    X, _ = ref.sample(T, random_state=3)
    logb = chain_log_emissions(X, means, 1 / var, gaussian_constants(var), np.arange(K))
    with np.errstate(divide="ignore"):
        g, ll = chain_forward_backward(logb, np.log(stay), np.log1p(-stay), np.array([0.0, -np.inf, -np.inf]), np.zeros(K))
    np.testing.assert_allclose(ll, ref.score(X), rtol=1e-10)
    np.testing.assert_allclose(g, ref.predict_proba(X), atol=1e-8)
    with np.errstate(divide="ignore"):
        path, score = chain_viterbi(logb, np.log(stay), np.log1p(-stay), np.array([0.0, -np.inf, -np.inf]), np.zeros(K))
    ref_score, ref_path = ref.decode(X, algorithm="viterbi")
    np.testing.assert_allclose(score, ref_score, rtol=1e-10)
    np.testing.assert_array_equal(path, ref_path)


def test_hsmm_viterbi_against_enumeration(rng):
    """Semi-Markov Viterbi: every split of T frames into K ordered non-empty runs, scored with Gaussian durations."""
    from mrhmm.model.hmm import hsmm_viterbi

    T, K = 9, 3
    logb = rng.normal(-3, 2, (T, K))
    mean, var = np.array([2.0, 4.0, 3.0]), np.array([1.0, 2.0, 0.5])
    best, best_pos = -np.inf, None
    for cuts in itertools.combinations(range(1, T), K - 1):
        edges = (0,) + cuts + (T,)
        pos = np.concatenate([[k] * (edges[k + 1] - edges[k]) for k in range(K)]).astype(int)
        d = np.diff(edges)
        s = logb[np.arange(T), pos].sum() - 0.5 * np.sum(np.log(2 * np.pi * var) + (d - mean) ** 2 / var)
        if s > best:
            best, best_pos = s, pos
    pos, score = hsmm_viterbi(logb, mean, var)
    np.testing.assert_allclose(score, best, rtol=1e-12)
    np.testing.assert_array_equal(pos, best_pos)
    assert hsmm_viterbi(logb[:2], mean, var)[1] == -np.inf  # fewer frames than states

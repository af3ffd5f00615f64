"""The numba kernels against their plain-numpy references in mrhmm._reference (as movement_primitives
cross-tests its fast and slow steps), on random chains, batches and trajectories."""

import numpy as np
import pytest

from mrhmm import _reference as ref
from mrhmm.generation.mlpg import mlpg
from mrhmm.model import hmm
from mrhmm.model.hmm import ChainBatch, StateParams


def random_params(rng, n_takes, S, D):
    var = rng.uniform(0.3, 3.0, (S, D))
    stay = rng.uniform(0.2, 0.95, S)
    return StateParams(rng.normal(0, 2, (n_takes, S, D)), 1 / var, hmm.gaussian_constants(var), np.log(stay), np.log1p(-stay))


def random_batch(rng, n_takes, S, D, free_end=False):
    """Segments of 4–30 frames, each through a chain of 1–3 primitives of 3 states drawn from S states."""
    lengths, states, chain_bounds, takes = [], [], [0], []
    for g in range(7):
        n_prims = rng.integers(1, 4)
        ids = np.concatenate([3 * rng.integers(0, S // 3) + np.arange(3) for _ in range(n_prims)])
        states.extend(ids)
        chain_bounds.append(len(states))
        lengths.append(int(rng.integers(len(ids), len(ids) + 25)))
        takes.append(g % n_takes)
    obs = rng.normal(0, 2, (sum(lengths), D))
    return ChainBatch(obs, np.concatenate([[0], np.cumsum(lengths)]), np.array(takes), np.array(chain_bounds),
                      np.array(states), np.full(len(takes), free_end))


@pytest.mark.parametrize("T", [1, 3, 4, 5, 9, 40])
def test_log_emissions(rng, T):
    p = random_params(rng, 1, 6, 11)
    obs, states = rng.normal(0, 2, (T, 11)), np.array([0, 2, 5, 3])
    np.testing.assert_allclose(hmm.chain_log_emissions(obs, p.mean[0], p.ivar, p.logconst, states),
                               ref.log_emissions(obs, p.mean[0], p.ivar, p.logconst, states), rtol=1e-12)


@pytest.mark.parametrize(("T", "K", "free_end"), [(1, 1, False), (5, 3, False), (30, 6, True), (12, 12, False), (4, 6, False)])
def test_forward_backward_and_viterbi(rng, T, K, free_end):
    logb = rng.normal(0, 5, (T, K))
    stay = rng.uniform(0.1, 0.9, K)
    args = hmm.chain_transitions(np.arange(K), np.log(stay), np.log1p(-stay), free_end)
    gamma, total = hmm.chain_forward_backward(logb, *args)
    gamma_ref, total_ref = ref.forward_backward(logb, *args)
    assert np.isclose(total, total_ref, rtol=1e-12) or total == total_ref == -np.inf
    np.testing.assert_allclose(gamma, gamma_ref, atol=1e-12)
    path, best = hmm.chain_viterbi(logb, *args)
    path_ref, best_ref = ref.viterbi(logb, *args)
    assert best == pytest.approx(best_ref, rel=1e-12) or best == best_ref == -np.inf
    np.testing.assert_array_equal(path, path_ref)


@pytest.mark.parametrize(("free_end", "want_sq"), [(False, True), (True, True), (False, False)])
def test_e_step(rng, free_end, want_sq):
    p = random_params(rng, 3, 12, 5)
    batch = random_batch(rng, 3, 12, 5, free_end)
    for got, want in zip(hmm.e_step(batch, p, want_sq), ref.e_step(batch, p, want_sq)):
        np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize("want_sq", [True, False])
def test_e_step_sums(rng, want_sq):
    """The kernel's sums over takes (means formed per segment from H and ξ) against the per-take reference, summed."""
    n_takes, S, D, k = 3, 12, 5, 4
    H, xi = rng.normal(0, 1, (S, D, k)), rng.normal(0, 1, (n_takes, k))
    p = random_params(rng, n_takes, S, D)
    p = p._replace(mean=np.einsum("sdk,nk->nsd", H, xi))
    batch = random_batch(rng, n_takes, S, D)
    got = hmm.e_step_sums(batch, H, xi, p.ivar, p.logconst, p.log_stay, p.log_leave, want_sq)
    for a, b in zip(got, ref.e_step_sums(batch, H, xi, p, want_sq)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def test_viterbi_segments(rng):
    p = random_params(rng, 3, 12, 5)
    batch = random_batch(rng, 3, 12, 5)
    pos, scores = hmm.viterbi_segments(batch, p)
    pos_ref, scores_ref = ref.viterbi_segments(batch, p)
    np.testing.assert_array_equal(pos, pos_ref)
    np.testing.assert_allclose(scores, scores_ref, rtol=1e-12)


@pytest.mark.parametrize(("T", "K"), [(3, 3), (20, 3), (45, 7), (6, 8)])
def test_hsmm_viterbi(rng, T, K):
    logb = rng.normal(0, 3, (T, K))
    dur_mean, dur_var = rng.uniform(1, 6, K), rng.uniform(0.5, 4, K)
    pos, score = hmm.hsmm_viterbi(logb, dur_mean, dur_var)
    pos_ref, score_ref = ref.hsmm_viterbi(logb, dur_mean, dur_var)
    assert score == pytest.approx(score_ref, rel=1e-12) or score == score_ref == -np.inf
    np.testing.assert_array_equal(pos, pos_ref)


@pytest.mark.parametrize("T", [1, 2, 3, 10, 64, 65, 131])
def test_mlpg(rng, T):
    means = rng.normal(0, 5, (T, 12))
    var = rng.uniform(0.1, 4.0, (T, 12))
    np.testing.assert_allclose(mlpg(means, var), ref.mlpg(means, var), atol=1e-9)

"""EM recovers a known multiple-regression HMM; the log-likelihood never decreases; clear errors."""

import warnings

import numpy as np
import pytest

from mrhmm import Corpus, ModelError, Motion, Segment, write_bvh, write_lab
from mrhmm.io.corpus import write_takes_csv
from mrhmm.model.train import TrainConfig, TrainingChains, equal_split, fit, train
from mrhmm.motion.features import fit_representation
from mrhmm.motion.skeleton import Skeleton

ROOT = Skeleton(("Root",), (-1,), np.zeros((1, 3)), (("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),),
                (0,), np.array([[0.0, 10.0, 0.0]]))


def known_model(rng, n_prims=2, S=3, D=6, m=2):
    """True regression matrices H (P·S, D, m+1) for the static features, well-separated state means."""
    H = np.zeros((n_prims * S, D, m + 1))
    H[:, :, 0] = rng.uniform(-40, 40, (n_prims * S, D))
    H[:, :, 1:] = rng.uniform(-8, 8, (n_prims * S, D, m))
    return H


def sample_corpus(folder, rng, H, n_takes=24, S=3, noise=0.3, durations=(5, 8)):
    """Takes of primitives a, b whose static vectors are H_s ξ + noise, state durations drawn from ``durations``."""
    folder.mkdir(parents=True, exist_ok=True)
    factors = rng.normal(0, 1, (n_takes, H.shape[2] - 1)) * [20.0, 5.0] + [100.0, -3.0]
    mean, scale = factors.mean(axis=0), factors.std(axis=0)
    rows = []
    for n, v in enumerate(factors):
        xi = np.concatenate([[1.0], (v - mean) / scale])
        statics, segs = [], []
        for p, name in enumerate(("a", "b")):
            start = sum(len(s) for s in statics)
            for k in range(S):
                d = int(rng.integers(durations[0], durations[1]))
                statics.append(np.tile(H[p * S + k] @ xi, (d, 1)) + rng.normal(0, noise, (d, H.shape[1])))
            segs.append(Segment(start, sum(len(s) for s in statics), name))
        c = np.concatenate(statics)
        values = np.concatenate([c[:, 3:], c[:, :3]], axis=1)  # static layout is [angles | root position]
        write_bvh(Motion(ROOT, values, 1 / 30, "0.0333333"), folder / f"t{n}.bvh")
        write_lab(segs, 1 / 30, folder / f"t{n}.lab")
        rows.append((f"t{n}", f"t{n}.bvh", f"t{n}.lab", v.tolist()))
    write_takes_csv(folder / "takes.csv", rows, ["f1", "f2"])
    return Corpus.load(folder), mean, scale


def sample_segments(rng, H, var, stay, n_takes=120):
    """Observations sampled from a known MR-HMM: per take ξ_n, primitives a and b as isolated segments; each a
    left-to-right path (stay with a_ii, else move on; leave the last state at the end) with o_t ~ N(H_s ξ_n, U_s)."""
    S, m = 3, H.shape[2] - 1
    xi = np.concatenate([np.ones((n_takes, 1)), rng.normal(0, 1, (n_takes, m))], axis=1)
    frames, bounds, take, chain, states = [], [0], [], [0], []
    for n in range(n_takes):
        for p in range(H.shape[0] // S):
            ids = [p * S + k for k in range(S)]
            path = []
            for s in ids:
                path.append(s)
                while rng.random() < stay[s]:
                    path.append(s)
            path = np.array(path)
            frames.append(np.einsum("tdk,k->td", H[path], xi[n]) + rng.normal(0, 1, (len(path), H.shape[1])) * np.sqrt(var[path]))
            bounds.append(bounds[-1] + len(path))
            take.append(n)
            states += ids
            chain.append(len(states))
    seg = TrainingChains(np.concatenate(frames), np.array(bounds), np.array(take), np.array(chain), np.array(states),
                   tuple(f"segment {g}" for g in range(len(take))))
    return seg, xi


def test_em_recovers_a_known_model(rng):
    """Data sampled from a known model: EM (from the paper's equal split) recovers H, the variances and transitions."""
    n_states, D, m = 6, 5, 2
    H = np.zeros((n_states, D, m + 1))
    H[:, :, 0] = rng.uniform(-6, 6, (n_states, D))
    H[:, :, 1:] = rng.uniform(-2, 2, (n_states, D, m))
    var = rng.uniform(0.2, 1.0, (n_states, D))
    stay = rng.uniform(0.6, 0.85, n_states)
    seg, xi = sample_segments(rng, H, var, stay)
    history = []
    cfg = TrainConfig(ridge=1e-8, iterations=60, tol=1e-7)
    result = fit(seg, xi, equal_split(seg, 3, "isolated", None), n_states, cfg, np.full(D, 1e-6),
                 [f"s{k}" for k in range(n_states)], progress=lambda it, ll: history.append(ll))
    assert np.all(np.diff(history) >= -1e-9 * abs(history[-1]))
    assert np.abs(result.H - H).max() < 0.35
    assert np.abs(result.var / var - 1).max() < 0.3
    assert np.abs(result.stay - stay).max() < 0.05


def test_corpus_training_end_to_end(tmp_path, rng):
    """From BVH files and labels: predicted static state means match the ones the takes were made from."""
    H = known_model(rng)
    corpus, mean, scale = sample_corpus(tmp_path / "c", rng, H, durations=(5, 8))
    model = train(corpus, TrainConfig(ridge=1e-6, kmeans=10))
    xi = model.xi(corpus.factors)
    learned = np.einsum("nk,sdk->nsd", xi, model.H[:, :6])
    true = np.einsum("nk,sdk->nsd", np.concatenate([np.ones((len(xi), 1)), (corpus.factors - mean) / scale], axis=1), H)
    assert np.median(np.abs(learned - true)) < 0.2
    assert np.abs(model.dur_H[:, 0] - 6.0).max() < 1.5


@pytest.mark.parametrize("mode", ["isolated", "embedded"])
def test_likelihood_never_decreases(tmp_path, rng, mode):
    corpus, _, _ = sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=10, noise=2.0)
    history = []
    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*log-likelihood decreased")
        train(corpus, TrainConfig(mode=mode, iterations=8, tol=0.0), progress=lambda it, ll: history.append(ll))
    assert 3 <= len(history) <= 8
    assert np.all(np.diff(history) >= -1e-6 * abs(history[-1]))


def test_plain_hmm_and_switches(tmp_path, rng):
    corpus, _, _ = sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=8)
    plain = train(corpus, TrainConfig(regression=False, iterations=3))
    assert plain.H.shape == (6, 18, 1) and not plain.regression
    fixed = train(corpus, TrainConfig(update_variances=False, update_transitions=False, iterations=3))
    init = train(corpus, TrainConfig(iterations=0))
    np.testing.assert_allclose(fixed.var, init.var)
    np.testing.assert_allclose(fixed.stay, init.stay)
    assert fixed.regression and fixed.H.shape == (6, 18, 3)


def test_too_few_takes_for_the_regression_is_reported(tmp_path, rng):
    corpus, _, _ = sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=2)
    with pytest.raises(ModelError, match="singular.*`ridge`.*`no_regression`"):
        train(corpus, TrainConfig(ridge=0.0, iterations=1))
    train(corpus, TrainConfig(ridge=0.1, iterations=1))  # the suggested remedy works


def test_instance_shorter_than_its_states(tmp_path, rng):
    corpus, _, _ = sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=3)
    with pytest.raises(ModelError, match=r"take 't0': primitive 'a' .* needs at least 20"):
        train(corpus, TrainConfig(n_states=20))


def test_rotvec_representation_is_recorded(tmp_path, rng):
    corpus, _, _ = sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=4)
    model = train(corpus, TrainConfig(representation="rotvec", iterations=2))
    assert model.representation.kind == "rotvec" and model.representation.reference.shape == (1, 4)
    assert fit_representation("euler", [corpus.takes[0].motion]).kind == "euler"

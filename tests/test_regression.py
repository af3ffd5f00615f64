"""Issue #14: nonlinear regression bases, per-primitive states, their leave-one-take-out choice, the paper's model kept
bit for bit, and the practitioners' baselines."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
from _helpers import known_model, sample_corpus, sample_segments

from mrhmm.cli import main
from mrhmm.model.basis import Basis
from mrhmm.model.model import Model
from mrhmm.model.train import TrainConfig, equal_split, fit, train

DATA = Path(__file__).parent / "data"


def test_paper_model_is_the_old_model(tmp_path):
    """`mrhmm train --basis linear --states 3` gives the arrays mrhmm trained before issue #14 (stored in
    tests/data/paper_model.npz, made by that code on this corpus): bit for bit until streaming EM (issue #17), whose
    chunked sums and merged variance round differently; since then to 1e-10 of each array's largest value."""
    rng = np.random.default_rng(20261215)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=8)
        assert main(["train", str(tmp_path / "c"), "-o", str(tmp_path / "m.npz"), "--basis", "linear", "--states", "3",
                     "--quiet", "--no-baseline"]) == 0
    model = Model.load(tmp_path / "m.npz")
    want = np.load(DATA / "paper_model.npz")
    for name in want.files:
        got, ref = np.asarray(getattr(model, name)), want[name]
        assert got.shape == ref.shape, name
        np.testing.assert_allclose(got, ref, rtol=0, atol=1e-10 * max(float(np.max(np.abs(ref), initial=0)), 1e-300), err_msg=name)
    assert model.basis.kind == "linear" and model.n_states == 3 and not model.selection


def test_old_model_files_load_as_linear_and_uniform(tmp_path, builtin_corpus_dir):
    """A file written before issue #14 (no basis, state counts or selection in its metadata) is the paper's model."""
    from mrhmm import Corpus

    model = train(Corpus.load(builtin_corpus_dir), TrainConfig(iterations=2).paper())
    arrays = model.to_arrays()
    meta = json.loads(str(arrays["meta"]))
    for key in ("basis", "state_counts", "selection"):
        del meta[key]
    arrays["meta"] = np.array(json.dumps(meta))
    old = Model.from_arrays(arrays, "old.npz")
    assert old.basis.kind == "linear" and old.counts == (3,) * len(old.primitives)
    z = (model.train_factors - model.factor_mean) / model.factor_scale
    np.testing.assert_array_equal(old.xi(model.train_factors), np.concatenate([np.ones((len(z), 1)), z], axis=1))


def test_em_recovers_a_quadratic_model(rng):
    """Data sampled from a model quadratic in the factors: EM with the quadratic basis recovers H, variances, stays."""
    n_states, D, m = 6, 4, 2
    basis = Basis("quadratic")
    z = rng.normal(0, 1, (150, m))
    xi = basis.features(z)
    k = xi.shape[1]
    H = np.zeros((n_states, D, k))
    H[:, :, 0] = rng.uniform(-6, 6, (n_states, D))
    H[:, :, 1:] = rng.uniform(-2, 2, (n_states, D, k - 1))
    var = rng.uniform(0.2, 1.0, (n_states, D))
    stay = rng.uniform(0.6, 0.85, n_states)
    seg, _ = sample_segments(rng, H, var, stay, xi=xi)
    cfg = TrainConfig(iterations=60, tol=1e-7)
    result = fit(seg, xi, equal_split(seg, 3, "isolated", None), n_states, cfg, np.full(D, 1e-6),
                 [f"s{i}" for i in range(n_states)], penalty=basis.penalty(m, 1e-8, 1e-8))
    assert np.abs(result.H - H).max() < 0.35
    assert np.abs(result.var / var - 1).max() < 0.3
    assert np.abs(result.stay - stay).max() < 0.05
    # the linear basis cannot: its per-frame error stays far above the noise
    lin = fit(seg, xi[:, : m + 1], equal_split(seg, 3, "isolated", None), n_states, cfg, np.full(D, 1e-6),
              [f"s{i}" for i in range(n_states)], penalty=1e-8)
    assert np.median(lin.var / var) > 2


def test_penalty_is_the_kernel_ridge_of_a_gp_mean(rng):
    """One frame per take, the rbf basis with penalty λ·K on the radial block and none on the linear part: the M-step
    solution is the GP posterior mean with kernel φ, noise λ and a flat prior on the linear mean function."""
    from mrhmm.model.train import ridge_solve

    z = rng.normal(0, 1, (12, 2))
    y = np.sin(z[:, 0]) + z[:, 1] ** 2
    basis = Basis.fit("rbf", z)
    X = basis.features(z)
    lam = 0.05
    P = basis.penalty(2, 0.0, lam, jitter=0.0)
    coef = ridge_solve((X.T @ X)[None], (X.T @ y)[None, None], np.array([1.0]), P, ["s"])[0, 0]
    q = rng.normal(0, 1, (5, 2))
    got = basis.features(q) @ coef
    # GP with a linear mean m(z) = [1, z] β, β flat (Rasmussen & Williams §2.7): β = (Hᵀ Ky⁻¹ H)⁻¹ Hᵀ Ky⁻¹ y
    K = basis.kernel_matrix()
    Ky = K + lam * np.eye(len(z))
    Hm = X[:, :3]
    Ki = np.linalg.inv(Ky)
    beta = np.linalg.solve(Hm.T @ Ki @ Hm, Hm.T @ Ki @ y)
    Ks = basis.features(q)[:, 3:]
    want = basis.features(q)[:, :3] @ beta + Ks @ Ki @ (y - Hm @ beta)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-8)


def _corpus(tmp_path, rng, quadratic: bool):
    basis = Basis("quadratic") if quadratic else None
    H = known_model(rng, k=6 if quadratic else 3)
    if quadratic:
        H[:, :, 3:] *= 2.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        corpus, _, _ = sample_corpus(tmp_path / ("q" if quadratic else "l"), rng, H, n_takes=16, noise=0.3, basis=basis)
    return corpus


def test_cross_validation_picks_linear_on_linear_data(tmp_path, rng):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = train(_corpus(tmp_path, rng, quadratic=False), TrainConfig(n_states=3, iterations=6, basis="auto"))
    assert model.basis.kind == "linear"
    chosen = [r for r in model.selection["table"] if r["chosen"]]
    assert len(chosen) == 1 and chosen[0]["loto_rmse_cm"] == min(r["loto_rmse_cm"] for r in model.selection["table"])
    assert {r["basis"] for r in model.selection["table"]} == {"linear", "quadratic", "rbf"}


def test_cross_validation_rejects_linear_on_quadratic_data(tmp_path, rng):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = train(_corpus(tmp_path, rng, quadratic=True), TrainConfig(n_states=3, iterations=6, basis="auto"))
    assert model.basis.kind in ("quadratic", "rbf")
    best_linear = min(r["loto_rmse_cm"] for r in model.selection["table"] if r["basis"] == "linear")
    assert min(r["loto_rmse_cm"] for r in model.selection["table"]) < 0.7 * best_linear


def test_per_primitive_states_follow_typical_lengths(builtin_corpus_dir):
    """Counts from a primitive's median length, never above its shortest instance; generation and alignment use them."""
    from mrhmm import Corpus, generate
    from mrhmm.model.select import state_layouts

    corpus = Corpus.load(builtin_corpus_dir)
    layouts = state_layouts(corpus, None)
    shortest = {p: min(s.length for t in corpus.takes for s in t.segments if s.name == p) for p in corpus.primitives}
    assert layouts[0][0] == (3,) * len(corpus.primitives)
    for counts, _ in layouts:
        assert all(3 <= c <= shortest[p] or c == shortest[p] for p, c in zip(corpus.primitives, counts))
    counts = layouts[1][0]
    model = train(corpus, TrainConfig(n_states=counts, basis="linear", iterations=3))
    assert model.counts == counts and model.n_states == 0 and model.H.shape[0] == sum(counts)
    assert generate(model, frames=100).n_frames == 100
    back = Model.from_arrays(model.to_arrays(), "m.npz")
    assert back.counts == counts

"""Issue #14: nonlinear regression bases, per-primitive states, their leave-one-take-out choice, the paper's model kept
bit for bit, and the practitioners' baselines."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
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
    """One frame per take, the rbf basis with penalty λ·K on the radial block (λ·I in its whitened coordinates) and
    none on the linear part: the M-step solution is the GP posterior mean with kernel φ, noise λ and a flat prior on
    the linear mean function."""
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
    Ks = basis.kernel(q)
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
    low = min(model.selection["table"], key=lambda r: r["loto_rmse_cm"])
    assert len(chosen) == 1 and chosen[0]["loto_rmse_cm"] <= low["loto_rmse_cm"] + low["loto_se_cm"]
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


def _ard_data(rng, n=24, m=3, outputs=8):
    """Targets that depend on factor 0 only, smoothly (a GP draw per output on that factor), plus a little noise."""
    z = rng.normal(0, 1, (n, m))
    K = np.exp(-0.5 * (z[:, :1] - z[:, :1].T) ** 2 / 0.8**2) + 1e-9 * np.eye(n)
    Y = np.linalg.cholesky(K) @ rng.normal(0, 1, (n, outputs)) + 0.05 * rng.normal(0, 1, (n, outputs))
    return z, Y


def test_lengthscales_gradient_and_scikit_learns_optimum(rng):
    """The marginal likelihood's analytic gradient against finite differences, and its optimum against scikit-learn's
    GaussianProcessRegressor (constant × ARD squared exponential + white noise) on the same principal-component
    scores: ours is at least as high, and the relevant factor's length scale is the same."""
    from scipy.optimize import check_grad
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

    from mrhmm.model.lengthscales import BOUNDS, _nll, fit_lengthscales

    z, Y = _ard_data(rng)
    R = Y - Y.mean(axis=0)
    U, sv, _ = np.linalg.svd(R, full_matrices=False)
    S = U[:, sv > 1e-9 * sv[0]] * sv[sv > 1e-9 * sv[0]]
    S = S / S.std()
    D2 = (z.T[:, :, None] - z.T[:, None, :]) ** 2
    for theta in (np.array([0.1, 1.0, -0.5, 0.2, -3.0]), np.array([-1.0, 2.0, 0.5, -0.3, -1.0])):
        err = check_grad(lambda t: _nll(t, D2, S)[0], lambda t: _nll(t, D2, S)[1], theta)
        assert err < 1e-4 * max(1.0, float(np.linalg.norm(_nll(theta, D2, S)[1])))
    ours = fit_lengthscales(z, Y)
    kernel = ConstantKernel(1.0, BOUNDS[1]) * RBF(np.ones(3), BOUNDS[0]) + WhiteKernel(1e-2, BOUNDS[2])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gp = GaussianProcessRegressor(kernel, random_state=0, n_restarts_optimizer=5).fit(z, S)
    assert ours.nll <= -gp.log_marginal_likelihood_value_ + 1e-6
    theirs = gp.kernel_.k1.k2.length_scale
    assert abs(np.log(ours.lengths[0] / theirs[0])) < 0.05, (ours.lengths, theirs)
    assert abs(np.log(ours.noise_ratio / (gp.kernel_.k2.noise_level / gp.kernel_.k1.k1.constant_value))) < 0.1


def test_lengthscales_find_the_factor_that_matters(rng):
    """Data depending on factor 0 only: its length scale is short, the others' at least ten times longer; too few
    takes, or takes all alike, leave nothing to fit."""
    from mrhmm.model.lengthscales import fit_lengthscales

    z, Y = _ard_data(rng)
    ls = fit_lengthscales(z, Y)
    assert 0.3 < ls.lengths[0] < 2.5 and np.all(ls.lengths[1:] > 10 * ls.lengths[0]), ls.lengths
    assert fit_lengthscales(z[:2], Y[:2]) is None
    assert fit_lengthscales(z, np.ones_like(Y)) is None
    flat = z.copy()
    flat[:, 2] = 0.0  # a factor that never varies has no gradient: held at the upper bound, not left where it started
    assert fit_lengthscales(flat, Y).lengths[2] == pytest.approx(1e3)
    few = fit_lengthscales(z[:4], Y[:4])  # four takes: the noise would run to its bound and interpolate them
    assert few.noise_ratio >= 1e-3


def test_whitened_radial_basis_fits_the_same_means(rng):
    """With per-factor widths too, the whitened radial features (penalty λ·I) give the GP posterior mean of kernel φ
    (dual form: no features at all) with noise λ and a flat linear mean; their Gram matrix is better conditioned by
    orders of magnitude than the raw features' with the penalty λ·(K + 1e-4 I) of earlier versions."""
    from mrhmm.model.lengthscales import fit_lengthscales
    from mrhmm.model.train import ridge_solve

    z, Y = _ard_data(rng)
    y = Y[:, 0]
    white = Basis.fit("rbf", z, 1.0, fit_lengthscales(z, Y))
    raw = Basis("rbf", white.centres, white.width)
    assert white.transform is not None and raw.transform is None and np.shape(white.width) == (3,)
    lam = 1e-2
    X = white.features(z)
    P = white.penalty(3, 0.0, lam)
    coef = ridge_solve((X.T @ X)[None], (X.T @ y)[None, None], np.array([1.0]), P, ["s"])[0, 0]
    q = rng.normal(0, 1, (7, 3))
    Ki = np.linalg.inv(raw.kernel_matrix() + lam * np.eye(len(z)))
    Hm, Hq = np.hstack([np.ones((len(z), 1)), z]), np.hstack([np.ones((len(q), 1)), q])
    beta = np.linalg.solve(Hm.T @ Ki @ Hm, Hm.T @ Ki @ y)
    want = Hq @ beta + raw.kernel(q) @ Ki @ (y - Hm @ beta)
    np.testing.assert_allclose(white.features(q) @ coef, want, rtol=1e-6, atol=1e-8)
    Xr = raw.features(z)
    assert np.linalg.cond(X.T @ X + P) * 100 < np.linalg.cond(Xr.T @ Xr + raw.penalty(3, 0.0, lam))


def test_default_model_is_radial_with_per_factor_widths(builtin_model, tmp_path):
    """The default chooses its basis by leave-one-take-out (the table stored); on the built-in corpus it is the
    radial one, whose widths (one per factor, the catch position's shorter than the ball velocity's) and whitening
    survive the model file, and `mrhmm info` shows them. A file of an rbf model before the widths (one width, raw
    radial features) still loads as that."""
    m = builtin_model
    assert m.basis.kind == "rbf" and m.selection["table"] and np.shape(m.basis.width) == (6,)
    w = dict(zip(m.factor_names, m.basis.width))
    assert max(w["catch_x"], w["catch_y"]) < min(w["vel_x"], w["vel_y"], w["vel_z"])
    back = Model.from_arrays(m.to_arrays(), "m.npz")
    np.testing.assert_array_equal(back.xi(m.train_factors), m.xi(m.train_factors))
    assert back.basis.ridge_ml == m.basis.ridge_ml
    text = back.describe()
    assert "widths catch_x" in text and "rbf" in text
    arrays = m.to_arrays()
    meta = json.loads(str(arrays["meta"]))
    meta["basis"] = {"kind": "rbf", "width": 2.5, "centres": m.basis.centres.tolist()}
    arrays["meta"] = np.array(json.dumps(meta))
    arrays["H"] = m.H[:, :, : 7 + len(m.basis.centres)] if m.H.shape[2] >= 7 + len(m.basis.centres) else np.zeros(
        m.H.shape[:2] + (7 + len(m.basis.centres),))
    old = Model.from_arrays(arrays, "old.npz")
    z = (m.train_factors - m.factor_mean) / m.factor_scale
    d2 = ((z[:, None] - m.basis.centres[None]) ** 2).sum(-1)
    np.testing.assert_allclose(old.xi(m.train_factors)[:, 7:], np.exp(-0.5 * d2 / 2.5**2))


def test_a_large_corpus_is_searched_on_a_subset(builtin_corpus_dir, monkeypatch):
    """Beyond SEARCH_TAKES takes the leave-one-take-out search runs on that many evenly spaced takes (the final fit
    on all, the table saying so); beyond MAX_CENTRES takes the radial centres are that many of them."""
    from mrhmm import Corpus
    from mrhmm.model import basis as basis_module
    from mrhmm.model import train as train_module

    monkeypatch.setattr(train_module, "SEARCH_TAKES", 8)
    monkeypatch.setattr(basis_module, "MAX_CENTRES", 10)
    corpus = Corpus.load(builtin_corpus_dir, motions=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = train(corpus, TrainConfig(iterations=3))
    assert model.selection["takes"] == 8 and "on 8 of the 14 takes" in model.selection["method"]
    assert len(model.train_factors) == 14
    if model.basis.kind == "rbf":
        assert len(model.basis.centres) == 10
    z = np.random.default_rng(0).normal(size=(30, 6))
    assert len(Basis.fit("rbf", z).centres) == 10


def test_the_simplest_setting_within_one_standard_error_is_chosen():
    """The one-standard-error rule: a radial basis a hair better than the linear one (within the takes' spread) loses
    to it; one better by more than a standard error wins; among settings of one basis the lowest error wins."""
    from mrhmm.generation.crossval import _one_standard_error
    from mrhmm.model.select import Candidate

    lin = Candidate((3, 3), "3 each", "linear", None, 0.01, None)
    rbf = Candidate((3, 3), "3 each", "rbf", 1.0, 0.01, None)
    fine = Candidate((5, 5), "1 per 3 frames", "rbf", 1.0, 0.01, None)
    lin2 = Candidate((3, 3), "3 each", "linear", None, 0.1, None)
    assert _one_standard_error([(lin, (14.8, 1.0)), (rbf, (14.65, 1.0)), (lin2, (14.9, 1.0))]) is lin
    assert _one_standard_error([(lin, (14.8, 0.1)), (rbf, (14.65, 0.1))]) is rbf
    assert _one_standard_error([(rbf, (3.0, 0.2)), (fine, (2.9, 0.2))]) is rbf
    assert _one_standard_error([(lin, (float("inf"), float("inf"))), (rbf, (3.0, float("inf")))]) is rbf


def test_radial_nonlinear_ridge_is_searched_as_multiples_of_the_marginal_likelihoods(builtin_model, builtin_corpus_dir):
    """Under 'auto' each radial setting is tried at every ML_SCALES multiple of its marginal-likelihood ridge (an
    explicit basis, or a given nonlinear ridge, at that alone); the final model uses the chosen multiple, and the
    table shows it."""
    from mrhmm import Corpus
    from mrhmm.model.model import format_selection
    from mrhmm.model.select import ML_SCALES, candidates

    corpus = Corpus.load(builtin_corpus_dir, motions=False)
    auto = candidates(corpus, TrainConfig(), True)
    rbf = [c for c in auto if c.basis == "rbf"]
    assert {c.ml_scale for c in rbf} == set(ML_SCALES) and all(c.ml_scale == 1.0 for c in auto if c.basis != "rbf")
    assert len(rbf) == len(ML_SCALES) * len({(c.width_factor, c.ridge) for c in rbf})
    assert all(c.ml_scale == 1.0 for c in candidates(corpus, TrainConfig(basis="rbf"), True))
    assert all(c.ml_scale == 1.0 and c.ridge_nonlinear == 0.5 for c in candidates(corpus, TrainConfig(ridge_nonlinear=0.5), True)
               if c.basis == "rbf")
    m = builtin_model
    chosen = next(r for r in m.selection["table"] if r["chosen"])
    if chosen["basis"] == "rbf":
        assert m.settings["ridge_nonlinear_used"] == pytest.approx(chosen["ml_scale"] * m.basis.ridge_ml, rel=1e-12)
    text = format_selection(m.selection)
    assert "0.33×ML" in text and " ML " in text


def test_ridge_solve_refuses_exactly_what_the_eigenvalue_rule_refuses(rng):
    """ridge_solve skips the eigenvalues where a Cholesky factor and ‖A‖_F ‖A⁻¹‖_F < 1e11 prove the rule passes (and
    ridge_inverse given ξ, the search's, where ‖A‖_F ‖L⁻¹‖_F² < 1e11 does); the decisions must still be the rule's
    (oracle: λ_min ≤ 10⁻¹² |λ_max| of each state's A_reg, by numpy's eigvalsh) on batches of well-conditioned, nearly
    singular (condition numbers 10¹⁰ … 10¹⁴, and within 10⁻⁴ of 10¹², where the bound and the eigenvalues round
    differently), singular, indefinite and non-finite matrices."""
    from mrhmm.errors import ModelError
    from mrhmm.model.train import ridge_inverse, ridge_solve

    k, checked = 6, {"accepted": 0, "refused": 0}
    for trial in range(1500):
        S = int(rng.integers(1, 4))
        Q = np.linalg.qr(rng.normal(size=(S, k, k)))[0]
        kind = trial % 5
        lam = 10.0 ** rng.uniform(-3, 3, (S, k))
        if kind == 1:  # condition numbers around the 1e12 limit, half of them within 1e-4 of it (one dominant eigenvalue)
            near = rng.random(S) < 0.5
            lam[:, 0] = lam[:, -1] * np.where(near, 1e-12 * (1 + rng.uniform(-1e-4, 1e-4, S)), 10.0 ** rng.uniform(-14, -10, S))
            lam[near, 1:-1] = lam[near, -1:] * 1e-6
        elif kind == 2:  # singular
            lam[:, 0] = 0.0
        elif kind == 3:  # indefinite
            lam[:, 0] = -lam[:, 0]
        A = np.einsum("sij,sj,skj->sik", Q, lam, Q)
        if kind == 4 and trial % 10 == 4:
            A[-1, 1, 2] = np.nan
        B = rng.normal(size=(S, 2, k))
        eig = np.linalg.eigvalsh(np.where(np.isfinite(A), A, 1.0))
        bad = ~np.isfinite(A).all(axis=(1, 2)) | (eig[:, 0] <= 1e-12 * np.abs(eig[:, -1]))
        names = [f"state {i}" for i in range(S)]
        xi = rng.normal(size=k)
        if bad.any():
            with pytest.raises(ModelError, match=f"state {np.flatnonzero(bad)[0]} is singular"):
                ridge_solve(A, B, np.ones(S), 0.0, names)
            with pytest.raises(ModelError, match=f"state {np.flatnonzero(bad)[0]} is singular"):
                ridge_inverse(A, np.ones(S), 0.0, names, xi)
            checked["refused"] += 1
        else:
            X = ridge_solve(A, B, np.ones(S), 0.0, names)
            np.testing.assert_allclose(np.einsum("sdk,skl->sdl", X, A), B, rtol=0, atol=1e-6 * np.abs(B).max() * np.linalg.cond(A).max())
            y = ridge_inverse(A, np.ones(S), 0.0, names, xi)
            np.testing.assert_allclose(np.einsum("skl,sl->sk", A, y), np.broadcast_to(xi, (S, k)), rtol=0,
                                       atol=1e-6 * np.abs(xi).max() * np.linalg.cond(A).max())
            checked["accepted"] += 1
    assert min(checked.values()) > 250, checked


def test_info_gives_the_lengths_generated_at_the_training_mean(builtin_model):
    """`mrhmm info`'s mean frames are the durations at the factors' mean, for the radial basis too (it printed the
    intercept, up to 40 % off what generation gives there: the radial terms are not 0 at the mean)."""
    import re

    from mrhmm.generation.generate import generate_detailed

    m = builtin_model
    line = next(x for x in m.describe().splitlines() if x.startswith("mean frames"))
    said = [float(v) for v in re.findall(r"(\d+\.\d)", line)]  # stay's two occurrences, then the others
    gen = generate_detailed(m, dict(zip(m.factor_names, m.factor_mean)), constraints=[])
    lengths = [s.length for s in gen.segments]  # stay, prep, catch, keep, throw, follow, stay
    got = [lengths[0], lengths[-1]] + lengths[1:-1]
    assert len(said) == len(got) and all(abs(a - b) < 1.0 for a, b in zip(said, got)), (line, lengths)


def test_info_gives_each_state_at_least_the_frame_generation_gives_it(builtin_model):
    """A duration regression extrapolated below one frame (a real capture of three takes: "stay 15.4 / -2.3") is said
    as the one frame a state gets when generated, not as a negative length."""
    import dataclasses
    import re

    from mrhmm.generation.generate import generate_detailed

    m = builtin_model
    c = len(m.dur_contexts) - 1  # the closing stay
    H = m.dur_ctx_H.copy()
    H[c] *= -1.0  # every state of it regressed to minus its length
    low = dataclasses.replace(m, dur_ctx_H=H)
    line = next(x for x in low.describe().splitlines() if x.startswith("mean frames"))
    closing = float(re.findall(r"(-?\d+\.\d)", line)[1])
    gen = generate_detailed(low, dict(zip(m.factor_names, m.factor_mean)), constraints=[])
    assert closing == gen.segments[-1].length == m.count("stay"), line


def test_the_searchs_sums_and_fold_means_are_the_m_steps(rng):
    """The leave-one-take-out search forms each fold's regression sums by BLAS products (``train.regression_sums``, the
    M-step's own) and a fold's state means as B (A_reg⁻¹ ξ) (``train.ridge_inverse`` given ξ), not through H = B A_reg⁻¹
    (S, 3D, k) itself: equal, to rounding, to the sums' definitions (einsum over the takes) and to H ξ (``ridge_solve``
    and ``model.state_means``), at the radial basis' sizes; and ``ridge_inverse`` refuses what ``ridge_solve`` does."""
    from mrhmm.errors import ModelError
    from mrhmm.model.model import state_means
    from mrhmm.model.train import regression_sums, ridge_inverse, ridge_solve

    n, S, k, D = 40, 6, 46, 30
    G = rng.uniform(0, 50, (n, S))
    X = np.c_[np.ones(n), rng.normal(size=(n, k - 1))]
    S1 = rng.normal(size=(n, S, D)) * G[..., None]
    A, B = regression_sums(G, S1, X)
    np.testing.assert_allclose(A, np.einsum("ns,nk,nl->skl", G, X, X), rtol=1e-12, atol=1e-12 * np.abs(A).max())
    np.testing.assert_allclose(B, np.einsum("nsd,nk->sdk", S1, X), rtol=1e-12, atol=1e-12 * np.abs(B).max())
    names = [f"state {i}" for i in range(S)]
    P = np.diag(np.r_[0.0, rng.uniform(0.01, 1.0, k - 1)])  # a penalty matrix, the bias unpenalised
    for ridge in (P, 0.3):
        xi = X[int(rng.integers(n))]
        ours = (B @ ridge_inverse(A, G.sum(axis=0), ridge, names, xi)[:, :, None])[..., 0]
        theirs = state_means(ridge_solve(A, B, G.sum(axis=0), ridge, names), xi)
        np.testing.assert_allclose(ours, theirs, rtol=1e-9, atol=1e-9 * np.abs(theirs).max())
    few = regression_sums(G[:3], S1[:3], X[:3])  # 3 takes, 46 regressors, no ridge: singular
    for solve in (lambda: ridge_inverse(few[0], G[:3].sum(axis=0), 0.0, names, X[0]), lambda: ridge_solve(*few, G[:3].sum(axis=0), 0.0, names)):
        with pytest.raises(ModelError, match="the regression for state 0 is singular"):
            solve()

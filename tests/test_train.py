"""EM recovers a known multiple-regression HMM; the log-likelihood never decreases; clear errors."""

import warnings

import numpy as np
import pytest
from _helpers import known_model, sample_corpus, sample_segments

from mrhmm import ModelError
from mrhmm.model.train import TrainConfig, equal_split, fit, train
from mrhmm.motion.features import fit_representation

PAPER = {"basis": "linear", "n_states": 3, "ridge": 1e-3}  # the paper's model, as mrhmm trained it before issue #14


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
    cfg = TrainConfig(basis="linear", n_states=3, ridge=1e-8, iterations=60, tol=1e-7)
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
    model = train(corpus, TrainConfig(basis="linear", n_states=3, ridge=1e-6, kmeans=10))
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
        train(corpus, TrainConfig(**PAPER, mode=mode, iterations=8, tol=0.0), progress=lambda it, ll: history.append(ll))
    assert 3 <= len(history) <= 8
    assert np.all(np.diff(history) >= -1e-6 * abs(history[-1]))


def test_plain_hmm_and_switches(tmp_path, rng):
    corpus, _, _ = sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=8)
    plain = train(corpus, TrainConfig(**PAPER, iterations=3).plain())
    assert plain.H.shape == (6, 18, 1) and not plain.regression
    fixed = train(corpus, TrainConfig(**PAPER, update_variances=False, update_transitions=False, iterations=3))
    init = train(corpus, TrainConfig(**PAPER, iterations=0))
    np.testing.assert_allclose(fixed.var, init.var)
    np.testing.assert_allclose(fixed.stay, init.stay)
    assert fixed.regression and fixed.H.shape == (6, 18, 3)


def test_too_few_takes_for_the_regression_is_reported(tmp_path, rng):
    corpus, _, _ = sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=2)
    with pytest.raises(ModelError, match="singular.*`ridge`.*`no_regression`"):
        train(corpus, TrainConfig(basis="linear", n_states=3, ridge=0.0, iterations=1))
    train(corpus, TrainConfig(basis="linear", n_states=3, ridge=0.1, iterations=1))  # the suggested remedy works


def test_instance_shorter_than_its_states(tmp_path, rng):
    corpus, _, _ = sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=3)
    with pytest.raises(ModelError, match=r"take 't0': primitive 'a' .* needs at least 20"):
        train(corpus, TrainConfig(n_states=20, basis="linear"))


def test_rotvec_representation_is_recorded(tmp_path, rng):
    corpus, _, _ = sample_corpus(tmp_path / "c", rng, known_model(rng), n_takes=4)
    model = train(corpus, TrainConfig(**PAPER, representation="rotvec", iterations=2))
    assert model.representation.kind == "rotvec" and model.representation.reference.shape == (1, 4)
    assert fit_representation("euler", [corpus.takes[0].motion]).kind == "euler"


@pytest.mark.parametrize("kw, said", [
    ({"representation": "Euler"}, "unknown `representation` 'Euler'"),  # trained rotation vectors in silence
    ({"representation": "quat"}, "unknown `representation` 'quat'"),
    ({"iterations": 2.5}, "`iterations` must be a whole number ≥ 0, got 2.5"),
    ({"iterations": "5"}, "`iterations` must be a whole number ≥ 0, got '5'"),
    ({"kmeans": 1.5}, "`kmeans` must be a whole number ≥ 0"),
    ({"ridge": "0.1"}, "`ridge` must be a finite number ≥ 0 or None, got '0.1'"),
    ({"tol": None}, "`tol` must be a number"),
    ({"var_floor": None}, "`var_floor` must be a number in [0, 1)"),
    ({"rbf_width": "2"}, "`rbf_width` must be a finite number > 0 or None"),
    ({"n_states": 3.0}, "`n_states` must be a whole number ≥ 1, got 3.0"),
    ({"n_states": ()}, "`n_states` gives no counts"),
    ({"regression": 1}, "`regression` must be True or False, got 1"),
    ({"mode": "Embedded"}, "unknown `mode` 'Embedded'"),
    ({"basis": "RBF"}, "unknown `basis` 'RBF'"),
])
def test_train_config_refuses_what_it_cannot_mean_naming_the_setting(kw, said):
    """The third adversarial pass of 2026-12-24: a typo in `representation` trained rotation vectors and recorded the
    typo; wrong types were Python's TypeErrors from deep inside training, naming nothing."""
    with pytest.raises(ModelError) as exc:
        TrainConfig(**kw)
    assert said in str(exc.value)


def test_train_config_takes_numpys_scalars_as_pythons():
    cfg = TrainConfig(n_states=np.int64(2), iterations=np.int32(4), ridge=np.float32(0.5), regression=np.bool_(True))
    assert (cfg.n_states, cfg.iterations, cfg.ridge, cfg.regression) == (2, 4, 0.5, True)
    assert type(cfg.n_states) is int and type(cfg.ridge) is float
    assert TrainConfig(n_states=np.array([3, 4])).n_states == (3, 4) and TrainConfig(n_states=[2, 3]).n_states == (2, 3)


def test_train_imported_alone_chooses_the_open_settings(tmp_path):
    """The leave-one-take-out chooser of open settings (generation.crossval) registers as it is imported, which only
    the package's `import mrhmm` did; `train` imports it itself, so a program that imports mrhmm.model.train alone (a
    fresh interpreter: in this one every module is imported already) chooses the states as mrhmm.train does."""
    import subprocess
    import sys

    from mrhmm.sim import write_corpus

    write_corpus(tmp_path / "c", n_takes=4, seed=1)
    code = ("import sys\nfrom mrhmm.io.corpus import Corpus\nfrom mrhmm.model.train import TrainConfig, train\n"
            "assert 'mrhmm.generation.crossval' not in sys.modules\n"
            "print(train(Corpus.load(sys.argv[1]), TrainConfig(basis='linear', n_states=None, iterations=2)).selection['method'])")
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path / "c")], capture_output=True, text=True, timeout=300, check=False)
    assert proc.returncode == 0 and "leave-one-take-out" in proc.stdout, proc.stderr

"""MLPG against a dense solve, against nnmnkwii, and on exact dynamic features."""

import numpy as np
import pytest

from mrhmm.generation.mlpg import mlpg
from mrhmm.motion.features import WINDOWS, deltas


def dense_mlpg(means, variances, windows=WINDOWS):
    """The oracle: build W (3T × T) per dimension with the boundary rule and solve the normal equations densely."""
    T, D3 = means.shape
    D = D3 // 3
    out = np.zeros((T, D))
    for d in range(D):
        rows, mu, prec = [], [], []
        for w, coef in enumerate(windows):
            for t in range(T):
                row = np.zeros(T)
                inside = True
                for k, c in zip((-1, 0, 1), coef):
                    if c == 0:
                        continue
                    if not 0 <= t + k < T:
                        inside = False
                        continue
                    row[t + k] = c
                rows.append(row)
                mu.append(means[t, w * D + d])
                prec.append(1 / variances[t, w * D + d] if inside else 0.0)
        W, mu, P = np.array(rows), np.array(mu), np.diag(prec)
        out[:, d] = np.linalg.solve(W.T @ P @ W, W.T @ P @ mu)
    return out


@pytest.mark.parametrize("T", [1, 2, 3, 17, 64, 65, 66, 130])
def test_matches_dense_solve(rng, T):
    D = 4
    means = rng.normal(0, 10, (T, 3 * D))
    var = rng.uniform(0.1, 5.0, (T, 3 * D))
    np.testing.assert_allclose(mlpg(means, var), dense_mlpg(means, var), atol=1e-9)


def test_other_windows_take_the_banded_reference(rng):
    windows = np.array([[0.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [1.0, -2.0, 1.0]])  # a backward-difference Δ
    means = rng.normal(0, 10, (40, 6))
    var = rng.uniform(0.1, 5.0, (40, 6))
    np.testing.assert_allclose(mlpg(means, var, windows), dense_mlpg(means, var, windows), atol=1e-9)
    assert not np.allclose(mlpg(means, var, windows), mlpg(means, var))


def test_exact_dynamic_features_return_the_input(rng):
    c = np.cumsum(rng.normal(0, 1, (50, 5)), axis=0)
    np.testing.assert_allclose(mlpg(deltas(c), np.ones((50, 15))), c, atol=1e-9)


@pytest.mark.parametrize(("T", "D"), [(30, 3), (1000, 60)])
def test_matches_nnmnkwii(rng, T, D):
    paramgen = pytest.importorskip("nnmnkwii.paramgen")
    means = rng.normal(0, 3, (T, 3 * D))
    var = rng.uniform(0.2, 3.0, (T, 3 * D))
    windows = [(0, 0, np.array([1.0])), (1, 1, np.array([-0.5, 0.0, 0.5])), (1, 1, np.array([1.0, -2.0, 1.0]))]
    np.testing.assert_allclose(mlpg(means, var), paramgen.mlpg(means, var, windows), atol=1e-8)


def test_rejects_bad_shapes():
    from mrhmm import MrhmmError

    with pytest.raises(MrhmmError):
        mlpg(np.zeros((5, 4)), np.ones((5, 4)))


@pytest.mark.parametrize(("where", "value"), [("var", 0.0), ("var", -1.0), ("var", np.inf), ("var", np.nan),
                                              ("mean", np.inf), ("mean", np.nan)])
def test_rejects_unusable_values_and_says_where(where, value):
    from mrhmm import MrhmmError

    T = 200  # past the first block of frames the kernel computes precisions for
    means, var = np.zeros((T, 6)), np.ones((T, 6))
    (var if where == "var" else means)[150, 4] = value
    with pytest.raises(MrhmmError, match="frame 150, column 4"):
        mlpg(means, var)

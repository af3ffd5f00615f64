"""Maximum-likelihood parameter generation with dynamic features (MLPG).

For every static dimension, (Wᵀ Σ⁻¹ W) c = Wᵀ Σ⁻¹ μ, with W stacking the static, Δ and Δ² windows of
motion.features.WINDOWS (written out in the kernel, which serves exactly those windows; other windows go to
the banded reference ``mrhmm._reference.mlpg``; the tests check both against a dense solve built from them).
The matrix P = Wᵀ Σ⁻¹ W is symmetric positive-definite and pentadiagonal (half-bandwidth 2), so each
dimension is an O(T) banded LDLᵀ solve; one compiled kernel builds and solves all dimensions at once.
Boundary rule (HTS_engine; nnmnkwii after its issue #95): where a Δ or Δ² window reaches outside
[0, T), that window's precision is 0.
"""

from __future__ import annotations

import threading
from typing import NamedTuple

import numpy as np
from numba import njit

from ..errors import MrhmmError
from ..motion.features import WINDOWS

# fastmath without 'nnan'/'ninf', so that the kernel's test for finite variances stays a real test
_FAST = {"nsz", "arcp", "contract", "afn", "reassoc"}
_BLOCK = 64  # frames whose precisions are computed together (two 66 × 3D buffers stay in L1/L2)


@njit(cache=True, fastmath=_FAST, error_model="numpy")
def _precisions(means, variances, first, last, p, pm, row):
    """Rows row, row+1, … of p and pm (n, 3D) get 1/σ² and μ/σ² of frames first … last−1, with the
    Δ and Δ² precisions of frames 0 and T−1 set to 0 (the boundary rule). Returns how many (mean,
    variance) pairs are unusable: a mean not finite or a variance not finite and positive."""
    T, D3 = means.shape
    D = D3 // 3
    bad = 0
    for t in range(first, last):
        rp, rm = p[row + t - first], pm[row + t - first]
        for j in range(D3):
            v, m = variances[t, j], means[t, j]
            bad += not ((v > 0.0) & (v < np.inf) & (abs(m) < np.inf))
            rp[j] = 1.0 / v
            rm[j] = rp[j] * m
        if t == 0 or t == T - 1:
            rp[D:] = 0.0
            rm[D:] = 0.0
    return bad


@njit(inline="always", fastmath=_FAST, error_model="numpy")
def _factor_solve(means, variances, x, l1, l2, dinv, store):
    """P = L Δ Lᵀ (L unit lower-triangular with sub-diagonals l1, l2, Δ = diag δ), then L w = r and Lᵀ x = Δ⁻¹ w.

    means, variances: (T, 3D); x, l1, l2: (T + 2, D), rows T and T+1 zero; x receives the solution, l1 and l2 the
    factor's sub-diagonals; dinv: (T + 2, D) receives 1/δ when ``store`` (``mlpg_factored``, whose
    ``inverse_columns`` reuses the factors). Inlined into ``_solve`` and ``_solve_store`` with ``store`` a constant,
    so MLPG alone has no store (nor its test) in the inner loop, which then vectorises. Returns
    False if a mean is not finite or a variance not finite and positive. With precisions p0, p1, p2 (static,
    Δ, Δ²) and the windows (0, 1, 0), (−½, 0, ½), (1, −2, 1), row t of P and of r = Wᵀ Σ⁻¹ μ are
        a = P[t, t]   = p0[t] + ¼ (p1[t−1] + p1[t+1]) + p2[t−1] + 4 p2[t] + p2[t+1]
        b = P[t, t−1] = −2 (p2[t−1] + p2[t])
        c = P[t, t−2] = p2[t−1] − ¼ p1[t−1]
        r[t]          = p0 μ0[t] + ½ (p1 μ1[t−1] − p1 μ1[t+1]) + p2 μ2[t−1] − 2 p2 μ2[t] + p2 μ2[t+1],
    and the factorisation and forward substitution, row by row, are
        l2[t] = c / δ[t−2],  g = b − c l1[t−1],  l1[t] = g / δ[t−1],  δ[t] = a − l1[t] g − l2[t] c,
        w[t] = r[t] − l1[t] w[t−1] − l2[t] w[t−2],  x[t] ← w[t] / δ[t];
    then back substitution x[t] ← x[t] − l1[t+1] x[t+1] − l2[t+2] x[t+2]. No square roots; 1/δ, w and l1 of
    the last two frames are carried in (D,) arrays. Precisions are computed for a block of frames at a time;
    buffer row i holds frame t0 − 1 + i, zeros outside [0, T).
    """
    T, D3 = means.shape
    D = D3 // 3
    p = np.zeros((_BLOCK + 2, D3))
    pm = np.zeros((_BLOCK + 2, D3))
    inv1, inv2, w1, w2, l1_prev = np.zeros(D), np.zeros(D), np.zeros(D), np.zeros(D), np.zeros(D)
    bad = 0
    for t0 in range(0, T, _BLOCK):
        if t0 > 0:  # the block's frames t0 − 1 and t0 were the previous block's last two rows
            p[:2] = p[_BLOCK:]
            pm[:2] = pm[_BLOCK:]
        first = t0 + 1 if t0 > 0 else 0
        last = min(T, t0 + _BLOCK + 1)
        bad += _precisions(means, variances, first, last, p, pm, first - t0 + 1)
        if T - t0 <= _BLOCK:  # frame T is in this block's buffer: zeros
            p[T - t0 + 1] = 0.0
            pm[T - t0 + 1] = 0.0
        for i in range(min(_BLOCK, T - t0)):
            pp, pc, pn, qp, qc, qn = p[i], p[i + 1], p[i + 2], pm[i], pm[i + 1], pm[i + 2]
            t = t0 + i
            for d in range(D):
                a = pc[d] + 4.0 * pc[2 * D + d] + 0.25 * (pp[D + d] + pn[D + d]) + pp[2 * D + d] + pn[2 * D + d]
                r = qc[d] - 2.0 * qc[2 * D + d] + 0.5 * (qp[D + d] - qn[D + d]) + qp[2 * D + d] + qn[2 * D + d]
                b = -2.0 * (pp[2 * D + d] + pc[2 * D + d])
                c = pp[2 * D + d] - 0.25 * pp[D + d]
                s2 = c * inv2[d]
                g = b - c * l1_prev[d]
                s1 = g * inv1[d]
                inv = 1.0 / (a - s1 * g - s2 * c)
                w = r - s1 * w1[d] - s2 * w2[d]
                l1[t, d] = s1
                l2[t, d] = s2
                if store:
                    dinv[t, d] = inv
                x[t, d] = w * inv
                inv2[d], inv1[d], w2[d], w1[d], l1_prev[d] = inv1[d], inv, w1[d], w, s1
    if bad:
        return False
    for t in range(T - 1, -1, -1):
        for d in range(D):
            x[t, d] -= l1[t + 1, d] * x[t + 1, d] + l2[t + 2, d] * x[t + 2, d]
    return True


@njit(cache=True, fastmath=_FAST, error_model="numpy")
def _solve(means, variances, x, l1, l2):
    """MLPG's solve (``_factor_solve`` without 1/δ): measured at T = 10,000, D = 60, 7.2 ms against 12.0 ms with the
    store in the loop."""
    return _factor_solve(means, variances, x, l1, l2, l1, False)


@njit(cache=True, fastmath=_FAST, error_model="numpy")
def _solve_store(means, variances, x, l1, l2, dinv):
    """``_factor_solve`` keeping 1/δ in dinv (T + 2, D), for ``mlpg_factored``."""
    return _factor_solve(means, variances, x, l1, l2, dinv, True)


@njit(cache=True, fastmath=_FAST, error_model="numpy")
def _inverse_columns(l1, l2, dinv, frames, out):
    """out[t, a, k] = (P_k⁻¹)[t, f] for f = frames[a]: P_k y = e_f solved with the factors of ``_solve_store``, for the
    K dimensions whose factors l1, l2, dinv ((T + 2, K), rows T, T+1 zero) are given.

    L w = e_f is zero before f and w[t] = −l1[t] w[t−1] − l2[t] w[t−2] after it; then y = Δ⁻¹ w and the back
    substitution y[t] ← y[t] − l1[t+1] y[t+1] − l2[t+2] y[t+2]. All K dimensions at once, along the contiguous rows
    of the factors: each dimension's recurrence is a chain of dependent steps, K of them side by side vectorise
    (27 dimensions at the 23 frames of a catch's hands: 0.50 → 0.17 ms, bit-identical).
    """
    T = out.shape[0]
    K = l1.shape[1]
    y = np.zeros((T + 2, K))
    for a in range(len(frames)):
        f = frames[a]
        y[:] = 0.0
        y[f] = 1.0
        for t in range(f + 1, T):
            for k in range(K):
                y[t, k] = -l1[t, k] * y[t - 1, k] - l2[t, k] * y[t - 2, k]
        for t in range(f, T):
            for k in range(K):
                y[t, k] *= dinv[t, k]
        for t in range(T - 1, -1, -1):
            for k in range(K):
                y[t, k] -= l1[t + 1, k] * y[t + 1, k] + l2[t + 2, k] * y[t + 2, k]
                out[t, a, k] = y[t, k]


class Factored(NamedTuple):
    """MLPG's solution and its factorisation, per static dimension P_d = L_d Δ_d L_dᵀ.

    x: (T, D) the solution P x = r; l1, l2: (T + 2, D) the sub-diagonals of L (rows T, T+1 zero); dinv: (T + 2, D) 1/δ.
    """

    x: np.ndarray
    l1: np.ndarray
    l2: np.ndarray
    dinv: np.ndarray

    def inverse_columns(self, frames: np.ndarray, dims: np.ndarray) -> np.ndarray:
        """(T, len(frames), len(dims)) columns of P⁻¹: entry [t, a, k] is (P_d⁻¹)[t, frames[a]] for d = dims[k]."""
        T = self.x.shape[0]
        out = np.empty((T, len(frames), len(dims)))
        dims = np.asarray(dims, dtype=np.int64)
        _inverse_columns(self.l1[:, dims], self.l2[:, dims], self.dinv[:, dims], np.asarray(frames, dtype=np.int64), out)
        return out


def mlpg_factored(means: np.ndarray, variances: np.ndarray) -> Factored:
    """``mlpg`` (default windows only) that also returns the banded factors, for solves with other right-hand sides."""
    means = np.ascontiguousarray(means, dtype=float)
    variances = np.ascontiguousarray(variances, dtype=float)
    if means.ndim != 2 or means.shape != variances.shape or means.shape[1] % 3 or not len(means):
        raise MrhmmError(f"mlpg needs means and variances of one shape (T, 3D), T ≥ 1; got {means.shape} and {variances.shape}")
    T, D = means.shape[0], means.shape[1] // 3
    x, l1, l2, dinv = (_padded(T, D) for _ in range(4))
    if not _solve_store(means, variances, x, l1, l2, dinv):
        raise MrhmmError(f"mlpg needs finite means and finite, positive variances; {_first_unusable(means, variances)}")
    return Factored(x[:T], l1, l2, dinv)


_work = threading.local()


def _padded(T: int, D: int, buf: np.ndarray | None = None) -> np.ndarray:
    """A (T + 2, D) array, from buf if given, whose last two rows are zero; the others are written before read."""
    a = np.empty((T + 2, D)) if buf is None else buf.reshape(T + 2, D)
    a[T:] = 0.0
    return a


def _work_arrays(T: int, D: int) -> tuple[np.ndarray, np.ndarray]:
    """l1 and l2, kept per thread and grown as needed (fresh large arrays cost page faults on every call)."""
    n = (T + 2) * D
    buf = getattr(_work, "buf", None)
    if buf is None or buf.size < 2 * n:
        buf = _work.buf = np.empty(2 * n)
    return _padded(T, D, buf[:n]), _padded(T, D, buf[n : 2 * n])


def _first_unusable(means: np.ndarray, variances: np.ndarray) -> str:
    """Where the first non-finite mean or non-positive or non-finite variance is, for the error message."""
    bad = ~((variances > 0) & (variances < np.inf) & np.isfinite(means))
    t, j = np.argwhere(bad)[0]
    return f"frame {t}, column {j} has mean {means[t, j]} and variance {variances[t, j]}"


def mlpg(means: np.ndarray, variances: np.ndarray, windows: np.ndarray | None = None) -> np.ndarray:
    """Static trajectory (T, D) from per-frame means and variances (T, 3D) in [static | Δ | Δ²] layout.

    Parameters
    ----------
    means, variances : (T, 3D) arrays
        Per-frame Gaussian means and variances of the static, Δ and Δ² features.
    windows : (3, 3) array, optional
        Window coefficients over frames t−1, t, t+1; default (and the fast kernel's) ``WINDOWS``.

    Returns
    -------
    (T, D) array
        c solving (Wᵀ Σ⁻¹ W) c = Wᵀ Σ⁻¹ μ, with the HTS boundary rule.
    """
    means = np.ascontiguousarray(means, dtype=float)
    variances = np.ascontiguousarray(variances, dtype=float)
    if means.ndim != 2 or means.shape != variances.shape or means.shape[1] % 3 or not len(means):
        raise MrhmmError(f"mlpg needs means and variances of one shape (T, 3D), T ≥ 1; got {means.shape} and {variances.shape}")
    T, D = means.shape[0], means.shape[1] // 3
    if windows is not None and not np.array_equal(windows, WINDOWS):
        if not (np.all(variances > 0) and np.all(np.isfinite(variances)) and np.all(np.isfinite(means))):
            raise MrhmmError(f"mlpg needs finite means and finite, positive variances; {_first_unusable(means, variances)}")
        from .._reference import mlpg as banded_mlpg

        return banded_mlpg(means, variances, np.asarray(windows, dtype=float))
    x = _padded(T, D)
    if not _solve(means, variances, x, *_work_arrays(T, D)):
        raise MrhmmError(f"mlpg needs finite means and finite, positive variances; {_first_unusable(means, variances)}")
    return x[:T]

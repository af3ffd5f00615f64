"""Maximum-likelihood parameter generation with dynamic features (MLPG).

For every static dimension, (Wᵀ Σ⁻¹ W) c = Wᵀ Σ⁻¹ μ, with W stacking the static, Δ and Δ² windows of
features.WINDOWS (written out in the kernel; the tests check it against a dense solve built from them).
The matrix is symmetric positive-definite and pentadiagonal (half-bandwidth 2), so each dimension is
an O(T) banded Cholesky solve; one compiled kernel builds and solves all dimensions.
Boundary rule (HTS_engine; nnmnkwii after its issue #95): where a Δ or Δ² window reaches outside
[0, T), that window's precision is 0.
"""

from __future__ import annotations

import threading

import numpy as np
from numba import njit

from .errors import MrhmmError


@njit(cache=True, fastmath=True)
def _solve(means, variances, y, inv0, l1, l2):  # noqa: ANN001, ANN202
    """Banded Cholesky of P = Wᵀ Σ⁻¹ W and the two substitutions, building each row of P as it goes.

    means, variances: (T, 3D); y, inv0, l1, l2 (T + 4, D) hold the solution and 1/L[t, t], L[t, t−1],
    L[t, t−2], frame t at row t + 2, their first two and last two rows zero so that the rows around the
    motion read as zeros. Returns False if a variance is not finite and positive.
    With precisions p0, p1, p2 (static, Δ, Δ²; p1 = p2 = 0 at frames 0 and T−1, the boundary rule) and
    the windows (0, 1, 0), (−½, 0, ½), (1, −2, 1), row t of P and of Wᵀ Σ⁻¹ μ are
        P[t, t]   = p0[t] + ¼ (p1[t−1] + p1[t+1]) + p2[t−1] + 4 p2[t] + p2[t+1]
        P[t−1, t] = −2 (p2[t−1] + p2[t])
        P[t−2, t] = p2[t−1] − ¼ p1[t−1]
        r[t]      = p0 μ0[t] + ½ (p1 μ1[t−1] − p1 μ1[t+1]) + p2 μ2[t−1] − 2 p2 μ2[t] + p2 μ2[t+1].
    Precisions and p·μ of frames t−1, t, t+1 live in 3-row rings; dimensions run innermost (vectorised).
    """
    T, D3 = means.shape
    D = D3 // 3
    ring_p = np.zeros((3, D3))  # frame τ at row τ % 3; a row of zeros stands for a frame outside [0, T)
    ring_pm = np.zeros((3, D3))
    for t in range(T):
        for tau in range(0 if t == 0 else t + 1, min(t + 2, T)):  # bring frames up to t+1 into the rings
            rp, rm = ring_p[tau % 3], ring_pm[tau % 3]
            edge = tau == 0 or tau == T - 1
            for j in range(D3):
                v = variances[tau, j]
                if not (v > 0.0 and v < np.inf):
                    return False
                p = 0.0 if edge and j >= D else 1.0 / v
                rp[j] = p
                rm[j] = p * means[tau, j]
        if t == T - 1 and T >= 3:  # no frame T: clear the row that held frame T−3
            ring_p[T % 3] = 0.0
            ring_pm[T % 3] = 0.0
        cur_p, cur_m = ring_p[t % 3], ring_pm[t % 3]
        prev_p, prev_m = ring_p[(t - 1) % 3], ring_pm[(t - 1) % 3]
        next_p, next_m = ring_p[(t + 1) % 3], ring_pm[(t + 1) % 3]
        k = t + 2  # row of frame t in the padded work arrays (rows 0, 1 and T+2, T+3 are zeros)
        for d in range(D):
            a = cur_p[d] + 4.0 * cur_p[2 * D + d] + 0.25 * (prev_p[D + d] + next_p[D + d]) + prev_p[2 * D + d] + next_p[2 * D + d]
            r = (cur_m[d] - 2.0 * cur_m[2 * D + d] + 0.5 * (prev_m[D + d] - next_m[D + d]) + prev_m[2 * D + d]
                 + next_m[2 * D + d])
            b = -2.0 * (prev_p[2 * D + d] + cur_p[2 * D + d])
            c = prev_p[2 * D + d] - 0.25 * prev_p[D + d]
            v2 = c * inv0[k - 2, d]
            v1 = (b - v2 * l1[k - 1, d]) * inv0[k - 1, d]
            l2[k, d] = v2
            l1[k, d] = v1
            inv = 1.0 / np.sqrt(a - v1 * v1 - v2 * v2)
            inv0[k, d] = inv
            y[k, d] = (r - v1 * y[k - 1, d] - v2 * y[k - 2, d]) * inv
    for t in range(T - 1, -1, -1):
        k = t + 2
        for d in range(D):
            y[k, d] = (y[k, d] - l1[k + 1, d] * y[k + 1, d] - l2[k + 2, d] * y[k + 2, d]) * inv0[k, d]
    return True


_work = threading.local()


def _padded(a: np.ndarray, T: int) -> np.ndarray:
    """Zero the two rows before and after the T rows of a (T + 4, D) array; the others are written before read."""
    a[:2] = 0.0
    a[T + 2 :] = 0.0
    return a


def _work_arrays(T: int, D: int) -> tuple[np.ndarray, ...]:
    """Three padded (T + 4, D) work arrays, kept per thread and grown as needed: fresh large arrays cost page faults."""
    n = (T + 4) * D
    buf = getattr(_work, "buf", None)
    if buf is None or buf.size < 3 * n:
        buf = _work.buf = np.empty(3 * n)
    return tuple(_padded(buf[k * n : (k + 1) * n].reshape(T + 4, D), T) for k in range(3))


def mlpg(means: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """Static trajectory (T, D) from per-frame means and variances (T, 3D) in [static | Δ | Δ²] layout."""
    means = np.ascontiguousarray(means, dtype=float)
    variances = np.ascontiguousarray(variances, dtype=float)
    if means.ndim != 2 or means.shape != variances.shape or means.shape[1] % 3 or not len(means):
        raise MrhmmError(f"mlpg needs means and variances of one shape (T, 3D), T ≥ 1; got {means.shape} and {variances.shape}")
    T, D = means.shape[0], means.shape[1] // 3
    y = _padded(np.empty((T + 4, D)), T)
    if not _solve(means, variances, y, *_work_arrays(T, D)):
        raise MrhmmError("mlpg needs finite, positive variances")
    return y[2 : T + 2]

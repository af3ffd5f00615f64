"""Maximum-likelihood parameter generation with dynamic features (MLPG).

For every static dimension, (Wᵀ Σ⁻¹ W) c = Wᵀ Σ⁻¹ μ, with W stacking the static, Δ and Δ² windows of
features.WINDOWS. The matrix is symmetric positive-definite and pentadiagonal (half-bandwidth 2), so
each dimension is an O(T) banded Cholesky solve; one compiled kernel builds and solves all dimensions.
Boundary rule (HTS_engine; nnmnkwii after its issue #95): where a Δ or Δ² window reaches outside
[0, T), that window's precision is 0.
"""

from __future__ import annotations

import threading

import numpy as np
from numba import njit

from .errors import MrhmmError
from .features import WINDOWS


@njit(cache=True, fastmath=True)
def _solve(means, variances, windows, x, inv0, l1, l2):  # noqa: ANN001, ANN202
    """Banded Cholesky of P = Wᵀ Σ⁻¹ W and the two substitutions, building each row of P as it goes.

    means, variances: (T, 3D); the solution goes to x (T, D); inv0, l1, l2 (T, D) are work arrays for
    1/L[t, t], L[t, t−1], L[t, t−2]. Returns False if a variance is not finite and positive.
    Row t of P needs the windows centred at t−1, t, t+1: P[i, j] = Σ_w Σ_τ p_w[τ] c_w(i−τ) c_w(j−τ), with
    p_w[τ] = 1/σ² (0 for a Δ or Δ² window at τ = 0 or T−1: the boundary rule), computed once per frame
    into a 3-row ring. Dimensions run in the innermost loops, so the recursion over time is vectorised.
    """
    T, D3 = means.shape
    D = D3 // 3
    ring = np.zeros((3, D3))
    a = np.empty(D)
    b = np.empty(D)  # P[t−1, t]
    c = np.empty(D)  # P[t−2, t]
    r = np.empty(D)
    for t in range(T):
        for tau in range(0 if t == 0 else t + 1, min(t + 2, T)):  # bring frames up to t+1 into the ring
            row = ring[tau % 3]
            for j in range(D3):
                v = variances[tau, j]
                if not (v > 0.0 and v < np.inf):
                    return False
                row[j] = 1.0 / v
            if tau == 0 or tau == T - 1:
                row[D:] = 0.0
        a[:] = 0.0
        b[:] = 0.0
        c[:] = 0.0
        r[:] = 0.0
        for w in range(3):
            off = w * D
            for tau in range(max(t - 1, 0), min(t + 2, T)):
                ct = windows[w, t - tau + 1]
                if ct == 0.0:
                    continue
                cb = windows[w, t - tau] if tau <= t else 0.0
                cc = windows[w, 0] if tau == t - 1 else 0.0
                prow = ring[tau % 3]
                for d in range(D):
                    p = prow[off + d]
                    a[d] += ct * ct * p
                    r[d] += ct * p * means[tau, off + d]
                    b[d] += cb * ct * p
                    c[d] += cc * ct * p
        if t >= 2:
            for d in range(D):
                v2 = c[d] * inv0[t - 2, d]
                v1 = (b[d] - v2 * l1[t - 1, d]) * inv0[t - 1, d]
                l2[t, d] = v2
                l1[t, d] = v1
                inv = 1.0 / np.sqrt(a[d] - v1 * v1 - v2 * v2)
                inv0[t, d] = inv
                x[t, d] = (r[d] - v1 * x[t - 1, d] - v2 * x[t - 2, d]) * inv
        elif t == 1:
            for d in range(D):
                v1 = b[d] * inv0[0, d]
                l1[1, d] = v1
                inv = 1.0 / np.sqrt(a[d] - v1 * v1)
                inv0[1, d] = inv
                x[1, d] = (r[d] - v1 * x[0, d]) * inv
        else:
            for d in range(D):
                inv = 1.0 / np.sqrt(a[d])
                inv0[0, d] = inv
                x[0, d] = r[d] * inv
    for t in range(T - 1, -1, -1):
        if t + 2 < T:
            for d in range(D):
                x[t, d] = (x[t, d] - l1[t + 1, d] * x[t + 1, d] - l2[t + 2, d] * x[t + 2, d]) * inv0[t, d]
        elif t + 1 < T:
            for d in range(D):
                x[t, d] = (x[t, d] - l1[t + 1, d] * x[t + 1, d]) * inv0[t, d]
        else:
            for d in range(D):
                x[t, d] = x[t, d] * inv0[t, d]
    return True


_work = threading.local()


def _work_arrays(T: int, D: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three (T, D) work arrays, kept per thread and grown as needed: fresh large arrays cost page faults."""
    buf = getattr(_work, "buf", None)
    if buf is None or buf.size < 3 * T * D:
        buf = _work.buf = np.empty(3 * T * D)
    return tuple(buf[k * T * D : (k + 1) * T * D].reshape(T, D) for k in range(3))


def mlpg(means: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """Static trajectory (T, D) from per-frame means and variances (T, 3D) in [static | Δ | Δ²] layout."""
    means = np.ascontiguousarray(means, dtype=float)
    variances = np.ascontiguousarray(variances, dtype=float)
    if means.ndim != 2 or means.shape != variances.shape or means.shape[1] % 3 or not len(means):
        raise MrhmmError(f"mlpg needs means and variances of one shape (T, 3D), T ≥ 1; got {means.shape} and {variances.shape}")
    T, D = means.shape[0], means.shape[1] // 3
    x = np.empty((T, D))
    if not _solve(means, variances, WINDOWS, x, *_work_arrays(T, D)):
        raise MrhmmError("mlpg needs finite, positive variances")
    return x

"""Maximum-likelihood parameter generation with dynamic features (MLPG).

For every static dimension, (Wᵀ Σ⁻¹ W) c = Wᵀ Σ⁻¹ μ, with W stacking the static, Δ and Δ² windows of
features.WINDOWS. The matrix is symmetric positive-definite and pentadiagonal (half-bandwidth 2), so
each dimension is an O(T) banded Cholesky solve; one compiled kernel builds and solves all dimensions.
Boundary rule (HTS_engine; nnmnkwii after its issue #95): where a Δ or Δ² window reaches outside
[0, T), that window's precision is 0.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .errors import MrhmmError
from .features import WINDOWS


@njit(cache=True, fastmath=True)
def _solve(means, prec, windows):  # noqa: ANN001, ANN202
    """Banded Cholesky of P = Wᵀ Σ⁻¹ W and the two substitutions, building each row of P as it goes.

    means, prec: (T, 3D) (prec already 0 where the boundary rule applies); returns (T, D).
    Row t of P needs the windows centred at t−1, t, t+1: P[i, j] = Σ_w Σ_τ p_w[τ] c_w(i−τ) c_w(j−τ).
    Dimensions run in the innermost loops, so the recursion over time is vectorised across them.
    """
    T, D3 = means.shape
    D = D3 // 3
    x = np.empty((T, D))
    inv0 = np.empty((T, D))  # 1 / L[t, t]
    l1 = np.zeros((T, D))  # L[t, t−1]
    l2 = np.zeros((T, D))  # L[t, t−2]
    a = np.empty(D)
    b = np.empty(D)  # P[t−1, t]
    c = np.empty(D)  # P[t−2, t]
    r = np.empty(D)
    for t in range(T):
        a[:] = 0.0
        b[:] = 0.0
        c[:] = 0.0
        r[:] = 0.0
        for w in range(3):
            for tau in range(max(t - 1, 0), min(t + 2, T)):
                ct = windows[w, t - tau + 1]
                if ct == 0.0:
                    continue
                cb = windows[w, t - tau] if tau <= t else 0.0
                cc = windows[w, 0] if tau == t - 1 else 0.0
                off = w * D
                for d in range(D):
                    p = prec[tau, off + d]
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
    return x


def mlpg(means: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """Static trajectory (T, D) from per-frame means and variances (T, 3D) in [static | Δ | Δ²] layout."""
    means = np.ascontiguousarray(means, dtype=float)
    variances = np.asarray(variances, dtype=float)
    if means.ndim != 2 or means.shape != variances.shape or means.shape[1] % 3 or not len(means):
        raise MrhmmError(f"mlpg needs means and variances of one shape (T, 3D), T ≥ 1; got {means.shape} and {variances.shape}")
    with np.errstate(divide="ignore", invalid="ignore"):
        prec = 1.0 / variances
    if not np.isfinite(prec).all() or not (prec > 0).all():
        raise MrhmmError("mlpg needs finite, positive variances")
    D = means.shape[1] // 3
    prec[[0, -1], D:] = 0.0  # the boundary rule: Δ and Δ² windows reach outside [0, T) at both ends
    return _solve(means, prec, WINDOWS)

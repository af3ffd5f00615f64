"""Maximum-likelihood parameter generation with dynamic features (MLPG).

For every static dimension, (Wᵀ Σ⁻¹ W) c = Wᵀ Σ⁻¹ μ, with W stacking the static, Δ and Δ² windows of
features.WINDOWS. The matrix is banded (half-bandwidth 2), so all dimensions are solved together as one
block-banded system by a banded Cholesky (scipy.linalg.solveh_banded): O(T·D).
Boundary rule (HTS_engine; nnmnkwii after its issue #95): where a Δ or Δ² window reaches outside
[0, T), that window's precision is 0.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solveh_banded

from .errors import MrhmmError
from .features import WINDOWS


def mlpg(means: np.ndarray, variances: np.ndarray) -> np.ndarray:
    """Static trajectory (T, D) from per-frame means and variances (T, 3D) in [static | Δ | Δ²] layout."""
    means = np.asarray(means, dtype=float)
    variances = np.asarray(variances, dtype=float)
    if means.ndim != 2 or means.shape != variances.shape or means.shape[1] % 3:
        raise MrhmmError(f"mlpg needs means and variances of one shape (T, 3D); got {means.shape} and {variances.shape}")
    if np.any(~np.isfinite(variances)) or np.any(variances <= 0):
        raise MrhmmError("mlpg needs finite, positive variances")
    T, D3 = means.shape
    D = D3 // 3
    prec = 1.0 / variances
    if T > 1:
        prec[[0, -1], D:] = 0.0  # the boundary rule: Δ and Δ² windows reach outside [0, T) at the ends
    else:
        prec[:, D:] = 0.0
    upper = np.zeros((3, T + 2, D))  # upper[b, q + 1] = P[q, q + b]
    rhs = np.zeros((T + 2, D))
    for w, coef in enumerate(WINDOWS):
        p = prec[:, w * D : (w + 1) * D]
        pm = p * means[:, w * D : (w + 1) * D]
        for k in (-1, 0, 1):
            ck = coef[k + 1]
            if ck == 0.0:
                continue
            rhs[1 + k : T + 1 + k] += ck * pm
            for b in range(0, 2 - k):
                cl = coef[k + b + 1]
                if cl != 0.0:
                    upper[b, 1 + k : T + 1 + k] += ck * cl * p
    ab = np.zeros((3, D, T))
    for b in range(3):
        ab[2 - b, :, b:] = upper[b, 1 : T + 1 - b].T
    c = solveh_banded(ab.reshape(3, D * T), rhs[1 : T + 1].T.reshape(D * T), check_finite=False)
    return c.reshape(D, T).T

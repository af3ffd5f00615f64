"""State durations for generation: Gaussian per state, mean regressed on ξ, HTS rule for a requested length."""

from __future__ import annotations

import numpy as np

from ..errors import MrhmmError


def round_to_total(d: np.ndarray, total: int) -> np.ndarray:
    """Integers ≥ 1 that sum to ``total`` and stay as close to ``d`` as possible (largest remainder)."""
    n = len(d)
    if total < n:
        raise MrhmmError(f"{total} frame{'' if total == 1 else 's'} cannot hold {n} states (at least one frame each)")
    d = np.maximum(np.asarray(d, dtype=float), 1.0)
    d = d * total / d.sum()
    out = np.maximum(np.floor(d).astype(int), 1)
    while out.sum() < total:
        out[np.argmax(d - out)] += 1
    while out.sum() > total:
        out[np.argmax(np.where(out > 1, out - d, -np.inf))] -= 1
    return out


def state_durations(mean: np.ndarray, var: np.ndarray, frames: int | None = None) -> np.ndarray:
    """Frames per state from duration means and variances (K,).

    Without ``frames``: the rounded means (at least 1). With ``frames`` = T, the HTS rule
    d_i = m_i + ρ σ_i², ρ = (T − Σ m_i) / Σ σ_i², rounded so that the total is exactly T.
    """
    mean = np.maximum(np.asarray(mean, dtype=float), 1.0)
    if frames is None:
        return np.maximum(np.round(mean).astype(int), 1)
    if frames < 1:
        raise MrhmmError(f"`frames` must be positive, got {frames}")
    var = np.asarray(var, dtype=float)
    rho = (frames - mean.sum()) / var.sum()
    return round_to_total(mean + rho * var, int(frames))

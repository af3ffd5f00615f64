"""Regression bases ξ(v) for μ_i(v) = H_i ξ(v), and the ridge penalty of each basis (DESIGN.md §1, issue #14).

With z = (v − mean) / scale the standardised factors (m,):
* ``linear``    ξ = [1, z]                                  (the paper), k = 1 + m;
* ``quadratic`` ξ = [1, z, z_i z_j (i ≤ j)]                   k = 1 + m + m(m+1)/2;
* ``rbf``       ξ = [1, z, φ(z, c_1), …, φ(z, c_M)],           φ(z, c) = exp(−|z − c|² / (2 w²)), k = 1 + m + M,
  centres c_j the training takes' standardised factors, width w = ``width_factor`` × their median pairwise distance;
* ``none``      ξ = [1] (the plain HMM).

The M-step minimises Σ_t γ_t |o_t − H ξ|²_U⁻¹ + G · tr(H P Hᵀ) with the penalty P of :meth:`Basis.penalty`: λ on the
linear terms, λ_nl on the quadratic terms, and for ``rbf`` λ_nl·K on the radial block (K_jl = φ(c_j, c_l)). That makes
the radial part a kernel ridge regression — the RKHS norm wᵀKw of f = Σ_j w_j φ(·, c_j) — and kernel ridge regression
is the posterior mean of a Gaussian process: with one frame per take, λ = 0 on the linear terms and centres on the
takes, μ(v) is exactly the GP mean with kernel φ, noise variance λ_nl and a linear mean function with a flat prior
(tests/test_regression.py checks this against the GP formula). λ on the linear terms shrinks that mean function less
than λ_nl shrinks the radial part, which is what the leave-one-take-out search usually prefers.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ModelError

KINDS = ("linear", "quadratic", "rbf")


@dataclass(frozen=True, eq=False)
class Basis:
    """A regression basis: kind ('linear', 'quadratic', 'rbf' or 'none'), for ``rbf`` its centres (M, m) in
    standardised factor units and the kernel width w (standardised units)."""

    kind: str = "linear"
    centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    width: float = 1.0

    def __post_init__(self):
        if self.kind not in KINDS + ("none",):
            raise ModelError(f"unknown basis {self.kind!r}; expected one of {', '.join(KINDS)}")

    @classmethod
    def fit(cls, kind: str, z: np.ndarray, width_factor: float = 1.0) -> Basis:
        """The basis of ``kind`` for standardised training factors z (N, m): rbf centres on every take."""
        if kind != "rbf":
            return cls(kind)
        c = np.asarray(z, dtype=float)
        d = np.sqrt(((c[:, None] - c[None]) ** 2).sum(-1))[np.triu_indices(len(c), 1)]
        med = float(np.median(d)) if d.size else 1.0
        return cls("rbf", c.copy(), width_factor * (med if med > 1e-12 else 1.0))

    def n_linear(self, m: int) -> int:
        """Columns of the paper's part [1, z]: 1 + m (1 for 'none')."""
        return 1 if self.kind == "none" else 1 + m

    def features(self, z: np.ndarray) -> np.ndarray:
        """ξ (..., k) for standardised factors z (..., m)."""
        z = np.asarray(z, dtype=float)
        ones = np.ones(z.shape[:-1] + (1,))
        if self.kind == "none":
            return ones
        parts = [ones, z]
        if self.kind == "quadratic":
            i, j = np.triu_indices(z.shape[-1])
            parts.append(z[..., i] * z[..., j])
        elif self.kind == "rbf":
            d2 = ((z[..., None, :] - self.centres) ** 2).sum(-1)
            parts.append(np.exp(-0.5 * d2 / self.width**2))
        return np.concatenate(parts, axis=-1)

    def penalty(self, m: int, ridge: float, ridge_nonlinear: float | None = None, jitter: float = 1e-4) -> np.ndarray:
        """The penalty P (k, k): 0 on the bias, ``ridge`` on z, ``ridge_nonlinear`` (default ``ridge``) on the rest
        (times K + jitter·I, the centres' kernel matrix, for 'rbf': K of a wide kernel is nearly singular, and the
        small ridge on the radial weights keeps the solve well conditioned)."""
        nl = ridge if ridge_nonlinear is None else ridge_nonlinear
        lin = self.n_linear(m)
        k = lin + (m * (m + 1) // 2 if self.kind == "quadratic" else len(self.centres) if self.kind == "rbf" else 0)
        P = np.zeros((k, k))
        idx = np.arange(1, lin)
        P[idx, idx] = ridge
        if self.kind == "quadratic":
            idx = np.arange(lin, k)
            P[idx, idx] = nl
        elif self.kind == "rbf":
            P[lin:, lin:] = nl * self.kernel_matrix(jitter)
        return P

    def kernel_matrix(self, jitter: float = 0.0) -> np.ndarray:
        """K (M, M) = φ(c_j, c_l), plus ``jitter`` on the diagonal."""
        return self.features(self.centres)[:, -len(self.centres):] + jitter * np.eye(len(self.centres))

    def to_meta(self) -> dict:
        return {"kind": self.kind, "width": self.width, "centres": self.centres.tolist()}

    @classmethod
    def from_meta(cls, meta: dict | None, regression: bool) -> Basis:
        """The basis from the model file's metadata; files without one (before issue #14) are linear."""
        if not meta:
            return cls("linear" if regression else "none")
        c = np.array(meta.get("centres", []), dtype=float)
        return cls(str(meta["kind"]), c.reshape(len(c), -1) if c.size else np.zeros((0, 0)), float(meta.get("width", 1.0)))

"""Regression bases ξ(v) for μ_i(v) = H_i ξ(v), and the ridge penalty of each basis (DESIGN.md §1, issue #14).

With z = (v − mean) / scale the standardised factors (m,):
* ``linear``    ξ = [1, z]                                  (the paper), k = 1 + m;
* ``quadratic`` ξ = [1, z, z_i z_j (i ≤ j)]                   k = 1 + m + m(m+1)/2;
* ``rbf``       ξ = [1, z, φ(z, c_1), …, φ(z, c_M)],   φ(z, c) = exp(−½ Σ_d (z_d − c_d)² / w_d²), k = 1 + m + M,
  centres c_j the training takes' standardised factors (at most MAX_CENTRES of them, evenly spaced), widths w (m,)
  = ``width_factor`` × the length scales that maximise a GP's marginal likelihood of the takes (``lengthscales``:
  one per factor, so a factor the motion does not depend on gets a long one), or without those targets one width
  for all, ``width_factor`` × the centres' median pairwise distance (model files of mrhmm ≤ 0.1 store that);
* ``none``      ξ = [1] (the plain HMM).

The M-step minimises Σ_t γ_t |o_t − H ξ|²_U⁻¹ + G · tr(H P Hᵀ) with the penalty P of :meth:`Basis.penalty`: λ on the
linear terms, λ_nl on the quadratic terms, and for ``rbf`` λ_nl·K on the radial block (K_jl = φ(c_j, c_l)). That makes
the radial part a kernel ridge regression — the RKHS norm wᵀKw of f = Σ_j w_j φ(·, c_j) — and kernel ridge regression
is the posterior mean of a Gaussian process: with one frame per take, λ = 0 on the linear terms and centres on the
takes, μ(v) is exactly the GP mean with kernel φ, noise variance λ_nl and a linear mean function with a flat prior
(tests/test_regression.py checks this against the GP formula). λ on the linear terms shrinks that mean function less
than λ_nl shrinks the radial part, which is what the leave-one-take-out search usually prefers. The marginal
likelihood that sets the widths also gives λ_nl (``ridge_ml`` = σ²/(s² N), ``lengthscales``); a given
``ridge_nonlinear`` overrides it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import ModelError
from .lengthscales import LengthScales

KINDS = ("linear", "quadratic", "rbf")
#: radial centres at most (evenly spaced takes): the E-step's sums grow with k (B) and k² (A) for every segment, and
#: a few dozen takes cover the factors' range
MAX_CENTRES = 64


@dataclass(frozen=True, eq=False)
class Basis:
    """A regression basis: kind ('linear', 'quadratic', 'rbf' or 'none'), for ``rbf`` its centres (M, m) in
    standardised factor units, the kernel widths (standardised units: one per factor (m,), or one for all, a float)
    and the nonlinear ridge the widths' marginal likelihood gives (None: widths not set that way)."""

    kind: str = "linear"
    centres: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    width: float | np.ndarray = 1.0
    ridge_ml: float | None = None
    transform: np.ndarray | None = None  # (M, M'): radial features k(z) V Λ^-½ (``whitened``); None: k(z) itself

    def __post_init__(self):
        if self.kind not in KINDS + ("none",):
            raise ModelError(f"unknown basis {self.kind!r}; expected one of {', '.join(KINDS)}")

    @classmethod
    def fit(cls, kind: str, z: np.ndarray, width_factor: float = 1.0, scales: LengthScales | None = None) -> Basis:
        """The basis of ``kind`` for standardised training factors z (N, m): rbf centres on the takes (every take up
        to MAX_CENTRES); with ``scales`` (``lengthscales.fit_lengthscales`` of these takes) one width per factor and
        ``ridge_ml`` = σ²/(s² N), without (or None: nothing to fit) one width, the centres' median distance."""
        if kind != "rbf":
            return cls(kind)
        z = np.asarray(z, dtype=float)
        c = z[np.unique(np.round(np.linspace(0, len(z) - 1, MAX_CENTRES)).astype(int))] if len(z) > MAX_CENTRES else z.copy()
        if scales is not None:
            return cls("rbf", c, width_factor * scales.lengths, scales.noise_ratio / len(z)).whitened()
        d = np.sqrt(((c[:, None] - c[None]) ** 2).sum(-1))[np.triu_indices(len(c), 1)]
        med = float(np.median(d)) if d.size else 1.0
        return cls("rbf", c, width_factor * (med if med > 1e-12 else 1.0)).whitened()

    def whitened(self, floor: float = 1e-10) -> Basis:
        """The same regression in better-conditioned coordinates. With K = V Λ Vᵀ the centres' kernel matrix, the
        radial features k(z) (M,) become u(z) = Λ^-½ Vᵀ k(z) (directions with Λ below ``floor`` × its largest
        dropped), so f = wᵀ k(z) = aᵀ u(z) with a = Λ^½ Vᵀ w and the RKHS penalty wᵀ K w = |a|²: the M-step's
        penalty block is λ_nl I instead of λ_nl K. The fitted means are the same; the Gram matrix of u over the
        centres is Λ itself, so its condition is that of the data, not 1e7 (k's columns are nearly collinear with
        the bias), and the statistics' rounding stays rounding in H."""
        lam, V = np.linalg.eigh(self.kernel_matrix())
        keep = lam > floor * lam[-1]
        return replace(self, transform=V[:, keep] / np.sqrt(lam[keep]))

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
            k = self.kernel(z)
            parts.append(k if self.transform is None else k @ self.transform)
        return np.concatenate(parts, axis=-1)

    def kernel(self, z: np.ndarray) -> np.ndarray:
        """k(z) (..., M) = φ(z, c_j) for standardised factors z (..., m)."""
        d2 = (((np.asarray(z, dtype=float)[..., None, :] - self.centres) / self.width) ** 2).sum(-1)
        return np.exp(-0.5 * d2)

    @property
    def n_radial(self) -> int:
        """Radial columns of ξ: M, or M' once whitened."""
        return len(self.centres) if self.transform is None else self.transform.shape[1]

    def penalty(self, m: int, ridge: float, ridge_nonlinear: float | None = None, jitter: float = 1e-4) -> np.ndarray:
        """The penalty P (k, k): 0 on the bias, ``ridge`` on z, ``ridge_nonlinear`` (default ``ridge``) on the rest
        (for 'rbf', times K + jitter·I, the centres' kernel matrix, or I once ``whitened``: K of a wide kernel is nearly
        singular, and the small ridge on the radial weights keeps the solve well conditioned). Training passes the
        radial basis' ``ridge_ml`` as ``ridge_nonlinear`` (``select.nonlinear_ridge``)."""
        nl = ridge if ridge_nonlinear is None else ridge_nonlinear
        lin = self.n_linear(m)
        k = lin + (m * (m + 1) // 2 if self.kind == "quadratic" else self.n_radial if self.kind == "rbf" else 0)
        P = np.zeros((k, k))
        idx = np.arange(1, lin)
        P[idx, idx] = ridge
        if self.kind == "quadratic":
            idx = np.arange(lin, k)
            P[idx, idx] = nl
        elif self.kind == "rbf":
            P[lin:, lin:] = nl * (self.kernel_matrix(jitter) if self.transform is None else np.eye(self.n_radial))
        return P

    def kernel_matrix(self, jitter: float = 0.0) -> np.ndarray:
        """K (M, M) = φ(c_j, c_l), plus ``jitter`` on the diagonal."""
        return self.kernel(self.centres) + jitter * np.eye(len(self.centres))

    def to_meta(self) -> dict:
        w = np.asarray(self.width, dtype=float)
        return {"kind": self.kind, "width": w.tolist() if w.ndim else float(w), "centres": self.centres.tolist(),
                **({"ridge_ml": self.ridge_ml} if self.ridge_ml is not None else {}),
                **({"transform": self.transform.tolist()} if self.transform is not None else {})}

    @classmethod
    def from_meta(cls, meta: dict | None, regression: bool) -> Basis:
        """The basis from the model file's metadata; files without one (before issue #14) are linear."""
        if not meta:
            return cls("linear" if regression else "none")
        c = np.array(meta.get("centres", []), dtype=float)
        w = np.asarray(meta.get("width", 1.0), dtype=float)
        ml, T = meta.get("ridge_ml"), meta.get("transform")
        T = None if T is None else np.array(T, dtype=float).reshape(len(c), -1)
        return cls(str(meta["kind"]), c.reshape(len(c), -1) if c.size else np.zeros((0, 0)), w if w.ndim else float(w),
                   None if ml is None else float(ml), T)

    def describe_width(self, names) -> str:
        """The widths as ``mrhmm info`` prints them: per factor, or the one width."""
        w = np.asarray(self.width, dtype=float)
        if not w.ndim:
            return f"width {float(w):.3g}"
        return "widths " + ", ".join(f"{n} {x:.3g}" for n, x in zip(names, w))

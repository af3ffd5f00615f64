"""Per-factor length scales of the radial basis by Gaussian-process marginal likelihood (automatic relevance
determination; issue #14).

A radial basis with one width for every factor treats a factor that does not move the motion (in the catch: the
ball's velocity, given where it is caught) like one that does, so its features blur over the factors that matter.
Kernel ridge regression on the radial features is a GP mean (``basis``), so the GP's own way of setting its
kernel applies: maximise the marginal likelihood over one length scale ℓ_d per factor, a signal variance s² and a
noise variance σ² (Rasmussen & Williams 2006, §5.4), on what the basis will be asked to fit.

The targets are the training takes time-normalised at their label boundaries: every primitive's joint positions
(forward kinematics, what the evaluation scores) resampled to its median length (``normalised_takes``), Y (N, P),
centred. Their principal-component scores R (r ≤ N − 1 columns, scaled to unit variance) share one kernel,

    K = s² Φ + σ² I,   Φ_ij = exp(−½ Σ_d (z_id − z_jd)² / ℓ_d²),
    −log p(R | θ) = ½ tr(Rᵀ K⁻¹ R) + r Σ_i log L_ii + ½ N r log 2π     (K = L Lᵀ),

minimised over θ = log(ℓ_1 … ℓ_m, s², σ²) by L-BFGS-B with the analytic gradient
    ∂/∂θ_j = ½ tr((r K⁻¹ − α αᵀ) ∂K/∂θ_j),  α = K⁻¹ R,
    ∂K/∂log ℓ_d = s² Φ ∘ (z_id − z_jd)² / ℓ_d²,  ∂K/∂log s² = s² Φ,  ∂K/∂log σ² = σ² I,
within the bounds the evaluation's GP baseline uses (ℓ in [1e-2, 1e3], s² in [1e-3, 1e8], σ² in [1e-8, 1e6]; tests hold the
optimum against scikit-learn's GaussianProcessRegressor). We do not call scikit-learn here: it is not a core
dependency, and this objective (many outputs sharing one kernel) is twenty lines.

The GP has a constant mean (the targets' sample mean, removed first, as scikit-learn's ``normalize_y``), not the
basis' linear one: removing the part linear in the factors first leaves a
14-take corpus 7 degrees of freedom, and its marginal likelihood then peaks at near-white-noise kernels (a length
scale at 0.1 on one factor and at the 1e3 bound on the others; measured on three simulated corpora), whereas the
constant-mean optimum ranks the factors as the catch does (where the ball is caught matters, its velocity little).

The GP mean with kernel s² Φ and noise σ² is kernel ridge regression with kernel Φ and ridge σ²/s²; the M-step's
penalty is scaled by the state's occupancy Σ_n G_n ≈ N g (N takes of about g frames each), so the nonlinear ridge
that gives the same mean is λ_nl = σ² / (s² N).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from .._blas import one_blas_thread

#: hyperparameter bounds (as eval.baselines' GP regression): length scales, signal variance, noise variance
BOUNDS = ((1e-2, 1e3), (1e-3, 1e8), (1e-8, 1e6))
#: the noise-to-signal ratio σ²/s² at least: with 4–5 takes the optimum runs to the noise bound (1e-8) and the radial
#: part would interpolate every take, capture noise included
MIN_NOISE_RATIO = 1e-3
#: at most this many takes enter the marginal likelihood (evenly spaced): its cost is O(N³) and the length scales of a
#: few hundred takes are as good as those of ten thousand
MAX_TAKES = 256


@dataclass(frozen=True)
class LengthScales:
    """The marginal-likelihood optimum: length scales (m,) in standardised factor units, s² and σ² (of the
    unit-variance scores), and the negative log marginal likelihood there."""

    lengths: np.ndarray
    signal: float
    noise: float
    nll: float

    @property
    def noise_ratio(self) -> float:
        """σ² / s², at least MIN_NOISE_RATIO: the kernel-ridge ridge of the GP mean."""
        return max(self.noise / self.signal, MIN_NOISE_RATIO)


def resample(x: np.ndarray, n: int) -> np.ndarray:
    """Linear time-normalisation of (L, …) to (n, …): sample i at u_i = i / (n − 1) of [0, 1], the L frames at
    s_j = j / (L − 1), and with s_j ≤ u_i < s_{j+1}

        y_i = (x_{j+1} − x_j) / (s_{j+1} − s_j) · (u_i − s_j) + x_j,   y_i = x_j where u_i = s_j,

    ``np.interp``'s arithmetic to the bit for finite float64 values (tests; np.interp's fallbacks for infinities are
    not copied, and the targets are finite), for every column at once: a column at a time was 1.1 s of the basis
    targets of 256 takes, four fifths of it."""
    if len(x) == 1:
        return np.repeat(x, n, axis=0)
    flat = x.reshape(len(x), -1)
    src, dst = np.linspace(0.0, 1.0, len(x)), np.linspace(0.0, 1.0, n)
    j = np.clip(np.searchsorted(src, dst, side="right") - 1, 0, len(x) - 2)
    slope = (flat[j + 1] - flat[j]) / (src[j + 1] - src[j])[:, None]
    out = slope * (dst - src[j])[:, None] + flat[j]
    on = dst == src[j]  # on a frame (u_0 = 0 among them): its value, not the line's rounding of it
    out[on] = flat[j[on]]
    out[dst >= src[-1]] = flat[-1]
    return out.reshape((n,) + x.shape[1:])


def normalised_takes(sequences: list[tuple[str, ...]], segments: list[list[tuple[int, int]]], motion_of,
                     max_takes: int = MAX_TAKES) -> tuple[np.ndarray, np.ndarray]:
    """The takes of the most common primitive sequence (at most ``max_takes``, evenly spaced), each primitive's frames
    [start, end) of ``motion_of(n)`` (T, …) resampled to that primitive's median length: their indices (N,) and
    Y (N, P) flattened."""
    seqs = [tuple(s) for s in sequences]
    labelled = [s for s in seqs if s]
    if not labelled:
        return np.zeros(0, dtype=int), np.zeros((0, 0))
    common = max(set(labelled), key=lambda s: (labelled.count(s), s))
    idx = np.array([n for n, s in enumerate(seqs) if s == common], dtype=int)
    if len(idx) > max_takes:
        idx = idx[np.round(np.linspace(0, len(idx) - 1, max_takes)).astype(int)]
    lengths = np.array([[b - a for a, b in segments[n]] for n in idx])
    samples = [max(2, round(float(v))) for v in np.median(lengths, axis=0)]
    rows = []
    for n in idx:
        x = np.asarray(motion_of(int(n)))
        rows.append(np.concatenate([resample(x[a:b], k).ravel() for (a, b), k in zip(segments[n], samples)]))
    return idx, np.stack(rows)


def _nll(theta: np.ndarray, D2: np.ndarray, R: np.ndarray) -> tuple[float, np.ndarray]:
    """Negative log marginal likelihood and its gradient (module docstring) at θ = log(ℓ (m,), s², σ²)."""
    m = D2.shape[0]
    ell2 = np.exp(2 * theta[:m])
    s2, n2 = np.exp(theta[m]), np.exp(theta[m + 1])
    N, r = R.shape
    Kf = s2 * np.exp(-0.5 * np.tensordot(1.0 / ell2, D2, axes=1))
    K = Kf + n2 * np.eye(N)
    try:
        c = cho_factor(K, lower=True)
    except np.linalg.LinAlgError:
        return 1e25, np.zeros_like(theta)
    alpha = cho_solve(c, R)
    nll = 0.5 * float(np.sum(R * alpha)) + r * float(np.log(np.diag(c[0])).sum()) + 0.5 * N * r * np.log(2 * np.pi)
    W = r * cho_solve(c, np.eye(N)) - alpha @ alpha.T  # ∂nll/∂θ_j = ½ tr(W ∂K/∂θ_j)
    WK = W * Kf
    grad = np.empty_like(theta)
    grad[:m] = 0.5 * np.tensordot(D2, WK, axes=([1, 2], [0, 1])) / ell2
    grad[m] = 0.5 * WK.sum()
    grad[m + 1] = 0.5 * n2 * np.trace(W)
    return nll, grad


def fit_lengthscales(z: np.ndarray, Y: np.ndarray, start: LengthScales | None = None) -> LengthScales | None:
    """The marginal-likelihood length scales for standardised factors z (N, m) and targets Y (N, P) (module
    docstring); None when there is nothing to fit: fewer than 3 takes, no factors, or takes all alike. ``start``: an
    optimum of nearly the same data (all takes, for a fold that leaves one out) to start from instead of the two
    default starts — a few iterations instead of a few dozen."""
    z, Y = np.asarray(z, dtype=float), np.asarray(Y, dtype=float).reshape(len(z), -1)
    N, m = z.shape
    if N < 3 or m == 0:
        return None
    R = Y - Y.mean(axis=0)
    # the principal-component scores from the N × N Gram matrix (P is thousands: one product instead of an SVD)
    ev, U = np.linalg.eigh(R @ R.T)
    ev, U = ev[::-1], U[:, ::-1]
    if not ev.size or ev[0] <= (1e-12 * max(float(np.abs(Y).max()), 1e-300)) ** 2 * R.shape[1]:  # the takes are all alike
        return None
    keep = ev > 1e-18 * ev[0]  # singular values above 1e-9 of the largest
    scores = U[:, keep] * np.sqrt(ev[keep])
    scores = scores / scores.std()
    D2 = (z.T[:, :, None] - z.T[:, None, :]) ** 2  # (m, N, N)
    # a factor that does not vary has no gradient: its length scale is held at the upper bound (irrelevant)
    flat = np.ptp(z, axis=0) <= 1e-12
    bounds = [(np.log(BOUNDS[0][1]),) * 2 if f else tuple(np.log(BOUNDS[0])) for f in flat] + \
        [tuple(np.log(BOUNDS[1])), tuple(np.log(BOUNDS[2]))]
    d = np.sqrt(D2.sum(axis=0))[np.triu_indices(N, 1)]
    best = None
    starts = [np.concatenate([np.full(m, np.log(ell)), [0.0, np.log(1e-2)]])  # scikit-learn's (ℓ = 1), the takes' spacing
              for ell in (1.0, float(np.median(d)))] if start is None else \
        [np.concatenate([np.log(start.lengths), [np.log(start.signal), np.log(start.noise)]])]
    with one_blas_thread():  # N ≤ MAX_TAKES: two BLAS threads made each evaluation 10× slower (mrhmm._blas)
        for x0 in starts:
            res = minimize(_nll, np.clip(x0, *np.array(bounds).T), args=(D2, scores), jac=True, method="L-BFGS-B", bounds=bounds)
            if best is None or res.fun < best.fun:
                best = res
    th = best.x
    return LengthScales(np.exp(th[:m]), float(np.exp(th[m])), float(np.exp(th[m + 1])), float(best.fun))

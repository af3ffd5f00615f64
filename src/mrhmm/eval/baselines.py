"""Example-based baselines, each time-warped primitive by primitive: the nearest training take, the k-NN blend, and
the methods practitioners use for parametric motion — RBF interpolation (scipy), contextual ProMP (movement_primitives)
and GP regression (scikit-learn) of time-normalised takes.

Each takes the training takes' static features (the model's representation), warps every primitive of a
take linearly to the target's primitive lengths, and (for the blend) averages the k nearest takes with
inverse-distance weights in standardised factor space.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import MrhmmError
from ..io.corpus import Take
from ..model.lengthscales import resample  # the linear time-normalisation the basis' targets use too
from ..model.model import Model
from ..motion.motion import Motion


def warped_take(model: Model, take: Take, sequence: tuple[str, ...], lengths: list[int]) -> np.ndarray:
    """A training take's static features (T, D), primitive by primitive warped to ``lengths``."""
    static = model.representation.encode(take.motion)
    pieces, used = [], {}
    for name, n in zip(sequence, lengths):
        k = used.get(name, 0)
        segs = [s for s in take.segments if s.name == name]
        if not segs:
            raise MrhmmError(f"take {take.name!r} has no {name!r} primitive to warp")
        s = segs[min(k, len(segs) - 1)]
        used[name] = k + 1
        pieces.append(resample(static[s.start : s.end], n))
    return np.concatenate(pieces)


def nearest_takes(train_takes: list[Take], factors: np.ndarray, k: int) -> tuple[list[Take], np.ndarray]:
    """The k training takes nearest in standardised factors, and their distances."""
    f = np.array([t.factors for t in train_takes])
    scale = np.where(f.std(axis=0) > 1e-12, f.std(axis=0), 1.0)
    d = np.linalg.norm((f - factors) / scale, axis=1)
    order = np.argsort(d)[:k]
    return [train_takes[i] for i in order], d[order]


def knn_blend(model: Model, train_takes: list[Take], factors: np.ndarray, sequence: tuple[str, ...], lengths: list[int],
              k: int) -> Motion:
    """Nearest take (k = 1) or the inverse-distance blend of the k nearest, time-warped to ``lengths``: among the takes
    in ``sequence`` (as the regressors are; a take whose labels leave a primitive out has nothing to warp there), or,
    if none is, those that have each of its primitives."""
    usable = [t for t in train_takes if t.sequence == sequence] or [t for t in train_takes if set(sequence) <= set(t.sequence)]
    if not usable:
        raise MrhmmError(f"no training take has every primitive of {' '.join(sequence)} to blend")
    takes, d = nearest_takes(usable, factors, min(k, len(usable)))
    w = 1.0 / (d + 1e-6)
    w /= w.sum()
    static = sum(wi * warped_take(model, t, sequence, lengths) for wi, t in zip(w, takes))
    return model.representation.decode(static, model.frame_time, "baseline")


# ----------------------------------------------------------------------------------------------------------------
# The practitioners' methods: regression over time-normalised takes (RBF interpolation, contextual ProMP, GP).
#
# Each training take's primitives are resampled, label boundary to label boundary, to a fixed number of samples per
# sequence position (the median length of that primitive there), so that the takes line up; a method regresses the
# stacked samples Y (N, L·D) on the standardised factors z (N, m); a prediction is warped back, primitive by
# primitive, to the lengths asked for (the reference's, as mrhmm is given them) and decoded like the model's output.
# Each method's one setting is chosen by leave-one-take-out joint-position error on the training takes alone.


@dataclass(frozen=True, eq=False)
class Normalised:
    """Takes time-normalised at their label boundaries: ``samples`` per sequence position, Y (N, L, D) static features
    (L = Σ samples), z (N, m) standardised factors with their mean and scale, the takes' positions (for scoring)."""

    model: Model
    sequence: tuple[str, ...]
    samples: list[int]
    Y: np.ndarray
    z: np.ndarray
    mean: np.ndarray
    scale: np.ndarray
    takes: list[Take]

    @classmethod
    def of(cls, model: Model, takes: list[Take], sequence: tuple[str, ...]) -> Normalised:
        lengths = []
        for t in takes:
            if t.sequence != sequence:
                raise MrhmmError(f"take {t.name!r} has the sequence {' '.join(t.sequence)}, not {' '.join(sequence)}")
            lengths.append([s.length for s in t.segments])
        samples = [max(2, round(float(x))) for x in np.median(lengths, axis=0)]
        Y = np.stack([warped_take(model, t, sequence, samples) for t in takes])
        f = np.array([t.factors for t in takes])
        mean, scale = f.mean(axis=0), np.where(f.std(axis=0) > 1e-12, f.std(axis=0), 1.0)
        return cls(model, sequence, samples, Y, (f - mean) / scale, mean, scale, list(takes))

    def standardise(self, factors: np.ndarray) -> np.ndarray:
        return (np.asarray(factors, dtype=float) - self.mean) / self.scale

    def subset(self, keep: np.ndarray) -> Normalised:
        """The same normalisation (samples, standardisation) restricted to the takes ``keep`` (for leave-one-out)."""
        return Normalised(self.model, self.sequence, self.samples, self.Y[keep], self.z[keep], self.mean, self.scale,
                          [t for t, k in zip(self.takes, keep) if k])

    def motion(self, y: np.ndarray, lengths: list[int]) -> Motion:
        """A normalised trajectory (L, D) warped primitive by primitive to ``lengths`` and decoded."""
        edges = np.concatenate([[0], np.cumsum(self.samples)])
        static = np.concatenate([resample(y[a:b], int(n)) for a, b, n in zip(edges[:-1], edges[1:], lengths)])
        return self.model.representation.decode(static, self.model.frame_time, "baseline")


def require_eval_extra() -> None:
    """A clear error where the evaluation extra (movement_primitives, scikit-learn) is not installed."""
    import importlib.util

    missing = [pkg for mod, pkg in (("movement_primitives", "movement-primitives"), ("sklearn", "scikit-learn"))
               if importlib.util.find_spec(mod) is None]
    if missing:
        raise MrhmmError(f"the baselines need {' and '.join(missing)}: pip install 'mrhmm[eval]'")


def _flat(Y: np.ndarray, setting) -> np.ndarray:
    return Y.reshape(len(Y), -1)


def _unflat(f: np.ndarray, setting, L: int, D: int) -> np.ndarray:
    return f.reshape(L, D)


@dataclass(frozen=True)
class Regressor:
    """One practitioners' method: the settings tried; ``features(Y (N, L, D), setting)`` -> F (N, q), per take and so
    computed once for all leave-one-out folds; ``fit(z, F, setting)`` -> a predictor z -> F̂ (q,);
    ``trajectory(F̂, setting, L, D)`` -> (L, D)."""

    settings: tuple
    fit: Callable
    features: Callable = _flat
    trajectory: Callable = _unflat


def _rbf_fit(z: np.ndarray, F: np.ndarray, kernel: str) -> Callable[[np.ndarray], np.ndarray]:
    """RBF interpolation (Rose et al. 1998, "Verbs and Adverbs"): scipy's RBFInterpolator with a degree-1 polynomial
    (a constant where there are fewer than m + 2 takes: then only the linear kernel is defined), no smoothing, so it
    passes through every training take."""
    from scipy.interpolate import RBFInterpolator

    span = _span(z)
    z = span(z)
    if not z.shape[1]:  # every take at the same factors: nothing to interpolate between
        mean = F.mean(axis=0)
        return lambda q: mean
    degree = 1 if len(z) >= z.shape[1] + 2 else 0
    if degree == 0 and kernel != "linear":
        raise ValueError(f"the {kernel} kernel needs a degree-1 polynomial: at least {z.shape[1] + 2} takes")
    f = RBFInterpolator(z, F, kernel=kernel, degree=degree)
    return lambda q: f(np.atleast_2d(span(q)))[0]


def _span(z: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Coordinates of the factors' affine span over the takes z (N, m): the identity where the centred z has full
    column rank (every corpus measured), else the orthonormal coordinates (q − z̄) V_r of the r directions its
    singular values above 10⁻¹⁰ of the largest give (distances within the span kept, so the interpolation is the
    same there). A factor constant over the takes, or two that move together, made RBFInterpolator's degree-1
    polynomial singular ("the matrix of monomials … does not have full column rank"), which stopped `evaluate`."""
    mean = z.mean(axis=0)
    sv, vt = np.linalg.svd(z - mean, full_matrices=False)[1:]
    rank = int(np.sum(sv > 1e-10 * sv.max())) if sv.size and sv.max() > 0 else 0
    if rank == z.shape[1]:
        return lambda q: q
    basis = vt[:rank].T
    return lambda q: (np.asarray(q) - mean) @ basis


def _phase(L: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, L)


def _promp_weights(Y: np.ndarray, n_weights: int) -> np.ndarray:
    """movement_primitives' ProMP weights (n_weights Gaussian bases over the normalised phase) of every channel of
    every take: (N, D · n_weights), channel by channel."""
    from movement_primitives.promp import ProMP

    one = ProMP(n_dims=1, n_weights_per_dim=n_weights)
    T = _phase(Y.shape[1])
    return np.stack([np.concatenate([one.weights(T, y[:, [d]]) for d in range(y.shape[1])]) for y in Y])


def _promp_fit(z: np.ndarray, W: np.ndarray, n_weights: int) -> Callable[[np.ndarray], np.ndarray]:
    """Contextual ProMP: the joint Gaussian of [z, w] over the takes conditioned on the factors,
    E[w | z] = μ_w + Σ_wz (Σ_zz + 1e-6 I)⁻¹ (z − μ_z) (movement_primitives has no contextual variant)."""
    mu_z, mu_w = z.mean(axis=0), W.mean(axis=0)
    Sz = np.atleast_2d(np.cov(z, rowvar=False)) + 1e-6 * np.eye(z.shape[1])
    gain = ((W - mu_w).T @ (z - mu_z) / (len(z) - 1)) @ np.linalg.inv(Sz)
    return lambda q: mu_w + gain @ (np.asarray(q) - mu_z)


def _promp_trajectory(w: np.ndarray, n_weights: int, L: int, D: int) -> np.ndarray:
    from movement_primitives.promp import ProMP

    one = ProMP(n_dims=1, n_weights_per_dim=n_weights)
    T = _phase(L)
    return np.concatenate([one.trajectory_from_weights(T, wd) for wd in w.reshape(D, n_weights)], axis=1)


def _gp_fit(z: np.ndarray, F: np.ndarray, kernel: str) -> Callable[[np.ndarray], np.ndarray]:
    """GP regression (scikit-learn) of the takes' principal-component scores on the factors: kernel ``rbf`` (squared
    exponential, one length scale per factor) or ``matern`` (ν = 5/2), each times a constant plus a white-noise term,
    hyperparameters by maximum marginal likelihood; all N − 1 components of the centred takes are kept."""
    from sklearn.exceptions import ConvergenceWarning
    from sklearn.gaussian_process import GaussianProcessRegressor
    from sklearn.gaussian_process.kernels import RBF, ConstantKernel, Matern, WhiteKernel

    m = z.shape[1]
    mean = F.mean(axis=0)
    _, sv, Vt = np.linalg.svd(F - mean, full_matrices=False)
    Vt = Vt[sv > 1e-9 * sv[0]] if sv.size and sv[0] > 0 else Vt[:0]
    scores = (F - mean) @ Vt.T
    if not len(Vt):  # the takes are all alike: nothing varies to regress
        return lambda q: mean.copy()
    base = RBF(np.ones(m), (1e-2, 1e3)) if kernel == "rbf" else Matern(np.ones(m), (1e-2, 1e3), nu=2.5)
    k = ConstantKernel(1.0, (1e-3, 1e8)) * base + WhiteKernel(1e-2, (1e-8, 1e6))
    unit = float(scores.std()) if scores.size and scores.std() > 0 else 1.0
    with warnings.catch_warnings():  # a length scale at its bound (a factor that does not matter) is not news here
        warnings.simplefilter("ignore", ConvergenceWarning)
        gp = GaussianProcessRegressor(k, normalize_y=False, random_state=0).fit(z, scores / unit)
    # (1, k) scores; scikit-learn returns (1,) for a single component (two training takes), hence the reshape
    return lambda q: mean + (np.reshape(gp.predict(np.atleast_2d(q)), (1, -1))[0] * unit) @ Vt


#: the practitioners' methods, each with the settings its leave-one-take-out chooses from
REGRESSORS: dict[str, Regressor] = {
    "RBF interpolation": Regressor(("linear", "thin_plate_spline", "cubic"), _rbf_fit),
    "contextual ProMP": Regressor((10, 20, 40), _promp_fit, _promp_weights, _promp_trajectory),
    "GP regression": Regressor(("rbf", "matern"), _gp_fit),
}


@dataclass(frozen=True, eq=False)
class FittedRegressor:
    """A practitioners' method fitted on training takes: its chosen setting, the leave-one-take-out RMSE (cm) of every
    setting tried, and the predictor of its features from standardised factors."""

    name: str
    setting: object
    loto_cm: dict
    norm: Normalised
    predict: Callable[[np.ndarray], np.ndarray]

    def trajectory(self, factors: np.ndarray) -> np.ndarray:
        """The normalised trajectory (L, D) for factors (m,)."""
        _, L, D = self.norm.Y.shape
        return REGRESSORS[self.name].trajectory(self.predict(self.norm.standardise(factors)), self.setting, L, D)

    def motion(self, factors: np.ndarray, lengths: list[int]) -> Motion:
        return self.norm.motion(self.trajectory(factors), lengths)


def loto_rmse(norm: Normalised, method: Regressor, setting, unit_cm: float) -> float:
    """Mean over the takes of the joint-position RMSE (cm) of each take predicted from the others at its own lengths."""
    N, L, D = norm.Y.shape
    F = method.features(norm.Y, setting)
    errs = []
    for h in range(N):
        keep = np.arange(N) != h
        try:
            y = method.trajectory(method.fit(norm.z[keep], F[keep], setting)(norm.z[h]), setting, L, D)
        except (np.linalg.LinAlgError, ValueError):
            return float("inf")
        take = norm.takes[h]
        gen = norm.motion(y, [s.length for s in take.segments]).positions()
        ref = take.motion.normalized().positions()[take.labelled]  # what is generated: the labelled frames
        errs.append(float(np.sqrt(np.mean(np.sum((gen - ref) ** 2, axis=-1)))) * unit_cm)
    return float(np.mean(errs))


def fit_regressor(name: str, model: Model, takes: list[Take], sequence: tuple[str, ...], unit_cm: float) -> FittedRegressor:
    """Fit one of REGRESSORS on ``takes``, its setting chosen by leave-one-take-out on those takes only (with fewer
    than 3 takes there is nothing to leave out: the first setting, and an empty table)."""
    method = REGRESSORS[name]
    require_eval_extra()
    if len(takes) < 2:
        raise MrhmmError(f"{name} needs at least 2 training takes, got {len(takes)}")
    norm = Normalised.of(model, takes, sequence)
    table = {str(s): loto_rmse(norm, method, s, unit_cm) for s in method.settings} if len(takes) >= 3 else {}
    best = min(method.settings, key=lambda s: table[str(s)]) if table else method.settings[0]
    return FittedRegressor(name, best, table, norm, method.fit(norm.z, method.features(norm.Y, best), best))

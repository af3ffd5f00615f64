"""MRHMM parameters and the model file (one ``.npz``, no pickle, JSON metadata, written atomically).

Primitive p has ``counts[p]`` states (the same S for all in the paper's model); state ``offsets[p] + k`` is state k of
primitive p. For factors v (m,), standardised as z = (v − mean)/scale, ξ = basis(z) — [1, zᵀ]ᵀ for the paper's
linear basis (model.basis) — and every state's output mean is μ = H ξ (DESIGN.md §1); without regression ξ = [1].
"""

from __future__ import annotations

import io
import json
import math
import os
import warnings
import zipfile
import zlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .._atomic import atomic_write
from ..errors import ModelError, MrhmmError
from ..motion.features import WINDOWS, Representation
from ..motion.skeleton import POSITIONS, ROTATIONS, Skeleton
from ..units import length_unit, with_unit
from .basis import Basis

FORMAT_VERSION = 1
_ARRAYS = ("H", "var", "stay", "dur_H", "dur_var", "factor_mean", "factor_scale", "train_factors", "log_likelihood")
_OPTIONAL = {"dur_ctx_H": (0, 0, 0), "dur_ctx_var": (0, 0),  # absent in files without occurrence durations
             "static_range": (0, 0)}  # absent in files written before constrained generation
_MAX_MEMBER_BYTES = 1 << 30  # no model array comes near this


def legacy_units(names: tuple[str, ...], unit_cm: float) -> tuple[str, ...]:
    """The units a model written before units were declared meant (backward compatibility only): the built-in
    corpus's catch factors were cm and cm/s; anything else was in the motion's own units ('')."""
    if unit_cm != 1.0:
        return ("",) * len(names)
    return tuple("cm" if n.startswith("catch_") else "cm/s" if n.startswith("vel_") else "" for n in names)


class _Members(Mapping):
    """The arrays of an .npz, read on first access only (allow_pickle=False), each after its header's shape and
    dtype are checked; unknown members are never decompressed."""

    def __init__(self, zf: zipfile.ZipFile, where: str) -> None:
        self._zf, self._where = zf, where
        self._names = {n[:-4] for n in zf.namelist() if n.endswith(".npy")}
        self._cache: dict[str, np.ndarray] = {}

    def __getitem__(self, key: str) -> np.ndarray:
        if key not in self._names:
            raise KeyError(key)
        if key not in self._cache:
            with self._zf.open(key + ".npy") as fh:
                version = np.lib.format.read_magic(fh)
                read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
                shape, _, dtype = read(fh)
            if dtype.hasobject or math.prod(shape) * dtype.itemsize > _MAX_MEMBER_BYTES:
                raise ModelError(f"{self._where}: member {key!r} ({dtype}, shape {shape}) is not a model array (corrupted?)")
            with self._zf.open(key + ".npy") as fh:
                self._cache[key] = np.lib.format.read_array(fh, allow_pickle=False)
        return self._cache[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._names)

    def __len__(self) -> int:
        return len(self._names)


def regressors(factors: np.ndarray, mean: np.ndarray, scale: np.ndarray, regression: bool = True,
               basis: Basis | None = None) -> np.ndarray:
    """ξ = basis((v − mean) / scale) for factors v (..., m) — [1, z] for the linear basis (the default); [1] without
    regression."""
    f = np.asarray(factors, dtype=float)
    ones = np.ones(f.shape[:-1] + (1,))
    if not regression:
        return ones
    z = (f - mean) / scale
    return np.concatenate([ones, z], axis=-1) if basis is None or basis.kind == "linear" else basis.features(z)


def format_selection(selection: dict) -> str:
    """The leave-one-take-out table of ``generation.crossval`` as text (one candidate a line, the chosen one marked)."""
    rows = selection.get("table", [])
    if not rows:
        return f"selection    {selection.get('method', 'none')}"
    lines = [(f"selection    by leave-one-take-out joint position RMSE over {selection.get('takes', '?')} takes; * = chosen; "
              "rbf: widths × the marginal likelihood's, ridge(nl) ML: its ridge (or a multiple)"),
             "             states        basis      ridge    ridge(nl)  width   LOTO RMSE (cm)"]
    for r in rows:
        ml = "ML" if r.get("ml_scale", 1.0) == 1.0 else f"{r['ml_scale']:.2g}×ML"
        nl = (ml if r["basis"] == "rbf" else "") if r["ridge_nonlinear"] is None else f"{r['ridge_nonlinear']:.3g}"
        width = "" if r.get("width_factor") is None else f"{r['width_factor']:.3g}"
        lines.append(f"           {'*' if r.get('chosen') else ' '} {r['states']:<13} {r['basis']:<10} {r['ridge']:<8.3g} "
                     f"{nl:<10} {width:<7} {r['loto_rmse_cm']:.3f}")
    return "\n".join(lines)


def state_means(H: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """μ = H ξ: state means (..., S, 3D) from regression matrices H (S, 3D, k) and regressors ξ (..., k), one matmul."""
    S, D3, k = H.shape
    return (xi @ H.reshape(S * D3, k).T).reshape(xi.shape[:-1] + (S, D3))


def _check_path(path, what: str) -> None:
    """ModelError unless ``path`` is a path (str or os.PathLike): Model.save(5) was pathlib's TypeError, naming nothing."""
    if not isinstance(path, (str, os.PathLike)):
        raise ModelError(f"{what} needs a file's path, got {type(path).__name__} {str(path)[:60]!r}")


def _inside(edge: float, towards: int, digits: int = 4) -> str:
    """A range's edge at ``digits`` significant digits, rounded towards the inside (``towards`` +1 for the lower
    edge, −1 for the upper): the shown range is one the user may type back without leaving it (97.915 showed as
    97.92, above the edge, and was warned about)."""
    if edge == 0 or not np.isfinite(edge):
        return f"{edge:.{digits}g}"
    step = 10.0 ** (int(np.floor(np.log10(abs(edge)))) - digits + 1)
    q = edge / step
    r = np.ceil(q - 1e-9) if towards > 0 else np.floor(q + 1e-9)
    return f"{r * step:.{digits}g}"


@dataclass(frozen=True, eq=False)
class Model:
    """A trained multiple-regression HMM.

    H (P·S, 3D, m+1): regression matrices; var (P·S, 3D): diagonal variances; stay (P·S,): self-transition
    probabilities; dur_H (P·S, m+1), dur_var (P·S,): state-duration Gaussians in frames (mean regressed on ξ);
    factor_mean / factor_scale (m,): standardisation; train_factors (N, m): the training takes' factors;
    baseline: optionally the plain HMM trained on the same corpus (for comparison, e.g. in the viewer);
    dur_contexts ('stay#0', …), dur_ctx_H (C, S, m+1), dur_ctx_var (C, S): durations of a primitive by its
    occurrence in a take, for primitives that occur more than once (see durations_for; padded to the largest count);
    static_range (2, D): the smallest and largest value of every static dimension in the training data (joint-angle
    bounds for constrained generation; (0, 0) if the file predates it, see ``static_bounds``).

    n_states: the states of every primitive when they all have the same count, else 0 (then state_counts has one per
    primitive); basis: the regression basis ξ(v); selection: how basis, ridge and state counts were chosen (the
    leave-one-take-out table of ``generation.crossval``), empty when they were given.
    """

    primitives: tuple[str, ...]
    n_states: int
    H: np.ndarray
    var: np.ndarray
    stay: np.ndarray
    dur_H: np.ndarray
    dur_var: np.ndarray
    factor_names: tuple[str, ...]
    factor_mean: np.ndarray
    factor_scale: np.ndarray
    train_factors: np.ndarray
    representation: Representation
    frame_time: float
    sequences: dict[str, int]
    settings: dict = field(default_factory=dict)
    log_likelihood: np.ndarray = field(default_factory=lambda: np.zeros(0))
    baseline: Model | None = None
    dur_contexts: tuple[str, ...] = ()
    dur_ctx_H: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 0)))
    dur_ctx_var: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    state_counts: tuple[int, ...] = ()
    basis: Basis = field(default_factory=Basis)
    selection: dict = field(default_factory=dict)
    static_range: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))

    def static_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(D,) lower and upper bounds of the static values: the training data's range, or for a model file without it
        the range of the state means over the training takes' factors widened by two standard deviations."""
        if self.static_range.shape == (2, self.dim):
            return self.static_range[0], self.static_range[1]
        mu = state_means(self.H, self.xi(self.train_factors))[..., : self.dim] if len(self.train_factors) else self.H[None, :, : self.dim, 0]
        sd = 2.0 * np.sqrt(self.var[:, : self.dim])
        return (mu - sd).min(axis=(0, 1)), (mu + sd).max(axis=(0, 1))

    @property
    def regression(self) -> bool:
        return self.H.shape[2] > 1

    @cached_property
    def counts(self) -> tuple[int, ...]:
        """States per primitive (P,)."""
        return tuple(self.state_counts) if self.state_counts else (self.n_states,) * len(self.primitives)

    @cached_property
    def offsets(self) -> np.ndarray:
        """The first state of every primitive (P + 1,), the last entry the total."""
        return np.concatenate([[0], np.cumsum(self.counts)]).astype(int)

    def count(self, primitive: str) -> int:
        """The number of states of ``primitive``."""
        self.state(primitive, 0)  # a ModelError naming the primitive if the model has none of that name
        return self.counts[self.primitives.index(primitive)]

    def states_in(self, sequence: tuple[str, ...] | list[str]) -> int:
        """How many states a primitive sequence passes through (each needs at least one frame)."""
        return sum(self.count(p) for p in sequence)

    @property
    def dim(self) -> int:
        """Static dimension D (the observation has 3D)."""
        return self.H.shape[1] // 3

    @property
    def factor_min(self) -> np.ndarray:
        return self.train_factors.min(axis=0)

    @property
    def factor_max(self) -> np.ndarray:
        return self.train_factors.max(axis=0)

    @cached_property
    def factor_precision(self) -> np.ndarray:
        """Pseudo-inverse of the training factors' covariance (m, m), for Mahalanobis distances."""
        f = self.train_factors
        if len(f) < 2 or f.shape[1] == 0:
            return np.zeros((f.shape[1], f.shape[1]))
        return np.linalg.pinv(np.atleast_2d(np.cov(f, rowvar=False)))

    @cached_property
    def factor_rank(self) -> int:
        """How many directions of the factors the training takes span (the covariance's rank): fewer than the factors
        (three CMU takes span 2 of 6) and the Mahalanobis distance measures only those."""
        return int(np.linalg.matrix_rank(self.factor_precision)) if self.factor_precision.size else 0

    def mahalanobis(self, factors: np.ndarray) -> np.ndarray:
        """Distance of factors (..., m) from the training takes' mean, in units of their covariance."""
        z = np.asarray(factors, dtype=float) - self.train_factors.mean(axis=0)
        return np.sqrt(np.maximum(np.einsum("...i,ij,...j->...", z, self.factor_precision, z), 0.0))

    @cached_property
    def train_mahalanobis_max(self) -> float:
        """The largest Mahalanobis distance of a training take."""
        return float(self.mahalanobis(self.train_factors).max()) if len(self.train_factors) else 0.0

    @property
    def unit_cm(self) -> float:
        """The length unit of the model's motions in cm (``settings["unit_cm"]``, the corpus's; 1 where none was kept)."""
        return float(self.settings.get("unit_cm", 1.0))

    @property
    def default_sequence(self) -> tuple[str, ...]:
        """The primitive sequence seen most often in training."""
        return tuple(max(self.sequences.items(), key=lambda kv: kv[1])[0].split())

    def state(self, primitive: str, k: int) -> int:
        try:
            return int(self.offsets[self.primitives.index(primitive)]) + k
        except ValueError:
            raise ModelError(f"unknown primitive {primitive!r}; the model has {', '.join(self.primitives)}") from None

    def durations_for(self, sequence: tuple[str, ...], xi: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """State ids (K,), duration means and variances (K,) in frames for a primitive sequence at ξ.

        The j-th occurrence of a primitive uses its 'name#j' duration model when training had one.
        """
        xi_full = np.concatenate([xi, np.zeros(self.dur_H.shape[1] - len(xi))])
        ids, mean, var = [], [], []
        seen: dict[str, int] = {}
        for p in sequence:
            first = self.state(p, 0)
            S = self.count(p)
            j = seen.get(p, 0)
            seen[p] = j + 1
            ctx = f"{p}#{j}"
            if ctx in self.dur_contexts:
                c = self.dur_contexts.index(ctx)
                mean.append(self.dur_ctx_H[c, :S] @ xi_full)
                var.append(self.dur_ctx_var[c, :S])
            else:
                mean.append(self.dur_H[first : first + S] @ xi_full)
                var.append(self.dur_var[first : first + S])
            ids.extend(range(first, first + S))
        return np.array(ids), np.concatenate(mean), np.concatenate(var)

    def xi(self, factors: np.ndarray) -> np.ndarray:
        """ξ = basis(standardised factors) for factors (..., m); [1] without regression."""
        return regressors(factors, self.factor_mean, self.factor_scale, self.regression, self.basis)

    @property
    def factor_units(self) -> tuple[str, ...]:
        """Each factor's unit, as its training corpus declared it ('' for a plain number)."""
        units = self.settings.get("factor_units") or [""] * len(self.factor_names)
        return tuple(str(u) for u in units)

    def _trained_takes(self) -> str:
        """How many takes training used: the labelled ones (their sequences), and the corpus's count where it had more."""
        labelled, total = sum(self.sequences.values()), len(self.train_factors)
        if not self.sequences or labelled == total:
            return f"{total} takes"
        return f"{labelled} labelled takes (of {total} in the corpus: the unlabelled ones are not trained on)"

    def describe(self) -> str:
        """A human summary of the model."""
        lo, hi = self.factor_min, self.factor_max
        lines = [
            f"model        mrhmm format {FORMAT_VERSION}, {'multiple-regression' if self.regression else 'plain (no regression)'} HMM",
            f"primitives   {len(self.primitives)} × {self.n_states} states: {' '.join(self.primitives)}" if self.n_states else
            f"primitives   {len(self.primitives)}, {self.offsets[-1]} states: "
            + " ".join(f"{p} ({c})" for p, c in zip(self.primitives, self.counts)),
            f"features     {self.dim} static × 3 = {3 * self.dim} ({self.representation.kind}), {self.representation.skeleton.n_joints} joints, {1 / self.frame_time:.4g} fps",
            f"trained on   {self._trained_takes()}; mode {self.settings.get('mode')}, {len(self.log_likelihood)} EM iterations"
            + (f", final log-likelihood {self.log_likelihood[-1]:.1f}" if len(self.log_likelihood) else ""),
            f"sequence     {' '.join(self.default_sequence)} (default)",
            f"baseline     {'plain HMM stored alongside' if self.baseline is not None else 'none'}",
        ]
        lines.append(f"length unit  {length_unit(self.unit_cm)} (the motion's positions, the ball's, "
                     "--pin targets and remaining distances; factors in their own units)")
        for k, (name, unit) in enumerate(zip(self.factor_names, self.factor_units)):
            lines.append(f"factor       {name:<10} trained on {with_unit(f'{_inside(lo[k], 1)} .. {_inside(hi[k], -1)}', unit)}")
        # at the training factors' mean: the intercept alone is that only for the linear basis (the radial terms are
        # not 0 there: the intercept was up to 40 % off the generated lengths); each state at least one frame, as
        # generation has it (durations.state_durations: a regression extrapolated below 1 said "-2.3 frames")
        xi = self.xi(self.factor_mean)
        dur = np.add.reduceat(np.maximum(self.dur_H @ xi, 1.0), self.offsets[:-1])
        by_occurrence = {c.split("#")[0]: [] for c in self.dur_contexts}
        for c, h in zip(self.dur_contexts, self.dur_ctx_H):
            by_occurrence[c.split("#")[0]].append(f"{np.maximum(h[: self.count(c.split('#')[0])] @ xi, 1.0).sum():.1f}")
        lines.append("mean frames  " + ", ".join(f"{p} {' / '.join(by_occurrence[p])}" if p in by_occurrence else f"{p} {d:.1f}"
                                                 for p, d in zip(self.primitives, dur)))
        if self.regression:
            st = self.settings
            nl = f", nonlinear terms {st.get('ridge_nonlinear_used'):.3g}" if self.basis.kind in ("quadratic", "rbf") else ""
            width = f", {self.basis.describe_width(self.factor_names)} (standardised units), {len(self.basis.centres)} centres" \
                if self.basis.kind == "rbf" else ""
            lines.append(f"basis        {self.basis.kind} ({self.H.shape[2]} regressors{width})")
            lines.append(f"ridge        linear terms {st.get('ridge_used', st.get('ridge')):.3g}{nl}")
        if self.selection:
            lines.append(format_selection(self.selection))
        return "\n".join(lines)

    # ------------------------------------------------------------------------------------------- file

    def to_arrays(self, prefix: str = "") -> dict[str, np.ndarray]:
        """The model as named arrays plus a JSON ``meta`` entry (keys prefixed, for a baseline stored alongside)."""
        rep = self.representation
        sk = rep.skeleton
        meta = {
            "format": "mrhmm-model",
            "format_version": FORMAT_VERSION,
            "primitives": list(self.primitives),
            "n_states": self.n_states,
            "factor_names": list(self.factor_names),
            "frame_time": self.frame_time,
            "sequences": self.sequences,
            "settings": self.settings,
            "windows": WINDOWS.tolist(),
            "representation": rep.kind,
            "channel_orders": [sk.rotation_order(j) for j in range(sk.n_joints)],
            "training_range": {n: [float(a), float(b)] for n, a, b in zip(self.factor_names, self.factor_min, self.factor_max)},
            "factor_normalisation": {n: {"mean": float(mu), "scale": float(sd)} for n, mu, sd in
                                     zip(self.factor_names, self.factor_mean, self.factor_scale)} if self.regression else {},
            "skeleton": {
                "names": list(sk.names), "parents": list(sk.parents), "offsets": sk.offsets.tolist(),
                "channels": [list(c) for c in sk.channels], "end_parents": list(sk.end_parents),
                "end_offsets": sk.end_offsets.tolist(),
            },
            "has_baseline": self.baseline is not None,
            "duration_contexts": list(self.dur_contexts),
            "state_counts": list(self.counts),
            "basis": self.basis.to_meta(),
            "selection": self.selection,
        }
        arrays = {prefix + name: np.asarray(getattr(self, name)) for name in _ARRAYS + tuple(_OPTIONAL)}
        arrays[prefix + "reference"] = rep.reference if rep.reference is not None else np.zeros((0, 4))
        arrays[prefix + "meta"] = np.array(json.dumps(meta))
        if self.baseline is not None:
            arrays.update(self.baseline.to_arrays(prefix + "baseline."))
        return arrays

    def save(self, path: str | Path) -> None:
        """Write the model (and its baseline, if any) to one ``.npz`` atomically; a model that ``load`` would
        refuse (non-finite arrays, say) is refused here, before anything is written."""
        _check_path(path, "Model.save")
        self.validate(str(path))
        buf = io.BytesIO()
        np.savez_compressed(buf, **self.to_arrays())
        with atomic_write(path, "wb") as fh:
            fh.write(buf.getvalue())

    @classmethod
    def load(cls, path: str | Path) -> Model:
        """Read a model file; a truncated, corrupted, inconsistent or newer-format file gives a ModelError naming it.

        Only the members a model has are read (a large unknown member costs nothing), each after its
        header's shape and type are checked.
        """
        _check_path(path, "Model.load")
        p = Path(path)
        try:
            with zipfile.ZipFile(p) as zf:
                return cls.from_arrays(_Members(zf, str(p)), str(p))
        except FileNotFoundError:
            raise ModelError(f"{p}: no such model file") from None
        except IsADirectoryError:
            raise ModelError(f"{p}: is a folder, not a model file") from None
        except zipfile.BadZipFile:
            raise ModelError(f"{p}: not a readable mrhmm model (truncated or corrupted? it is not an .npz archive)") from None
        except (ValueError, OSError, EOFError, KeyError, zipfile.LargeZipFile, NotImplementedError, RuntimeError, zlib.error) as exc:
            raise ModelError(f"{p}: not a readable mrhmm model (truncated or corrupted?): {exc}") from None

    @classmethod
    def from_arrays(cls, data: dict[str, np.ndarray], where: str, prefix: str = "") -> Model:
        """The inverse of :meth:`to_arrays`; ``where`` names the file in errors."""
        try:
            meta = json.loads(str(data[prefix + "meta"]))
        except (KeyError, json.JSONDecodeError):
            raise ModelError(f"{where}: not an mrhmm model (no metadata entry)") from None
        if meta.get("format") != "mrhmm-model":
            raise ModelError(f"{where}: not an mrhmm model file")
        version = meta.get("format_version")
        if isinstance(version, bool) or not isinstance(version, int):
            raise ModelError(f"{where}: model format version {version!r} is not a whole number (corrupted?)")
        if version < 1:
            raise ModelError(f"{where}: model format version {version} was never written by mrhmm (corrupted?)")
        if version > FORMAT_VERSION:
            raise ModelError(f"{where}: model format version {version} is newer than this mrhmm reads ({FORMAT_VERSION}); upgrade mrhmm")
        if "windows" in meta and meta["windows"] != WINDOWS.tolist():
            raise ModelError(f"{where}: the model was trained with windows {meta['windows']}; this mrhmm uses {WINDOWS.tolist()}")
        missing = [k for k in _ARRAYS + ("reference",) if prefix + k not in data]
        if missing:
            raise ModelError(f"{where}: model file lacks {', '.join(missing)} (corrupted?)")
        try:
            s = meta["skeleton"]
            skel = Skeleton(
                names=tuple(s["names"]), parents=tuple(s["parents"]), offsets=np.array(s["offsets"], dtype=float),
                channels=tuple(tuple(c) for c in s["channels"]), end_parents=tuple(s["end_parents"]),
                end_offsets=np.array(s["end_offsets"], dtype=float).reshape(-1, 3),
            )
            ref = data[prefix + "reference"] if meta["representation"] == "rotvec" else None
            model = cls(
                primitives=tuple(meta["primitives"]), n_states=int(meta["n_states"]),
                factor_names=tuple(meta["factor_names"]), representation=Representation(meta["representation"], skel, ref),
                frame_time=float(meta["frame_time"]), sequences=dict(meta["sequences"]), settings=dict(meta["settings"]),
                baseline=cls.from_arrays(data, where, prefix + "baseline.") if meta.get("has_baseline") else None,
                dur_contexts=tuple(meta.get("duration_contexts", ())),
                state_counts=tuple(int(c) for c in meta.get("state_counts", ())) if int(meta["n_states"]) == 0 else (),
                basis=Basis.from_meta(meta.get("basis"), data[prefix + "H"].shape[-1] > 1),
                selection=dict(meta.get("selection", {})),
                **{k: data[prefix + k] for k in _ARRAYS},
                **{k: data.get(prefix + k, np.zeros(shape)) for k, shape in _OPTIONAL.items()},
            )
        except (KeyError, TypeError, ValueError, AttributeError, OverflowError) as exc:
            raise ModelError(f"{where}: malformed model metadata (corrupted?): {exc}") from None
        except ModelError:
            raise
        except MrhmmError as exc:
            raise ModelError(f"{where}: malformed model skeleton (corrupted?): {exc}") from None
        model.validate(where)
        if "factor_units" not in model.settings and model.factor_names and not prefix:
            units = legacy_units(model.factor_names, model.unit_cm)
            warnings.warn(f"{where}: written before factors had declared units; reading them in the old convention: "
                          + ", ".join(f"{n} {u or '(motion units)'}" for n, u in zip(model.factor_names, units)), stacklevel=3)
            model.settings["factor_units"] = list(units)
        return model

    def validate(self, where: str) -> None:
        """Check the whole model: types, shapes against each other, finiteness and ranges of every array;
        ModelError naming ``where`` and the first problem."""

        def bad(what: str) -> ModelError:
            return ModelError(f"{where}: {what} (corrupted?)")

        P, S = len(self.primitives), self.n_states
        if not P or not all(isinstance(p, str) and p and not any(c.isspace() for c in p) for p in self.primitives):
            raise bad("primitives must be a non-empty list of names without spaces")
        if len(set(self.primitives)) != P:
            raise bad("primitive names repeat")
        if self.state_counts:
            if S != 0 or len(self.state_counts) != P or not all(
                    isinstance(c, int) and not isinstance(c, bool) and 1 <= c <= 1000 for c in self.state_counts):
                raise bad(f"state counts {list(self.state_counts)} are not one whole number from 1 to 1000 per primitive")
        elif isinstance(S, bool) or not isinstance(S, int) or not 1 <= S <= 1000:
            raise bad(f"n_states = {S!r} is not a whole number from 1 to 1000")
        S = max(self.counts)
        if self.representation.kind not in ("euler", "rotvec"):
            raise bad(f"unknown rotation representation {self.representation.kind!r}; expected 'euler' or 'rotvec'")
        if not (isinstance(self.frame_time, float) and math.isfinite(self.frame_time) and 1e-4 <= self.frame_time <= 10):
            raise bad(f"frame time {self.frame_time!r} s is not between 0.0001 and 10")
        m = len(self.factor_names)
        if not all(isinstance(f, str) and f for f in self.factor_names) or len(set(self.factor_names)) != m:
            raise bad("factor names must be distinct non-empty names")
        b = self.basis
        if b.kind == "rbf" and not (b.centres.ndim == 2 and b.centres.shape[1] == m and len(b.centres)
                                    and np.all(np.isfinite(b.centres)) and np.shape(b.width) in ((), (m,))
                                    and np.all(np.isfinite(b.width)) and np.all(np.asarray(b.width) > 0)
                                    and (b.transform is None or (b.transform.ndim == 2 and len(b.transform) == len(b.centres)
                                                                 and np.all(np.isfinite(b.transform))))):
            raise bad(f"the rbf basis has centres of shape {b.centres.shape} for {m} factors, width {b.width!r} and a "
                      f"transform of shape {None if b.transform is None else b.transform.shape} (finite, one row per centre, expected)")
        if b.ridge_ml is not None and not (math.isfinite(b.ridge_ml) and b.ridge_ml >= 0):
            raise bad(f"the rbf basis' marginal-likelihood ridge is {b.ridge_ml!r}; expected a finite number ≥ 0")
        n, D3 = int(self.offsets[-1]), 3 * self.representation.dim
        k = b.features(np.zeros(m)).shape[-1] if self.regression else 1
        shapes = {
            "H": (n, D3, k), "var": (n, D3), "stay": (n,), "dur_var": (n,), "factor_mean": (m,), "factor_scale": (m,),
            "dur_ctx_var": (len(self.dur_contexts), S) if self.dur_contexts else None,
            "dur_ctx_H": (len(self.dur_contexts), S, self.dur_H.shape[-1]) if self.dur_contexts else None,
        }
        for name, arr in (("H", self.H), ("var", self.var)):
            if arr.ndim != len(shapes[name]):
                raise bad(f"{name} has {arr.ndim} dimensions, expected {len(shapes[name])}")
        if self.H.shape[2] != k and not (self.H.shape[2] == 1 and not self.regression):
            raise bad(f"H has {self.H.shape[2]} regression columns for {m} factors and the {b.kind} basis")
        for name, shape in shapes.items():
            arr = getattr(self, name)
            if shape is not None and arr.shape != shape:
                raise bad(f"{name} has shape {arr.shape}, expected {shape}")
        if self.dur_H.ndim != 2 or self.dur_H.shape[0] != n or self.dur_H.shape[1] < self.H.shape[2]:
            raise bad(f"dur_H has shape {self.dur_H.shape}, expected ({n}, {self.H.shape[2]})")
        if self.train_factors.ndim != 2 or self.train_factors.shape[1] != m or len(self.train_factors) < 1:
            raise bad(f"train_factors has shape {self.train_factors.shape}, expected (takes ≥ 1, {m})")
        for name in _ARRAYS + tuple(_OPTIONAL):
            arr = getattr(self, name)
            if arr.dtype.kind not in "fiu":
                raise bad(f"{name} holds {arr.dtype} values, not numbers")
            if not np.all(np.isfinite(arr)):
                raise bad(f"{name} holds non-finite values")
        if self.static_range.shape not in ((0, 0), (2, self.dim)):
            raise bad(f"static_range has shape {self.static_range.shape}, expected (2, {self.dim})")
        if np.any(self.var <= 0) or np.any(self.dur_var < 0) or np.any(self.factor_scale <= 0):
            raise bad("variances and factor scales must be positive")
        if np.any((self.stay < 0) | (self.stay > 1)):
            raise bad("self-transition probabilities must be within [0, 1]")
        if np.any(np.abs(self.dur_H) > 1e6) or np.any(self.dur_var > 1e12) or np.any(np.abs(self.train_factors) > 1e9):
            raise bad("state durations or training factors beyond any recording (|dur_H| > 1e6 frames, |factor| > 1e9)")
        if self.representation.kind == "rotvec":
            ref = self.representation.reference
            if ref is None or ref.shape != (self.representation.skeleton.n_joints, 4) or not np.all(np.isfinite(ref)):
                raise bad("the rotvec reference rotations do not match the skeleton")
        for c in self.dur_contexts:
            if not (isinstance(c, str) and c.partition("#")[0] in self.primitives and c.partition("#")[2].isdigit()):
                raise bad(f"duration context {c!r} is not 'primitive#occurrence'")
        if not self.sequences:
            raise bad("no training sequences")
        for seq, count in self.sequences.items():
            if not isinstance(seq, str) or not seq.split() or any(p not in self.primitives for p in seq.split()):
                raise bad(f"training sequence {seq!r} names unknown primitives")
            if isinstance(count, bool) or not isinstance(count, int) or count < 1:
                raise bad(f"training sequence {seq!r} has count {count!r}")
        unit = self.settings.get("unit_cm", 1.0)
        if isinstance(unit, bool) or not isinstance(unit, (int, float)) or not (math.isfinite(unit) and 1e-6 <= unit <= 1e6):
            raise bad(f"unit_cm = {unit!r} is not a positive number of centimetres per unit")
        units = self.settings.get("factor_units")  # one a factor: a shorter list dropped factors from `info`
        if units is not None and not (isinstance(units, list) and len(units) == m and all(isinstance(u, str) for u in units)):
            raise bad(f"factor units {units!r} are not one string per factor ({m})")
        sk = self.representation.skeleton  # as the BVH reader would have it: a NaN offset, 'ZZZ' read back
        for j, chans in enumerate(sk.channels):
            if not all(c in ROTATIONS + POSITIONS for c in chans) or len(set(chans)) != len(chans):
                raise bad(f"joint {sk.names[j]!r} has channels {' '.join(map(str, chans))}: each of X/Y/Z position and "
                          "rotation at most once")
        if not (np.all(np.isfinite(sk.offsets)) and np.all(np.isfinite(sk.end_offsets))
                and np.all(np.abs(sk.offsets) < 1e9) and np.all(np.abs(sk.end_offsets) < 1e9)):
            raise bad("the skeleton's offsets are not finite numbers within 1e9")
        if sk.offsets.shape != (sk.n_joints, 3) or not all(0 <= p < sk.n_joints for p in sk.end_parents):
            raise bad("the skeleton's offsets or End Sites do not match its joints")
        if self.baseline is not None:
            self.baseline.validate(where + " (baseline)")

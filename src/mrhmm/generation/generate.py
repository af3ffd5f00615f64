"""Generation: factors -> state durations -> per-frame means and variances -> MLPG -> Motion (DESIGN.md §1)."""

from __future__ import annotations

import json
import threading
import warnings as _warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import pairwise
from pathlib import Path

import numpy as np

from .._atomic import write_files
from ..errors import FactorError, MrhmmError, check_whole
from ..io.bvh import format_bvh
from ..io.labels import Segment, format_lab
from ..model.model import Model, state_means
from ..motion.motion import Motion, frame_rate
from ..units import with_unit
from .constrained import PointConstraint, check_cancel, solve_constrained
from .durations import state_durations
from .mlpg import mlpg

#: What ``generate``/``generate_detailed`` take as constraints: PointConstraints, or a function that builds them from the
#: unconstrained Generation (its motion and segments; a task layer uses this, e.g. mrhmm.catch's contact and feet).
Constraints = Sequence[PointConstraint] | Callable[["Generation"], Sequence[PointConstraint]]

#: The longest motion generated unless asked otherwise (an hour at 30 fps; 100,000 frames take ~7 s and 0.7 GB).
MAX_FRAMES = 108_000
#: The longest motion generated under constraints: the feet's rows are eliminated frame by frame (O(T)), but the hands'
#: multipliers hold dense columns of P⁻¹ and M (T × rows); 3,000 frames (the viewer's most) took 1.6 s and 0.43 GB.
MAX_CONSTRAINED_FRAMES = 3000


@dataclass(frozen=True, eq=False)
class Generation:
    """A generated motion and how it was made.

    motion: the generated Motion (F frames); segments: its primitives with their frame ranges;
    durations: (K,) frames per state of the sequence; factors: the factor values used, by name (factor_units: their
    units); warnings: range warnings (and constraints that could not be met); mahalanobis: the factors' distance from
    the training takes; constraints: the kinematic constraints the motion was generated under (empty: plain MLPG);
    remaining: (n,) each constraint's remaining distance in the motion's length unit; unconstrained: the plain MLPG
    motion when constraints were applied; length_unit_cm: the motion's length unit in cm (its positions, the ball's,
    pin targets and remaining distances: the model's ``unit_cm``, 5.6444 for a CMU import).
    A task layer may subclass it to carry more (``mrhmm.catch.CatchGeneration`` adds the ball).
    """

    motion: Motion
    segments: tuple[Segment, ...]
    durations: np.ndarray
    factors: dict[str, float]
    warnings: tuple[str, ...]
    mahalanobis: float
    constraints: tuple[PointConstraint, ...] = ()
    remaining: np.ndarray | None = None
    unconstrained: Motion | None = None
    factor_units: dict[str, str] = field(default_factory=dict)
    length_unit_cm: float = 1.0

    def info(self) -> dict:
        """What OUT.json holds: factors, frames, fps (six digits) and the exact frame time, primitives, state durations, warnings, Mahalanobis distance."""
        return {
            "factors": self.factors,
            "factor_units": self.factor_units,
            "length_unit_cm": self.length_unit_cm,  # of the motion's positions, the ball's and remaining distances
            "frames": self.motion.n_frames,
            "fps": frame_rate(self.motion.frame_time),
            "frame_time": self.motion.frame_time,
            "primitives": [{"name": s.name, "start": s.start, "end": s.end} for s in self.segments],
            "state_durations": self.durations.tolist(),
            "warnings": list(self.warnings),
            "mahalanobis": self.mahalanobis,
            "constraints": {"count": len(self.constraints),
                            "max_remaining": float(self.remaining.max()) if self.remaining is not None and len(self.remaining) else 0.0},
        }


def check_model(model) -> None:
    """FactorError unless ``model`` is a Model (a path was "'str' object has no attribute 'factor_names'")."""
    if not isinstance(model, Model):
        raise FactorError(f"generation needs a Model (mrhmm.Model.load(path)), got {type(model).__name__} {str(model)[:60]!r}")


def resolve_factors(model: Model, given: Mapping[str, float] | None) -> np.ndarray:
    """The factor vector (m,) in the model's order; factors not given take their training mean. FactorError for a
    model that is not a Model (a path: ``Model.load`` it) or factors that are not a mapping of names to numbers (a
    list or an array of values was an AttributeError)."""
    check_model(model)
    if given is not None and not (isinstance(given, Mapping) or (callable(getattr(given, "items", None))
                                                                and not isinstance(given, np.ndarray))):
        raise FactorError(f"factors must be a dict of names to values (dict(zip(model.factor_names, values))), "
                          f"got {type(given).__name__}")
    v = model.train_factors.mean(axis=0).copy() if len(model.train_factors) else np.zeros(len(model.factor_names))
    for name, value in ({} if given is None else given).items():  # `given or {}` asked a pandas Series for its truth
        if name not in model.factor_names:
            raise FactorError(f"unknown factor {name!r}; the model's factors are {', '.join(model.factor_names) or '(none)'}")
        said = " ".join(repr(value).split())[:80]  # one line: a 2-D array's or a pandas column's repr is several
        if isinstance(value, (str, bytes, bool, np.bool_)) or (isinstance(value, np.ndarray) and value.dtype.kind in "bUS"):
            # "10" and True were taken as 10 and 1 cm
            raise FactorError(f"factor {name} = {said} is not a number (give a number, not a {type(value).__name__})")
        try:
            val = float(value)
        except (TypeError, ValueError):
            raise FactorError(f"factor {name} = {said} is not a number") from None
        if not np.isfinite(val):
            raise FactorError(f"factor {name} = {said} is not finite")
        v[model.factor_names.index(name)] = val
    return v


def shown(*values: float) -> list[str]:
    """The values at 4 significant digits, or at more where 4 print two different values alike ("catch_x = 1e+08 is
    outside the training range 1e+08 .. 1e+08"), up to the 17 that tell any two floats apart."""
    for digits in range(4, 18):
        out = [f"{x:.{digits}g}" for x in values]
        if len(set(out)) == len(set(values)):
            return out
    return [repr(float(x)) for x in values]


def check_range(model: Model, v: np.ndarray, allow_extrapolation: bool = False) -> tuple[list[str], float]:
    """Warnings for factors outside the training range; FactorError if far outside (unless allowed).

    Warned: a factor outside its range, or a Mahalanobis distance above the largest of the training
    takes. Far outside: a factor beyond its range by more than half the range's width, or a
    Mahalanobis distance above 3× the training takes' largest.
    """
    if not isinstance(allow_extrapolation, (bool, np.bool_)):  # 'no' is a true string: it extrapolated
        raise FactorError(f"`allow_extrapolation` must be True or False, got {allow_extrapolation!r}")
    lo, hi = model.factor_min, model.factor_max
    d = float(model.mahalanobis(v))
    d_train = model.train_mahalanobis_max
    out, far = [], []
    for k, (name, unit) in enumerate(zip(model.factor_names, model.factor_units)):
        slack = 1e-9 * (abs(lo[k]) + abs(hi[k]) + 1.0)  # the training mean of equal values may differ from them by rounding
        if v[k] < lo[k] - slack or v[k] > hi[k] + slack:
            given, low, high = shown(v[k], lo[k], hi[k])
            msg = (f"{name} = {with_unit(given, unit)} is outside the training range {with_unit(f'{low} .. {high}', unit)}"
                   if lo[k] < hi[k] else f"{name} = {with_unit(given, unit)}, but it is {with_unit(low, unit)} in every "
                   "training take (a factor that never varied has no range to generate in)")
            out.append(msg)
            width = max(hi[k] - lo[k], 1e-9)
            if max(lo[k] - v[k], v[k] - hi[k]) > 0.5 * width:
                far.append(msg)
    if out or d > d_train:
        m, r = len(model.factor_names), model.factor_rank
        blind = (f" (the {len(model.train_factors)} training takes span {r} of the {m} factor directions: the distance "
                 "sees only those, the ranges above the others)") if r < m else ""
        out.append(f"Mahalanobis distance {d:.2f} from the training takes (largest in training {d_train:.2f}){blind}; "
                   "the regression's linear part extrapolates without bound")
    if d > 3 * d_train and d_train > 0:
        far.append(f"Mahalanobis distance {d:.2f} > 3 × the training takes' largest ({d_train:.2f})")
    if far and not allow_extrapolation:
        raise FactorError("factors far outside the training range: " + "; ".join(far) + " (use `allow_extrapolation` to generate anyway)")
    return out, d


def state_plan(model: Model, xi: np.ndarray, sequence: tuple[str, ...], frames: int | None,
               primitive_frames: list[int] | None = None, max_frames: int = MAX_FRAMES) -> tuple[np.ndarray, np.ndarray]:
    """The state ids of the sequence (K,) and their durations in frames (K,).

    With ``primitive_frames`` (one count per primitive of the sequence) each primitive gets exactly that
    many frames, shared among its states by the HTS rule; otherwise the whole sequence gets ``frames``.
    More than ``max_frames`` in all (asked for, or implied by extrapolated durations) is refused before
    any work.
    """
    ids, dur_mean, dur_var = model.durations_for(sequence, xi)
    if not (np.all(np.isfinite(dur_mean)) and np.all(np.isfinite(dur_var))):
        raise FactorError("the state durations at these factors are not finite (factors too far outside the training range)")
    if frames is not None and (isinstance(frames, bool) or not isinstance(frames, (int, np.integer))):
        raise MrhmmError(f"`frames` must be a whole number, got {frames!r}")
    check_whole(max_frames, "max_frames", 1)
    if primitive_frames is not None:  # [10.5] * 7 was cut to 10 each, [-1, …] blamed `frames`
        if isinstance(primitive_frames, (str, bytes)) or not isinstance(primitive_frames, Iterable):
            raise MrhmmError(f"`primitive_frames` must be a list of frame counts, one per primitive, got {primitive_frames!r:.80}")
        primitive_frames = list(primitive_frames)
        bad = [n for n in primitive_frames if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer, float, np.floating))
               or not float(n).is_integer() or n < 1]  # 10.0 is ten frames; 10.5 was cut to 10
        if bad:
            raise MrhmmError(f"`primitive_frames` must be whole numbers of at least 1, got {bad[0]!r}")
        primitive_frames = [int(n) for n in primitive_frames]
        if len(primitive_frames) != len(sequence):
            raise MrhmmError(f"`primitive_frames`: {len(primitive_frames)} primitive lengths for a sequence of "
                             f"{len(sequence)} primitives")
    if frames is not None and frames < 1:
        raise MrhmmError(f"`frames` must be positive, got {frames}")
    if frames is not None and frames < model.states_in(sequence):
        raise MrhmmError(f"`frames` = {frames} cannot hold the {model.states_in(sequence)} states of the sequence "
                         f"{' '.join(sequence)} (at least one frame each)")
    total = (float(frames) if frames is not None else float(sum(primitive_frames)) if primitive_frames is not None
             else float(np.maximum(np.round(dur_mean), 1.0).sum()))
    if total > max_frames:
        what = "asked for" if frames is not None or primitive_frames is not None else "implied by the factors' durations"
        shown = f"{total:,.0f}" if total < 1e9 else f"{total:.3g}"  # not a 300-digit number for durations that overflow
        raise MrhmmError(f"{shown} frames {what}: more than the {max_frames:,} allowed; "
                         "ask for fewer `frames`, a shorter `sequence`, or factors nearer the training range")
    edges = np.concatenate([[0], np.cumsum([model.count(p) for p in sequence])])
    if primitive_frames is None and frames is None and max(model.counts) > 3:
        # many short states: rounding each mean alone drifts the primitive's length by up to half a frame per state;
        # a primitive gets its rounded total mean instead, shared by the same rule
        means = np.maximum(dur_mean, 1.0)
        primitive_frames = [max(int(np.round(means[a:b].sum())), int(b - a)) for a, b in pairwise(edges)]
    if primitive_frames is None:
        return ids, state_durations(dur_mean, dur_var, frames)
    dur = np.concatenate([state_durations(dur_mean[a:b], dur_var[a:b], int(n))
                          for a, b, n in zip(edges[:-1], edges[1:], primitive_frames)])
    return ids, dur


def _sequence(model: Model, sequence: str | tuple[str, ...] | list[str] | None) -> tuple[str, ...]:
    if sequence is not None and not isinstance(sequence, str):
        names = tuple(sequence) if isinstance(sequence, Iterable) else None  # once: a generator is read by the check
        if names is None or not all(isinstance(p, str) for p in names):
            raise MrhmmError(f"`sequence` must be primitive names (\"stay prep …\" or a list of them), got {sequence!r:.80}")
        sequence = names
    seq = model.default_sequence if sequence is None else tuple(sequence.split() if isinstance(sequence, str) else sequence)
    if not seq:
        raise MrhmmError("the primitive sequence is empty")
    if len(seq) > MAX_FRAMES or model.states_in(seq) > MAX_FRAMES:
        raise MrhmmError(f"the primitive sequence has {len(seq)} primitives with {model.states_in(seq)} states; "
                         f"at most {MAX_FRAMES} fit any motion")
    for p in seq:
        model.state(p, 0)
    return seq


def trajectory(model: Model, xi: np.ndarray, ids: np.ndarray, durations: np.ndarray) -> np.ndarray:
    """MLPG static trajectory (T, D) for states ``ids`` held for ``durations`` frames."""
    means = state_means(model.H, xi)[ids]  # every state once (no copy of H[ids]: a primitive may recur)
    frames = np.repeat(np.arange(len(ids)), durations)
    return mlpg(means[frames], model.var[ids][frames])


def _constrain(model: Model, gen: Generation, xi: np.ndarray, ids: np.ndarray, dur: np.ndarray,
               constraints: Constraints | None, bounded: bool = True, *, cancel: threading.Event | None = None, progress: Callable[[str], None] | None = None) -> Generation:
    """``gen`` regenerated under the constraints (generation.constrained), with the training range as joint bounds."""
    cons = tuple(constraints(gen) if callable(constraints) else (constraints or ()))
    if not cons:
        return gen
    if gen.motion.n_frames > MAX_CONSTRAINED_FRAMES:
        note = (f"constraints are applied to motions of at most {MAX_CONSTRAINED_FRAMES} frames; these "
                f"{gen.motion.n_frames} frames are the plain MLPG motion: none of its {len(cons)} constraints "
                f"({', '.join(c.label for c in cons[:2])}{', …' if len(cons) > 2 else ''}) is applied")
        return replace(gen, warnings=gen.warnings + (note,))
    means = state_means(model.H[ids], xi)
    frames = np.repeat(np.arange(len(ids)), dur)
    lo, hi = model.static_bounds() if bounded else (None, None)
    res = solve_constrained(means[frames], model.var[ids][frames], model.representation, cons, lo, hi,
                            tolerance=1e-6, warn_distance=1e-2, cancel=cancel, progress=progress, unit_cm=gen.length_unit_cm)
    motion = model.representation.decode(res.x, model.frame_time, "generated")
    return replace(gen, motion=motion, warnings=gen.warnings + res.warnings, constraints=cons, remaining=res.remaining,
                   unconstrained=gen.motion)


def generate(model: Model, factors: Mapping[str, float] | None = None, frames: int | None = None,
             sequence: str | tuple[str, ...] | None = None, allow_extrapolation: bool = False,
             constraints: Constraints | None = None, *, cancel: threading.Event | None = None, progress: Callable[[str], None] | None = None) -> Motion:
    """A motion for the given factors: durations (HTS rule), μ = Hξ per state, then MLPG (the fast path).

    Parameters
    ----------
    model : Model
    factors : mapping of str to float, optional
        Factor values by name; factors not given take their training mean.
    frames : int, optional
        Total frames (state durations scaled by the HTS rule); default the model's mean durations.
    sequence : str or tuple of str, optional
        Primitive sequence (default the model's most common one).
    allow_extrapolation : bool
        Generate even far outside the training range (otherwise FactorError).
    constraints : PointConstraints or a function of the unconstrained Generation returning them, optional
        Kinematic constraints (``mrhmm.pin``, …) the motion must meet (``generate_detailed``); one that cannot be
        met is warned about (``UserWarning``, with the remaining distance) and the nearest motion found returned.
    cancel, progress : as :func:`generate_detailed`'s (used only with constraints).

    Returns
    -------
    Motion
        F frames in the model's skeleton. :func:`generate_detailed` also gives labels, durations and warnings.
    """
    check_cancel(cancel)  # even where no constrained solve would read it
    if constraints is not None and (callable(constraints) or constraints):
        gen = generate_detailed(model, factors, frames, sequence, allow_extrapolation, constraints=constraints, cancel=cancel,
                                progress=progress)
        for w in gen.warnings:  # the factors' range, constraints that could not be met
            _warnings.warn(w, stacklevel=2)
        return gen.motion
    v = resolve_factors(model, factors)
    for w in check_range(model, v, allow_extrapolation)[0]:
        _warnings.warn(w, stacklevel=2)
    xi = model.xi(v)
    ids, dur = state_plan(model, xi, _sequence(model, sequence), frames)
    return check_finite(model.representation.decode(trajectory(model, xi, ids, dur), model.frame_time))


def check_finite(motion: Motion) -> Motion:
    """FactorError unless every generated value is finite (and within what a BVH can sensibly hold)."""
    ok = np.isfinite(motion.values) & (np.abs(motion.values) < 1e12)
    if not ok.all():
        f, c = map(int, np.argwhere(~ok)[0])
        raise FactorError(f"the factors give a value that is not finite or too large ({motion.values[f, c]:.3g}) at frame {f}, "
                          f"channel {c}: "
                          "too far outside the training range to generate")
    return motion


def generate_detailed(model: Model, factors: Mapping[str, float] | None = None, frames: int | None = None,
                      sequence: str | tuple[str, ...] | None = None, allow_extrapolation: bool = False,
                      primitive_frames: list[int] | None = None, max_frames: int = MAX_FRAMES,
                      constraints: Constraints | None = None, *, cancel: threading.Event | None = None, progress: Callable[[str], None] | None = None) -> Generation:
    """Generate a motion with its labels, state durations and range warnings (parameters as :func:`generate`).

    Parameters
    ----------
    primitive_frames : list of int, optional
        Each primitive's length in frames (to align with a recording, as evaluation does).
    max_frames : int
        More frames in all (asked for, or implied by extrapolated durations) are refused before any work.
    constraints : sequence of PointConstraint, or a function of the unconstrained Generation returning them
        The motion is then the most likely one that meets them (generation.constrained), with the training data's
        joint-angle range as bounds; the unconstrained one is kept beside it (``Generation.unconstrained``).
    cancel : threading.Event (anything with ``is_set()``), optional
        Once set, the constrained solve stops within an iteration and raises ``mrhmm.errors.Cancelled`` (a server
        whose client has gone; ``solve_constrained``).
    progress : callable, optional
        Called with "solve" or "reach" (the search for the nearest motion where the constraints cannot all be met)
        before every iteration of the constrained solve (``solve_constrained``).

    Returns
    -------
    Generation
        The motion, its segments, durations (K,) per state, the factors used, warnings, Mahalanobis distance.
        The task layer builds on this: ``mrhmm.catch.generate_catch`` adds the ball's path and its constraints.
    """
    check_cancel(cancel)
    if progress is not None and not callable(progress):  # it was called only once the solve began: 0.2 s of work later
        raise MrhmmError(f"`progress` must be a function of the phase (\"solve\" or \"reach\"), got {type(progress).__name__}")
    v = resolve_factors(model, factors)
    warn, d = check_range(model, v, allow_extrapolation)
    xi = model.xi(v)
    seq = _sequence(model, sequence)
    ids, dur = state_plan(model, xi, seq, frames, primitive_frames, max_frames)
    motion = model.representation.decode(trajectory(model, xi, ids, dur), model.frame_time, "generated")
    check_finite(motion)
    per_prim = np.add.reduceat(dur, np.concatenate([[0], np.cumsum([model.count(p) for p in seq])[:-1]]))
    ends = np.cumsum(per_prim)
    segs = tuple(Segment(int(e - n), int(e), p) for p, n, e in zip(seq, per_prim, ends))
    gen = Generation(motion, segs, dur, dict(zip(model.factor_names, map(float, v))), tuple(warn), d,
                     factor_units=dict(zip(model.factor_names, model.factor_units)),
                     length_unit_cm=model.unit_cm)
    return _constrain(model, gen, xi, ids, dur, constraints, cancel=cancel, progress=progress) if constraints is not None else gen


def planned_frames(model: Model, factors: Mapping[str, float] | None = None, frames: int | None = None,
                   sequence: str | tuple[str, ...] | None = None, allow_extrapolation: bool = False) -> int:
    """How many frames ``generate_detailed`` makes for these arguments, from the duration plan alone (no MLPG), with
    its checks of the factors, the sequence and the length as it makes them (a batch's rows checked up front)."""
    v = resolve_factors(model, factors)
    check_range(model, v, allow_extrapolation)
    return int(state_plan(model, model.xi(v), _sequence(model, sequence), frames)[1].sum())


def output_paths(out: str | Path) -> tuple[Path, Path, Path]:
    """OUT.bvh, OUT.lab and OUT.json for an output name OUT.bvh; MrhmmError for any other name."""
    bvh = Path(out)
    if bvh.suffix.lower() != ".bvh" or not str(out).strip():
        raise MrhmmError(f"{str(out)!r}: the output must be a file name ending in .bvh, such as catch.bvh")
    return bvh, bvh.with_suffix(".lab"), bvh.with_suffix(".json")


def write_generation(gen: Generation, out: str | Path) -> list[Path]:
    """Write OUT.bvh, OUT.lab and OUT.json (factors, durations, warnings, ball path) atomically; returns the paths."""
    if not isinstance(gen, Generation):  # a Motion (mrhmm.generate's) has no segments or info: write_bvh writes it
        raise MrhmmError(f"write_generation needs a Generation (generate_detailed's, generate_catch's), got "
                         f"{type(gen).__name__}; mrhmm.write_bvh writes a Motion")
    bvh, lab, js = output_paths(out)
    try:
        info = json.dumps(gen.info(), indent=1, allow_nan=False)
    except ValueError:
        raise MrhmmError(f"{js}: the generation holds non-finite numbers; nothing written") from None
    return write_files({bvh: format_bvh(gen.motion), lab: format_lab(list(gen.segments), gen.motion.frame_time), js: info})

"""Catch generation: the generic generation under the catch's constraints (contact, holding, planted feet, the floor), plus the ball."""

from __future__ import annotations

import threading
import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..errors import MrhmmError
from ..generation.constrained import PointConstraint, unmet_prefix
from ..generation.generate import MAX_FRAMES, Generation, check_finite, check_model, generate_detailed
from ..generation.generate import generate as plain_generate
from ..model.model import Model
from ..motion.motion import Motion
from ..units import length_text
from .ball import ball_path, path_json
from .constraints import FLOOR_CM, FLOOR_ROUNDS, contact_constraints, feet_constraints, floor_constraints
from .factors import CONTACT_PRIMITIVE, catch_in_motion_units, contact_segment, has_ball
from .reach import nearest_reach


@dataclass(frozen=True, eq=False)
class CatchGeneration(Generation):
    """A generation with the ball: its centre per frame (F, 3), NaN where hidden, and the contact frame."""

    ball: np.ndarray | None = None
    contact_frame: int | None = None

    def info(self) -> dict:
        """Generation.info() with the ball's contact frame and positions."""
        info = super().info()
        if self.ball is not None:
            info["ball"] = {"contact_frame": self.contact_frame, "positions": path_json(self.ball, 3)}
        return info


def generate_catch(model: Model, factors: Mapping[str, float] | None = None, frames: int | None = None,
                   sequence: str | tuple[str, ...] | None = None, allow_extrapolation: bool = False,
                   primitive_frames: list[int] | None = None, constraints: bool = True,
                   pins: Sequence[PointConstraint] = (), contact_ik: bool | None = None,
                   max_frames: int = MAX_FRAMES, *, cancel: threading.Event | None = None, progress: Callable[[str], None] | None = None) -> CatchGeneration:
    """``generate_detailed`` under the catch's constraints, and, for a model whose factors are the catch factors, the ball.

    constraints: for a catch model, generate under contact (hands on the ball at the first frame of ``keep``),
    holding (through ``keep``), planted feet and the floor under them (catch.constraints) — the default; False gives the paper's plain
    MLPG. pins: further constraints of the user's (applied either way). contact_ik: deprecated alias of
    ``constraints`` (the post-hoc contact correction it named is gone). A model without catch factors gives a
    CatchGeneration without a ball (and only the pins). cancel, progress: as ``generate_detailed``'s.

    A catch the solve leaves more than AIM_FROM_CM short of the ball (out of the arms' reach, or beyond what its
    search for the nearest motion finds) is solved once more with the contact aimed at the point the nearest pose
    standing where its feet stand brings the hands to (``catch.nearest_reach``), and the aimed motion kept where it
    is nearer (see AIM_GAIN_CM); its ``constraints`` then hold the contact as asked, at the catch point, with its
    remaining distance from the ball, and its warning says so, with both distances. Not where the user gave pins, of
    which that pose knows nothing.
    """
    check_model(model)
    if contact_ik is not None:
        warnings.warn("contact_ik is deprecated: constrained generation is the default (constraints=False turns it off)",
                      DeprecationWarning, stacklevel=2)
        constraints = constraints or contact_ik
    pins = tuple(pins)
    ball = has_ball(model.factor_names)
    unit = model.unit_cm

    missing: list[str] = []
    floor: list[PointConstraint] = []  # the floor's pins found so far (catch.constraints.floor_constraints)
    aim: list = []  # (point, cm): the contact's target where the catch point is out of reach (below); the catch point itself if empty
    contact: list[PointConstraint] = []  # the contact's two rows (the midpoint, the spacing), as ``build`` made them last

    def build(gen: Generation) -> list[PointConstraint]:
        missing.clear()  # said once, however often the solve runs
        task = []
        if constraints and ball:
            catch, _ = catch_in_motion_units(model.factor_names, np.array(list(gen.factors.values())), model.factor_units, unit)
            near = contact_constraints(gen.motion, gen.segments, catch, unit, aim=aim[0] if aim else None)
            contact[:] = near[:2]
            task = near + feet_constraints(gen.motion, unit)  # the floor under them: ``floor_constraints``, below
            missing.extend(_missing_points(gen.motion.skeleton))
            if contact_segment(gen.segments) is None:  # was silent: a catch without the catch
                missing.append(f"the sequence {' '.join(s.name for s in gen.segments)} has no '{CONTACT_PRIMITIVE}': the "
                               "catch's contact and holding constraints are not applied (no frame is the contact)")
            far = _far_pull(gen.motion, gen.segments, catch, unit)
            if far is not None:
                missing.append(far)
        return task + list(pins) + floor

    told = [progress]  # the aimed solve below is the search for the nearest motion: told as "reach" throughout

    def run() -> Generation:
        return generate_detailed(model, factors, frames, sequence, allow_extrapolation, primitive_frames, max_frames,
                                 constraints=build if (constraints and ball) or pins else None, cancel=cancel, progress=told[0])

    def solved() -> Generation:  # the solve, then the floor as an active set: solved again with the frames below pinned
        floor.clear()
        gen = run()  # (which checks the pins)
        mine = {(c.points[0], c.frame) for c in pins if len(c.points) == 1 and 1 in c.axes}  # a foot height the user pins: theirs
        for done in range(FLOOR_ROUNDS + 1 if constraints and ball else 0):
            if gen.unconstrained is None:
                break
            more = floor_constraints(gen.motion, gen.unconstrained, unit, pinned={(c.points[0], c.frame) for c in floor} | mine)
            if not more:
                break
            if done == FLOOR_ROUNDS:  # said, not left silent
                points = sorted({c.points[0] for c in more})
                missing.append(f"the floor: {', '.join(points)} still more than {FLOOR_CM:g} cm below it at {len({c.frame for c in more})} "
                               f"frame(s) from frame {min(c.frame for c in more)} after {FLOOR_ROUNDS} more solves")
                break
            floor.extend(more)
            gen = run()
        return gen

    gen = solved()
    miss = _contact_miss_cm(gen, contact, unit)
    if miss is not None and miss[0] > AIM_FROM_CM and not pins:  # short of the ball: aimed at the nearest point any pose reaches
        reach = nearest_reach(model, gen, cancel=cancel, progress=progress)
        if reach is not None and reach.feasible and reach.midpoint_cm < miss[0] - AIM_GAIN_CM:
            first, said, asked = gen, list(missing), contact[0]
            aim.append((reach.midpoint, reach.midpoint_cm))
            told[0] = None if progress is None else (lambda phase: progress("reach"))
            aimed = solved()
            got = _contact_miss_cm(aimed, contact, unit, asked.target)
            if got is not None and got[0] <= miss[0] and np.hypot(*got) < np.hypot(*miss) - AIM_GAIN_CM:  # nearer, both rows
                text = (f"{unmet_prefix(asked.label)}{length_text(got[0] / unit, unit)} remain: the catch point is out "
                        f"of the arms' reach — no pose of the contact frame with the hands a ball's diameter apart, standing where "
                        f"the feet stand, above the floor and within the joints' training range, brings their midpoint nearer than "
                        f"{reach.midpoint_cm:.3g} cm (catch.nearest_reach); the motion aimed there is returned "
                        f"({miss[0]:.3g} cm aimed at the catch point itself)")
                gen = _as_asked(aimed, contact[0], asked, got[0] / unit, text)
            else:
                gen, missing[:] = first, said
    out = CatchGeneration(**{f: getattr(gen, f) for f in Generation.__dataclass_fields__})
    keeps = sum(s.name == CONTACT_PRIMITIVE for s in gen.segments)
    if ball and keeps > 1:  # was silent: a second keep that holds nothing (with constraints or without)
        missing.append(f"the sequence has {keeps} '{CONTACT_PRIMITIVE}' primitives: only the first is the catch "
                       "(its contact, holding and the ball); the ball is caught once, the others hold no ball")
    out = replace(out, warnings=tuple(out.warnings) + tuple(missing))
    if not ball:
        return out
    catch, velocity = catch_in_motion_units(model.factor_names, np.array(list(gen.factors.values())), model.factor_units, unit)
    path, contact = ball_path(gen.motion, gen.segments, catch, velocity, unit)
    if not np.all(np.isfinite(path) | np.isnan(path)):  # NaN marks a hidden ball; ±inf is an overflow
        raise MrhmmError("the ball's path at these factors is not finite: too far outside the training range to generate")
    return replace(out, motion=check_finite(gen.motion), ball=path, contact_frame=contact)


#: a catch whose hands end further than this from the catch point (cm) asks the reach oracle for the nearest point any
#: pose reaches (``catch.nearest_reach``: ~1 s, on a path that has taken seconds already), and is solved again aimed
#: there where that is more than AIM_GAIN_CM nearer; the aimed motion is kept where its hands' midpoint is no further
#: from the ball and the contact's two rows together (√(midpoint² + spacing²): the midpoint's miss, the hands' distance
#: from a ball's diameter apart) end more than AIM_GAIN_CM nearer. Measured (2026-12-25): seed 0's lower ball 8.92 →
#: 5.03 cm (the oracle's pose 4.16); three of the viewer's low slider corners 21.2–23.5 → 15.3–21.4 cm; the oracle
#: 0.5–1.7 s on an idle machine. Not with pins of the user's: the oracle's pose knows nothing of them
AIM_FROM_CM = 1.0
AIM_GAIN_CM = 0.5


def _as_asked(gen: Generation, aimed: PointConstraint, asked: PointConstraint, remaining: float, text: str) -> Generation:
    """``gen`` solved with the contact ``aimed`` at the reach oracle's point, told as asked: its constraints with the
    contact ``asked`` (at the catch point) in its place and ``remaining`` (length units) its distance, and the solve's
    warning about the aimed row replaced by ``text`` — so OUT.json's largest remaining distance and the warnings give
    the hands' distance from the ball, not from the aim."""
    k = next(i for i, c in enumerate(gen.constraints) if c is aimed)
    left = np.array(gen.remaining, dtype=float)
    left[k] = remaining
    said = tuple(text if w.startswith(unmet_prefix(aimed.label)) else w for w in gen.warnings)
    return replace(gen, constraints=gen.constraints[:k] + (asked,) + gen.constraints[k + 1 :], remaining=left,
                   warnings=said if text in said else said + (text,))


def _contact_miss_cm(gen: Generation, contact: list[PointConstraint], unit: float,
                     catch: np.ndarray | None = None) -> tuple[float, float] | None:
    """(cm) The hands' midpoint to the catch point at the contact frame, and how far the hands are from a ball's
    diameter apart there: the contact's two rows' remaining distances as the solve measured them (``catch`` None: the
    midpoint's target was the catch point), else the midpoint measured against ``catch`` (motion units) by forward
    kinematics of that frame alone; None where ``gen`` was not solved under ``contact``."""
    if len(contact) < 2 or gen.remaining is None:
        return None
    at = [next((i for i, c in enumerate(gen.constraints) if c is row), None) for row in contact]  # the first two, as ``build`` puts them
    if None in at:
        return None
    spacing = float(gen.remaining[at[1]]) * unit
    if catch is None:
        return float(gen.remaining[at[0]]) * unit, spacing
    from .hands import hand_points, miss_distance

    c = contact[0].frame
    return miss_distance(hand_points(gen.motion.slice(c, c + 1)), 0, catch) * unit, spacing


#: the model's own hands further than this fraction of the body's height from the catch point (about an arm's length):
#: said. Measured: the built-in corpus' unseen balls of seeds 0–2 at most 13 cm inside the training range and 20 cm
#: outside it (bodies of 168–169 cm); the CMU example's three-take model 264 cm on average, which the constraints
#: then pulled the body through at 5× the unconstrained jerk, its feet skating (README, "Real motion capture")
FAR_PULL = 1 / 3


def _far_pull(motion: Motion, segments, catch: np.ndarray, unit: float) -> str | None:
    """A warning where the unconstrained motion's hands are further than FAR_PULL × the body's height (its largest
    vertical extent at the first, the contact and the last frame: a catch starts and ends standing) from the catch
    point at the contact frame; None otherwise, or without hands. The height is that of the model's joints (an
    upper-body `--joints` model's is its hips to its head, ~85 cm). Forward kinematics of those three frames only:
    0.25 ms for every frame of a 100-frame catch, on a path whose whole budget is 2 ms."""
    from ..motion.skeleton import forward_kinematics
    from .hands import hand_point_rows, miss_distance

    rows, keep = hand_point_rows(motion.skeleton), contact_segment(segments)
    if rows is None or keep is None or keep.start >= motion.n_frames:
        return None
    c = keep.start
    joints, ends, _ = forward_kinematics(motion.skeleton, motion.values[[c, 0, motion.n_frames - 1]])
    y = joints[..., 1]
    height = float(np.max(y.max(axis=1) - y.min(axis=1)))
    d = miss_distance(np.concatenate([joints[0], ends[0]])[rows][None], 0, catch)
    if not d > FAR_PULL * height:
        return None
    return (f"the model's own hands are {d * unit:.0f} cm from the catch point at the contact frame, more than a third of the "
            f"body's height (its joints span {height * unit:.0f} cm, top to bottom): the constraints pull the body that far, "
            "which seldom looks natural (few takes near these factors?); constraints=False (--no-constraints) gives the "
            "model's own motion")


def _missing_points(sk) -> list[str]:
    """What a model's skeleton lacks for the catch's constraints (a model trained on `--joints` without the arms or
    legs): each a warning, where they were left out without a word."""
    from .constraints import FEET
    from .hands import hand_point_names

    out = []
    if hand_point_names(sk) is None:
        out.append("the model's skeleton has no LeftHand or RightHand: the catch's contact and holding constraints are not applied")
    if not any(f in sk.names for f in FEET):
        out.append(f"the model's skeleton has no {' or '.join(FEET)}: the planted-feet constraints are not applied")
    return out


def generate(model: Model, factors: Mapping[str, float] | None = None, frames: int | None = None,
             sequence: str | tuple[str, ...] | None = None, allow_extrapolation: bool = False,
             constraints: Sequence[PointConstraint] | bool = True, *, cancel: threading.Event | None = None, progress: Callable[[str], None] | None = None) -> Motion:
    """``mrhmm.generate``: a motion for the given factors; for a catch model, under the catch's constraints.

    constraints: True (default) — a catch model's contact, holding and planted feet; False — plain MLPG (the
    paper's); a list of PointConstraints (``mrhmm.pin``, …) — those, added to the catch's. A constraint that cannot
    be met gives a UserWarning with the remaining distance, and the nearest motion found. cancel, progress: as
    ``generate_detailed``'s (a ``threading.Event`` that stops the constrained solve, ``mrhmm.Cancelled``; a callable told
    "solve" or "reach" before each of its iterations).
    """
    check_model(model)
    if isinstance(constraints, np.bool_) or (isinstance(constraints, np.ndarray) and constraints.shape == () and constraints.dtype == bool):
        constraints = bool(constraints)
    elif isinstance(constraints, PointConstraint):  # one, not in a list
        constraints = [constraints]
    elif not isinstance(constraints, bool) and (isinstance(constraints, (str, bytes)) or not isinstance(constraints, Iterable)):
        raise MrhmmError(f"constraints must be True, False or a list of PointConstraints (mrhmm.pin, …), got {str(constraints)[:80]!r}")
    if constraints is False or (constraints is True and not has_ball(model.factor_names)):
        return plain_generate(model, factors, frames, sequence, allow_extrapolation, cancel=cancel)  # which checks it
    pins = () if isinstance(constraints, bool) else tuple(constraints)
    gen = generate_catch(model, factors, frames, sequence, allow_extrapolation, constraints=constraints is not False, pins=pins,
                         cancel=cancel, progress=progress)
    for w in gen.warnings:  # the factors' range, constraints that could not be met, a motion too long for them
        warnings.warn(w, stacklevel=2)
    return gen.motion



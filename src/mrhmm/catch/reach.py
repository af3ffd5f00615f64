"""How near the hands can come to the catch point: an oracle for "the ball within the arms' reach".

A constrained catch that leaves the hands short of the ball (``generate_catch`` warns "cannot be met") may be short
because no body standing where the model stands can reach it, or because the solve found a worse motion than there
is. ``nearest_reach`` tells the two apart. For the pose x (D,) of the contact frame c alone it solves

    min_x  ‖m(x) − b‖²  m: the hands' midpoint, b the catch point (``contact_constraints``' contact row)
    s.t.   s(x) = 0     the hands a ball's diameter apart along their direction (its spacing row: hands that hold it)
           f(x) = 0     the feet's pins at c (``feet_constraints`` of the unconstrained motion: each planted foot where
                           the model plants it, a stepping foot on its step's path)
           y_p(x) ≥ h_p − FLOOR_CM     for every foot point p (ankles, toes): the floor (``floor_heights``)
           lo_d ≤ x_d ≤ hi_d           every rotation value within the bounds the constrained solve keeps: the
                                       training range, widened to the unconstrained value where that lies outside

by ``generation.reach.nearest_pose`` (SLSQP) from the unconstrained pose, the generated pose and ``starts`` − 2
poses drawn uniformly within the bounds (the root's position: the generated one's), and returns the best feasible one.
It relaxes the solve's floor: the solve pins a foot point that went below h − FLOOR_CM at h exactly (the oracle only
keeps it above h − FLOOR_CM). On the hands it asks more than the solve: they stay a ball's diameter apart, where the
solve's search for the nearest motion may give that up with the contact (2 of the viewer's 16 corner catches leave it
1.5 and 7.0 cm off). So its bound is one for motions that hold the ball between the hands: a verdict "out of reach"
holds for them under the solve's rules, and where a generated pose gave the spacing up the oracle's distance may
exceed the solve's own (its generated start is then not feasible). The problem is static — nothing of the model's likelihood or of the frames around c — so it asks
only what the body can reach from where its feet are, within the joints' training range and above the floor: its
optimum bounds from below the contact distance of every motion that keeps those rules (up to SLSQP's local minima,
which the starts guard against; on the evaluation's lower ball of seed 0 the sixteen starts end between 4.16 and
4.79 cm). "Within the arms' reach" is ``Reach.midpoint_cm`` ≤ a distance: 2 cm in the evaluation (its hands-to-ball measure).
``generate_catch`` uses it too: a catch left short is solved again aimed at ``Reach.midpoint`` (catch.generate, AIM_FROM_CM).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import Cancelled, MrhmmError
from ..generation.generate import Generation
from ..generation.reach import distance, distance_rows, nearest_pose
from ..model.model import Model
from .constraints import FLOOR_CM, contact_constraints, feet_constraints, floor_heights
from .factors import catch_in_motion_units, contact_segment, has_ball

STARTS = 16  # SLSQP runs: the unconstrained and the generated pose, and 14 random ones


@dataclass(frozen=True, eq=False)
class Reach:
    """The nearest reach found: ``midpoint_cm`` the hands' midpoint to the catch point (cm; what the evaluation's
    "hands to ball at contact" measures), the hands a ball's diameter apart; ``contact_cm`` the contact's rows
    together (the midpoint's and the spacing's: ≈ midpoint_cm); ``pose`` (D,) the static vector of the contact frame
    that reaches it; ``midpoint`` (3,) its hands' midpoint (motion units: where ``generate_catch`` aims a catch out of
    reach); ``frame`` the contact frame; ``feasible`` the SLSQP runs that ended feasible (0: none did, the generated
    pose is given, and the distances are its own, no verdict)."""

    contact_cm: float
    midpoint_cm: float
    pose: np.ndarray
    midpoint: np.ndarray
    frame: int
    feasible: int


def nearest_reach(model: Model, gen: Generation, starts: int = STARTS, seed: int = 0, *,
                  cancel: threading.Event | None = None, progress: Callable[[str], None] | None = None) -> Reach | None:
    """The nearest the hands can come to the catch point of ``gen`` (a constrained ``generate_catch`` of ``model``)
    at its contact frame, standing where its feet stand (see the module doc); None for a model without the catch's
    factors, a generation without a contact frame, hands or an unconstrained motion (``constraints=False``).
    starts: SLSQP runs (at least 1: the unconstrained pose; 2 adds the generated one; more add random poses);
    seed: the random poses'; cancel, progress: as ``generate_catch``'s (checked, and told "reach", before each start)."""
    if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or starts < 1:
        raise MrhmmError(f"`starts` must be a whole number of at least 1, got {starts!r}")
    keep = contact_segment(gen.segments)
    if not has_ball(model.factor_names) or keep is None or gen.unconstrained is None or keep.start >= gen.motion.n_frames:
        return None
    unit, rep = model.unit_cm, model.representation
    catch, _ = catch_in_motion_units(model.factor_names, np.array(list(gen.factors.values())), model.factor_units, unit)
    c = keep.start
    contact = contact_constraints(gen.unconstrained, gen.segments, catch, unit, holding=False)
    if not contact:
        return None
    feet = [k for k in feet_constraints(gen.unconstrained, unit) if k.frame == c]
    floor = [(p, h - FLOOR_CM / unit) for p, h in floor_heights(gen.unconstrained).items()]
    xu, xg = rep.encode(gen.unconstrained)[c], rep.encode(gen.motion)[c]
    lo, hi = model.static_bounds()
    lo, hi = np.minimum(lo, xu), np.maximum(hi, xu)  # as the constrained solve widens them (``solve_constrained``)
    rng = np.random.default_rng(seed)
    rot = np.arange(rep.dim) < rep.dim - 3
    firsts = [xu, xg] + [np.where(rot, rng.uniform(lo, hi), xg) for _ in range(starts - 2)]

    def tick() -> None:
        if cancel is not None and cancel.is_set():
            raise Cancelled("the reach search cancelled by its caller")
        if progress is not None:
            progress("reach")

    found = nearest_pose(rep, contact[:1], firsts[:starts], contact[1:] + feet, floor, lo, hi, tick=tick)  # hands a ball apart
    x = xg if found.x is None else found.x
    mid = distance_rows(rep, contact[:1], x) + contact[0].target
    return Reach(distance(rep, contact, x) * unit, distance(rep, contact[:1], x) * unit, x, mid, c, found.feasible)

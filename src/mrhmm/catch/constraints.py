"""The catch's kinematic constraints for constrained generation (generation.constrained): contact, holding, planted feet, the floor.

* contact: at the contact frame c (the first frame of ``keep``) the midpoint of the hand points is at the catch
  point and the hands are a ball's diameter apart, on either side of it (along the direction the model's own
  hands have there);
* holding: through ``keep`` the hands keep that offset from each other, so the ball between them stays in the
  palms while it moves with them (the ball's path follows the hands' midpoint, catch.ball);
* feet: where the model's own (unconstrained) motion has a foot planted — within PLANTED_CM = 5 cm of its lowest
  height (eval.metrics.foot_skating counts within 2 cm; measured on the built-in corpus, 2 cm left 0.03 cm/frame of
  skating on unseen balls and 5 cm 0.01) — the foot stands still (the root's position is free, so pinning the
  height too keeps the body from rising off the floor to reach). Where the model's foot moves over such a stretch
  — the performer steps wide for a wide ball, and the model, averaging takes with and without the step, slides
  half of one — the stretch is cut into at most MAX_STANCES stances (``stances``: the least-squares split into the
  fewest pieces for which that split keeps each piece's points within STEP_CM of its mean, by exact dynamic
  programming); each stance is pinned at its mean point in all three coordinates at every frame, and the
  2 × STEP_FRAMES frames between two are a step (``step_constraints``): lift-off over the stance it leaves, a swing
  STEP_LIFT_CM off the floor, touch-down over the next; so are fewer frames than a step's between two such stretches
  (the model lifts the foot for a moment), widened to a step's. (Measured on 20 unseen balls each of seeds 0, 1 and 2: one
  point per stretch, as before, raised the joint error above the unconstrained motion's on seed 2, 2.35 against
  2.25 cm; with the steps 2.18 / 1.96 / 2.09. A step that slid along the floor, or only lifted at its middle frame,
  left 0.03–0.06 cm/frame of skating: the foot moved sideways while still within 2 cm of the floor.)
* floor: no foot point (the foot joint, its toe) more than FLOOR_CM below the lowest height the model's own motion
  gives it — the frames a solve leaves below are pinned at that height and the motion solved again
  (``floor_constraints``, an active set run by ``generate_catch``).
"""

from __future__ import annotations

from collections.abc import Sequence
from itertools import pairwise

import numpy as np

from ..errors import MrhmmError
from ..generation.constrained import END, PointConstraint, midpoint, offset, pins
from ..io.labels import Segment
from ..motion.motion import Motion
from ..motion.skeleton import forward_kinematics
from .ball import BALL_RADIUS_CM
from .factors import contact_segment
from .hands import hand_point_names

FEET = ("LeftFoot", "RightFoot")
PLANTED_CM = 5.0  # a foot within this of its lowest height in the unconstrained motion is planted (wider than the
# 2 cm eval.metrics.foot_skating counts by: the constrained body moves the feet, and a slide a few cm up still skates)
MAX_FOOT_FRAMES = 1000  # pinned frames per foot at most (a longer motion pins every k-th planted frame)
MAX_STANCE_FRAMES = 400  # a planted stretch longer than this is split into stances on a coarser grid (``stances``)
MAX_HOLD_FRAMES = 50  # held frames constrained at most (likewise)
FEET_PRIORITY = 100.0  # where a catch point is out of reach, the feet stay on the floor and the arms reach as far as they can
MAX_STANCES = 3  # a stretch is at most: the stance, a step out to the ball's side, the step back
STEP_CM = 4.0  # a stance's points within this of its mean (the model's smeared steps move the foot 5–16 cm; tried 1.5
# and 3 cm: more, shorter stances, more steps, and more joint error)
STEP_FRAMES = 4  # a step's frames on either side of a stance's change (tried 2 and 3: the foot moved as fast as a
# jolt, the motion 1.2–1.6 × as jerky as the performer)
STEP_HOLD = 2  # a step's first and last frames over the stance it leaves / reaches (``step_constraints``)
FLOOR_CM = 0.5  # a foot point this far below the model's own lowest height for it is through the floor (floor_constraints)
FLOOR_ROUNDS = 3  # solves again with the floor's pins at most (``generate_catch``)
STEP_LIFT_CM = 3.0  # a step's height at its middle above the line between its stances: a step, not a slide along the
# floor (clear of the 2 cm band eval.metrics.foot_skating counts as planted; 5 cm made the motion jerkier and no better)


def planted_runs(heights: np.ndarray, threshold: float, min_length: int = 2) -> list[tuple[int, int]]:
    """Stretches [start, end) of frames whose height (F,) is within ``threshold`` of the lowest, at least ``min_length`` long."""
    low = heights <= heights.min() + threshold
    edges = np.flatnonzero(np.diff(np.concatenate([[0], low.astype(int), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_length]


def contact_constraints(motion: Motion, segments: Sequence[Segment], catch: np.ndarray, unit_cm: float = 1.0,
                        holding: bool = True, aim: tuple[np.ndarray, float] | None = None) -> list[PointConstraint]:
    """Contact at the first frame of ``keep`` and (``holding``) the hands' offset kept through ``keep``; [] without hands or keep.
    aim: (point (3,) in motion units, its distance from ``catch`` in cm) — the contact's target where the catch point
    is out of the arms' reach (``generate_catch``: the nearest point the reach oracle's pose brings the hands to)."""
    names = hand_point_names(motion.skeleton)
    keep = contact_segment(segments)
    if names is None or keep is None or keep.start >= motion.n_frames:
        return []
    from ..motion.skeleton import forward_kinematics
    from .hands import hand_point_rows

    c = keep.start
    joints, ends, _ = forward_kinematics(motion.skeleton, motion.values[c : c + 1])
    hands = np.concatenate([joints[0], ends[0]])[hand_point_rows(motion.skeleton)]
    sep = hands[0] - hands[1]
    sep = sep / np.linalg.norm(sep) if np.linalg.norm(sep) > 1e-9 else np.array([1.0, 0.0, 0.0])
    sep = sep * 2.0 * BALL_RADIUS_CM / unit_cm
    left, right = names
    contact = (midpoint(left, right, c, catch, name=f"contact (hands' midpoint at the catch point, frame {c})") if aim is None else
               midpoint(left, right, c, aim[0], name=f"contact (hands' midpoint as near the catch point as the body reaches, "
                                                     f"{aim[1]:.3g} cm from it, frame {c})"))
    out = [contact,
           offset(left, right, c, sep, name=f"hands a ball's diameter apart at frame {c}")]
    if holding:
        held = range(c + 1, min(keep.end, motion.n_frames))
        stride = max(1, -(-len(held) // MAX_HOLD_FRAMES))
        out += [offset(left, right, t, sep, name=f"ball held between the hands at frame {t}") for t in held[::stride]]
    return out


def stances(xz: np.ndarray, tolerance: float, most: int = MAX_STANCES) -> list[tuple[int, int]]:
    """Consecutive pieces [a, b) of a foot's horizontal path xz (n, 2), at most ``most``: for j = 1, 2, … the
    least-squares split into j pieces (dynamic programming over the split points, exact:
    D_j(b) = min_a D_{j−1}(a) + Σ_{t∈[a,b)} |x_t − x̄_{a:b}|²), the first whose pieces each keep their points within
    ``tolerance`` (per axis) of their mean; with none, ``most`` pieces. (Another split into fewer pieces may meet
    the tolerance where the least-squares one does not: this is the least-squares rule, not the fewest pieces.)
    The dynamic programme is O(n²) in time and memory; a stretch of more than MAX_STANCE_FRAMES frames is split on
    every k-th frame (k the smallest that brings it within), its split points then k frames apart at most."""
    n = len(xz)
    if n > MAX_STANCE_FRAMES:
        k = -(-n // MAX_STANCE_FRAMES)
        coarse = stances(xz[::k], tolerance, most)
        edges = [0, *(min(k * q, n) for _, q in coarse[:-1]), n]
        return list(pairwise(edges))
    if not n or np.abs(xz - xz.mean(axis=0)).max() <= tolerance:  # one piece does (the rule's j = 1), no programme needed
        return [(0, n)]
    c1 = np.concatenate([np.zeros((1, 2)), np.cumsum(xz, axis=0)])
    c2 = np.concatenate([[0.0], np.cumsum(np.sum(xz**2, axis=1))])
    a, b = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")  # cost[a, b]: the piece [a, b)
    with np.errstate(invalid="ignore", divide="ignore"):
        s = c1[b] - c1[a]
        cost = np.where(b > a, c2[b] - c2[a] - np.sum(s**2, axis=-1) / np.maximum(b - a, 1), np.inf)
    D, back = cost[0].copy(), []  # D[b]: the best split of [0, b) into j pieces
    for j in range(1, most + 1):
        if j > 1:
            total = D[:, None] + cost
            back.append(np.argmin(total, axis=0))
            D = total[back[-1], np.arange(n + 1)]
        edges = [n]
        for arg in reversed(back):
            edges.append(int(arg[edges[-1]]))
        pieces = list(pairwise([0, *edges[::-1]]))
        if j == most or all(np.abs(xz[p:q] - xz[p:q].mean(axis=0)).max() <= tolerance for p, q in pieces):
            return pieces
    return [(0, n)]


def step_constraints(foot: str, start: int, end: int, before: np.ndarray, after: np.ndarray, unit_cm: float = 1.0) -> list[PointConstraint]:
    """A step over the free frames [start, end) between two stances at ``before`` and ``after`` (3,): the height
    follows the line between the stances plus STEP_LIFT_CM · sin(π j / (n + 1)) at the j-th of the n frames; the
    first and last STEP_HOLD frames keep the foot over the stance it leaves or reaches (lift-off and touch-down, so
    that the foot moves sideways only off the floor); in between it swings free."""
    n = end - start
    j = np.arange(1, n + 1)
    f = j / (n + 1)
    targets = np.zeros((n, 3))
    targets[:, 1] = before[1] + f * (after[1] - before[1]) + STEP_LIFT_CM / unit_cm * np.sin(np.pi * f)
    leaving, reaching = j <= STEP_HOLD, j > n - STEP_HOLD
    targets[:, [0, 2]] = np.where(leaving[:, None], before[[0, 2]], np.where(reaching[:, None], after[[0, 2]], 0.0))
    axes = [(0, 1, 2) if a or b else (1,) for a, b in zip(leaving, reaching)]
    frames = range(start, end)
    return pins(foot, frames, targets, axes, [f"{foot} stepping at frame {t}" for t in frames], FEET_PRIORITY)


def feet_constraints(motion: Motion, unit_cm: float = 1.0, feet: Sequence[str] = FEET, height_stride: int = 1) -> list[PointConstraint]:
    """Each planted stretch of each foot (planted_runs) split into its stances (``stances``), each pinned at its mean
    position: horizontally (X, Z) at every frame, the height at every ``height_stride``-th frame and the last (every
    frame by default: with every 5th, a hand pinned metres out of reach lifted the feet 1.2 m between those frames,
    even with the feet met exactly); the 2 × STEP_FRAMES frames between two stances are a step (``step_constraints``).
    Two stretches with fewer frames than a step between them (the model lifts the foot for a moment) are a step too,
    the free frames widened to one by taking frames off the stances on either side: left free, a foot that had to
    travel 10 cm in 3 frames between two pins slid along the floor (a ball inside the training range, 2.7 cm/frame);
    not where the planted frames are strided (a motion of thousands of frames: the pins' bound holds).
    A foot planted for more than MAX_FOOT_FRAMES frames in all is pinned at every k-th of them (bounded cost)."""
    sk = motion.skeleton
    present = [f for f in feet if f in sk.names]
    if not present:
        return []
    pos = motion.positions()[:, [sk.index(f) for f in present]]
    out = []
    for k, foot in enumerate(present):
        runs = planted_runs(pos[:, k, 1], PLANTED_CM / unit_cm)
        stride = max(1, -(-sum(b - a for a, b in runs) // MAX_FOOT_FRAMES))  # 1 for any catch of a few seconds
        kept, stepped = [], []  # every stance of the foot in time order [lo, hi); stepped[i]: a step between i − 1 and i
        for a, b in runs:
            pieces = [(a + p, a + q) for p, q in stances(pos[a:b, k][:, [0, 2]], STEP_CM / unit_cm)]
            # each stance's frames with its steps' taken off; a stance shorter than its steps is passed through
            inner = [(min(p + (STEP_FRAMES if i > 0 else 0), q), max(q - (STEP_FRAMES if i < len(pieces) - 1 else 0), p))
                     for i, (p, q) in enumerate(pieces)]
            here = [[lo, hi] for lo, hi in inner if hi > lo] or [[a, b]]
            if kept and stride == 1 and here[0][0] - kept[-1][1] < 2 * STEP_FRAMES:  # a short lift between two stretches: a step
                short = 2 * STEP_FRAMES - (here[0][0] - kept[-1][1])
                before = min((short + 1) // 2, kept[-1][1] - kept[-1][0] - 1)  # each stance keeps a frame at least
                kept[-1][1] -= before
                here[0][0] += min(short - before, here[0][1] - here[0][0] - 1)
                stepped.append(True)
            elif kept:
                stepped.append(False)  # off the floor for longer than a step: the model's own swing
            stepped += [True] * (len(here) - 1)
            kept += here
        targets = [pos[lo:hi, k].mean(axis=0) for lo, hi in kept]
        for i, (lo, hi) in enumerate(kept):
            if i > 0 and stepped[i - 1]:  # the step from the stance before: lift-off, swing, touch-down over the frames between
                out += step_constraints(foot, kept[i - 1][1], lo, targets[i - 1], targets[i], unit_cm)
            frames = sorted(set(range(lo, hi, stride)) | {hi - 1})
            tall = set(frames[::height_stride]) | {hi - 1}
            out += pins(foot, frames, np.broadcast_to(targets[i], (len(frames), 3)), [(0, 1, 2) if t in tall else (0, 2) for t in frames],
                        [f"{foot} planted at frame {t}" for t in frames], FEET_PRIORITY)
    return out


def floor_constraints(motion: Motion, unconstrained: Motion, unit_cm: float = 1.0, feet: Sequence[str] = FEET,
                      pinned: set[tuple[str, int]] = frozenset()) -> list[PointConstraint]:
    """The floor under a constrained ``motion``: each foot point (the foot joint, and its toe: ``_toe``) at every frame
    where it is more than FLOOR_CM below the lowest height the model's own ``unconstrained`` motion ever gives it,
    pinned at that height (its Y only, priority FEET_PRIORITY). The constraints must not push a foot through the floor
    the model stands on: a catch below the training range was met by crouching through the legs, the ankles 8–13 cm
    under it and the toes up to 20 (a helper's audit), and inside the range a pinned ankle let its toe tip 2.9 cm into
    it. (point, frame) pairs in ``pinned`` are left out (pinned already). Used as an active set (``generate_catch``):
    the solve again with these, until no frame is below."""
    out = []
    heights = _foot_heights(motion, feet)
    for point, floor in floor_heights(unconstrained, feet).items():
        frames = [int(t) for t in np.flatnonzero(heights[point] < floor - FLOOR_CM / unit_cm) if (point, int(t)) not in pinned]
        if frames:
            out += pins(point, frames, np.array([0.0, floor, 0.0]), (1,),
                        [f"{point} above the floor at frame {t}" for t in frames], FEET_PRIORITY)
    return out


def floor_heights(unconstrained: Motion, feet: Sequence[str] = FEET) -> dict[str, float]:
    """The floor of ``floor_constraints``: per foot point (the foot joint, its toe: ``_toe``) the lowest height the
    model's own ``unconstrained`` motion gives it (a point may go FLOOR_CM below it)."""
    return {point: float(y.min()) for point, y in _foot_heights(unconstrained, feet).items()}


def _foot_heights(motion: Motion, feet: Sequence[str] = FEET) -> dict[str, np.ndarray]:
    """Per foot point (each foot of ``feet`` in the skeleton, then its toe where it has one) its height (F,)."""
    sk = motion.skeleton
    joints, ends, _ = forward_kinematics(sk, motion.values)
    out = {}
    for foot in (f for f in feet if f in sk.names):
        for point in (foot, _toe(sk, foot)):
            if point is not None:
                out[point] = ends[:, sk.end_site(point[: -len(END)]), 1] if point.endswith(END) else joints[:, sk.index(point), 1]
    return out


def _toe(sk, foot: str) -> str | None:
    """The point below a foot that its toes are: the foot's End Site, else its one child joint (a toe joint); None."""
    try:
        sk.end_site(foot)
        return foot + END
    except MrhmmError:
        pass
    children = [n for n, p in zip(sk.names, sk.parents) if p >= 0 and sk.names[p] == foot]
    return children[0] if len(children) == 1 else None

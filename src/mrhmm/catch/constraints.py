"""The catch's kinematic constraints for constrained generation (generation.constrained): contact, holding, planted feet.

* contact: at the contact frame c (the first frame of ``keep``) the midpoint of the hand points is at the catch
  point and the hands are a ball's diameter apart, on either side of it (along the direction the model's own
  hands have there);
* holding: through ``keep`` the hands keep that offset from each other, so the ball between them stays in the
  palms while it moves with them (the ball's path follows the hands' midpoint, catch.ball);
* feet: where the model's own (unconstrained) motion has a foot planted — within PLANTED_CM = 5 cm of its lowest
  height (eval.metrics.foot_skating counts within 2 cm; measured on the built-in corpus, 2 cm left 0.03 cm/frame of
  skating on unseen balls and 5 cm 0.01) — the foot stays at one point for the whole stretch (the root's
  position is free, so pinning the height too keeps the body from rising off the floor to reach).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..generation.constrained import PointConstraint, midpoint, offset, pin
from ..io.labels import Segment
from ..motion.motion import Motion
from .ball import BALL_RADIUS_CM
from .factors import contact_segment
from .hands import hand_point_names

FEET = ("LeftFoot", "RightFoot")
PLANTED_CM = 5.0  # a foot within this of its lowest height in the unconstrained motion is planted (wider than the
# 2 cm eval.metrics.foot_skating counts by: the constrained body moves the feet, and a slide a few cm up still skates)
MAX_FOOT_FRAMES = 1000  # pinned frames per foot at most (a longer motion pins every k-th planted frame)
MAX_HOLD_FRAMES = 50  # held frames constrained at most (likewise)
FEET_PRIORITY = 100.0  # where a catch point is out of reach, the feet stay on the floor and the arms reach as far as they can


def planted_runs(heights: np.ndarray, threshold: float, min_length: int = 2) -> list[tuple[int, int]]:
    """Stretches [start, end) of frames whose height (F,) is within ``threshold`` of the lowest, at least ``min_length`` long."""
    low = heights <= heights.min() + threshold
    edges = np.flatnonzero(np.diff(np.concatenate([[0], low.astype(int), [0]])))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_length]


def contact_constraints(motion: Motion, segments: Sequence[Segment], catch: np.ndarray, unit_cm: float = 1.0,
                        holding: bool = True) -> list[PointConstraint]:
    """Contact at the first frame of ``keep`` and (``holding``) the hands' offset kept through ``keep``; [] without hands or keep."""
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
    out = [midpoint(left, right, c, catch, name=f"contact (hands' midpoint at the catch point, frame {c})"),
           offset(left, right, c, sep, name=f"hands a ball's diameter apart at frame {c}")]
    if holding:
        held = range(c + 1, min(keep.end, motion.n_frames))
        stride = max(1, -(-len(held) // MAX_HOLD_FRAMES))
        out += [offset(left, right, t, sep, name=f"ball held between the hands at frame {t}") for t in held[::stride]]
    return out


def feet_constraints(motion: Motion, unit_cm: float = 1.0, feet: Sequence[str] = FEET, height_stride: int = 5) -> list[PointConstraint]:
    """Each planted stretch of each foot (planted_runs) pinned at its mean position: horizontally (X, Z) at every frame,
    the height at every ``height_stride``-th frame and the last (enough to keep the body from rising off the floor).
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
        for a, b in runs:
            target = pos[a:b, k].mean(axis=0)
            frames = sorted(set(range(a, b, stride)) | {b - 1})
            tall = set(frames[::height_stride]) | {b - 1}
            out += [pin(foot, t, target, axes=(0, 1, 2) if t in tall else (0, 2), name=f"{foot} planted at frame {t}", priority=FEET_PRIORITY)
                    for t in frames]
    return out


def catch_constraints(motion: Motion, segments: Sequence[Segment], catch: np.ndarray, unit_cm: float = 1.0, feet: bool = True,
                      holding: bool = True) -> list[PointConstraint]:
    """Contact, holding and planted feet for a catch generated as ``motion`` (the unconstrained MLPG motion)."""
    out = contact_constraints(motion, segments, catch, unit_cm, holding)
    return out + (feet_constraints(motion, unit_cm) if feet else [])

"""The simulated performer's body: a 19-joint skeleton in cm (Y up, facing +Z) and analytic two-bone IK.

Joints are named like the moving joints of the CMU files; every joint has Z X Y rotation channels.
Each hand has an End Site at the palm centre: the *hand point*.
"""

from __future__ import annotations

import numpy as np

from ..motion.skeleton import Skeleton

ZXY = ("Zrotation", "Xrotation", "Yrotation")

#: (name, parent, offset in cm). The performer faces +Z; their left is +X.
JOINTS: tuple[tuple[str, str | None, tuple[float, float, float]], ...] = (
    ("Hips", None, (0.0, 0.0, 0.0)),
    ("LowerBack", "Hips", (0.0, 10.0, 0.0)),
    ("Spine", "LowerBack", (0.0, 14.0, 0.0)),
    ("Spine1", "Spine", (0.0, 14.0, 0.0)),
    ("Neck", "Spine1", (0.0, 14.0, 0.0)),
    ("Neck1", "Neck", (0.0, 6.0, 0.0)),
    ("Head", "Neck1", (0.0, 6.0, 0.0)),
    ("LeftArm", "Spine1", (17.0, 10.0, 0.0)),
    ("LeftForeArm", "LeftArm", (29.0, 0.0, 0.0)),
    ("LeftHand", "LeftForeArm", (26.0, 0.0, 0.0)),
    ("RightArm", "Spine1", (-17.0, 10.0, 0.0)),
    ("RightForeArm", "RightArm", (-29.0, 0.0, 0.0)),
    ("RightHand", "RightForeArm", (-26.0, 0.0, 0.0)),
    ("LeftUpLeg", "Hips", (9.0, -3.0, 0.0)),
    ("LeftLeg", "LeftUpLeg", (0.0, -42.0, 0.0)),
    ("LeftFoot", "LeftLeg", (0.0, -41.0, 0.0)),
    ("RightUpLeg", "Hips", (-9.0, -3.0, 0.0)),
    ("RightLeg", "RightUpLeg", (0.0, -42.0, 0.0)),
    ("RightFoot", "RightLeg", (0.0, -41.0, 0.0)),
)
#: End Sites: (parent joint, offset), in the file's depth-first order; the palm centres are the hand points.
END_SITES = (
    ("Head", (0.0, 18.0, 0.0)),
    ("LeftHand", (9.0, 0.0, 0.0)),
    ("RightHand", (-9.0, 0.0, 0.0)),
    ("LeftFoot", (0.0, -7.0, 13.0)),
    ("RightFoot", (0.0, -7.0, 13.0)),
)
NAMES = tuple(j[0] for j in JOINTS)
J = {name: k for k, name in enumerate(NAMES)}
HAND_POINTS = ("LeftHand", "RightHand")
UPPER_ARM, FOREARM, HAND = 29.0, 26.0, 9.0
THIGH, SHIN = 42.0, 41.0


def performer_skeleton() -> Skeleton:
    """The 19-joint performer skeleton with Z X Y rotation channels and root position channels."""
    return Skeleton(
        names=NAMES,
        parents=tuple(-1 if p is None else NAMES.index(p) for _, p, _ in JOINTS),
        offsets=np.array([o for _, _, o in JOINTS], dtype=float),
        channels=tuple((("Xposition", "Yposition", "Zposition") + ZXY) if p is None else ZXY for _, p, _ in JOINTS),
        end_parents=tuple(NAMES.index(p) for p, _ in END_SITES),
        end_offsets=np.array([o for _, o in END_SITES], dtype=float),
    )


def rot_y(a: float) -> np.ndarray:
    """Rotation about Y by a radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis of (..., 3) arrays (np.cross without its overhead)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1], a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def unit(v: np.ndarray) -> np.ndarray:
    """v (..., 3) scaled to length 1 along the last axis (zero vectors unchanged)."""
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 1e-12, v / np.where(n > 1e-12, n, 1.0), v)


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a · b over the last axis, keeping it: (..., 1)."""
    return np.sum(np.asarray(a) * np.asarray(b), axis=-1, keepdims=True)


def frame_from(axis_a: np.ndarray, axis_b: np.ndarray, local_a: np.ndarray, local_b: np.ndarray) -> np.ndarray:
    """The rotations (..., 3, 3) mapping orthonormal local axes (local_a, local_b) onto world axes (axis_a, axis_b) (..., 3)."""
    world = np.stack([axis_a, axis_b, cross(axis_a, axis_b)], axis=-1)
    local = np.stack([local_a, local_b, cross(local_a, local_b)], axis=-1)
    return world @ np.swapaxes(local, -1, -2)


def two_bone_ik(
    root: np.ndarray, target: np.ndarray, l1: float, l2: float, pole: np.ndarray, rest_dir: np.ndarray, hinge: np.ndarray,
    soft: float = 0.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World rotations of the upper and lower bone so that the chain's tip reaches ``target``, frame by frame.

    root, target, pole: (F, 3). The middle joint (elbow, knee) bends toward ``pole`` and is a pure hinge
    about the bone's local ``hinge`` axis (flexion positive). ``rest_dir`` is the bones' direction in their
    local frames. Returns (R_upper (F, 3, 3), R_lower (F, 3, 3), reached (F,)): an unreachable target is
    approached as closely as possible. The upper bone leaves the root at angle α from the target direction,
    cos α = (l1² + d² − l2²) / (2 l1 d), in the plane of the target and the pole.

    ``soft`` > 0 (cm) is 'soft IK': within ``soft`` of full reach L the tip stops at
    d' = L − s·exp(−(d − (L − s))/s) instead of d (C¹ at d = L − s, d' → L), so a target sweeping out
    of reach does not snap the joint straight; only targets nearer than L − s count as reached.
    """
    d_vec = target - root
    dist = np.linalg.norm(d_vec, axis=-1)
    u = d_vec / dist[..., None]
    reach = l1 + l2
    reached = (abs(l1 - l2) + 1e-6 <= dist) & (dist <= reach - max(soft, 1e-6))
    if soft > 0:
        dist = np.where(dist > reach - soft, reach - soft * np.exp(-(dist - (reach - soft)) / soft), dist)
    d = np.clip(dist, abs(l1 - l2) + 1e-3, reach - 1e-3)[..., None]
    w = pole - dot(pole, u) * u
    fallback = np.where(np.abs(u[..., 2:3]) < 0.9, cross(u, [0.0, 0.0, 1.0]), cross(u, [1.0, 0.0, 0.0]))
    w = unit(np.where(np.linalg.norm(w, axis=-1, keepdims=True) < 1e-6, fallback, w))
    alpha = np.arccos(np.clip((l1 * l1 + d * d - l2 * l2) / (2 * l1 * d), -1.0, 1.0))
    b = np.cos(alpha) * u + np.sin(alpha) * w
    f = unit(d * u - l1 * b)
    n = unit(cross(w, u))
    return frame_from(b, n, rest_dir, hinge), frame_from(f, n, rest_dir, hinge), reached

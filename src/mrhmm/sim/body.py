"""The simulated performer's body: a 19-joint skeleton in cm (Y up, facing +Z) and analytic two-bone IK.

Joints are named like the moving joints of the CMU files; every joint has Z X Y rotation channels.
Each hand has an End Site at the palm centre: the *hand point*.
"""

from __future__ import annotations

import math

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


def unit(v: np.ndarray) -> np.ndarray:
    """v scaled to length 1 (unchanged if it is zero)."""
    v = np.asarray(v, dtype=float)
    n = math.sqrt(float(v.dot(v)))  # what np.linalg.norm computes for a vector, without its dispatch
    return v / n if n > 1e-12 else v


def cross3(a, b) -> np.ndarray:
    """a × b of two 3-vectors: the same products and differences as np.cross, without its per-call array set-up
    (the performer calls it several times per frame)."""
    a0, a1, a2 = float(a[0]), float(a[1]), float(a[2])
    b0, b1, b2 = float(b[0]), float(b[1]), float(b[2])
    return np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


def frame_from(axis_a: np.ndarray, axis_b: np.ndarray, local_a: np.ndarray, local_b: np.ndarray) -> np.ndarray:
    """The rotation mapping orthonormal local axes (local_a, local_b) onto world axes (axis_a, axis_b)."""
    world = np.array([axis_a, axis_b, cross3(axis_a, axis_b)]).T
    local = np.array([local_a, local_b, cross3(local_a, local_b)])
    return world @ local


def two_bone_ik(
    root: np.ndarray, target: np.ndarray, l1: float, l2: float, pole: np.ndarray, rest_dir: np.ndarray, hinge: np.ndarray
) -> tuple[np.ndarray, np.ndarray, bool]:
    """World rotations of the upper and lower bone so that the chain's tip reaches ``target``.

    The middle joint (elbow, knee) bends toward ``pole`` and is a pure hinge about the bone's local
    ``hinge`` axis (flexion positive). ``rest_dir`` is the bones' direction in their local frames.
    Returns (R_upper, R_lower, reached): an unreachable target is approached as closely as possible.
    """
    d_vec = target - root
    dist = math.sqrt(float(d_vec.dot(d_vec)))
    u = d_vec / dist
    reach = l1 + l2
    reached = abs(l1 - l2) + 1e-6 <= dist <= reach - 1e-6
    d = float(np.clip(dist, abs(l1 - l2) + 1e-3, reach - 1e-3))
    w = pole - np.dot(pole, u) * u
    if math.sqrt(float(w.dot(w))) < 1e-6:
        w = cross3(u, [0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else cross3(u, [1.0, 0.0, 0.0])
    w = unit(w)
    cos_a = (l1 * l1 + d * d - l2 * l2) / (2 * l1 * d)
    alpha = np.arccos(np.clip(cos_a, -1.0, 1.0))
    b = np.cos(alpha) * u + np.sin(alpha) * w
    elbow = root + l1 * b
    f = unit(root + d * u - elbow)
    n = unit(cross3(w, u))
    return frame_from(b, n, rest_dir, hinge), frame_from(f, n, rest_dir, hinge), reached

"""Which way is up: a capture turned to mrhmm's Y up, and a check that names a capture which does not stand along Y."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import MrhmmError
from .motion import Motion

# Q per up axis: the proper rotation (det +1) that takes that axis to +Y, the fewest axes moved. Z up (Blender's, 3ds
# Max's exports) is a quarter turn about X, (x, y, z) → (x, z, −y): up to +Y, the old forward +Y to −Z.
UP_ROTATIONS: dict[str, np.ndarray] = {
    "y": np.eye(3),
    "z": np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),  # R_x(−90°)
    "-z": np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),  # R_x(+90°)
    "x": np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]]),  # R_z(+90°)
    "-x": np.array([[0.0, 1, 0], [-1, 0, 0], [0, 0, 1]]),  # R_z(−90°)
    "-y": np.diag([1.0, -1, -1]),  # R_x(180°)
}

FLAT_RATIO = 0.6  # a standing body spans less along Y than this × its widest other extent: said (T-poses span ~1 : 1)


def to_y_up(motion: Motion, up: str) -> Motion:
    """The motion turned so that its ``up`` axis ('y', 'z', '-z', 'x', '-x', '-y') points along +Y, in mrhmm's layout.

    The whole body is turned, its rest pose too: with Q = UP_ROTATIONS[up], every offset and End Site offset becomes
    Q o and every joint's rotation (the root's included) Q R Qᵀ, so that each world position becomes Q p (the chain
    p_j = p_parent + W_parent o_j with W' = Q W Qᵀ; tested against FK of the original). Q is a signed permutation of
    the axes, Q e_k = s_k e_π(k), and so

        Q R_k(θ) Qᵀ = R_π(k)(s_k θ):

    each channel is relabelled to its new axis and its values multiplied by s_k — no Euler angles are re-derived, so
    nothing is lost near gimbal lock and no angle jumps that did not jump in the file. A joint's rotation order is
    relabelled with it (Z X Y turned from Z up is Y X Z)."""
    if up not in UP_ROTATIONS:
        raise MrhmmError(f"`up` must be one of {', '.join(UP_ROTATIONS)}, got {up!r}")
    if up == "y":
        return motion.normalized()
    q = UP_ROTATIONS[up]
    target = np.abs(q).argmax(axis=0)  # π(k): the axis e_k is turned onto
    sign = q[target, np.arange(3)]  # s_k
    skel = motion.skeleton
    channels, scale = [], []
    for chans in skel.channels:
        new = []
        for c in chans:
            k = "XYZ".index(c[0])
            new.append("XYZ"[target[k]] + c[1:])
            scale.append(sign[k])
        channels.append(tuple(new))
    turned = replace(skel, offsets=skel.offsets @ q.T, end_offsets=skel.end_offsets @ q.T, channels=tuple(channels))
    values = motion.values * np.array(scale) if motion.has_values else motion.values
    return Motion(turned, values, motion.frame_time, motion.frame_time_text, motion.source).normalized()


def body_span(motion: Motion, frames: int = 50) -> np.ndarray:
    """(3,) the body's median extent along X, Y and Z over up to ``frames`` evenly spaced frames (zeros without any):
    along Y, the height it stands (or crouches) to."""
    if not motion.has_values or not motion.n_frames:
        return np.zeros(3)
    pick = np.unique(np.linspace(0, motion.n_frames - 1, min(frames, motion.n_frames)).astype(int))
    return np.median(np.ptp(Motion(motion.skeleton, motion.values[pick], motion.frame_time).positions(), axis=1), axis=0)


def flat_along_y(motion: Motion, frames: int = 50) -> str | None:
    """A one-line warning when the body is flat along Y (its ``body_span`` along Y below FLAT_RATIO × its widest along
    X or Z): a capture with another axis up; None when it stands along Y."""
    if motion.skeleton.n_joints < 3:
        return None
    span = body_span(motion, frames)
    wide = int(np.argmax(span[[0, 2]])) * 2  # 0: X, 2: Z
    if not span[wide] > 0 or span[1] >= FLAT_RATIO * span[wide]:
        return None
    axis = "XYZ"[wide]
    return (f"{motion.source or 'motion'}: the body spans {span[1]:.3g} along Y but {span[wide]:.3g} along {axis} (median over "
            f"up to {frames} frames): a capture with {axis} up? mrhmm's floor and gravity are along Y; give `up` {axis.lower()} "
            f"(or -{axis.lower()}) to turn it")


PERSON_CM = (50.0, 300.0)  # how tall a captured person's median span along Y can be, in cm (a child crouching … arms up)
UNIT_RATIO = 1.5  # files whose bodies differ in height by more: not one length unit (or not one performer)


def size_warnings(motions: list[Motion], unit_cm: float) -> list[str]:
    """One-line warnings for a corpus' files whose length unit looks wrong: a body whose height (``body_span`` along Y
    × ``unit_cm``) is not a person's (PERSON_CM: a mm file read as cm is 10× too tall), and files whose heights differ
    by more than UNIT_RATIO (mm and m files given together). Bodies flat along Y are left to ``flat_along_y``."""
    heights = [(m, body_span(m)[1]) for m in motions if m.skeleton.n_joints >= 3 and flat_along_y(m) is None]
    heights = [(m, h) for m, h in heights if h > 0]
    out = []
    off = [(m, h) for m, h in heights if not PERSON_CM[0] <= h * unit_cm <= PERSON_CM[1]]
    if off:
        m, h = off[0]
        guess = 170.0 / h  # the unit_cm that would make it an average person
        more = f" ({len(off)} of the {len(heights)} files)" if len(off) > 1 else ""
        out.append(f"{m.source or 'motion'}: the body stands {h * unit_cm:.4g} cm tall ({h:.4g} units × `unit_cm` {unit_cm:g}){more}, "
                   f"not a person's {PERSON_CM[0]:g}–{PERSON_CM[1]:g} cm: is the file in another unit (`unit_cm` ≈ {guess:.3g}; mm: 0.1, "
                   "m: 100, inches: 2.54)?")
    if len(heights) > 1:
        (lo, h_lo), (hi, h_hi) = min(heights, key=lambda p: p[1]), max(heights, key=lambda p: p[1])
        if h_hi > UNIT_RATIO * h_lo:
            out.append(f"{hi.source}: the body stands {h_hi / h_lo:.3g}× as tall as in {lo.source} ({h_hi:.4g} against {h_lo:.4g} "
                       "units): files in different length units? A corpus has one `unit_cm`")
    return out

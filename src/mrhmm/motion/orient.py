"""Which way is up: a capture turned to mrhmm's Y up, and a check that names a capture which does not stand along Y."""

from __future__ import annotations

import re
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


def _points(motion: Motion, values: np.ndarray) -> np.ndarray:
    """(N, J + E, 3) every joint and End Site at the frames ``values`` (N, C)."""
    m = Motion(motion.skeleton, values, motion.frame_time)
    return np.concatenate([m.positions(), m.end_site_positions()], axis=1)


def _picked(motion: Motion, frames: int) -> np.ndarray:
    return motion.values[np.unique(np.linspace(0, motion.n_frames - 1, min(frames, motion.n_frames)).astype(int))]


def sampled(motion: Motion, frames: int = 50) -> Motion:
    """The motion at up to ``frames`` evenly spaced frames (what ``body_span`` and the checks read): a long capture
    checked without turning all of it."""
    if not motion.has_values or motion.n_frames <= frames:
        return motion
    return Motion(motion.skeleton, _picked(motion, frames), motion.frame_time, motion.frame_time_text, motion.source)


def body_span(motion: Motion, frames: int = 50) -> np.ndarray:
    """(3,) the body's median extent (its joints and End Sites) along X, Y and Z over up to ``frames`` evenly spaced
    frames (zeros without any): along Y, the height it stands (or crouches) to."""
    if not motion.has_values or not motion.n_frames:
        return np.zeros(3)
    return np.median(np.ptp(_points(motion, _picked(motion, frames)), axis=1), axis=0)


def rest_span(motion: Motion) -> np.ndarray:
    """(3,) the extent of the rest pose (every channel 0: the offsets alone) along X, Y and Z."""
    return np.ptp(_points(motion, np.zeros((1, motion.skeleton.n_channels)))[0], axis=0)


def _flat(span: np.ndarray) -> tuple[float, int]:
    """(span along Y / the widest along X or Z, which of X (0) and Z (2) that is)."""
    wide = int(np.argmax(span[[0, 2]])) * 2
    return (span[1] / span[wide] if span[wide] > 0 else np.inf), wide


_HEAD = re.compile(r"head", re.IGNORECASE)
_FOOT = re.compile(r"foot|toe|ankle", re.IGNORECASE)


def upside_down(motion: Motion, frames: int = 50) -> bool | None:
    """Whether the joint named …Head… is below those named …Foot…/…Toe…/…Ankle… (median over up to ``frames``
    frames); None where the skeleton names no head or no feet (then nothing is known)."""
    names = motion.skeleton.names
    head = [j for j, n in enumerate(names) if _HEAD.search(n)]
    feet = [j for j, n in enumerate(names) if _FOOT.search(n)]
    if not head or not feet or not motion.has_values or not motion.n_frames:
        return None
    y = _points(motion, _picked(motion, frames))[:, :, 1]
    return bool(np.median(y[:, head[0]]) < np.median(y[:, feet].mean(axis=1)))


def _opposite(up: str) -> str:
    return up[1:] if up.startswith("-") else "-" + up


def orientation_warnings(turned: Motion, up: str = "y", frames: int = 50) -> list[str]:
    """One-line warnings for a motion turned by ``to_y_up(…, up)`` that does not stand along +Y:

    * flat along Y — its ``body_span`` along Y under FLAT_RATIO × its widest along X or Z, and its rest pose's too (a
      crouch with arms spread, legs spread in a dance, stand on a rest pose that stands; a body in a Z-up export lies
      in both), or under FLAT_RATIO / 2 whatever the rest pose: with ``up`` 'y', the axis it stands along is named,
      with the sign that puts the head above the feet where the joints' names tell (``upside_down``);
    * upside down — its head below its feet: the other sign of ``up``."""
    where = turned.source or "motion"
    if not turned.has_values or not turned.n_frames or turned.skeleton.n_joints + len(turned.skeleton.end_parents) < 3:
        return []
    span = body_span(turned, frames)
    ratio, wide = _flat(span)
    if ratio < FLAT_RATIO / 2 or (ratio < FLAT_RATIO and _flat(rest_span(turned))[0] < FLAT_RATIO):
        axis = "xyz"[wide]
        said = (f"{where}: the body spans {span[1]:.3g} along Y but {span[wide]:.3g} along {axis.upper()} (median over up to "
                f"{frames} frames)")
        if up != "y":
            return [f"{said} after its turn with `up` {up}: give `up` the axis it stands along in the file"]
        down = upside_down(to_y_up(turned, axis))
        fix = {None: f"{axis} (or -{axis} if it then stands on its head)", False: axis, True: f"-{axis}"}[down]
        return [f"{said}: a capture with {axis.upper()} up? mrhmm's floor and gravity are along Y; give `up` {fix} to turn it"]
    if upside_down(turned, frames):
        turned_with = f" turned with `up` {up}" if up != "y" else ""
        return [f"{where}{turned_with}: its head is below its feet (median over up to {frames} frames): give `up` {_opposite(up)}"]
    return []


PERSON_CM = (50.0, 300.0)  # how tall a captured person's median span along Y can be, in cm (a child crouching … arms up)
UNIT_RATIO = 1.5  # files whose bodies differ in height by more: not one length unit (or not one performer)


def size_warnings(standing: list[Motion], unit_cm: float) -> list[str]:
    """One-line warnings for a corpus' files whose length unit looks wrong: a body whose height (``body_span`` along Y
    × ``unit_cm``) is not a person's (PERSON_CM: a mm file read as cm is 10× too tall), and files whose heights differ
    by more than UNIT_RATIO (mm and m files given together). ``standing``: the files' bodies that stand along Y (no
    ``orientation_warnings``; the others' heights mean nothing)."""
    heights = [(m, body_span(m)[1]) for m in standing]
    heights = [(m, h) for m, h in heights if h > 0]
    out = []
    off = [(m, h) for m, h in heights if not PERSON_CM[0] <= h * unit_cm <= PERSON_CM[1]]
    if off:
        m, h = off[0]
        guess = 170.0 / h  # the unit_cm that would make it an average person
        more = f" ({len(off)} of the {len(heights)} files)" if len(off) > 1 else ""
        out.append(f"{m.source or 'motion'}: the body stands {h * unit_cm:.4g} cm tall ({h:.4g} units × `unit_cm` {unit_cm:g}){more}, "
                   f"not a person's {PERSON_CM[0]:g}–{PERSON_CM[1]:g} cm: is the file in another unit (`unit_cm` ≈ {guess:.3g}; mm: 0.1, "
                   "m: 100, inches: 2.54, CMU's: 5.6444)?")
    if len(heights) > 1:
        (lo, h_lo), (hi, h_hi) = min(heights, key=lambda p: p[1]), max(heights, key=lambda p: p[1])
        if h_hi > UNIT_RATIO * h_lo:
            out.append(f"{hi.source}: the body stands {h_hi / h_lo:.3g}× as tall as in {lo.source} ({h_hi:.4g} against {h_lo:.4g} "
                       "units): files in different length units? A corpus has one `unit_cm`")
    return out

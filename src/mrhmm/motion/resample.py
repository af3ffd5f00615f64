"""A motion at another frame rate: the root's position interpolated linearly, every joint's rotation by slerp."""

from __future__ import annotations

import numbers
import warnings

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import MrhmmError
from .motion import Motion, frame_rate

MIN_FPS = 1.0  # a Frame Time of at most 1 s, as the BVH reader takes (io.bvh.MAX_FRAME_TIME)
MAX_FPS = 1000.0
NEAR_LOCK = 2.0  # degrees from gimbal lock within which a joint's outer angles follow the file's where they may
LOCK_SLACK = 0.05  # degrees of rotation the file's angles may differ from slerp's there (mocap noise is ~10× that)


def check_fps(fps: object) -> None:
    """MrhmmError unless ``fps`` is a real number (numpy's, a Fraction) from MIN_FPS to MAX_FPS."""
    try:
        ok = not isinstance(fps, bool) and isinstance(fps, numbers.Real) and MIN_FPS <= float(fps) <= MAX_FPS
    except (TypeError, ValueError, OverflowError):  # 10**400
        ok = False
    if not ok:
        raise MrhmmError(f"`fps` must be a number of frames per second from {MIN_FPS:g} to {MAX_FPS:g}, got {fps!r}"[:200])


def resample(motion: Motion, fps: float) -> Motion:
    """The motion at ``fps`` frames per second, in mrhmm's layout: its duration kept (F frames last F / r, r the
    file's rate as ``frame_rate`` reads its Frame Time: 0.0083333 s is 120 fps), so round(F · fps / r) frames at
    t_k = k / fps, a t_k past the last frame's holding that pose. Between the file's frames i ≤ u_k ≤ i + 1,
    u_k = t_k r and w = u_k − i,

        p(t_k) = (1 − w) p_i + w p_i+1,      R_j(t_k) = R_j,i (R_j,iᵀ R_j,i+1)^w      (slerp, scipy's ``Slerp``)

    for the root's position p and each joint's rotation R_j, written back as Euler angles in the joint's own order.
    A rotation has two sets of Tait–Bryan angles, (a, b, c) and (a + 180°, 180° − b, c + 180°), each up to whole
    turns: the one nearest the file's own angles interpolated the short way between its two frames is kept, so the
    channels follow the file's branch (a middle angle beyond ±90°, through gimbal lock, a channel that wraps at
    ±180°) instead of jumping to scipy's; at gimbal lock (b = ±90°, where only a ± c is fixed) c is the file's and a
    solved from R R_c(−c) = R_a(a) R_b(b). Within NEAR_LOCK degrees of lock, where a and c are ill-conditioned (a
    rotation 0.01° from lock can swing them by 90°), the guide's angles are written where their rotation is within
    LOCK_SLACK of slerp's: there the channels are smooth and the rotation exact to LOCK_SLACK, not to rounding.
    Slerp takes the shorter way between two frames, so a file step of 180° or more is interpolated the other way
    round (the guide too). A new frame that falls on one of the file's (u_k whole: every 4th when 120 fps becomes 30) keeps the
    file's values exactly."""
    check_fps(fps)
    m = motion.normalized()
    rate = frame_rate(m.frame_time)  # the rate the Frame Time's few digits stand for
    n_new = max(1, int(np.floor(m.n_frames * fps / rate + 0.5 - 1e-9)))  # a tie (46.5) rounds down: never past
    if not m.n_frames:
        return Motion(m.skeleton, m.values, 1.0 / fps, None, m.source)
    if not m.has_values:  # a header-only motion (the feature store's corpora): its frame count, resampled
        return Motion(m.skeleton, np.zeros((n_new, 0)), 1.0 / fps, None, m.source)
    u = np.arange(n_new) * (rate / fps)  # each new frame's time in the file's frames
    nearest = np.rint(u)
    exact = (np.abs(u - nearest) <= 1e-9) & (nearest <= m.n_frames - 1)
    held = ~exact & (u > m.n_frames - 1)  # past the file's last frame: that pose, its values
    u = np.where(exact, nearest, np.minimum(u, m.n_frames - 1))
    orig = np.arange(m.n_frames, dtype=float)
    if m.n_frames == 1:  # one pose: held for the take's duration
        return Motion(m.skeleton, np.repeat(m.values, n_new, axis=0), 1.0 / fps, None, m.source)
    values = np.empty((n_new, m.values.shape[1]))
    values[:, :3] = np.column_stack([np.interp(u, orig, m.values[:, a]) for a in range(3)])
    for j in range(m.skeleton.n_joints):
        cols = slice(3 + 3 * j, 6 + 3 * j)
        order = m.skeleton.rotation_order(j)
        angles = m.values[:, cols]
        # the file's angles interpolated the short way between each pair of its frames: exact at its frames, wrapped
        # where the file wraps (an unwrapped guide sat a whole turn from a file's wrapped frames, and the result then
        # jumped between the two every frame or two: the review's 105 jumps in a CMU thumb at 60 fps)
        i0 = np.minimum(np.floor(u).astype(int), m.n_frames - 2)
        guide = angles[i0] + (u - i0)[:, None] * ((angles[i0 + 1] - angles[i0] + 180.0) % 360.0 - 180.0)
        rotations = Slerp(orig, Rotation.from_euler(order, angles, degrees=True))(u)
        with warnings.catch_warnings():  # scipy's "Gimbal lock detected" (the third angle set to 0): handled below
            warnings.simplefilter("ignore", UserWarning)
            one = rotations.as_euler(order, degrees=True)
        lock = np.abs(np.abs(one[:, 1]) - 90.0) < 1e-5  # at lock only a ± c is fixed: c kept at the file's, a solved
        if lock.any():  # R R_c(−c) = R_a(a) R_b(b), decomposed with its third angle 0 (exactly, at lock)
            c = guide[lock, 2]
            rest = rotations[lock] * Rotation.from_euler(order[2], -c[:, None], degrees=True)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)
                ab = rest.as_euler(order, degrees=True)
            one[lock] = np.column_stack([ab[:, 0], ab[:, 1], ab[:, 2] + c])
        other = one + np.array([180.0, 0.0, 180.0])
        other[:, 1] = 180.0 - one[:, 1]
        one, other = (c + 360.0 * np.round((guide - c) / 360.0) for c in (one, other))  # each within half a turn of it
        nearer = np.abs(other - guide).sum(axis=1) < np.abs(one - guide).sum(axis=1)
        best = np.where(nearer[:, None], other, one)  # the nearer of the two sets
        near = np.abs(np.cos(np.radians(best[:, 1]))) < np.sin(np.radians(NEAR_LOCK))  # a and c ill-conditioned:
        if near.any():  # the guide's own angles where they are within LOCK_SLACK of slerp's rotation (passing near
            idx = np.flatnonzero(near)  # lock between two frames put a 90° spike in a and c)
            off = (Rotation.from_euler(order, guide[idx], degrees=True).inv() * rotations[idx]).magnitude()
            keep = idx[off < np.radians(LOCK_SLACK)]
            best[keep] = guide[keep]
        values[:, cols] = best
    values[exact] = m.values[nearest[exact].astype(int)]
    values[held] = m.values[-1]
    return Motion(m.skeleton, values, 1.0 / fps, None, m.source)

"""A motion at another frame rate: the root's position interpolated linearly, every joint's rotation by slerp."""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import MrhmmError
from .motion import Motion, frame_rate

MIN_FPS = 1.0  # a Frame Time of at most 1 s, as the BVH reader takes (io.bvh.MAX_FRAME_TIME)
MAX_FPS = 1000.0


def resample(motion: Motion, fps: float) -> Motion:
    """The motion at ``fps`` frames per second, in mrhmm's layout: its duration kept (F frames last F / r, r the
    file's rate as ``frame_rate`` reads its Frame Time: 0.0083333 s is 120 fps), so round(F · fps / r) frames at
    t_k = k / fps, a t_k past the last frame's holding that pose. Between the file's frames i ≤ u_k ≤ i + 1,
    u_k = t_k r and w = u_k − i,

        p(t_k) = (1 − w) p_i + w p_i+1,      R_j(t_k) = R_j,i (R_j,iᵀ R_j,i+1)^w      (slerp, scipy's ``Slerp``)

    for the root's position p and each joint's rotation R_j, written back as Euler angles in the joint's own order.
    A rotation has two sets of Tait–Bryan angles, (a, b, c) and (a + 180°, 180° − b, c + 180°), each up to whole
    turns: of the four nearest the file's own angles interpolated linearly (unwrapped first), the nearest is kept, so
    the channels follow the file's branch (a middle angle beyond ±90°, or through gimbal lock) instead of jumping to
    scipy's. A new frame that falls on one of the file's (u_k whole: every 4th when 120 fps becomes 30) keeps the
    file's values exactly."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not np.isfinite(fps) or not MIN_FPS <= fps <= MAX_FPS:
        raise MrhmmError(f"`fps` must be a number of frames per second from {MIN_FPS:g} to {MAX_FPS:g}, got {fps!r}")
    m = motion.normalized()
    rate = frame_rate(m.frame_time)  # the rate the Frame Time's few digits stand for
    n_new = max(1, int(np.floor(m.n_frames * fps / rate + 0.5 - 1e-9)))  # a tie (46.5) rounds down: never past
    if not m.has_values or not m.n_frames:
        return Motion(m.skeleton, m.values[:0] if not m.n_frames else m.values, 1.0 / fps, None, m.source)
    u = np.arange(n_new) * (rate / fps)  # each new frame's time in the file's frames
    nearest = np.rint(u)
    exact = (np.abs(u - nearest) <= 1e-9) & (nearest <= m.n_frames - 1)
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
        with warnings.catch_warnings():  # scipy's "Gimbal lock detected": the branch is chosen below, by the file's
            warnings.simplefilter("ignore", UserWarning)
            one = Slerp(orig, Rotation.from_euler(order, angles, degrees=True))(u).as_euler(order, degrees=True)
        guide = np.column_stack([np.interp(u, orig, col) for col in np.unwrap(angles, period=360.0, axis=0).T])
        other = one + np.array([180.0, 0.0, 180.0])
        other[:, 1] = 180.0 - one[:, 1]
        best = None
        for cand in (one, other):  # each put within half a turn of the guide, the nearer of the two sets kept
            cand = cand + 360.0 * np.round((guide - cand) / 360.0)
            if best is None:
                best = cand
            else:
                nearer = np.abs(cand - guide).sum(axis=1) < np.abs(best - guide).sum(axis=1)
                best[nearer] = cand[nearer]
        values[:, cols] = best
    values[exact] = m.values[nearest[exact].astype(int)]
    return Motion(m.skeleton, values, 1.0 / fps, None, m.source)

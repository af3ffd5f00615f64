"""A motion at another frame rate: the root's position interpolated linearly, every joint's rotation by slerp."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..errors import MrhmmError
from .motion import Motion

MAX_FPS = 1000.0


def resample(motion: Motion, fps: float) -> Motion:
    """The motion at ``fps`` frames per second, in mrhmm's layout: its duration kept (F frames of Δt last F Δt, as
    its labels have it), so round(F Δt · fps) frames at t_k = k / fps, a t_k past the last frame's (F − 1) Δt holding
    that pose. Between the original frames t_i ≤ t_k ≤ t_i+1, with u = (t_k − t_i) / Δt,

        p(t_k) = (1 − u) p_i + u p_i+1,      R_j(t_k) = R_j,i (R_j,iᵀ R_j,i+1)^u      (slerp, scipy's ``Slerp``)

    for the root's position p and each joint's rotation R_j, written back as Euler angles in the joint's own order,
    unwrapped over frames and then shifted by whole turns to start where the file's channel starts. A new frame that
    falls on an original one (t_k = t_i to 10⁻⁹ of a frame: every 4th when 120 fps becomes 30) keeps the file's values
    exactly, with no angles re-derived."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not np.isfinite(fps) or not 0 < fps <= MAX_FPS:
        raise MrhmmError(f"`fps` must be a number of frames per second above 0 and at most {MAX_FPS:g}, got {fps}")
    m = motion.normalized()
    if not m.has_values or m.n_frames < 2:
        return Motion(m.skeleton, m.values, 1.0 / fps, None, m.source)
    step = (1.0 / fps) / m.frame_time  # new frames per original frame, inverted: original frames per new frame
    n_new = max(1, int(np.floor(m.n_frames * m.frame_time * fps + 0.5 - 1e-9)))  # a tie (46.5) rounds down: never past
    u = np.arange(n_new) * step  # each new frame's time in original frames
    nearest = np.rint(u)
    exact = np.abs(u - nearest) <= 1e-9
    u = np.where(exact, nearest, np.minimum(u, m.n_frames - 1))
    orig = np.arange(m.n_frames, dtype=float)
    values = np.empty((n_new, m.values.shape[1]))
    values[:, :3] = np.column_stack([np.interp(u, orig, m.values[:, a]) for a in range(3)])
    for j in range(m.skeleton.n_joints):
        cols = slice(3 + 3 * j, 6 + 3 * j)
        order = m.skeleton.rotation_order(j)
        angles = m.values[:, cols]
        new = Slerp(orig, Rotation.from_euler(order, angles, degrees=True))(u).as_euler(order, degrees=True)
        new = np.unwrap(new, period=360.0, axis=0)
        new += 360.0 * np.round((angles[0] - new[0]) / 360.0)  # the file's own turn count (its first frame is exact)
        values[:, cols] = new
    values[exact] = m.values[nearest[exact].astype(int)]
    return Motion(m.skeleton, values, 1.0 / fps, None, m.source)

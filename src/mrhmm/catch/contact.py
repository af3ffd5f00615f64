"""Contact correction (beyond the paper, off by default): make the generated hands meet the ball.

The MRHMM's regression is linear in joint angles, so at the contact frame the hands land near, not
on, the requested catch point. This moves the arm joints (every joint between the hands and their
common ancestor) by damped least squares so that the midpoint of the hand points is at the catch
point at the contact frame (the first frame of ``keep``), the hands keeping their separation, and
spreads that joint-angle change over the neighbouring frames with a Gaussian window, so the motion
stays smooth.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..errors import MrhmmError
from ..io.labels import Segment
from ..motion.motion import Motion
from ..motion.skeleton import ROTATIONS, forward_kinematics
from .factors import CONTACT_PRIMITIVE, contact_frame
from .hands import hand_point_rows


def arm_channels(motion: Motion) -> tuple[np.ndarray, list[int]]:
    """Rotation-channel columns of the joints between each hand and the hands' common ancestor, and the
    hand-point rows in [joints | End Sites] (ball.hand_point_rows)."""
    sk = motion.skeleton
    rows = hand_point_rows(sk)
    if rows is None:
        raise MrhmmError("contact correction needs LeftHand and RightHand joints")

    def chain(j: int) -> list[int]:
        out = [j]
        while sk.parents[out[-1]] >= 0:
            out.append(sk.parents[out[-1]])
        return out

    left, right = chain(sk.index("LeftHand")), chain(sk.index("RightHand"))
    common = next(j for j in left if j in right)
    joints = left[: left.index(common)] + right[: right.index(common)]
    starts = sk.channel_starts
    cols = [starts[j] + k for j in sorted(joints) for k, c in enumerate(sk.channels[j]) if c in ROTATIONS]
    return np.array(cols), rows


def _hands(motion: Motion, values: np.ndarray, rows: list[int]) -> np.ndarray:
    joints, ends, _ = forward_kinematics(motion.skeleton, values[None])
    return np.concatenate([joints[0], ends[0]])[rows]


def correct_contact(motion: Motion, segments: tuple[Segment, ...] | list[Segment], catch: np.ndarray,
                    spread: float = 4.0, iterations: int = 12, tolerance: float = 0.05, max_change: float = 45.0) -> Motion:
    """The motion with its hand points' midpoint moved onto ``catch`` at the contact frame (see module doc).

    spread: σ of the Gaussian window in frames; tolerance: in the motion's length units; max_change: the
    largest change of any one angle (degrees), so an unreachable catch point bends the arms toward it
    rather than twisting them.
    """
    c = contact_frame(segments)
    if c is None:
        raise MrhmmError(f"contact correction needs a '{CONTACT_PRIMITIVE}' primitive: the contact frame is its first frame")
    m = motion.normalized()
    cols, rows = arm_channels(m)
    theta = m.values[c].copy()
    start = _hands(m, theta, rows)
    target = start + (np.asarray(catch, dtype=float) - start.mean(axis=0))
    step = 1e-3  # degrees, for the finite-difference Jacobian
    for _ in range(iterations):
        now = _hands(m, theta, rows)
        err = (target - now).ravel()
        if np.abs(err).max() < tolerance:
            break
        J = np.empty((6, len(cols)))
        for k, col in enumerate(cols):
            probe = theta.copy()
            probe[col] += step
            J[:, k] = ((_hands(m, probe, rows) - now) / step).ravel()
        damping = 1e-2 * np.trace(J @ J.T) / 6
        delta = J.T @ np.linalg.solve(J @ J.T + damping * np.eye(6), err)
        theta[cols] = m.values[c, cols] + np.clip(theta[cols] + delta - m.values[c, cols], -max_change, max_change)
    change = theta[cols] - m.values[c, cols]
    w = np.exp(-0.5 * ((np.arange(m.n_frames) - c) / spread) ** 2)
    values = m.values.copy()
    values[:, cols] += w[:, None] * change
    return replace(m, values=values)

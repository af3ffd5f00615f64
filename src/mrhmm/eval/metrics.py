"""Evaluation metrics: joint-position, pose and joint-angle RMSE, hands-to-ball distance at contact, the held ball's
gap from the palms, foot skating, jerk.

Positions come from forward kinematics; lengths are converted to cm with the corpus' ``unit_cm``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..catch.ball import BALL_RADIUS_CM
from ..catch.hands import hand_points, miss_distance
from ..errors import MrhmmError
from ..motion.features import wrap_degrees
from ..motion.motion import Motion


def _rmse(pa: np.ndarray, pb: np.ndarray, axis: int | None = None) -> np.ndarray:
    """√(mean |p_a − p_b|²) over frames and joints (axis None) or over frames only (axis 0), positions (F, J, 3)."""
    return np.sqrt(np.mean(np.sum((pa - pb) ** 2, axis=-1), axis=axis))


def _jerk(p: np.ndarray, frame_time: float) -> float:
    """Mean |d³p/dt³| (units/s³) of positions (F, J, 3), by third differences."""
    return float(np.mean(np.linalg.norm(np.diff(p, 3, axis=0), axis=-1))) / frame_time**3 if len(p) >= 4 else 0.0


def position_rmse(a: Motion, b: Motion, unit_cm: float = 1.0) -> float:
    """√(mean over frames and joints of |p_a − p_b|²), in cm."""
    return float(_rmse(a.positions(), b.positions())) * unit_cm


def pose_rmse(a: Motion, b: Motion, unit_cm: float = 1.0) -> float:
    """Position RMSE with each frame's root moved to the origin (the pose, without where it stands), in cm."""
    pa, pb = a.positions(), b.positions()
    return float(_rmse(pa - pa[:, :1], pb - pb[:, :1])) * unit_cm


def per_joint_rmse(a: Motion, b: Motion, unit_cm: float = 1.0) -> np.ndarray:
    """Position RMSE of every joint (J,), in cm."""
    return _rmse(a.positions(), b.positions(), axis=0) * unit_cm


def angle_rmse(a: Motion, b: Motion) -> float:
    """RMSE of all rotation channels (degrees), differences wrapped into (−180, 180]."""
    va, vb = a.normalized().values[:, 3:], b.normalized().values[:, 3:]
    return float(np.sqrt(np.mean(wrap_degrees(va - vb) ** 2)))


def contact_distance(motion: Motion, frame: int, point: np.ndarray, unit_cm: float = 1.0) -> float:
    """Distance (cm) between the midpoint of the hand points and ``point`` at ``frame``."""
    hands = hand_points(motion)
    if hands is None:
        raise MrhmmError("the skeleton has no LeftHand/RightHand joints to measure the catch with")
    return miss_distance(hands, frame, point) * unit_cm


def hold_gap(motion: Motion, keep: tuple[int, int], point: np.ndarray, unit_cm: float = 1.0, radius_cm: float = BALL_RADIUS_CM) -> float:
    """How far (cm) the held ball is from where the palms hold it, at worst over the frames [start, end) of ``keep``.

    The ball is caught at ``point`` at frame ``start`` and then moves with the hands, keeping its offset from the hand
    points' midpoint m: b_t = m_t + (point − m_start). Held, its centre is between the palms and they are on its
    surface: the gap at frame t is max(|b_t − m_t|, | |h_L − h_R| / 2 − radius |), and |b_t − m_t| is the miss at
    contact on every frame; so the worst gap is the larger of the miss at contact and the hands' worst squeeze or
    spread (0 when both palms stay on the ball).
    """
    hands = hand_points(motion)
    if hands is None:
        raise MrhmmError("the skeleton has no LeftHand/RightHand joints to measure the held ball with")
    a, b = keep
    mid = hands[a:b].mean(axis=1)
    off = np.linalg.norm(np.asarray(point, dtype=float) - mid[0]) * unit_cm if b > a else 0.0
    squeeze = np.abs(0.5 * np.linalg.norm(hands[a:b, 0] - hands[a:b, 1], axis=-1) * unit_cm - radius_cm)
    return float(max(off, squeeze.max())) if b > a else 0.0


FEET = ("LeftFoot", "RightFoot")


def foot_skating(motion: Motion, unit_cm: float = 1.0, threshold_cm: float = 2.0, feet: tuple[str, ...] = FEET) -> float:
    """Foot skating (cm per frame): the mean horizontal speed of a foot while it is planted.

    A foot (the joint named in ``feet``) is planted at frame t when its height is within ``threshold_cm`` of its
    lowest height in the motion; for every pair of consecutive planted frames t−1, t the horizontal (X, Z)
    distance it moved counts. The mean is over those pairs of both feet together (0 if there are none; NaN for a
    motion whose feet are not all finite).
    """
    sk = motion.skeleton
    missing = [f for f in feet if f not in sk.names]
    if missing:
        raise MrhmmError(f"the skeleton has no {', '.join(missing)} joints to measure foot skating with")
    p = motion.positions()[:, [sk.index(f) for f in feet]] * unit_cm  # (F, n_feet, 3) in cm
    if not np.all(np.isfinite(p)):  # no lowest height to be planted near: unknown, as every other metric says (it read 0)
        return float("nan")
    planted = p[:, :, 1] <= p[:, :, 1].min(axis=0) + threshold_cm
    both = planted[1:] & planted[:-1]
    step = np.linalg.norm(np.diff(p[:, :, [0, 2]], axis=0), axis=-1)
    return float(step[both].mean()) if both.any() else 0.0


def mean_abs_jerk(motion: Motion, unit_cm: float = 1.0) -> float:
    """Mean |d³p/dt³| over joints and frames (m/s³), by third differences."""
    return _jerk(motion.positions(), motion.frame_time) * unit_cm / 100.0


@dataclass(frozen=True)
class Scores:
    """One method on one case: RMSEs (cm, degrees), contact distance (cm), jerk (m/s³) of generated and reference,
    the held ball's gap (cm, ``hold_gap``; 0 without a keep range) and foot skating (cm/frame) of generated and reference."""

    position_rmse: float
    pose_rmse: float
    angle_rmse: float
    contact_cm: float
    jerk: float
    jerk_reference: float
    hold_gap_cm: float = 0.0
    foot_skating: float = 0.0
    foot_skating_reference: float = 0.0


def score(gen: Motion, ref: Motion, contact: int, point: np.ndarray, unit_cm: float, keep: tuple[int, int] | None = None) -> Scores:
    """All metrics of one generated motion against its reference (forward kinematics once for each); ``keep``: the
    frames [start, end) the ball is held, for ``hold_gap``."""
    pg, pr = gen.positions(), ref.positions()
    feet = all(f in gen.skeleton.names for f in FEET)
    return Scores(float(_rmse(pg, pr)) * unit_cm, float(_rmse(pg - pg[:, :1], pr - pr[:, :1])) * unit_cm, angle_rmse(gen, ref),
                  contact_distance(gen, contact, point, unit_cm), _jerk(pg, gen.frame_time) * unit_cm / 100.0,
                  _jerk(pr, ref.frame_time) * unit_cm / 100.0, hold_gap(gen, keep, point, unit_cm) if keep else 0.0,
                  foot_skating(gen, unit_cm) if feet else 0.0, foot_skating(ref, unit_cm) if feet else 0.0)

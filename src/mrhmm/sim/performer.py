"""The simulated performer: one catch-and-throw for a ball arriving at position p with velocity v.

The motion is driven by targets on keyframe tracks (quintic Hermite, C²): hand points, torso posture,
feet, elbow directions and gaze; joint rotations come from analytic two-bone IK for arms and legs, so
at the contact frame the palms meet the ball exactly. Phases and labels:

    stay (reaction) | prep (hands up toward the interception) | catch (reach; ends at contact)
    | keep (absorb along the ball's velocity, bring it to the chest) | throw (wind-up, overhand)
    | follow (follow-through) | stay (settle)

The palms move on arcs about their shoulders (``PalmPath``) except while both hold the ball, the elbow
directions are interpolated between the keys, the arms' IK is soft near full reach and the throw keeps
its elbow forward: so no joint turns more than 20° between frames at 30 fps (tested on 200 takes,
measured on 1,400), and the built-in corpus does not trip training's gimbal-lock warning.

The contact frame is the first frame of ``keep``. Units: cm, seconds; Y up; the performer faces +Z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from ..catch.ball import BALL_RADIUS_CM, GRAVITY_CM, ballistic
from ..catch.hands import miss_distance
from ..io.labels import Segment
from ..motion.motion import Motion
from ..motion.skeleton import euler_to_matrix
from .body import (
    FOREARM,
    HAND,
    HAND_POINTS,
    NAMES,
    SHIN,
    THIGH,
    UPPER_ARM,
    J,
    cross,
    performer_skeleton,
    rot_y,
    two_bone_ik,
    unit,
)
from .tracks import Track

GRAVITY = np.array([0.0, -GRAVITY_CM, 0.0])  # cm/s²
BALL_RADIUS = BALL_RADIUS_CM
ARM_SOFT_REACH = 8.0  # cm: the arms' soft IK range short of full reach (see two_bone_ik)
STAND_HEIGHT = 92.5  # pelvis height standing (cm)
TORSO = 48.0  # pelvis to shoulder line (cm)
PRIMITIVES = ("stay", "prep", "catch", "keep", "throw", "follow")
SEQUENCE = ("stay", "prep", "catch", "keep", "throw", "follow", "stay")
#: The throw (an overhand throw with the elbow forward, so the throwing arm never meets its Euler gimbal lock), at its
#: keys lift, wind-up, release, through and follow: the right palm relative to the right shoulder (cm, world axes; the
#: lift is then moved onto the arc from the chest to the wind-up), the right elbow's swivel (degrees) and the left palm
#: relative to the left shoulder in the chest's frame (the guiding arm turns with the torso).
THROW_REACH = ((0.0, 0.0, 38.0), (-4.0, 40.0, -2.0), (-4.0, 45.0, 12.0), (0.0, 10.0, 46.0), (21.6, -33.8, 11.0))
THROW_SWIVEL = (70.0, 45.0, 80.0, 70.0, 40.0)
LEFT_THROW = ((0.0, -14.0, 38.0), (8.0, -8.0, 38.0), (-4.0, -20.0, 30.0), (-4.0, -28.0, 22.0), (-1.0, -38.0, 12.0))
#: When the throw's keys are: lift and wind-up as shares of the throw, 'through' as a share of the follow-through.
LIFT, WOUND, THROUGH = 0.25, 0.65, 0.45


@dataclass(frozen=True)
class Style:
    """How one take is performed: timing (s), posture (cm, rad), idle sway and capture noise. Defaults: the mean performer."""

    wait: float = 0.25
    reaction: float = 0.22
    reach_time: float = 1.0
    keep: float = 0.80
    throw: float = 0.70
    follow: float = 0.55
    settle: float = 0.60
    stance: float = 11.0
    hand_x: float = 21.0
    hand_y: float = 84.0
    hand_z: float = 8.0
    absorb: float = 1.0
    throw_speed: float = 330.0
    windup_height: float = 0.0
    lean: float = 0.04
    sway_amp: float = 0.6
    sway_freq: float = 0.35
    sway_phase: float = 0.0
    noise_deg: float = 0.0
    noise_cm: float = 0.0
    noise_seed: int = 0

    @classmethod
    def random(cls, rng: np.random.Generator) -> Style:
        """A plausible take-to-take variation around the mean performer, with marker-like noise."""
        d = cls()

        def jitter(name: str, rel: float) -> float:
            return float(getattr(d, name) * (1 + rel * rng.standard_normal()))

        return replace(
            d,
            wait=float(rng.uniform(0.12, 0.4)),
            reaction=float(rng.uniform(0.18, 0.28)),
            **{k: jitter(k, 0.08) for k in ("reach_time", "keep", "throw", "follow", "settle", "absorb", "throw_speed")},
            stance=float(rng.uniform(9.0, 14.0)),
            hand_x=float(rng.uniform(19.0, 24.0)),
            hand_y=float(rng.uniform(81.0, 87.0)),
            hand_z=float(rng.uniform(4.0, 12.0)),
            windup_height=float(rng.normal(0.0, 4.0)),
            lean=float(rng.uniform(0.0, 0.08)),
            sway_amp=float(rng.uniform(0.3, 1.0)),
            sway_freq=float(rng.uniform(0.25, 0.45)),
            sway_phase=float(rng.uniform(0, 2 * np.pi)),
            noise_deg=0.08,
            noise_cm=0.05,
            noise_seed=int(rng.integers(2**31)),
        )


@dataclass(frozen=True, eq=False)
class Performance:
    """One performed take. ball: (F, 3) ball centre per frame; hand_points: (F, 2, 3) left and right palm centres."""

    motion: Motion
    segments: tuple[Segment, ...]
    contact_frame: int
    release_frame: int
    ball: np.ndarray
    hand_points: np.ndarray
    catch_position: np.ndarray
    catch_velocity: np.ndarray
    reached: bool

    @property
    def factors(self) -> np.ndarray:
        """[catch_x, catch_y, catch_z, vel_x, vel_y, vel_z] (cm, cm/s)."""
        return np.concatenate([self.catch_position, self.catch_velocity])

    @property
    def contact_error(self) -> float:
        """Distance (cm) between the hand points' midpoint and the ball centre at the contact frame."""
        return miss_distance(self.hand_points, self.contact_frame, self.catch_position)


def phase_frames(speed: float, style: Style, fps: float, frames: int | None = None) -> list[int]:
    """Frames of the seven phases; a faster ball (speed in cm/s) gives a shorter prep and catch.

    With ``frames`` the phases are scaled to exactly that total (largest remainder, at least 3 each).
    """
    mps = speed / 100.0
    reach = float(np.clip(1.05 - 0.04 * mps, 0.6, 0.85)) * style.reach_time
    catch = float(np.clip(0.34 - 0.012 * mps, 0.16, 0.30)) * style.reach_time
    keep = style.keep * (0.9 + 0.02 * mps)
    secs = np.array([style.wait + style.reaction, reach - catch, catch, keep, style.throw, style.follow, style.settle])
    target = secs * fps
    if frames is not None:
        if frames < 3 * len(secs):
            raise ValueError(f"a catch-and-throw needs at least {3 * len(secs)} frames, got {frames}")
        target = target * frames / target.sum()
        n = np.maximum(np.floor(target).astype(int), 3)
        while n.sum() < frames:
            n[np.argmax(target - n)] += 1
        while n.sum() > frames:
            k = np.argmax(np.where(n > 3, n - target, -np.inf))
            n[k] -= 1
        return [int(x) for x in n]
    return [int(x) for x in np.maximum(np.round(target).astype(int), 3)]


def palm_axis(velocity: np.ndarray) -> np.ndarray:
    """The direction from the right palm to the left palm at contact: horizontal, across the ball's path."""
    a = cross(velocity, [0.0, 1.0, 0.0])
    a[1] = 0.0
    a = unit(a) if np.linalg.norm(a) > 1e-6 else np.array([1.0, 0.0, 0.0])
    return a if a[0] >= 0 else -a


def catch_posture(ball: np.ndarray, step_x: float, lean: float) -> np.ndarray:
    """Torso posture [Px, Py, Pz, pitch, roll, yaw] that brings the shoulders within easy reach of the ball.

    The shoulder-line centre aims at C* = p − 42 cm·û (û from the neutral shoulders to the ball); the
    pelvis drops (knees bend) and the spine bends or leans until it gets there, within human limits.
    """
    c0 = np.array([0.0, STAND_HEIGHT + TORSO, 0.0])
    u = ball - c0
    dist = np.linalg.norm(u)
    c_star = ball - unit(u) * min(dist, 42.0)
    p = np.array([float(np.clip(0.5 * c_star[0], -8, 8)) + 0.5 * step_x, STAND_HEIGHT, 0.0])
    pitch = roll = 0.0
    for _ in range(6):
        d = c_star - p
        pitch = float(np.clip(np.arctan2(d[2], d[1]), -0.15, 0.95))
        roll = float(np.clip(-np.arctan2(d[0], d[1]), -0.4, 0.4))
        p[2] = -0.22 * TORSO * np.sin(pitch)
        p[1] = float(np.clip(c_star[1] - TORSO * np.cos(pitch) * np.cos(roll), 76.0, STAND_HEIGHT))
    yaw = float(np.clip(0.5 * np.arctan2(ball[0], ball[2] + 40.0), -0.5, 0.5))
    return np.array([p[0], p[1], p[2], pitch + lean, roll, yaw])


def elbow_direction(reach: np.ndarray, side: float, swivel: float) -> np.ndarray:
    """The elbow's direction for an arm reaching along ``reach``: swivel 0 points it outward (±X), 90° 'down'.

    e1 = the outward axis made ⟂ û, e2 = side·(e1 × û); the direction is cos φ e1 + sin φ e2. For an arm
    pointing (nearly) sideways 'outward' is ill-defined, so as |out·û| goes from 0.5 to 0.9 e1 turns
    smoothly to the backward axis made ⟂ û for a reach outward, to the forward axis for a reach across the
    body (each agrees with 'outward' for reaches in front).
    """
    u = unit(reach)
    out = np.array([side, 0.0, 0.0])
    along = float(np.dot(out, u))
    fallback = np.array([0.0, 0.0, -1.0 if along > 0 else 1.0])
    s = float(np.clip((abs(along) - 0.5) / 0.4, 0.0, 1.0))
    blend = s * s * (3 - 2 * s)
    e1 = unit((1 - blend) * (out - along * u) + blend * (fallback - np.dot(fallback, u) * u))
    e2 = side * unit(cross(e1, u))
    return np.cos(swivel) * e1 + np.sin(swivel) * e2


def _wrap(a: float, prev: float) -> float:
    """a − 360 · round((a − prev) / 360), with np.round's signed zero (round(−0.2) is −0.0, so that −0.0 − 360 · −0.0
    is +0.0 as the numpy version of this loop gave)."""
    v = (a - prev) / 360.0
    r = round(v)
    return a - 360.0 * (r if r else math.copysign(0.0, v))


def euler_continuous(mats: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles (F, 3) in degrees of rotations (F, 3, 3), continuous along time.

    Of the two equivalent Tait–Bryan triples, (a, b, c) and (a+180, 180−b, c+180), each frame takes the
    one nearer the previous frame, so a knee bent past 90° does not flip.
    """
    e = Rotation.from_matrix(mats).as_euler(order, degrees=True)
    alt = np.stack([e[:, 0] + 180.0, 180.0 - e[:, 1], e[:, 2] + 180.0], axis=1)
    # the choice at each frame depends on the previous one, so this loop is sequential; on Python floats (3 values a
    # frame) it costs a tenth of the same arithmetic on small numpy arrays (it was 2/3 of the performer's time)
    out = []
    p0 = p1 = p2 = 0.0
    for (a0, a1, a2), (b0, b1, b2) in zip(e.tolist(), alt.tolist()):
        a0, a1, a2 = _wrap(a0, p0), _wrap(a1, p1), _wrap(a2, p2)
        b0, b1, b2 = _wrap(b0, p0), _wrap(b1, p1), _wrap(b2, p2)
        if abs(b0 - p0) + abs(b1 - p1) + abs(b2 - p2) < abs(a0 - p0) + abs(a1 - p1) + abs(a2 - p2):
            a0, a1, a2 = b0, b1, b2
        out.append((a0, a1, a2))
        p0, p1, p2 = a0, a1, a2
    return np.array(out, dtype=float).reshape(len(e), 3)


@dataclass(frozen=True)
class PhaseTimes:
    """When the phases end (s), computed from the phase boundaries in frames.

    ``contact`` is the contact frame's time (the first frame of keep), ``release`` the release frame's;
    ``absorbed`` is when the hands have taken the ball's momentum (40 % into keep), ``settled`` a little
    before the end of the last stay, ``end`` the last frame's time.
    """

    reacted: float
    prepared: float
    contact: float
    kept: float
    released: float
    followed: float
    settled: float
    end: float
    absorbed: float

    @classmethod
    def from_bounds(cls, bounds: np.ndarray, fps: float) -> PhaseTimes:
        """From the phase boundaries (8,) in frames: bounds[k] is the first frame of phase k, bounds[-1] the frame count."""
        reacted, prepared, contact, kept, released, followed = (bounds[1:7] / fps).tolist()
        settled = (bounds[6] + 0.8 * (bounds[7] - bounds[6])) / fps
        absorbed = contact + 0.4 * (kept - contact)
        return cls(reacted, prepared, contact, kept, released, followed, settled, (int(bounds[-1]) - 1) / fps, absorbed)


def side_step(catch_x: float) -> float:
    """The side step (cm, signed like X) toward a wide ball: none within 25 cm of the middle, at most 30 cm."""
    return float(np.clip(abs(catch_x) - 25.0, 0.0, 30.0)) * np.sign(catch_x)


def plan_feet(step: float, style: Style, times: PhaseTimes, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left and right ankle positions (F, 3) at times t (F,).

    The foot on the ball's side takes the step during prep and brings it back while settling, lifted
    5 cm·sin²(πs) on the way; the other foot stays planted.
    """
    ankle_l = np.array([style.stance, 7.0, 0.0])
    ankle_r = ankle_l * [-1, 1, 1]
    step_vec = np.array([step, 0.0, 4.0 * abs(step) / 30.0])
    out = (times.reacted + 0.1 * (times.prepared - times.reacted), times.prepared + 0.3 * (times.contact - times.prepared))
    back = (times.followed, times.followed + 0.7 * (times.settled - times.followed))
    knots = [0.0, *out, *back, max(times.end, back[1] + 1e-3)]
    stepped = [0, 0, 1, 1, 0, 0]
    feet = []
    for ankle, side in ((ankle_l, 1.0), (ankle_r, -1.0)):
        moves = step != 0 and np.sign(step) == side
        pos = Track(knots, [ankle + (step_vec if moves and s else 0.0) for s in stepped], scale=0.0)(t)
        if moves:
            for t0, t1 in (out, back):
                s = np.clip((t - t0) / (t1 - t0), 0, 1)
                pos[:, 1] += 5.0 * np.sin(np.pi * s) ** 2
        feet.append(pos)
    return feet[0], feet[1]


@dataclass(frozen=True)
class Key:
    """One row of the keyframe table: a time (s), the torso posture [Px, Py, Pz, pitch, roll, yaw] (cm, rad),
    the right and left palm targets (cm) and the elbow swivels (degrees, see ``elbow_direction``): 0° points the
    elbow outward, 90° 'down' when reaching forward (back when the arm hangs, forward-up when it is raised
    behind the head). The swivels say where the elbows point at the keys; between keys the elbow
    directions themselves are interpolated (``elbow_poles``), since a swivel angle is undefined for an arm
    pointing sideways and turns fast near it."""

    time: float
    posture: np.ndarray
    right_palm: np.ndarray
    left_palm: np.ndarray
    left_swivel: float
    right_swivel: float


#: Indices in the keyframe table of the contact, keep-end and release keys.
CONTACT_KEY, KEPT_KEY, RELEASE_KEY = 3, 5, 8


def keyframes(catch: np.ndarray, velocity: np.ndarray, step: float, style: Style, times: PhaseTimes) -> list[Key]:
    """The keyframe table of one take: rest, ready, contact, absorb, keep, lift, wind-up, release, through, follow, settle.

    At contact the palms are either side of the ball (±r along the palm axis); while absorbing they move
    along the ball's velocity by 4–24 cm (more for a faster ball), then bring it to the chest. In the
    throw the right palm is placed relative to the right shoulder (``THROW_REACH``).
    """
    a = palm_axis(velocity)
    r = BALL_RADIUS
    rest_l = np.array([style.hand_x, style.hand_y, style.hand_z])
    rest_r = rest_l * [-1, 1, 1]
    rest = np.array([0.0, STAND_HEIGHT, 0.0, style.lean, 0.0, 0.0])
    contact = catch_posture(catch, step, style.lean)
    # at the end of prep each palm is as far along its arc to the catch as prep is of the reach in time
    ready_share = (times.prepared - times.reacted) / (times.contact - times.reacted)
    prepared = rest + 0.55 * (contact - rest)
    absorbing = rest + 0.85 * (contact - rest)
    absorbed = within_reach(absorb_point(catch, velocity, style), r * a, absorbing)
    kept = np.array([-6.0, 114.0, 36.0])
    lift = times.kept + LIFT * (times.released - times.kept)
    wound = times.kept + WOUND * (times.released - times.kept)
    through = times.released + THROUGH * (times.followed - times.released)
    windup = np.array([-3.0, STAND_HEIGHT - 2.0, -4.0, -0.08 + style.lean, 0.05, -0.45])
    released = np.array([3.0, STAND_HEIGHT - 3.0, 4.0, 0.25 + style.lean, -0.03, 0.30])
    followed = np.array([2.0, STAND_HEIGHT - 4.0, 3.0, 0.35 + style.lean, 0.0, 0.25])
    throw = [(lift, 0.5 * (rest + windup), 60), (wound, windup, 60), (times.released, released, 75),
             (through, 0.5 * (released + followed), 78), (times.followed, followed, 80)]
    keys = [
        Key(0.0, rest, rest_r, rest_l, 80, 80),
        Key(times.reacted, rest, rest_r, rest_l, 80, 80),
        Key(times.prepared, prepared, *(arc_point(rest, rest_palm, contact, catch + side * r * a, prepared, side, ready_share)
                                        for side, rest_palm in ((-1.0, rest_r), (1.0, rest_l))), 45, 45),
        Key(times.contact, contact, catch - r * a, catch + r * a, 45, 45),
        Key(times.absorbed, absorbing, absorbed - r * a, absorbed + r * a, 50, 50),
        Key(times.kept, rest + 0.3 * (contact - rest) * [1, 1, 1, 1, 1, 0], kept - r * a, kept + r * a, 60, 60),
    ]
    for (time, posture, left_swivel), reach, swivel, left_reach in zip(throw, THROW_REACH, THROW_SWIVEL, LEFT_THROW, strict=True):
        palm = posture_shoulder(posture, -1.0) + reach
        r_chest, p_chest = chest_frame_of(posture)
        left = shoulder_position(r_chest, p_chest, 1.0) + r_chest @ left_reach
        if time == wound:
            palm = palm + [0.0, style.windup_height, 0.0]
        keys.append(Key(time, posture, palm, left, left_swivel, swivel))
    # the lift is on the throwing palm's arc from the chest to the wind-up
    kept_key, lift_key, wound_key = keys[KEPT_KEY], keys[KEPT_KEY + 1], keys[KEPT_KEY + 2]
    keys[KEPT_KEY + 1] = replace(lift_key, right_palm=arc_point(kept_key.posture, kept_key.right_palm, wound_key.posture,
                                                                wound_key.right_palm, lift_key.posture, -1.0,
                                                                (lift - times.kept) / (wound - times.kept)))
    keys.append(Key(times.settled, rest, rest_r, rest_l, 80, 80))
    if times.end > times.settled:
        keys.append(replace(keys[-1], time=times.end))
    return keys


def arc_point(posture_a: np.ndarray, palm_a: np.ndarray, posture_b: np.ndarray, palm_b: np.ndarray, posture: np.ndarray,
              side: float, share: float) -> np.ndarray:
    """A palm (3,) a ``share`` of the way along the arc about its shoulder from palm_a (in posture_a) to palm_b (in posture_b):
    the direction from the shoulder slerped, the distance interpolated, about the shoulder of ``posture``."""
    rel_a = palm_a - posture_shoulder(posture_a, side)
    rel_b = palm_b - posture_shoulder(posture_b, side)
    d_a, d_b = np.linalg.norm(rel_a), np.linalg.norm(rel_b)
    u_a, u_b = rel_a / d_a, rel_b / d_b
    omega = float(np.arccos(np.clip(np.dot(u_a, u_b), -1.0, 1.0)))
    u = u_a if omega < 1e-9 else (np.sin((1 - share) * omega) * u_a + np.sin(share * omega) * u_b) / np.sin(omega)
    return posture_shoulder(posture, side) + ((1 - share) * d_a + share * d_b) * u


def within_reach(ball: np.ndarray, half_gap: np.ndarray, posture: np.ndarray, margin: float = 2.0) -> np.ndarray:
    """The ball centre (3,), moved toward the shoulders' midpoint until both palms (ball ∓ half_gap) are within the arms'
    exact reach (full reach − ARM_SOFT_REACH − margin) of their shoulders in ``posture``."""
    limit = UPPER_ARM + FOREARM + HAND - ARM_SOFT_REACH - margin
    right, left = posture_shoulder(posture, -1.0), posture_shoulder(posture, 1.0)
    centre = 0.5 * (right + left)
    for _ in range(20):
        over = max(np.linalg.norm(ball - half_gap - right), np.linalg.norm(ball + half_gap - left)) - limit
        if over <= 0:
            break
        ball = ball + min(over + 0.1, np.linalg.norm(centre - ball)) * unit(centre - ball)
    return ball


def absorb_point(catch: np.ndarray, velocity: np.ndarray, style: Style) -> np.ndarray:
    """Where the ball's centre is once absorbed: catch + û·absorb·clip(4 + 1.6·|v| [m/s], 6, 24) cm, at least 24 cm in front."""
    speed = float(np.linalg.norm(velocity))
    point = catch + unit(velocity) * style.absorb * float(np.clip(4.0 + 1.6 * speed / 100.0, 6.0, 24.0))
    point[2] = max(point[2], 24.0)
    return point


def body_posture(keys: list[Key], style: Style, t: np.ndarray) -> np.ndarray:
    """Torso posture (F, 6) through the keys at times t (F,), with the idle sway added to Px and Pz."""
    posture = Track([k.time for k in keys], [k.posture for k in keys])(t)
    posture[:, 0] += style.sway_amp * np.sin(2 * np.pi * style.sway_freq * t + style.sway_phase)
    posture[:, 2] += 0.5 * style.sway_amp * np.sin(2 * np.pi * 0.7 * style.sway_freq * t + 1.3 * style.sway_phase)
    return posture


#: The chest's forward axis: palm directions about a shoulder are stored as rotation vectors that turn it onto them.
FORWARD = np.array([0.0, 0.0, 1.0])


def direction_rotvec(u: np.ndarray) -> np.ndarray:
    """The rotation vector (3,) of the shortest rotation taking FORWARD onto the unit vector u (undefined only straight back)."""
    axis = cross(FORWARD, u)
    s = float(np.linalg.norm(axis))
    return axis / s * np.arctan2(s, float(np.dot(FORWARD, u))) if s > 1e-12 else np.zeros(3)


def smooth_window(t: np.ndarray, rise: tuple[float, float], fall: tuple[float, float]) -> np.ndarray:
    """(F,) weights: 0 before rise[0], smoothstep up to 1 at rise[1], 1 until fall[0], smoothstep down to 0 at fall[1]."""
    def step(x: np.ndarray) -> np.ndarray:
        x = np.clip(x, 0.0, 1.0)
        return x * x * (3 - 2 * x)
    return step((t - rise[0]) / (rise[1] - rise[0])) * (1 - step((t - fall[0]) / (fall[1] - fall[0])))


class PalmPath:
    """One palm's path (F, 3) through its keys, as an arm moves: an arc about the shoulder.

    About the shoulder, in the chest's frame, the palm is at distance d(t) in direction
    exp(ρ(t)) · forward, with d and the rotation vector ρ keyframe tracks through the keys (the chest
    frame includes the sway, so the keys are met exactly). The shoulder turns the arm and the elbow
    only bends as fast as d changes, so no joint spins when a palm passes near its shoulder. While both
    palms hold the ball (contact to the end of keep) the palm follows its straight keyframe track
    instead, blended in over the catch phase and out by the lift (smoothstep weights).
    ``release=(key, speed)`` pins the direction's angular speed there to speed/d (the throw).
    """

    def __init__(self, keys: list[Key], side: float, style: Style, held: Track, release: tuple[int, float] | None = None) -> None:
        self.keys, self.side, self.style, self.held = keys, side, style, held
        knots = np.array([k.time for k in keys])
        rel = []
        for k, posture in zip(keys, body_posture(keys, style, knots)):
            r_chest, p_chest = chest_frame_of(posture)
            palm = k.left_palm if side > 0 else k.right_palm
            rel.append(r_chest.T @ (palm - shoulder_position(r_chest, p_chest, side)))
        rel = np.array(rel)
        dist = np.linalg.norm(rel, axis=1)
        self.distance = Track(knots, dist[:, None])
        self.direction = Track(knots, [direction_rotvec(u) for u in rel / dist[:, None]])
        if release is not None:
            i, speed = release
            self.direction.velocities[i] = unit(self.direction.velocities[i]) * speed / dist[i]
            self.distance.velocities[i] = 0.0
        self.window = ((keys[CONTACT_KEY - 1].time, keys[CONTACT_KEY].time), (keys[KEPT_KEY].time, keys[KEPT_KEY + 1].time))

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.atleast_1d(np.asarray(t, dtype=float))
        rel = self.distance(t) * Rotation.from_rotvec(self.direction(t)).apply(FORWARD)
        r_chest, p_chest = chest_frame_of(body_posture(self.keys, self.style, t))
        about = shoulder_position(r_chest, p_chest, self.side) + rotate(r_chest, rel)
        w = smooth_window(t, *self.window)[:, None]
        return w * self.held(t) + (1 - w) * about

    def velocity(self, t: float, h: float = 1e-4) -> np.ndarray:
        """The palm's velocity (3,) at time t (central difference)."""
        p = self(np.array([t - h, t + h]))
        return (p[1] - p[0]) / (2 * h)


def palm_tracks(keys: list[Key], catch: np.ndarray, velocity: np.ndarray, style: Style) -> tuple[PalmPath, PalmPath]:
    """The right (throwing) and left palm paths; both palms stay on the ball from contact to the end of keep.

    Holding the ball, both move at half the mean absorbing velocity at contact, the left palm takes the
    right one's knot velocity at the absorb key, and both come to rest at the chest at the end of keep.
    """
    knots = [k.time for k in keys]
    contact, absorbed = keys[CONTACT_KEY], keys[CONTACT_KEY + 1]
    v_contact = 0.5 * (0.5 * (absorbed.right_palm + absorbed.left_palm) - catch) / (absorbed.time - contact.time)
    pinned = {CONTACT_KEY: v_contact, KEPT_KEY: np.zeros(3)}  # the ball gathered at the chest before the throw
    right = Track(knots, [k.right_palm for k in keys], pinned=pinned)
    left = Track(knots, [k.left_palm for k in keys], pinned=pinned)
    for k in (CONTACT_KEY + 1, CONTACT_KEY + 2):
        left.velocities[k] = right.velocities[k]
    return PalmPath(keys, -1.0, style, right, (RELEASE_KEY, style.throw_speed)), PalmPath(keys, 1.0, style, left)


def ball_path(catch: np.ndarray, velocity: np.ndarray, right_palm: PalmPath, t: np.ndarray, contact_frame: int,
              release_frame: int, times: PhaseTimes, style: Style) -> np.ndarray:
    """The ball's centre (F, 3) at times t (F,).

    Held by the thrower until the throw at t_r·wait/(wait + reaction), ballistic in to the catch at the
    contact frame, held beside the right palm (r along the palm axis) through keep and throw, ballistic
    out from the release frame at the right palm's release velocity.
    """
    offset = BALL_RADIUS * palm_axis(velocity)
    hand = right_palm(t)
    thrown = times.reacted * style.wait / (style.wait + style.reaction)
    ball = np.empty((len(t), 3))
    ball[:contact_frame] = ballistic(catch, velocity, np.maximum(t[:contact_frame], thrown) - times.contact, GRAVITY)
    ball[contact_frame:release_frame] = hand[contact_frame:release_frame] + offset
    ball[release_frame:] = ballistic(hand[release_frame - 1] + offset, right_palm.velocity(times.released),
                                     t[release_frame:] - t[release_frame - 1], GRAVITY)
    return ball


def chest_frame(root: np.ndarray, pitch: np.ndarray, roll: np.ndarray, yaw: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(R_hips, R_spine, R_chest (..., 3, 3), p_chest (..., 3)) for root positions (..., 3) and angles (...,) in rad.

    The hips take a quarter of the roll, 0.3 of the pitch and 0.4 of the yaw, each of the three spine joints
    (LowerBack, Spine, Spine1) a third of the rest; p_chest is Spine1's end.
    """
    r_hips = euler_to_matrix(np.stack([0.25 * roll, 0.3 * pitch, 0.4 * yaw], axis=-1) * 180 / np.pi, "ZXY")
    spine = euler_to_matrix(np.stack([0.75 * roll / 3, 0.7 * pitch / 3, 0.2 * yaw], axis=-1) * 180 / np.pi, "ZXY")
    r_chest, p_chest = r_hips, np.asarray(root, dtype=float)
    for off in (10.0, 14.0, 14.0):
        p_chest = p_chest + off * r_chest[..., :, 1]
        r_chest = r_chest @ spine
    return r_hips, spine, r_chest, p_chest


def rotate(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """R v for rotations (..., 3, 3) and vectors (..., 3) or (3,)."""
    return np.einsum("...ij,...j->...i", r, v)


def shoulder_position(r_chest: np.ndarray, p_chest: np.ndarray, side: float) -> np.ndarray:
    """The shoulder joint (..., 3) of the left (side 1) or right (side −1) arm."""
    return p_chest + rotate(r_chest, np.array([17.0 * side, 10.0, 0.0]))


def chest_frame_of(posture: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_chest, p_chest) of torso postures (..., 6) [Px, Py, Pz, pitch, roll, yaw] (the pelvis not lowered)."""
    _, _, r_chest, p_chest = chest_frame(posture[..., :3], posture[..., 3], posture[..., 4], posture[..., 5])
    return r_chest, p_chest


def posture_shoulder(posture: np.ndarray, side: float) -> np.ndarray:
    """The shoulder (..., 3) of the left (1) or right (−1) arm in torso postures (..., 6)."""
    return shoulder_position(*chest_frame_of(posture), side)


def elbow_poles(keys: list[Key], side: float) -> np.ndarray:
    """Elbow directions (K, 3) at the keys in the chest's frame, from the keys' swivels, palms and torso postures."""
    poles = []
    for k in keys:
        r_chest, p_chest = chest_frame_of(k.posture)
        palm, swivel = (k.left_palm, k.left_swivel) if side > 0 else (k.right_palm, k.right_swivel)
        poles.append(r_chest.T @ elbow_direction(palm - shoulder_position(r_chest, p_chest, side), side, np.radians(swivel)))
    return np.array(poles)


#: Where the performer looks once the ball is caught: the thrower, ahead (cm).
THROW_TARGET = (0.0, 150.0, 400.0)


def gaze_points(ball: np.ndarray, times: PhaseTimes, t: np.ndarray) -> np.ndarray:
    """The point looked at (F, 3): the ball until the end of keep, then, turning smoothly (smoothstep over the
    first half of the throw), the thrower."""
    s = np.clip((t - times.kept) / (0.5 * (times.released - times.kept)), 0.0, 1.0)[:, None]
    w = s * s * (3 - 2 * s)
    return (1 - w) * ball + w * np.array(THROW_TARGET)


@dataclass(frozen=True)
class FrameTargets:
    """What the body must do, frame by frame: torso postures (F, 6), ankle and palm targets (F, 3), elbow directions
    (F, 3) in the chest's frame, gaze points (F, 3)."""

    posture: np.ndarray
    left_ankle: np.ndarray
    right_ankle: np.ndarray
    left_palm: np.ndarray
    right_palm: np.ndarray
    left_elbow: np.ndarray
    right_elbow: np.ndarray
    gaze: np.ndarray


def transpose(r: np.ndarray) -> np.ndarray:
    """Rᵀ of rotations (..., 3, 3)."""
    return np.swapaxes(r, -1, -2)


def solve_poses(target: FrameTargets) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local joint rotations (F, J, 3, 3) and root positions (F, 3) that meet the targets, and whether both palms reach (F,).

    The torso bends as ``chest_frame`` says; the pelvis is lowered (twice, by the larger excess) if a leg
    could not reach its ankle. Neck1 and Head each take half of 60 % of the shortest turn of the chest's
    forward axis toward the gaze point; arms and legs are two-bone IK (elbows toward their directions,
    knees forward).
    """
    n = len(target.posture)
    local = np.zeros((n, len(NAMES), 3, 3))
    px, py, pz, pitch, roll, yaw = target.posture.T
    r_hips = euler_to_matrix(np.stack([0.25 * roll, 0.3 * pitch, 0.4 * yaw], axis=-1) * 180 / np.pi, "ZXY")
    legs = ((1.0, target.left_ankle), (-1.0, target.right_ankle))
    for _ in range(2):  # keep both legs within reach by lowering the pelvis if needed
        pelvis = np.stack([px, py, pz], axis=-1)
        excess = np.max([np.linalg.norm(pelvis + rotate(r_hips, np.array([9.0 * s, -3.0, 0.0])) - ankle, axis=-1)
                         for s, ankle in legs], axis=0) - (THIGH + SHIN - 0.6)
        py = py - np.maximum(excess, 0.0)
    root = np.stack([px, py, pz], axis=-1)
    r_hips, spine, r_chest, p_chest = chest_frame(root, pitch, roll, yaw)
    local[:, J["Hips"]] = r_hips
    for name in ("LowerBack", "Spine", "Spine1"):
        local[:, J[name]] = spine
    p_neck = p_chest + 20.0 * r_chest[..., :, 1]
    look = rotate(transpose(r_chest), unit(target.gaze - p_neck))
    axis = cross(FORWARD, look)
    sin = np.linalg.norm(axis, axis=-1, keepdims=True)
    turn = np.where(sin > 1e-12, axis / np.where(sin > 1e-12, sin, 1.0), 0.0) * np.arctan2(sin, look[:, 2:3]) * 0.6
    half = Rotation.from_rotvec(turn / 2).as_matrix()
    local[:, J["Neck"]] = np.eye(3)
    local[:, J["Neck1"]] = half
    local[:, J["Head"]] = half
    reached = np.ones(n, dtype=bool)
    for side, palm, elbow, name in ((1, target.left_palm, target.left_elbow, "Left"),
                                    (-1, target.right_palm, target.right_elbow, "Right")):
        up, lo, ok = two_bone_ik(shoulder_position(r_chest, p_chest, side), palm, UPPER_ARM, FOREARM + HAND,
                                 rotate(r_chest, elbow), np.array([side, 0.0, 0.0]), np.array([0.0, -side, 0.0]),
                                 soft=ARM_SOFT_REACH)
        reached &= ok
        local[:, J[f"{name}Arm"]] = transpose(r_chest) @ up
        local[:, J[f"{name}ForeArm"]] = transpose(up) @ lo
        local[:, J[f"{name}Hand"]] = np.eye(3)
    for side, ankle, name in ((1, target.left_ankle, "Left"), (-1, target.right_ankle, "Right")):
        hip = root + rotate(r_hips, np.array([9.0 * side, -3.0, 0.0]))
        knee_pole = rotate(r_hips, np.array([0.1 * side, 0.0, 1.0]))
        up, lo, _ = two_bone_ik(hip, ankle, THIGH, SHIN, knee_pole, np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
        local[:, J[f"{name}UpLeg"]] = transpose(r_hips) @ up
        local[:, J[f"{name}Leg"]] = transpose(up) @ lo
        local[:, J[f"{name}Foot"]] = transpose(lo) @ rot_y(0.12 * side)
    return local, root, reached


def perform(catch: np.ndarray, velocity: np.ndarray, style: Style = Style(), fps: float = 30.0, frames: int | None = None,
            source: str | None = None) -> Performance:
    """Perform one catch-and-throw of a ball arriving at ``catch`` (cm) with ``velocity`` (cm/s).

    Phases → phase times → feet and keyframe table → posture, palm and elbow tracks → ball (and gaze)
    → IK (all frames at once) → continuous ZXY Euler angles, plus capture noise.
    """
    catch = np.asarray(catch, dtype=float)
    velocity = np.asarray(velocity, dtype=float)
    n_phase = phase_frames(float(np.linalg.norm(velocity)), style, fps, frames)
    bounds = np.concatenate([[0], np.cumsum(n_phase)])
    n = int(bounds[-1])
    segments = tuple(Segment(int(bounds[k]), int(bounds[k + 1]), name) for k, name in enumerate(SEQUENCE))
    contact_frame, release_frame = int(bounds[3]), int(bounds[5])
    t = np.arange(n) / fps
    times = PhaseTimes.from_bounds(bounds, fps)

    step = side_step(catch[0])
    left_ankle, right_ankle = plan_feet(step, style, times, t)
    keys = keyframes(catch, velocity, step, style, times)
    posture = body_posture(keys, style, t)
    right_track, left_track = palm_tracks(keys, catch, velocity, style)
    right_palm, left_palm = right_track(t), left_track(t)
    knots = [k.time for k in keys]
    left_elbow, right_elbow = (Track(knots, elbow_poles(keys, side))(t) for side in (1.0, -1.0))
    ball = ball_path(catch, velocity, right_track, t, contact_frame, release_frame, times, style)
    gaze = gaze_points(ball, times, t)

    local, root_pos, reached = solve_poses(FrameTargets(posture, left_ankle, right_ankle, left_palm, right_palm, left_elbow,
                                                        right_elbow, gaze))

    angles = np.concatenate([euler_continuous(local[:, j], "ZXY") for j in range(len(NAMES))], axis=1)
    if style.noise_deg or style.noise_cm:
        noise = np.random.default_rng(style.noise_seed)
        angles = angles + noise.normal(0.0, style.noise_deg, angles.shape)
        root_pos = root_pos + noise.normal(0.0, style.noise_cm, root_pos.shape)
    skel = performer_skeleton()
    motion = Motion(skel, np.concatenate([root_pos, angles], axis=1), 1.0 / fps, f"{1.0 / fps:.7f}", source)
    hand_points = motion.end_site_positions()[:, [skel.end_site(h) for h in HAND_POINTS]]
    return Performance(motion, segments, contact_frame, release_frame, ball, hand_points, catch, velocity,
                       bool(reached[contact_frame]))

"""The simulated performer: one catch-and-throw for a ball arriving at position p with velocity v.

The motion is driven by targets on keyframe tracks (quintic Hermite, C²): hand points, torso posture,
feet, elbow directions and gaze; joint rotations come from analytic two-bone IK for arms and legs, so
at the contact frame the palms meet the ball exactly. Phases and labels:

    stay (reaction) | prep (hands up toward the interception) | catch (reach; ends at contact)
    | keep (absorb along the ball's velocity, bring it to the chest) | throw (wind-up, overhand)
    | follow (follow-through) | stay (settle)

The contact frame is the first frame of ``keep``. Units: cm, seconds; Y up; the performer faces +Z.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from ..catch.ball import BALL_RADIUS_CM, GRAVITY_CM, ballistic
from ..catch.hands import miss_distance
from ..io.labels import Segment
from ..motion.motion import Motion
from ..motion.skeleton import euler_to_matrix
from .body import FOREARM, HAND, HAND_POINTS, NAMES, SHIN, THIGH, UPPER_ARM, J, performer_skeleton, rot_y, two_bone_ik, unit
from .tracks import Track

GRAVITY = np.array([0.0, -GRAVITY_CM, 0.0])  # cm/s²
BALL_RADIUS = BALL_RADIUS_CM
STAND_HEIGHT = 92.5  # pelvis height standing (cm)
TORSO = 48.0  # pelvis to shoulder line (cm)
PRIMITIVES = ("stay", "prep", "catch", "keep", "throw", "follow")
SEQUENCE = ("stay", "prep", "catch", "keep", "throw", "follow", "stay")
#: The throwing (right) arm: palm target at the top of the wind-up, elbow directions at wind-up, release, follow.
WINDUP_HAND = (-24.0, 176.0, -28.0)
RELEASE_HAND = (-12.0, 158.0, 38.0)
#: Elbow swivel angles in the key table of perform(): 0° points the elbow outward, 90° 'down' when
#: reaching forward (back when the arm hangs, forward-up when it is raised behind the head).


@dataclass(frozen=True)
class Style:
    """How one take is performed: timing (s), posture (cm, rad), idle sway and capture noise. Defaults: the mean performer."""

    wait: float = 0.25
    reaction: float = 0.22
    reach_time: float = 1.0
    keep: float = 0.60
    throw: float = 0.70
    follow: float = 0.50
    settle: float = 0.75
    stance: float = 11.0
    hand_x: float = 21.0
    hand_y: float = 84.0
    hand_z: float = 8.0
    absorb: float = 1.0
    throw_speed: float = 450.0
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
    reach = float(np.clip(0.95 - 0.045 * mps, 0.38, 0.85)) * style.reach_time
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
    a = np.cross(velocity, [0.0, 1.0, 0.0])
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

    e1 = outward ⟂ reach, e2 = side·(e1 × û); the direction is cos φ e1 + sin φ e2. It is continuous as
    long as the arm does not point straight sideways.
    """
    u = unit(reach)
    out = np.array([side, 0.0, 0.0])
    e1 = unit(out - np.dot(out, u) * u)
    e2 = side * unit(np.cross(e1, u))
    return np.cos(swivel) * e1 + np.sin(swivel) * e2


def euler_continuous(mats: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles (F, 3) in degrees of rotations (F, 3, 3), continuous along time.

    Of the two equivalent Tait–Bryan triples, (a, b, c) and (a+180, 180−b, c+180), each frame takes the
    one nearer the previous frame, so a knee bent past 90° does not flip.
    """
    e = Rotation.from_matrix(mats).as_euler(order, degrees=True)
    alt = np.stack([e[:, 0] + 180.0, 180.0 - e[:, 1], e[:, 2] + 180.0], axis=1)
    out = np.empty_like(e)
    prev = np.zeros(3)
    for f in range(len(e)):
        best = None
        for cand in (e[f], alt[f]):
            c = cand - 360.0 * np.round((cand - prev) / 360.0)
            if best is None or np.abs(c - prev).sum() < np.abs(best - prev).sum():
                best = c
        out[f] = prev = best
    return out


def perform(catch: np.ndarray, velocity: np.ndarray, style: Style = Style(), fps: float = 30.0, frames: int | None = None,
            source: str | None = None) -> Performance:
    """Perform one catch-and-throw of a ball arriving at ``catch`` (cm) with ``velocity`` (cm/s)."""
    b = np.asarray(catch, dtype=float)
    v = np.asarray(velocity, dtype=float)
    speed = float(np.linalg.norm(v))
    n_phase = phase_frames(speed, style, fps, frames)
    bounds = np.concatenate([[0], np.cumsum(n_phase)])
    n = int(bounds[-1])
    segs = tuple(Segment(int(bounds[k]), int(bounds[k + 1]), name) for k, name in enumerate(SEQUENCE))
    fc, frel = int(bounds[3]), int(bounds[5])
    tt = np.arange(n) / fps
    t_r, t_p, t_c, t_k, t_rel, t_f = (bounds[1:7] / fps).tolist()  # ends of the phases; t_c is the contact frame's time
    t_s = (bounds[6] + 0.8 * n_phase[6]) / fps  # settled, a little before the end
    t_end = (n - 1) / fps
    t_a = t_c + 0.4 * (t_k - t_c)

    a = palm_axis(v)
    r = BALL_RADIUS
    rest_l = np.array([style.hand_x, style.hand_y, style.hand_z])
    rest_r = rest_l * [-1, 1, 1]

    # feet: a side step toward a wide ball, taken during prep and brought back while settling
    step = float(np.clip(abs(b[0]) - 25.0, 0.0, 30.0)) * np.sign(b[0])
    ankle_l = np.array([style.stance, 7.0, 0.0])
    ankle_r = ankle_l * [-1, 1, 1]
    step_vec = np.array([step, 0.0, 4.0 * abs(step) / 30.0])
    t_step0, t_step1 = t_r + 0.1 * (t_p - t_r), t_p + 0.3 * (t_c - t_p)
    t_back0, t_back1 = t_f, t_f + 0.7 * (t_s - t_f)
    foot_knots = [0.0, t_step0, t_step1, t_back0, t_back1, max(t_end, t_back1 + 1e-3)]
    stepped = [0, 0, 1, 1, 0, 0]
    feet = []
    for ankle, side in ((ankle_l, 1.0), (ankle_r, -1.0)):
        moves = step != 0 and np.sign(step) == side
        vals = [ankle + (step_vec if moves and s else 0.0) for s in stepped]
        pos = Track(foot_knots, vals, scale=0.0)(tt)
        if moves:
            for t0, t1 in ((t_step0, t_step1), (t_back0, t_back1)):
                s = np.clip((tt - t0) / (t1 - t0), 0, 1)
                pos[:, 1] += 5.0 * np.sin(np.pi * s) ** 2
        feet.append(pos)

    # keyframes: time, torso posture [Px, Py, Pz, pitch, roll, yaw], right and left palm targets, elbow swivels
    rest = np.array([0.0, STAND_HEIGHT, 0.0, style.lean, 0.0, 0.0])
    contact = catch_posture(b, step, style.lean)
    m_ready = np.array([0.0, 125.0, 15.0]) + 0.7 * (b - np.array([0.0, 125.0, 15.0]))
    m_abs = b + unit(v) * style.absorb * float(np.clip(4.0 + 1.6 * speed / 100.0, 6.0, 24.0))
    m_abs[2] = max(m_abs[2], 24.0)
    m_keep = np.array([-6.0, 118.0, 30.0])
    t_lift = t_k + 0.25 * (t_rel - t_k)
    t_w = t_k + 0.6 * (t_rel - t_k)
    windup = np.array([-3.0, STAND_HEIGHT - 2.0, -4.0, -0.08 + style.lean, 0.05, -0.45])
    keys = [  # (time, posture, right palm, left palm, left swivel, right swivel)
        (0.0, rest, rest_r, rest_l, 80, 80),
        (t_r, rest, rest_r, rest_l, 80, 80),
        (t_p, rest + 0.55 * (contact - rest), m_ready - (r + 14.0) * a, m_ready + (r + 14.0) * a + [0, -4, 0], 45, 45),
        (t_c, contact, b - r * a, b + r * a, 45, 45),
        (t_a, rest + 0.85 * (contact - rest), m_abs - r * a, m_abs + r * a, 50, 50),
        (t_k, rest + 0.3 * (contact - rest) * [1, 1, 1, 1, 1, 0], m_keep - r * a, m_keep + r * a, 60, 60),
        (t_lift, 0.5 * (rest + windup), np.array([-40.0, 140.0, 18.0]), np.array([22.0, 125.0, 30.0]), 60, 50),
        (t_w, windup, np.array(WINDUP_HAND) + [0.0, style.windup_height, 0.0], np.array([22.0, 135.0, 30.0]), 60, 75),
        (t_rel, np.array([3.0, STAND_HEIGHT - 3.0, 4.0, 0.25 + style.lean, -0.03, 0.30]), np.array(RELEASE_HAND),
         np.array([18.0, 105.0, 15.0]), 75, 85),
        (t_f, np.array([2.0, STAND_HEIGHT - 4.0, 3.0, 0.35 + style.lean, 0.0, 0.25]), np.array([8.0, 100.0, 30.0]),
         np.array([20.0, 95.0, 5.0]), 80, 80),
        (t_s, rest, rest_r, rest_l, 80, 80),
    ]
    if t_end > t_s:
        keys.append((t_end,) + keys[-1][1:])
    knots = [k[0] for k in keys]
    posture = Track(knots, [k[1] for k in keys])(tt)
    sway = style.sway_amp * np.sin(2 * np.pi * style.sway_freq * tt + style.sway_phase)
    posture[:, 0] += sway
    posture[:, 2] += 0.5 * style.sway_amp * np.sin(2 * np.pi * 0.7 * style.sway_freq * tt + 1.3 * style.sway_phase)

    # hands: both palms on the ball from contact to the end of keep (same knots, same velocities there)
    v_contact = 0.5 * (m_abs - b) / (t_a - t_c)
    i_c, i_rel = 3, 8
    track_r = Track(knots, [k[2] for k in keys], pinned={i_c: v_contact, i_rel: np.array([0.0, 80.0, style.throw_speed])})
    track_l = Track(knots, [k[3] for k in keys], pinned={i_c: v_contact})
    for k in (i_c + 1, i_c + 2):
        track_l.velocities[k] = track_r.velocities[k]
    hand_r, hand_l = track_r(tt), track_l(tt)
    swivel = np.radians(Track(knots, [k[4] for k in keys])(tt)[:, 0])
    swivel_r = np.radians(Track(knots, [k[5] for k in keys])(tt)[:, 0])

    # the ball: thrown at t_throw (held by the thrower before), ballistic in, held at the right palm
    # through keep and throw, ballistic out from release
    t_throw = t_r * style.wait / (style.wait + style.reaction)
    ball = np.empty((n, 3))
    ball[:fc] = ballistic(b, v, np.maximum(tt[:fc], t_throw) - t_c, GRAVITY)
    ball[fc:frel] = hand_r[fc:frel] + r * a
    ball[frel:] = ballistic(hand_r[frel - 1] + r * a, track_r.velocities[i_rel], tt[frel:] - tt[frel - 1], GRAVITY)
    gaze = np.where((np.arange(n) < frel)[:, None], ball, np.array([0.0, 150.0, 400.0]))

    local = np.zeros((n, len(NAMES), 3, 3))
    root_pos = np.empty((n, 3))
    reached_contact = True
    for f in range(n):
        px, py, pz, pitch, roll, yaw = posture[f]
        r_hips = euler_to_matrix(np.array([0.25 * roll, 0.3 * pitch, 0.4 * yaw]) * 180 / np.pi, "ZXY")
        # keep both legs within reach by lowering the pelvis if needed
        for _ in range(2):
            pelvis = np.array([px, py, pz])
            excess = max(np.linalg.norm(pelvis + r_hips @ [9 * s, -3, 0] - ank[f]) - (THIGH + SHIN - 0.6)
                         for s, ank in ((1, feet[0]), (-1, feet[1])))
            if excess > 0:
                py -= excess
        root_pos[f] = [px, py, pz]
        local[f, J["Hips"]] = r_hips
        spine = euler_to_matrix(np.array([0.75 * roll / 3, 0.7 * pitch / 3, 0.2 * yaw]) * 180 / np.pi, "ZXY")
        world_r, world_p = r_hips, root_pos[f].copy()
        for name, off in (("LowerBack", 10.0), ("Spine", 14.0), ("Spine1", 14.0)):
            world_p = world_p + world_r @ [0.0, off, 0.0]
            world_r = world_r @ spine
            local[f, J[name]] = spine
        r_chest, p_chest = world_r, world_p
        # gaze: Neck1 and Head share the turn toward the ball
        p_neck = p_chest + r_chest @ [0.0, 20.0, 0.0]
        look = unit(gaze[f] - p_neck)
        fwd_local = r_chest.T @ look
        turn = Rotation.align_vectors([fwd_local], [[0.0, 0.0, 1.0]])[0].as_rotvec() * 0.6
        half = Rotation.from_rotvec(turn / 2).as_matrix()
        local[f, J["Neck"]] = np.eye(3)
        local[f, J["Neck1"]] = half
        local[f, J["Head"]] = half
        for side, hand, phi, name in ((1, hand_l, swivel, "Left"), (-1, hand_r, swivel_r, "Right")):
            shoulder = p_chest + r_chest @ [17.0 * side, 10.0, 0.0]
            up, lo, ok = two_bone_ik(shoulder, hand[f], UPPER_ARM, FOREARM + HAND, elbow_direction(hand[f] - shoulder, side, phi[f]),
                                     np.array([side, 0.0, 0.0]), np.array([0.0, -side, 0.0]))
            if f == fc and not ok:
                reached_contact = False
            local[f, J[f"{name}Arm"]] = r_chest.T @ up
            local[f, J[f"{name}ForeArm"]] = up.T @ lo
            local[f, J[f"{name}Hand"]] = np.eye(3)
        for side, ank, name in ((1, feet[0], "Left"), (-1, feet[1], "Right")):
            hip = root_pos[f] + r_hips @ [9.0 * side, -3.0, 0.0]
            knee_pole = r_hips @ [0.1 * side, 0.0, 1.0]
            up, lo, _ = two_bone_ik(hip, ank[f], THIGH, SHIN, knee_pole, np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
            local[f, J[f"{name}UpLeg"]] = r_hips.T @ up
            local[f, J[f"{name}Leg"]] = up.T @ lo
            local[f, J[f"{name}Foot"]] = lo.T @ rot_y(0.12 * side)

    angles = np.concatenate([euler_continuous(local[:, j], "ZXY") for j in range(len(NAMES))], axis=1)
    if style.noise_deg or style.noise_cm:
        noise = np.random.default_rng(style.noise_seed)
        angles = angles + noise.normal(0.0, style.noise_deg, angles.shape)
        root_pos = root_pos + noise.normal(0.0, style.noise_cm, root_pos.shape)
    skel = performer_skeleton()
    motion = Motion(skel, np.concatenate([root_pos, angles], axis=1), 1.0 / fps, f"{1.0 / fps:.7f}", source)
    hand_points = motion.end_site_positions()[:, [skel.end_site(h) for h in HAND_POINTS]]
    return Performance(motion, segs, fc, frel, ball, hand_points, b, v, reached_contact)

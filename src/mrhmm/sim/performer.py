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
    behind the head)."""

    time: float
    posture: np.ndarray
    right_palm: np.ndarray
    left_palm: np.ndarray
    left_swivel: float
    right_swivel: float


#: Indices in the keyframe table of the contact and the release keys (their palm velocities are pinned).
CONTACT_KEY, RELEASE_KEY = 3, 8


def keyframes(catch: np.ndarray, velocity: np.ndarray, step: float, style: Style, times: PhaseTimes) -> list[Key]:
    """The keyframe table of one take: rest, ready, contact, absorb, keep, lift, wind-up, release, follow, settle.

    At contact the palms are either side of the ball (±r along the palm axis); while absorbing they move
    along the ball's velocity by 4–24 cm (more for a faster ball), then bring it to the chest.
    """
    a = palm_axis(velocity)
    r = BALL_RADIUS
    rest_l = np.array([style.hand_x, style.hand_y, style.hand_z])
    rest_r = rest_l * [-1, 1, 1]
    rest = np.array([0.0, STAND_HEIGHT, 0.0, style.lean, 0.0, 0.0])
    contact = catch_posture(catch, step, style.lean)
    ready = np.array([0.0, 125.0, 15.0]) + 0.7 * (catch - np.array([0.0, 125.0, 15.0]))
    absorbed = absorb_point(catch, velocity, style)
    kept = np.array([-6.0, 118.0, 30.0])
    lift = times.kept + 0.25 * (times.released - times.kept)
    wound = times.kept + 0.6 * (times.released - times.kept)
    windup = np.array([-3.0, STAND_HEIGHT - 2.0, -4.0, -0.08 + style.lean, 0.05, -0.45])
    keys = [
        Key(0.0, rest, rest_r, rest_l, 80, 80),
        Key(times.reacted, rest, rest_r, rest_l, 80, 80),
        Key(times.prepared, rest + 0.55 * (contact - rest), ready - (r + 14.0) * a, ready + (r + 14.0) * a + [0, -4, 0], 45, 45),
        Key(times.contact, contact, catch - r * a, catch + r * a, 45, 45),
        Key(times.absorbed, rest + 0.85 * (contact - rest), absorbed - r * a, absorbed + r * a, 50, 50),
        Key(times.kept, rest + 0.3 * (contact - rest) * [1, 1, 1, 1, 1, 0], kept - r * a, kept + r * a, 60, 60),
        Key(lift, 0.5 * (rest + windup), np.array([-40.0, 140.0, 18.0]), np.array([22.0, 125.0, 30.0]), 60, 50),
        Key(wound, windup, np.array(WINDUP_HAND) + [0.0, style.windup_height, 0.0], np.array([22.0, 135.0, 30.0]), 60, 75),
        Key(times.released, np.array([3.0, STAND_HEIGHT - 3.0, 4.0, 0.25 + style.lean, -0.03, 0.30]), np.array(RELEASE_HAND),
            np.array([18.0, 105.0, 15.0]), 75, 85),
        Key(times.followed, np.array([2.0, STAND_HEIGHT - 4.0, 3.0, 0.35 + style.lean, 0.0, 0.25]), np.array([8.0, 100.0, 30.0]),
            np.array([20.0, 95.0, 5.0]), 80, 80),
        Key(times.settled, rest, rest_r, rest_l, 80, 80),
    ]
    if times.end > times.settled:
        keys.append(replace(keys[-1], time=times.end))
    return keys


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


def palm_tracks(keys: list[Key], catch: np.ndarray, velocity: np.ndarray, style: Style) -> tuple[Track, Track]:
    """The right and left palm tracks; both palms stay on the ball from contact to the end of keep.

    At contact both move at half the mean absorbing velocity, and through absorb and keep the left palm
    takes the right one's knot velocities; at release the right palm moves at (0, 80, throw_speed) cm/s.
    """
    knots = [k.time for k in keys]
    contact, absorbed = keys[CONTACT_KEY], keys[CONTACT_KEY + 1]
    v_contact = 0.5 * (absorb_point(catch, velocity, style) - catch) / (absorbed.time - contact.time)
    right = Track(knots, [k.right_palm for k in keys],
                  pinned={CONTACT_KEY: v_contact, RELEASE_KEY: np.array([0.0, 80.0, style.throw_speed])})
    left = Track(knots, [k.left_palm for k in keys], pinned={CONTACT_KEY: v_contact})
    for k in (CONTACT_KEY + 1, CONTACT_KEY + 2):
        left.velocities[k] = right.velocities[k]
    return right, left


def ball_path(catch: np.ndarray, velocity: np.ndarray, right_palm: Track, t: np.ndarray, contact_frame: int,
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
    ball[release_frame:] = ballistic(hand[release_frame - 1] + offset, right_palm.velocities[RELEASE_KEY],
                                     t[release_frame:] - t[release_frame - 1], GRAVITY)
    return ball


@dataclass(frozen=True)
class FrameTargets:
    """What the body must do in one frame: torso posture (6,), ankle, palm targets (3,) each, elbow swivels (rad), gaze point."""

    posture: np.ndarray
    left_ankle: np.ndarray
    right_ankle: np.ndarray
    left_palm: np.ndarray
    right_palm: np.ndarray
    left_swivel: float
    right_swivel: float
    gaze: np.ndarray


def solve_pose(target: FrameTargets) -> tuple[np.ndarray, np.ndarray, bool]:
    """The local joint rotations (J, 3, 3) and root position (3,) that meet one frame's targets; and whether both palms reach.

    The hips take a quarter of the roll, 0.3 of the pitch and 0.4 of the yaw, the three spine joints
    share the rest; the pelvis is lowered if a leg could not reach its ankle. Neck1 and Head share 60 %
    of the turn toward the gaze point; arms and legs are two-bone IK (elbows by swivel, knees forward).
    """
    local = np.zeros((len(NAMES), 3, 3))
    px, py, pz, pitch, roll, yaw = target.posture
    r_hips = euler_to_matrix(np.array([0.25 * roll, 0.3 * pitch, 0.4 * yaw]) * 180 / np.pi, "ZXY")
    ankles = ((1, target.left_ankle), (-1, target.right_ankle))
    for _ in range(2):  # keep both legs within reach by lowering the pelvis if needed
        pelvis = np.array([px, py, pz])
        excess = max(np.linalg.norm(pelvis + r_hips @ [9 * s, -3, 0] - ankle) - (THIGH + SHIN - 0.6) for s, ankle in ankles)
        if excess > 0:
            py -= excess
    root = np.array([px, py, pz])
    local[J["Hips"]] = r_hips
    spine = euler_to_matrix(np.array([0.75 * roll / 3, 0.7 * pitch / 3, 0.2 * yaw]) * 180 / np.pi, "ZXY")
    r_chest, p_chest = r_hips, root.copy()
    for name, off in (("LowerBack", 10.0), ("Spine", 14.0), ("Spine1", 14.0)):
        p_chest = p_chest + r_chest @ [0.0, off, 0.0]
        r_chest = r_chest @ spine
        local[J[name]] = spine
    p_neck = p_chest + r_chest @ [0.0, 20.0, 0.0]
    look = r_chest.T @ unit(target.gaze - p_neck)
    turn = Rotation.align_vectors([look], [[0.0, 0.0, 1.0]])[0].as_rotvec() * 0.6
    half = Rotation.from_rotvec(turn / 2).as_matrix()
    local[J["Neck"]] = np.eye(3)
    local[J["Neck1"]] = half
    local[J["Head"]] = half
    reached = True
    for side, palm, swivel, name in ((1, target.left_palm, target.left_swivel, "Left"),
                                     (-1, target.right_palm, target.right_swivel, "Right")):
        shoulder = p_chest + r_chest @ [17.0 * side, 10.0, 0.0]
        up, lo, ok = two_bone_ik(shoulder, palm, UPPER_ARM, FOREARM + HAND, elbow_direction(palm - shoulder, side, swivel),
                                 np.array([side, 0.0, 0.0]), np.array([0.0, -side, 0.0]))
        reached = reached and ok
        local[J[f"{name}Arm"]] = r_chest.T @ up
        local[J[f"{name}ForeArm"]] = up.T @ lo
        local[J[f"{name}Hand"]] = np.eye(3)
    for side, ankle, name in ((1, target.left_ankle, "Left"), (-1, target.right_ankle, "Right")):
        hip = root + r_hips @ [9.0 * side, -3.0, 0.0]
        knee_pole = r_hips @ [0.1 * side, 0.0, 1.0]
        up, lo, _ = two_bone_ik(hip, ankle, THIGH, SHIN, knee_pole, np.array([0.0, -1.0, 0.0]), np.array([1.0, 0.0, 0.0]))
        local[J[f"{name}UpLeg"]] = r_hips.T @ up
        local[J[f"{name}Leg"]] = up.T @ lo
        local[J[f"{name}Foot"]] = lo.T @ rot_y(0.12 * side)
    return local, root, reached


def perform(catch: np.ndarray, velocity: np.ndarray, style: Style = Style(), fps: float = 30.0, frames: int | None = None,
            source: str | None = None) -> Performance:
    """Perform one catch-and-throw of a ball arriving at ``catch`` (cm) with ``velocity`` (cm/s).

    Phases → phase times → feet and keyframe table → posture, palm and swivel tracks → ball (and gaze)
    → per-frame IK → continuous ZXY Euler angles, plus capture noise.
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
    left_swivel = np.radians(Track(knots, [k.left_swivel for k in keys])(t)[:, 0])
    right_swivel = np.radians(Track(knots, [k.right_swivel for k in keys])(t)[:, 0])
    ball = ball_path(catch, velocity, right_track, t, contact_frame, release_frame, times, style)
    gaze = np.where((np.arange(n) < release_frame)[:, None], ball, np.array([0.0, 150.0, 400.0]))

    local = np.zeros((n, len(NAMES), 3, 3))
    root_pos = np.empty((n, 3))
    reached_contact = True
    for f in range(n):
        local[f], root_pos[f], reached = solve_pose(FrameTargets(posture[f], left_ankle[f], right_ankle[f], left_palm[f],
                                                                 right_palm[f], left_swivel[f], right_swivel[f], gaze[f]))
        if f == contact_frame:
            reached_contact = reached

    angles = np.concatenate([euler_continuous(local[:, j], "ZXY") for j in range(len(NAMES))], axis=1)
    if style.noise_deg or style.noise_cm:
        noise = np.random.default_rng(style.noise_seed)
        angles = angles + noise.normal(0.0, style.noise_deg, angles.shape)
        root_pos = root_pos + noise.normal(0.0, style.noise_cm, root_pos.shape)
    skel = performer_skeleton()
    motion = Motion(skel, np.concatenate([root_pos, angles], axis=1), 1.0 / fps, f"{1.0 / fps:.7f}", source)
    hand_points = motion.end_site_positions()[:, [skel.end_site(h) for h in HAND_POINTS]]
    return Performance(motion, segments, contact_frame, release_frame, ball, hand_points, catch, velocity, reached_contact)

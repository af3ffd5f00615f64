"""The ball of a catch: ballistic in, held by the hands through ``keep`` and ``throw``, ballistic out.

Used when a model's or corpus' factors are a catch position and velocity (``factors.FACTOR_NAMES``). The
contact frame is ``factors.contact_frame`` (the first frame of ``keep``); the ball is released at the first
frame after ``throw``.
"""

from __future__ import annotations

import numpy as np

from ..io.labels import Segment
from ..motion.motion import Motion
from .factors import contact_segment
from .hands import hand_points

GRAVITY_CM = 981.0
BALL_RADIUS_CM = 11.0  # a handball-sized ball


def ballistic(p0: np.ndarray, v0: np.ndarray, dt: np.ndarray, gravity: np.ndarray) -> np.ndarray:
    """Positions (len(dt), 3) of a ball at p0 with velocity v0 at dt = 0: p0 + v0 dt + ½ g dt²."""
    return p0 + np.outer(dt, v0) + 0.5 * np.outer(dt**2, gravity)


def path_json(ball: np.ndarray, decimals: int) -> list[list[float] | None]:
    """A ball path (F, 3) as JSON-ready lists, None where the ball is hidden (NaN)."""
    return [None if np.isnan(p[0]) else [round(float(x), decimals) for x in p] for p in ball]


def ball_path(motion: Motion, segments: list[Segment] | tuple[Segment, ...], catch: np.ndarray, velocity: np.ndarray,
              unit_cm: float = 1.0, lead_time: float = 1.0) -> tuple[np.ndarray, int | None]:
    """Ball centre per frame (F, 3), NaN where not in view (more than ``lead_time`` s before contact, below the floor
    y = 0 on its way in, or from the frame it falls below the floor after release on: it was drawn 4 m under it), and
    the contact frame.

    At the contact frame the ball is at ``catch``; after it, between the hand points (so a generated
    catch that misses shows as a jump), from the end of keep in the right hand, ballistic after throw.
    """
    n, ft = motion.n_frames, motion.frame_time
    g = np.array([0.0, -GRAVITY_CM / unit_cm, 0.0])
    out = np.full((n, 3), np.nan)
    keep = contact_segment(segments)
    if keep is None:
        return out, None
    c = keep.start
    dt = (np.arange(c) - c) * ft
    show = dt >= -lead_time
    out[:c][show] = ballistic(catch, velocity, dt[show], g)
    out[:c][out[:c, 1] < 0] = np.nan  # not yet thrown: the arc would be below the floor
    hands = hand_points(motion)
    throw = next((s for s in segments if s.name == "throw" and s.start >= keep.end), None)
    release = throw.end if throw is not None else keep.end
    if hands is None:
        out[c:release] = catch
        return out, c
    mid = hands.mean(axis=1)
    out[c] = catch  # the ball arrives where it was asked to; from the next frame the hands hold it
    out[c + 1 : keep.end] = mid[c + 1 : keep.end]
    offset = mid[keep.end - 1] - hands[keep.end - 1, 1]
    out[keep.end : release] = hands[keep.end : release, 1] + offset
    if release < n:
        p0 = out[release - 1]
        v0 = (out[release - 1] - out[release - 2]) / ft if release - 2 >= c else np.zeros(3)
        dt = (np.arange(release, n) - (release - 1)) * ft
        out[release:] = ballistic(p0, v0, dt, g)
        landed = np.flatnonzero(out[release:, 1] < 0)
        if len(landed):  # through the floor: gone from the frame it reaches it on
            out[release + landed[0] :] = np.nan
    return out, c

"""The hand points of a catch: where the palms are, how far their midpoint is from the ball, and catch factors
read off the hands of a recorded take."""

from __future__ import annotations

import numpy as np

from ..errors import CorpusError
from ..io.corpus import Corpus
from ..motion.motion import Motion
from ..motion.skeleton import Skeleton, forward_kinematics
from .factors import CONTACT_PRIMITIVE, contact_frame

CATCH_JOINTS = ("LeftHand", "RightHand", "LeftFoot", "RightFoot")  # the palms (or their End Sites), the planted feet


def missing_joints_note(sk: Skeleton) -> str | None:
    """A one-line note when the skeleton lacks a joint of CATCH_JOINTS (None when it has them all): what the catch
    layer then cannot do, and how to import the names (a namespace such as Mixamo's, or a rename)."""
    missing = [n for n in CATCH_JOINTS if n not in sk.names]
    if not missing:
        return None
    stripped = {n.rpartition(":")[2]: n for n in sk.names if ":" in n}
    hint = (f"its joints carry a namespace ({stripped[missing[0]]!r}): import with `strip_namespace`" if missing[0] in stripped
            else f"import with `rename` OLD={missing[0]},…")
    return (f"no joint named {', '.join(missing)}: the catch layer reads the hands and feet by these names (factors from the "
            f"hands, the contact, holding and feet constraints); {hint}")


def hand_point_rows(sk: Skeleton) -> list[int] | None:
    """Rows of the left and right hand points in [joints | End Sites] positions: the End Site below LeftHand and
    RightHand, or the joint itself if it has none; None if the skeleton has no such joints."""
    if not {"LeftHand", "RightHand"} <= set(sk.names):
        return None
    rows = []
    for name in ("LeftHand", "RightHand"):
        j = sk.index(name)
        rows.append(sk.n_joints + sk.end_parents.index(j) if j in sk.end_parents else j)
    return rows


def hand_points(motion: Motion) -> np.ndarray | None:
    """(F, 2, 3) left and right hand points (see hand_point_rows); None if the skeleton has no hands."""
    rows = hand_point_rows(motion.skeleton)
    if rows is None:
        return None
    joints, ends, _ = forward_kinematics(motion.skeleton, motion.values)
    return np.concatenate([joints, ends], axis=1)[:, rows]


def miss_distance(hands: np.ndarray, frame: int, point: np.ndarray) -> float:
    """Distance between the midpoint of the hand points (F, 2, 3) at ``frame`` and ``point``."""
    return float(np.linalg.norm(hands[frame].mean(axis=0) - point))


def contact_distances(model, gen) -> tuple[float, float | None] | None:
    """The hands' midpoint to the catch point at the contact frame, in cm, of a catch generation (``generate_catch``)
    and of its unconstrained MLPG (None where it was not constrained); None where the model has no ball or no hands."""
    from .factors import catch_in_motion_units, has_ball

    hands = hand_points(gen.motion)
    if not has_ball(model.factor_names) or gen.contact_frame is None or hands is None:
        return None
    unit = model.unit_cm
    catch, _ = catch_in_motion_units(model.factor_names, np.array(list(gen.factors.values())), model.factor_units, unit)
    free = None if gen.unconstrained is None else miss_distance(hand_points(gen.unconstrained), gen.contact_frame, catch) * unit
    return miss_distance(hands, gen.contact_frame, catch) * unit, free


def factors_from_hands(corpus: Corpus, window: int = 3) -> np.ndarray:
    """Per take (N, 6): the hand points' midpoint at the contact frame and its velocity over the ``window``
    frames before contact (units per second), in FACTOR_NAMES order."""
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or not 1 <= window <= 1000:
        raise CorpusError(f"`window` must be a whole number of frames from 1 to 1000, got {window}")
    rows = []
    for t in corpus.takes:
        c = contact_frame(t.segments)
        if c is None:
            raise CorpusError(f"take {t.name!r}: no '{CONTACT_PRIMITIVE}' label, so no contact frame (label it or use `mrhmm align`)")
        hands = hand_points(t.motion)
        if hands is None:
            raise CorpusError(f"{t.bvh_path}: no LeftHand and RightHand joints to take the catch from")
        mid = hands.mean(axis=1)
        if c < 1:
            raise CorpusError(f"take {t.name!r}: contact at frame 0 leaves no frames before it for the velocity")
        w = min(window, c)
        vel = (mid[c] - mid[c - w]) / (w * t.motion.frame_time)
        rows.append(np.concatenate([mid[c], vel]))
    return np.array(rows)


def hand_point_names(sk: Skeleton) -> tuple[str, str] | None:
    """The left and right hand points as constraint point names ("LeftHand:end" for the End Site; see hand_point_rows)."""
    rows = hand_point_rows(sk)
    if rows is None:
        return None
    return tuple(f"{n}:end" if r >= sk.n_joints else n for n, r in zip(("LeftHand", "RightHand"), rows))  # type: ignore[return-value]

"""Joint selection: fold fixed joints into their kept descendants, and find the joints that move."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import BvhError
from .motion import Motion
from .skeleton import Skeleton, local_transforms

_DIGIT_PARENT = re.compile(r"(hand|wrist|foot|ankle)$", re.IGNORECASE)


def fold_joints(motion: Motion, keep: list[str]) -> Motion:
    """Keep only the named joints (the root always), folding removed joints into their kept descendants.

    A removed joint must not rotate over time (its constant rotation and offset are folded into its
    children, so world positions of kept joints are unchanged). A kept joint that loses all its
    children gets an End Site where its first removed child was, so its bone can still be drawn.
    """

    m = motion.normalized()
    skel = m.skeleton
    keep_set = set(keep) | {skel.names[0]}
    unknown = sorted(keep_set - set(skel.names))
    if unknown:
        raise BvhError(f"{motion.source or 'motion'}: no joints named {', '.join(unknown)}")
    rot, trans = local_transforms(skel, m.values)
    # acc[j]: transform from the nearest kept ancestor's frame to joint j's frame (rotation, offset).
    acc_r = np.empty_like(rot)
    acc_t = np.empty_like(trans)
    new_index: dict[int, int] = {}
    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[tuple[str, ...]] = []
    cols: list[np.ndarray] = []
    end_parents: list[int] = []
    end_offsets: list[np.ndarray] = []
    starts = skel.channel_starts
    kept_parent: dict[int, int] = {}
    for j, p in enumerate(skel.parents):
        if p < 0 or skel.names[p] in keep_set:
            base_r, base_t = np.broadcast_to(np.eye(3), rot[:, j].shape), np.zeros_like(trans[:, j])
            anchor = p
        else:
            base_r, base_t, anchor = acc_r[:, p], acc_t[:, p], kept_parent[p]
        acc_t[:, j] = base_t + np.einsum("fab,fb->fa", base_r, trans[:, j])
        acc_r[:, j] = base_r @ rot[:, j]
        kept_parent[j] = anchor
        if skel.names[j] in keep_set:
            r_pre = base_r
            if not np.allclose(r_pre, np.eye(3), atol=1e-9) and m.n_frames and not np.allclose(r_pre, r_pre[:1], atol=1e-6):
                turning, a = [], p  # the removed joints above j whose own rotation changes
                while a >= 0 and skel.names[a] not in keep_set:
                    if not np.allclose(rot[:, a], rot[:1, a], atol=1e-6):
                        turning.append(skel.names[a])
                    a = skel.parents[a]
                named = ", ".join(repr(n) for n in turning[::-1]) or "the joints"
                raise BvhError(f"{motion.source or 'motion'}: cannot fold away {named} above {skel.names[j]!r}: "
                               f"{'it rotates' if len(turning) == 1 else 'they rotate'} over the motion, so folding "
                               f"would move {skel.names[j]!r}; keep {'it' if len(turning) == 1 else 'them'} in `joints`")
            new_index[j] = len(names)
            names.append(skel.names[j])
            parents.append(-1 if anchor < 0 else new_index[anchor])
            offsets.append(acc_t[0, j].copy() if m.n_frames else skel.offsets[j])
            channels.append(skel.channels[j])
            block = m.values[:, starts[j] : starts[j + 1]].copy()
            if not np.allclose(r_pre, np.eye(3), atol=1e-9):
                order = skel.rotation_order(j)
                block[:, 3 * (j == 0) :] = Rotation.from_matrix(acc_r[:, j]).as_euler(order, degrees=True)
            if j == 0:
                offsets[-1] = skel.offsets[0]
            cols.append(block)
            acc_r[:, j] = np.eye(3)
            acc_t[:, j] = 0.0
    for e, p in enumerate(skel.end_parents):
        if skel.names[p] in keep_set:
            end_parents.append(new_index[p])
            end_offsets.append(skel.end_offsets[e])
    for j, p in enumerate(skel.parents):
        if p >= 0 and skel.names[j] not in keep_set and skel.names[p] in keep_set:
            kp = new_index[p]
            if kp not in parents[1:] and kp not in end_parents:
                end_parents.append(kp)
                end_offsets.append(trans[0, j] if m.n_frames else skel.offsets[j])
    by_parent = [int(i) for i in np.argsort(end_parents, kind="stable")]
    new_skel = Skeleton(
        names=tuple(names),
        parents=tuple(parents),
        offsets=np.array(offsets, dtype=float).reshape(-1, 3),
        channels=tuple(channels),
        end_parents=tuple(int(end_parents[i]) for i in by_parent),
        end_offsets=np.array([end_offsets[i] for i in by_parent], dtype=float).reshape(-1, 3),
    )
    return replace(m, skeleton=new_skel, values=np.concatenate(cols, axis=1))


def moving_joints(motion: Motion | Sequence[Motion], tol_degrees: float = 0.5) -> list[str]:
    """Joints whose rotation changes over the motion (or over any of several motions of one skeleton: a short or
    still take among them — a T-pose, a calibration — does not decide alone), without the digits.

    The digits are the descendants of joints named ...Hand/Wrist/Foot/Ankle (fingers, thumbs, toes),
    whose captured angles are mostly noise in real mocap. The root is always included, and so are those
    extremities themselves, rotating or not: they are where the body touches things (hands on a ball, feet on
    the floor). Joints in between that turn less than ``tol_degrees`` are folded away by :func:`fold_joints` where
    they do not turn at all, and kept where they do (a fold would move the joints below them). For the CMU files
    this gives the 19 body joints.
    """

    ms = [x.normalized() for x in ([motion] if isinstance(motion, Motion) else motion)]
    skel = ms[0].skeleton
    ms = [x for x in ms if x.skeleton.same_layout(skel)]  # another layout is refused by the corpus's own check
    starts = skel.channel_starts
    digit = [False] * skel.n_joints
    for j, p in enumerate(skel.parents):
        digit[j] = p >= 0 and (digit[p] or bool(_DIGIT_PARENT.search(skel.names[p])))

    def turn(j: int) -> float:  # the widest range (degrees) any of joint j's channels covers over any motion
        return max((float(np.ptp(ang, axis=0).max()) for x in ms if (ang := x.values[:, starts[j] : starts[j + 1]]).size),
                   default=0.0)

    keep = {0}
    for j in range(1, skel.n_joints):
        if not digit[j] and (_DIGIT_PARENT.search(skel.names[j]) or turn(j) > tol_degrees):
            keep.add(j)  # an extremity (…Hand, …Foot) even if it never turns
    for j in sorted(keep, reverse=True):  # a joint above a kept one can be folded away only if it never turns at all
        a = skel.parents[j]
        while a > 0 and a not in keep:
            if turn(a) > 1e-9:
                keep.add(a)
            a = skel.parents[a]
    return [skel.names[j] for j in range(skel.n_joints) if j in keep]


def rename_joints(motion: Motion, rename: dict[str, str] | None = None, strip_namespace: bool = False) -> Motion:
    """The motion with its joints renamed: first by ``rename`` (the file's name → the new one; every name given must be
    a joint of the file), then, with ``strip_namespace``, every name's part up to its last ':' dropped (Mixamo's
    'mixamorig:LeftHand' → 'LeftHand'). BvhError naming the file where a name is unknown, empty, or would be taken twice."""
    skel, where = motion.skeleton, motion.source or "motion"
    rename = dict(rename or {})
    unknown = [old for old in rename if old not in skel.names]
    if unknown:
        raise BvhError(f"{where}: no joint named {unknown[0]!r} to rename; its joints are {', '.join(skel.names)}")
    names = [rename.get(n, n) for n in skel.names]
    if strip_namespace:
        names = [n.rpartition(":")[2] for n in names]
    for old, new in zip(skel.names, names):  # a name the BVH reader reads back: one word, no braces, printable
        if not new or not new.isprintable() or any(c.isspace() or c in "{}" for c in new):
            raise BvhError(f"{where}: joint {old!r} would be renamed {new!r}; a BVH joint name is one word of printable "
                           "characters without '{' or '}'")
    taken: dict[str, str] = {}
    for old, new in zip(skel.names, names):
        if new in taken:
            raise BvhError(f"{where}: joints {taken[new]!r} and {old!r} would both be named {new!r}; rename one of them")
        taken[new] = old
    return replace(motion, skeleton=replace(skel, names=tuple(names)))

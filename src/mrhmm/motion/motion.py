"""The Motion type: a skeleton and its channel values per frame, in the file's own units and degrees."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import BvhError
from .skeleton import AXIS, POSITIONS, ROTATIONS, Skeleton, forward_kinematics

#: a joint's position channels (below the root) count as constant where they stay within this fraction of the body's
#: scale (its largest offset or channel value, at least 1) of their first frame: a file's last digits, not a motion
POSITION_TOLERANCE = 1e-5


def frame_rate(frame_time: float) -> float:
    """Frames per second as files and people read it: the whole number 1 / frame_time is within 10⁻⁴ of (a Frame Time
    is written with a few digits: 0.0333333 s is 30 fps, not 30.00003; 0.0166667, 60; CMU's 0.008333, 120), else
    1 / frame_time to six significant digits (NTSC's 0.0333667 s, 29.97)."""
    rate = 1.0 / frame_time
    whole = round(rate)
    return float(whole) if whole and abs(rate - whole) <= 1e-4 * rate else float(f"{rate:.6g}")


@dataclass(frozen=True, eq=False)
class Motion:
    """A skeleton and its channel values.

    values: (F, C) channel values per frame in the skeleton's channel order (degrees, file units).
    frame_time: seconds per frame; frame_time_text: the file's own spelling, written back unchanged.
    """

    skeleton: Skeleton
    values: np.ndarray
    frame_time: float
    frame_time_text: str | None = None
    source: str | None = None

    @property
    def n_frames(self) -> int:
        return int(self.values.shape[0])

    @property
    def has_values(self) -> bool:
        """False for a header-only motion (``io.bvh.read_bvh_header``: values of shape (F, 0))."""
        return self.values.shape[1] == self.skeleton.n_channels

    @property
    def fps(self) -> float:
        """1 / frame_time, exact (what computations use; :func:`frame_rate` is the one to show)."""
        return 1.0 / self.frame_time

    @property
    def duration(self) -> float:
        return self.n_frames * self.frame_time

    def positions(self) -> np.ndarray:
        """World positions of all joints for all frames, (F, J, 3)."""
        return forward_kinematics(self.skeleton, self.values)[0]

    def end_site_positions(self) -> np.ndarray:
        """World positions of all End Sites for all frames, (F, E, 3)."""
        return forward_kinematics(self.skeleton, self.values)[1]

    def channel(self, joint: str, name: str) -> np.ndarray:
        """One channel's values over time, (F,)."""
        j = self.skeleton.index(joint)
        chans = self.skeleton.channels[j]
        if name not in chans:
            raise BvhError(f"joint {joint!r} has no channel {name}; it has {' '.join(chans)}")
        return self.values[:, self.skeleton.channel_starts[j] + chans.index(name)]

    def slice(self, start: int, stop: int) -> Motion:
        """Frames [start, stop)."""
        return replace(self, values=self.values[start:stop].copy())

    def normalized(self) -> Motion:
        """The same motion in mrhmm's layout (DESIGN.md §3).

        ROOT OFFSET 0 0 0 with X/Y/Z position channels first, then three rotation channels on every
        joint in its own order (missing axes appended with zero angle). Non-root position channels
        must be constant; they are folded into the OFFSET.

        One gather builds the new columns for all frames: column c of the result is ``values[:, src[c]]``
        where the channel exists, else the joint's OFFSET (positions) or 0 (a missing rotation axis).
        """
        skel = self.skeleton
        starts = skel.channel_starts
        n_new = 3 + 3 * skel.n_joints
        src = np.full(n_new, -1, dtype=np.int64)  # source column of each new column, −1: the constant fill
        fill = np.zeros(n_new)
        fill[:3] = skel.offsets[0]  # a root without position channels keeps its OFFSET as the position
        channels: list[tuple[str, ...]] = []
        offsets = skel.offsets.copy()
        offsets[0] = 0.0
        for j, chans in enumerate(skel.channels):
            order = skel.rotation_order(j)
            order += "".join(a for a in "ZXY" if a not in order)
            base = 3 + 3 * j
            for k, c in enumerate(chans):
                if c in ROTATIONS:
                    src[base + order.index(c[0])] = starts[j] + k
            rot_names = tuple(f"{a}rotation" for a in order)
            pos_cols = {AXIS[c[0]]: starts[j] + k for k, c in enumerate(chans) if c in POSITIONS}
            if j == 0:
                for a, col in pos_cols.items():
                    src[a] = col
                channels.append(POSITIONS + rot_names)
                continue
            if pos_cols and self.has_values:  # a header-only motion (no values) keeps its OFFSETs
                cols = list(pos_cols.values())
                names = [ch for ch in chans if ch in POSITIONS]  # the block's columns, in the file's order
                block = self.values[:, cols]
                bad = ~np.isfinite(block)
                if bad.any():
                    f, c = np.argwhere(bad)[0]
                    raise BvhError(f"{self.source or 'motion'}: frame {f}: joint {skel.names[j]!r}: its {names[c]} is "
                                   f"{block[f, c]}, not a finite number")
                # constant to the file's digits: an exporter's last-digit round-off (MotionBuilder writes every joint's
                # translation, 0.000001 apart from frame to frame) is not a motion
                tol = POSITION_TOLERANCE * max(1.0, float(np.abs(skel.offsets).max(initial=0.0)), float(np.abs(block).max(initial=0.0)))
                change = np.abs(block - block[:1]) if self.n_frames else block
                if change.size and change.max() > tol:
                    f, c = np.unravel_index(int(np.argmax(change)), change.shape)
                    # a root without channels above the moving joint: Blender's dummy root over several root bones
                    dummy = skel.parents[j] == 0 and not skel.channels[0]
                    fix = (f"; the root {skel.names[0]!r} has no channels (Blender adds such a root above an armature's "
                           "root bones): make one bone the armature's only root and export again") if dummy else \
                        "; export the joint without them, or with its translation fixed"
                    raise BvhError(
                        f"{self.source or 'motion'}: frame {f}: joint {skel.names[j]!r}: its {names[c]} "
                        f"is {block[f, c]:.6g}, {change[f, c]:.3g} from frame 0's {block[0, c]:.6g}: mrhmm's layout keeps translations "
                        f"on the root only (a joint's position channels must stay constant, to {tol:.2g}){fix}")
                if self.n_frames:
                    for a, col in pos_cols.items():
                        offsets[j, a] = self.values[0, col]
            channels.append(rot_names)
        if not self.has_values:  # a header-only motion (io.bvh.read_bvh_header) stays header-only
            values = np.zeros((self.n_frames, 0))
        elif self.values.shape[1]:  # C order, as the kernels read frame by frame (the gather alone gives Fortran order)
            values = np.ascontiguousarray(np.where(src >= 0, self.values[:, np.maximum(src, 0)], fill))
        else:  # a skeleton without channels: its rest pose
            values = np.broadcast_to(fill, (self.n_frames, n_new)).copy()
        new_skel = replace(skel, offsets=offsets, channels=tuple(channels))
        return replace(self, skeleton=new_skel, values=values)

    def select_joints(self, keep: list[str]) -> Motion:
        """Keep only the named joints (the root always), folding removed ones into their kept descendants (:func:`mrhmm.motion.joints.fold_joints`)."""
        from .joints import fold_joints

        return fold_joints(self, keep)

    def moving_joints(self, tol_degrees: float = 0.5) -> list[str]:
        """Joints whose rotation changes over the motion, without the digits (:func:`mrhmm.motion.joints.moving_joints`)."""
        from .joints import moving_joints

        return moving_joints(self, tol_degrees)

    def describe(self) -> str:
        """A human summary: joints, channel orders, frames, rate, duration, the joints that move."""
        skel = self.skeleton
        orders: dict[str, list[str]] = {}
        for j in range(skel.n_joints):
            orders.setdefault(skel.rotation_order(j) or "-", []).append(skel.names[j])
        root_pos = "".join(c[0] for c in skel.channels[0] if c.endswith("position"))
        try:
            moving = self.moving_joints()
            moving_line = f"moving       {len(moving)} joints ({3 * len(moving) + 3} static values): {' '.join(moving)}"
        except BvhError:  # a layout mrhmm cannot take (a joint's position changes): the rest is still described
            moving_line = "moving       (unknown: the file is not in a layout mrhmm takes; see below)"
        return "\n".join([
            f"BVH file     {self.source}",
            f"joints       {skel.n_joints} ({len(skel.end_parents)} End Sites), {skel.n_channels} channels per frame",
            f"root         {skel.names[0]}, channels {' '.join(skel.channels[0])}"
            + (f" (positions {root_pos})" if root_pos else " (no position channels)"),
            "rotation orders " + "; ".join(f"{o}: {len(n)} joint(s)" for o, n in orders.items()),
            f"frames       {self.n_frames} at {self.fps:.4g} fps (Frame Time {self.frame_time_text}), {self.duration:.3f} s",
            moving_line,
            "joint list   " + " ".join(skel.names),
        ])

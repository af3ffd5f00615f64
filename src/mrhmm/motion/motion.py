"""The Motion type: a skeleton and its channel values per frame, in the file's own units and degrees."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..errors import BvhError
from .skeleton import POSITIONS, ROTATIONS, Skeleton, forward_kinematics, local_transforms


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
    def fps(self) -> float:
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
        """
        skel = self.skeleton
        starts = skel.channel_starts
        cols: list[np.ndarray] = []
        channels: list[tuple[str, ...]] = []
        offsets = skel.offsets.copy()
        _, trans = local_transforms(skel, self.values)
        for j, chans in enumerate(skel.channels):
            block = self.values[:, starts[j] : starts[j + 1]]
            order = skel.rotation_order(j)
            order += "".join(a for a in "ZXY" if a not in order)
            angles = np.zeros((self.n_frames, 3))
            for k, c in enumerate(chans):
                if c in ROTATIONS:
                    angles[:, order.index(c[0])] = block[:, k]
            rot_names = tuple(f"{a}rotation" for a in order)
            if j == 0:
                cols.append(trans[:, 0])
                channels.append(POSITIONS + rot_names)
                offsets[0] = 0.0
            else:
                if any(c in POSITIONS for c in chans):
                    spread = np.ptp(trans[:, j], axis=0) if self.n_frames else np.zeros(3)
                    if np.any(spread > 1e-9):
                        raise BvhError(
                            f"{self.source or 'motion'}: joint {skel.names[j]!r} has position channels that change "
                            "over time; mrhmm's layout keeps translations on the root only"
                        )
                    if self.n_frames:
                        offsets[j] = trans[0, j]
                channels.append(rot_names)
            cols.append(angles)
        new_skel = replace(skel, offsets=offsets, channels=tuple(channels))
        return replace(self, skeleton=new_skel, values=np.concatenate(cols, axis=1))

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
        moving = self.moving_joints()
        return "\n".join([
            f"BVH file     {self.source}",
            f"joints       {skel.n_joints} ({len(skel.end_parents)} End Sites), {skel.n_channels} channels per frame",
            f"root         {skel.names[0]}, channels {' '.join(skel.channels[0])}"
            + (f" (positions {root_pos})" if root_pos else " (no position channels)"),
            "rotation orders " + "; ".join(f"{o}: {len(n)} joint(s)" for o, n in orders.items()),
            f"frames       {self.n_frames} at {self.fps:.4g} fps (Frame Time {self.frame_time_text}), {self.duration:.3f} s",
            f"moving       {len(moving)} joints ({3 * len(moving) + 3} static values): {' '.join(moving)}",
            "joint list   " + " ".join(skel.names),
        ])

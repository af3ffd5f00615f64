"""Skeleton hierarchy and vectorised forward kinematics.

Conventions (DESIGN.md §4): Euler angles are intrinsic and applied in the order the channels are
listed, joint by joint; a position channel *replaces* the matching OFFSET component.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from ..errors import BvhError

ROTATIONS = ("Xrotation", "Yrotation", "Zrotation")
POSITIONS = ("Xposition", "Yposition", "Zposition")
AXIS = {"X": 0, "Y": 1, "Z": 2}


@dataclass(frozen=True, eq=False)
class Skeleton:
    """A joint hierarchy in depth-first order (every parent before its children).

    names: joint names, (J,).  parents: parent index per joint, -1 for the root, (J,).
    offsets: (J, 3) rest offsets from the parent.  channels: per joint, its channel names in file order.
    end_parents / end_offsets: End Sites, (E,) parent joint index and (E, 3) offset.
    """

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray
    channels: tuple[tuple[str, ...], ...]
    end_parents: tuple[int, ...] = ()
    end_offsets: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        if len(set(self.names)) != len(self.names):
            dup = sorted({n for n in self.names if self.names.count(n) > 1})
            raise BvhError(f"joint names must be unique; repeated: {', '.join(dup)}")
        for j, p in enumerate(self.parents):
            if not (p == -1 if j == 0 else 0 <= p < j):
                raise BvhError(f"joint {self.names[j]!r}: parent index {p} is not an earlier joint")

    @property
    def n_joints(self) -> int:
        return len(self.names)

    @property
    def n_channels(self) -> int:
        return sum(len(c) for c in self.channels)

    @property
    def channel_starts(self) -> np.ndarray:
        """(J+1,) index of each joint's first channel in a frame row; the last entry is the total."""
        return np.concatenate([[0], np.cumsum([len(c) for c in self.channels])]).astype(int)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise BvhError(f"no joint named {name!r}; joints: {', '.join(self.names)}") from None

    def rotation_order(self, j: int) -> str:
        """The joint's rotation axes in channel order, e.g. 'ZXY' ('' if it has none)."""
        return "".join(c[0] for c in self.channels[j] if c in ROTATIONS)

    def end_site(self, joint: str) -> int:
        """Index of the first End Site below ``joint`` (for a hand: its hand point)."""
        j = self.index(joint)
        if j not in self.end_parents:
            raise BvhError(f"joint {joint!r} has no End Site")
        return self.end_parents.index(j)

    def children(self, j: int) -> list[int]:
        return [k for k, p in enumerate(self.parents) if p == j]

    def same_layout(self, other: Skeleton) -> bool:
        """True if names, parents and channels agree (offsets may differ)."""
        return (self.names, self.parents, self.channels) == (other.names, other.parents, other.channels)

    def layout_difference(self, other: Skeleton) -> str | None:
        """The first way ``other``'s layout differs from this one's, in words (None where ``same_layout``): the joints'
        count, a name, a parent or a joint's channels, each naming the joint."""
        if self.n_joints != other.n_joints:
            more, fewer = sorted(set(other.names) - set(self.names)), sorted(set(self.names) - set(other.names))
            what = (f"{', '.join(more[:3])}{', …' if len(more) > 3 else ''} only here" if more else
                    f"no {', '.join(fewer[:3])}{', …' if len(fewer) > 3 else ''} here")
            return f"{other.n_joints} joints, not {self.n_joints} ({what})"
        for j, (a, b) in enumerate(zip(self.names, other.names)):
            if a != b:
                return f"joint {j} (counting from the root, 0) is {b!r}, not {a!r}"
        for j, (a, b) in enumerate(zip(self.parents, other.parents)):
            if a != b:
                was, now = ("no parent" if q < 0 else repr(self.names[q]) for q in (a, b))
                return f"joint {self.names[j]!r} hangs from {now}, not {was}"
        for j, (a, b) in enumerate(zip(self.channels, other.channels)):
            if a != b:
                return f"joint {self.names[j]!r} has channels {' '.join(b) or 'none'}, not {' '.join(a) or 'none'}"
        return None


def elemental(axis: int, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices about one coordinate axis for an array of angles: (...,) -> (..., 3, 3)."""
    a = np.radians(degrees)
    c, s = np.cos(a), np.sin(a)
    m = np.zeros(a.shape + (3, 3))
    i, k = [(1, 2), (2, 0), (0, 1)][axis]
    m[..., axis, axis] = 1.0
    m[..., i, i] = c
    m[..., k, k] = c
    m[..., i, k] = -s
    m[..., k, i] = s
    return m


def euler_to_matrix(angles: np.ndarray, order: str) -> np.ndarray:
    """Intrinsic Euler angles in degrees, (..., len(order)) -> (..., 3, 3): R = R_order[0] R_order[1] ..."""
    out = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3)).copy()
    for k, ax in enumerate(order):
        out = out @ elemental(AXIS[ax], angles[..., k])
    return out


def local_transforms(skel: Skeleton, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-joint local rotations (F, J, 3, 3) and translations (F, J, 3) from channel values (F, C); the joints that
    share a rotation order are turned into matrices together (one ``euler_to_matrix`` call per order)."""
    n_frames = values.shape[0]
    rot = np.empty((n_frames, skel.n_joints, 3, 3))
    trans = np.broadcast_to(skel.offsets, (n_frames, skel.n_joints, 3)).copy()
    rotations, positions = _channel_layout(skel)
    for order, (joints, cols) in rotations.items():
        rot[:, joints] = euler_to_matrix(values[:, cols], order)
    for j, axis, col in positions:
        trans[:, j, axis] = values[:, col]
    return rot, trans


_LAYOUTS: dict = {}


def _channel_layout(skel: Skeleton) -> tuple[dict, list]:
    """{rotation order: (joints (n,), their rotation channels' columns (n, len(order)))} and [(joint, axis, column)]
    of the position channels; cached by the channels' layout."""
    key = skel.channels
    if key not in _LAYOUTS:
        starts = skel.channel_starts
        rotations: dict = {}
        positions = []
        for j, chans in enumerate(skel.channels):
            joints, cols = rotations.setdefault(skel.rotation_order(j), ([], []))
            joints.append(j)
            cols.append([starts[j] + k for k, c in enumerate(chans) if c in ROTATIONS])
            positions += [(j, AXIS[c[0]], starts[j] + k) for k, c in enumerate(chans) if c in POSITIONS]
        _LAYOUTS[key] = ({o: (np.array(js), np.array(cs, dtype=int).reshape(len(js), len(o))) for o, (js, cs) in rotations.items()},
                         positions)
    return _LAYOUTS[key]


def forward_kinematics(skel: Skeleton, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World joint positions (F, J, 3), End Site positions (F, E, 3) and joint rotations (F, J, 3, 3).

    p_j = p_parent + R_parent t_j,  R_j = R_parent R_local_j (``forward_kinematics_numpy``), compiled
    (``_fk_kernel``): the numpy version's per-joint array operations cost ~1 ms for a 100-frame motion of 20 joints
    — what a constrained catch reads its feet and hands from, and every viewer request its skeleton — the kernel ~20 µs.
    """
    values = np.ascontiguousarray(np.atleast_2d(values), dtype=float)
    if values.ndim != 2 or values.shape[1] < skel.n_channels:  # the kernel reads every channel's column unchecked
        raise BvhError(f"forward kinematics needs {skel.n_channels} channel values a frame (the skeleton's channels), "
                       f"got an array of shape {values.shape}" + (" (a header-only motion: read its frames first)"
                                                                  if values.ndim == 2 and values.shape[1] == 0 else ""))
    n = values.shape[0]
    world_p = np.empty((n, skel.n_joints, 3))
    world_r = np.empty((n, skel.n_joints, 3, 3))
    ends = np.empty((n, len(skel.end_parents), 3))
    axes, cols, n_rot, pos = _kernel_channels(skel)
    _fk_kernel(values, np.asarray(skel.parents, dtype=np.int64), np.ascontiguousarray(skel.offsets, dtype=float), axes, cols,
               n_rot, pos, np.asarray(skel.end_parents, dtype=np.int64),
               np.ascontiguousarray(np.reshape(skel.end_offsets, (-1, 3)), dtype=float), world_p, world_r, ends)
    return world_p, ends, world_r


def forward_kinematics_numpy(skel: Skeleton, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``forward_kinematics`` in numpy, all frames at once joint by joint: the reference its kernel is tested against.

    p_j = p_parent + R_parent t_j,  R_j = R_parent R_local_j.
    """
    rot, trans = local_transforms(skel, np.atleast_2d(values))
    world_r = np.empty_like(rot)
    world_p = np.empty_like(trans)
    for j, p in enumerate(skel.parents):
        if p < 0:
            world_r[:, j] = rot[:, j]
            world_p[:, j] = trans[:, j]
        else:
            world_r[:, j] = world_r[:, p] @ rot[:, j]
            world_p[:, j] = world_p[:, p] + np.einsum("fab,fb->fa", world_r[:, p], trans[:, j])
    ends = np.empty((world_p.shape[0], len(skel.end_parents), 3))
    for e, p in enumerate(skel.end_parents):
        ends[:, e] = world_p[:, p] + world_r[:, p] @ skel.end_offsets[e]
    return world_p, ends, world_r


_KERNEL_CHANNELS: dict = {}


def _kernel_channels(skel: Skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``_channel_layout`` as ``_fk_kernel`` reads it: per joint its rotation axes and columns (J, R) in channel order
    (R the most any joint has), how many (J,), and its position channels' columns (J, 3) (−1: none, the offset's
    component kept); cached by the channels' layout, as ``_channel_layout`` is."""
    key = skel.channels
    if key not in _KERNEL_CHANNELS:
        rotations, positions = _channel_layout(skel)
        R = max([len(order) for order in rotations] + [1])
        axes = np.zeros((skel.n_joints, R), dtype=np.int64)
        cols = np.zeros((skel.n_joints, R), dtype=np.int64)
        n_rot = np.zeros(skel.n_joints, dtype=np.int64)
        for order, (joints, columns) in rotations.items():
            axes[joints, : len(order)] = [AXIS[a] for a in order]
            cols[joints, : len(order)] = columns
            n_rot[joints] = len(order)
        pos = np.full((skel.n_joints, 3), -1, dtype=np.int64)
        for j, axis, col in positions:
            pos[j, axis] = col
        _KERNEL_CHANNELS[key] = (axes, cols, n_rot, pos)
    return _KERNEL_CHANNELS[key]


@njit(cache=True)
def _fk_kernel(values, parents, offsets, axes, cols, n_rot, pos, end_parents, end_offsets, world_p, world_r, ends):
    """``forward_kinematics`` frame by frame: R_local = E_{a0}(θ0) E_{a1}(θ1) … (intrinsic, degrees, channel order),
    t_j = the offset with its position channels' values in place, R_j = R_parent R_local, p_j = p_parent + R_parent t_j;
    an End Site e at p_parent(e) + R_parent(e) offset_e."""
    n = values.shape[0]
    J = len(parents)
    loc = np.empty((3, 3))
    t = np.empty(3)
    deg = np.pi / 180.0
    for f in range(n):
        for j in range(J):
            for r in range(3):
                for q in range(3):
                    loc[r, q] = 1.0 if r == q else 0.0
            for k in range(n_rot[j]):  # loc ← loc · E_a(θ): columns i = a + 1, m = a + 2 (mod 3) turn
                a = axes[j, k]
                th = values[f, cols[j, k]] * deg
                c, s = np.cos(th), np.sin(th)
                i, m = (a + 1) % 3, (a + 2) % 3
                for r in range(3):
                    x1, x2 = loc[r, i], loc[r, m]
                    loc[r, i] = x1 * c + x2 * s
                    loc[r, m] = x2 * c - x1 * s
            for r in range(3):
                t[r] = values[f, pos[j, r]] if pos[j, r] >= 0 else offsets[j, r]
            p = parents[j]
            for r in range(3):
                if p < 0:
                    world_p[f, j, r] = t[r]
                    for q in range(3):
                        world_r[f, j, r, q] = loc[r, q]
                else:
                    acc = world_p[f, p, r]
                    for q in range(3):
                        acc += world_r[f, p, r, q] * t[q]
                    world_p[f, j, r] = acc
                    for q in range(3):
                        s2 = 0.0
                        for u in range(3):
                            s2 += world_r[f, p, r, u] * loc[u, q]
                        world_r[f, j, r, q] = s2
        for e in range(len(end_parents)):
            p = end_parents[e]
            for r in range(3):
                acc = world_p[f, p, r]
                for q in range(3):
                    acc += world_r[f, p, r, q] * end_offsets[e, q]
                ends[f, e, r] = acc

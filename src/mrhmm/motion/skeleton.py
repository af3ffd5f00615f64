"""Skeleton hierarchy and vectorised forward kinematics.

Conventions (DESIGN.md §4): Euler angles are intrinsic and applied in the order the channels are
listed, joint by joint; a position channel *replaces* the matching OFFSET component.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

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

    p_j = p_parent + R_parent t_j,  R_j = R_parent R_local_j, for all frames at once.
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

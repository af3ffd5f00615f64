"""Motion <-> static feature vectors, and the dynamic features Δ, Δ².

Feature layout. A static vector c_t (D values) is every joint's rotation (3 values, joint by joint
in skeleton order) followed by the root position X, Y, Z: D = 3J + 3 (60 for 19 joints). An
observation o_t (3D values) is [c_t | Δc_t | Δ²c_t] with
    Δc_t = (c_{t+1} − c_{t−1}) / 2,   Δ²c_t = c_{t+1} − 2 c_t + c_{t−1}   (DESIGN.md §1),
edges replicated (c_{−1} := c_0, c_T := c_{T−1}).

Two rotation representations:
* ``euler`` (the paper's): each joint's Euler angles in degrees in the BVH file's own channel order,
  unwrapped along time and shifted by whole turns so that each take's mean lies in (−180, 180].
* ``rotvec``: each joint's rotation relative to its mean rotation over the corpus, as a rotation
  vector in degrees. It does not jump near gimbal lock; BVH is written back in the file's orders.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import MrhmmError
from .motion import Motion
from .skeleton import Skeleton, euler_to_matrix

#: Windows of the static, Δ and Δ² features: coefficients over frames t−1, t, t+1 (the one definition: features,
#: MLPG and the model file all use it; a model written with other windows is refused at load).
WINDOWS = np.array([[0.0, 1.0, 0.0], [-0.5, 0.0, 0.5], [1.0, -2.0, 1.0]])
WINDOWS.flags.writeable = False

Kind = Literal["euler", "rotvec"]


def deltas(static: np.ndarray) -> np.ndarray:
    """(T, D) statics -> (T, 3D) observations [c | Δc | Δ²c], edge replication at both ends (c₋₁ = c₀, c_T = c_{T−1}).

    Feature w at frame t is Σ_k WINDOWS[w, k] c_{t+k−1}; the taps are summed from t+1 down to t−1, so that
    Δ²c = (c_{t+1} − 2c_t) + c_{t−1} rounds as it always has.
    """
    padded = np.concatenate([static[:1], static, static[-1:]], axis=0)
    taps = (padded[:-2], padded[1:-1], padded[2:])  # c_{t−1}, c_t, c_{t+1}
    features = []
    for coef in WINDOWS:
        terms = [c * x if c != 1.0 else x for c, x in zip(coef[::-1], taps[::-1]) if c != 0.0]
        features.append(sum(terms[1:], terms[0]))
    return np.concatenate(features, axis=1)


def unwrap_degrees(angles: np.ndarray) -> np.ndarray:
    """Unwrap (T, K) angles along time (no ±180° jumps), then shift each column by whole turns so its mean is in (−180, 180]."""
    un = np.unwrap(angles, period=360.0, axis=0)
    turns = np.ceil((un.mean(axis=0) - 180.0) / 360.0)
    return un - 360.0 * turns


def wrap_degrees(angles: np.ndarray) -> np.ndarray:
    """Angles into (−180, 180]."""
    return 180.0 - np.mod(180.0 - angles, 360.0)


def _require_layout(skel: Skeleton, source: str | None) -> None:
    if not all(len(c) == 3 for c in skel.channels[1:]) or skel.channels[0][:3] != ("Xposition", "Yposition", "Zposition"):
        raise MrhmmError(f"{source or 'motion'}: features need mrhmm's layout; call Motion.normalized() first")


@dataclass(frozen=True, eq=False)
class Representation:
    """How a motion on ``skeleton`` becomes static vectors and back.

    kind: 'euler' or 'rotvec'. reference: (J, 4) quaternions (scipy's x, y, z, w) of each joint's mean
    rotation, used by 'rotvec' only.
    """

    kind: Kind
    skeleton: Skeleton
    reference: np.ndarray | None = None

    @property
    def dim(self) -> int:
        return 3 * self.skeleton.n_joints + 3

    def column_names(self) -> list[str]:
        """A name for every static column, e.g. 'LeftArm.Zrotation' or 'Hips.rv0', then 'Hips.Xposition'."""
        skel = self.skeleton
        names = []
        for j, chans in enumerate(skel.channels):
            rot = [c for c in chans if c.endswith("rotation")]
            names += [f"{skel.names[j]}.{c}" for c in rot] if self.kind == "euler" else [f"{skel.names[j]}.rv{k}" for k in range(3)]
        return names + [f"{skel.names[0]}.{a}position" for a in "XYZ"]

    def encode(self, motion: Motion) -> np.ndarray:
        """(T, D) static vectors of a motion on this skeleton layout."""
        m = motion.normalized()
        _require_layout(m.skeleton, motion.source)
        if not m.skeleton.same_layout(self.skeleton):
            raise MrhmmError(f"{motion.source or 'motion'}: skeleton layout differs from the model's")
        pos, ang = m.values[:, :3], m.values[:, 3:]
        if self.kind == "euler":
            return np.concatenate([unwrap_degrees(ang), pos], axis=1)
        rel = []
        assert self.reference is not None  # fit_representation sets it for 'rotvec'
        for j in range(self.skeleton.n_joints):
            r = Rotation.from_matrix(euler_to_matrix(ang[:, 3 * j : 3 * j + 3], self.skeleton.rotation_order(j)))
            rel.append(np.degrees((Rotation.from_quat(self.reference[j]).inv() * r).as_rotvec()))
        return np.concatenate(rel + [pos], axis=1)

    def decode(self, static: np.ndarray, frame_time: float, source: str | None = None) -> Motion:
        """A Motion on this skeleton from (T, D) static vectors; angles re-wrapped into (−180, 180]."""
        if static.ndim != 2 or static.shape[1] != self.dim:
            raise MrhmmError(f"expected static vectors of shape (T, {self.dim}), got {static.shape}")
        pos, rot = static[:, -3:], static[:, :-3]
        if self.kind == "euler":
            ang = wrap_degrees(rot)
        else:
            assert self.reference is not None
            cols = []
            for j in range(self.skeleton.n_joints):
                r = Rotation.from_quat(self.reference[j]) * Rotation.from_rotvec(np.radians(rot[:, 3 * j : 3 * j + 3]))
                cols.append(r.as_euler(self.skeleton.rotation_order(j), degrees=True))
            ang = np.concatenate(cols, axis=1)
        return Motion(self.skeleton, np.concatenate([pos, ang], axis=1), frame_time, None, source)


def fit_representation(kind: Kind, motions: list[Motion]) -> Representation:
    """The representation for a set of motions sharing one layout (rotvec: mean rotation per joint)."""
    if kind not in ("euler", "rotvec"):
        raise MrhmmError(f"unknown rotation representation {kind!r}; expected 'euler' or 'rotvec'")
    normal = [m.normalized() for m in motions]
    skel = normal[0].skeleton
    _require_layout(skel, motions[0].source)
    if kind == "euler":
        return Representation("euler", skel)
    ang = np.concatenate([m.values[:, 3:] for m in normal], axis=0)
    ref = np.array(
        [Rotation.from_matrix(euler_to_matrix(ang[:, 3 * j : 3 * j + 3], skel.rotation_order(j))).mean().as_quat() for j in range(skel.n_joints)]
    )
    return Representation("rotvec", skel, ref)

"""Constrained parameter generation: the most likely trajectory whose body points meet kinematic constraints.

MLPG maximises log N(W x; μ, Σ) over the static trajectory x (T, D), i.e. minimises ½ xᵀ P x − rᵀ x with
P = Wᵀ Σ⁻¹ W (banded, one block per static dimension) and r = Wᵀ Σ⁻¹ μ; its solution is x_u = P⁻¹ r.
Here x must also satisfy g(x) = 0, where each row of g is a coordinate of a weighted sum of body points
(joints or End Sites, by forward kinematics) at one frame minus its target (``PointConstraint``). Gauss–Newton /
SQP: at the current trajectory x_k the constraints are linearised, g(x_k) + J (x − x_k) = 0, and the linearised
problem is solved exactly with Lagrange multipliers,

    x_{k+1} = x_u + P⁻¹ Jᵀ (J P⁻¹ Jᵀ)⁻¹ (J x_k − g(x_k) − J x_u),

so that every correction is spread over all joints and frames as the model's precisions dictate. P⁻¹ is
applied through MLPG's banded LDLᵀ factors (``mlpg.Factored``): only the columns of P⁻¹ at the constrained
frames are needed, and J P⁻¹ Jᵀ is small and dense (one row per constrained coordinate). A few iterations meet
reachable constraints to ``tolerance``.

Safeguards: a step is taken only as far as it reduces ‖g‖ (halving), so an unreachable or contradictory
constraint ends at the nearest motion the iteration finds, with a warning giving the remaining distance, never
NaN; J P⁻¹ Jᵀ gets a tiny ridge (10⁻¹⁰ of its diagonal) so that dependent rows (the same point pinned twice) are solved in the
least-squares sense; where constraints of different priorities cannot all be met, the higher ones are met exactly
and the lower ones brought as far as they can go towards what they reach on their own (``_reach``, by bisection on
the fraction of the way), so a point out of reach never drags the planted feet off the floor; three or more
priorities are taken in that order, a level at a time (``_by_level``). Optional bounds on the static values (the training data's joint-angle range) are kept in
two stages (``_solve_group``): a penalty, which adds −½ w p (x − b)² to the objective for a value x past its
bound b (w = SOFT_WEIGHT times the value's own precision p: a second Gaussian observation of it, so P stays
banded) and solves again with the constraints exact; then an active set, which pins a value still outside at
its bound and solves again (what is left outside after that, only where the constraints cannot all be met, is
clipped).
"""

from __future__ import annotations

import copy
import math
import threading
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit
from scipy.linalg import cho_factor, cho_solve, cho_solve_banded, cholesky_banded
from scipy.linalg.blas import dsyrk
from scipy.spatial.transform import Rotation

from .._blas import one_blas_thread
from ..errors import Cancelled, MrhmmError
from ..motion.features import Representation
from ..motion.skeleton import AXIS, Skeleton, elemental, forward_kinematics
from ..units import length_text
from .mlpg import _FAST, Factored, mlpg_factored

END = ":end"  # "LeftHand:end" is the End Site below LeftHand
BOUND_WEIGHT = 1000.0  # a hard bound's row counts this much more than a constraint's where they cannot all be met
SOFT_WEIGHT = 1e4  # a penalised value is observed at its bound with this many times its own precision
SOFT_ROUNDS = 6  # rounds of the bounds' penalty stage at most (``_solve_group``); the loop stops when no value is newly
# outside: the built-in corpus' lower ball needs 2 under the paper's model and 5 under the radial default
BOUND_ROUNDS = 3  # rounds of the bounds' active set
RELEASED = 1e300  # a released penalty's S: its row's multiplier vanishes (w = 0), the linearisation's rows unchanged
REACH_STEPS = 5  # halvings of the reachable fraction where constraints of different priorities conflict (``_reach``)
MAX_REACH_TRIES = 3  # constraints to move one by one before moving every unmet one (``_reach``)
ROUND_TOLERANCE = 1e-3  # the constraints' tolerance (length unit) within the bounds' rounds, before the last (``_solve_group``)
MAX_EXTEND = 64  # a bounds' round with more new rows than this starts from a fresh linearisation (``_solve_group``)


@dataclass(frozen=True, eq=False)
class PointConstraint:
    """Σ_k weights[k] · p_k(frame) = target, coordinates ``axes`` only, for body points p_k.

    points: joint names, or ``"JOINT:end"`` for the End Site below a joint; weights: one per point;
    frame: the frame (0 ≤ frame < T); target: (3,) in the motion's length unit, world coordinates;
    axes: the coordinates constrained (0, 1, 2 = X, Y, Z); name: what warnings call it; priority: which constraints
    give way where they cannot all be met (irrelevant when they can): the highest are met where they can be, then each
    lower priority brought as near as the search for the nearest motion finds without giving up what the higher ones
    reached (``_reach``, ``_by_level``; a search, not a proof of the nearest); in the solve of all of them at once
    that comes first, the rows are scaled by it;
    moves: the joints whose rotations (for the root, also its position) may change to meet it — () means every
    joint above its points and the root's position. Constraints whose ``moves`` do not overlap are solved as
    separate problems, one after another (``constraint_groups``); constraints whose ``moves`` overlap are one
    problem, in which each may move the union of theirs.
    """

    points: tuple[str, ...]
    weights: tuple[float, ...]
    frame: int
    target: np.ndarray
    axes: tuple[int, ...] = (0, 1, 2)
    name: str = ""
    priority: float = 1.0
    moves: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str):
            raise MrhmmError(f"constraint {self.name!r}: its name must be a string")
        for name in ("points", "moves"):  # a bare string would be taken letter by letter
            v = getattr(self, name)
            if isinstance(v, str) or not isinstance(v, Iterable) or not all(isinstance(q, str) for q in v):
                raise MrhmmError(f"constraint {self.name or repr(v)}: {name} must be a tuple of joint names (\"JOINT\" or "
                                 f"\"JOINT:end\"), got {v!r}")
            object.__setattr__(self, name, tuple(v))
        object.__setattr__(self, "frame", _frame_index(self.frame, self.label))
        object.__setattr__(self, "target", _target(self.target, self.label))
        try:
            if isinstance(self.weights, str):
                raise TypeError
            weights = tuple(float(w) for w in self.weights)
        except (TypeError, ValueError):
            raise MrhmmError(f"constraint {self.label}: weights must be numbers, one per point, got {self.weights!r}") from None
        if len(self.points) != len(weights) or not self.points:
            raise MrhmmError(f"constraint {self.label}: needs one weight per point, got {len(self.points)} points, {len(weights)} weights")
        if not all(math.isfinite(w) and abs(w) <= MAX_WEIGHT for w in weights) or not any(weights):
            raise MrhmmError(f"constraint {self.label}: weights must be finite, at most {MAX_WEIGHT:g} in size and not all zero, "
                             f"got {list(self.weights)}")
        object.__setattr__(self, "weights", weights)
        object.__setattr__(self, "axes", _axes(self.axes, self.label))
        _check_priority(self.priority, self.label)

    @property
    def label(self) -> str:
        return self.name or f"{'+'.join(self.points)}@{self.frame}"


#: a target further than this from the origin (length units) is no place on a body's scale (the BVH reader's limit)
MAX_TARGET = 1e9
#: a weight or priority larger than this swamps every other row of the solve (the feet's priority is 100)
MAX_WEIGHT = 1e6


def _frame_index(frame, label: str) -> int:
    """A constraint's frame as an int: a whole number (an int, numpy's, or a float with no fraction), else MrhmmError."""
    ok = isinstance(frame, (int, np.integer, float, np.floating)) and not isinstance(frame, (bool, np.bool_))
    if not (ok and float(frame).is_integer()):
        raise MrhmmError(f"constraint {label}: frame must be a whole number, got {frame!r}")
    return int(frame)


def _target(target, label: str) -> np.ndarray:
    """A constraint's target as (3,) floats, finite and within MAX_TARGET, else MrhmmError: a read-only copy (a buffer the
    caller writes again, as a robot's loop does, changed a constraint built from it, past its checks)."""
    try:
        t = np.array(target, dtype=float)
    except (TypeError, ValueError):
        t = None
    if t is None or t.size != 3:
        raise MrhmmError(f"constraint {label}: target must be 3 numbers (X, Y, Z), got {target!r}")
    t = t.reshape(3)
    if not all(math.isfinite(v) and abs(v) < MAX_TARGET for v in t.tolist()):  # math, not numpy: a task builds hundreds of these
        raise MrhmmError(f"constraint {label}: target {t.tolist()} is not finite or beyond {MAX_TARGET:g} length units")
    t.flags.writeable = False
    return t


def _axes(axes, label: str) -> tuple[int, ...]:
    """A constraint's axes as a tuple of ints among 0, 1, 2 (one int: that axis alone), else MrhmmError."""
    one = isinstance(axes, (int, np.integer)) and not isinstance(axes, (bool, np.bool_))
    seq = (axes,) if one else tuple(axes) if isinstance(axes, Iterable) and not isinstance(axes, str) else None
    if not seq or any(isinstance(a, (bool, np.bool_)) or a not in (0, 1, 2) for a in seq):
        raise MrhmmError(f"constraint {label}: axes must be among 0, 1, 2, got {axes!r}")
    return tuple(int(a) for a in seq)


def check_cancel(cancel) -> None:
    """MrhmmError unless ``cancel`` is None or has an ``is_set()`` (a ``threading.Event``)."""
    if cancel is not None and not callable(getattr(cancel, "is_set", None)):
        raise MrhmmError(f"cancel must have an is_set() method (a threading.Event), got {type(cancel).__name__}")


def _check_priority(priority, label: str) -> None:
    if isinstance(priority, (bool, np.bool_)) or not (isinstance(priority, (int, float, np.integer, np.floating))
                                                       and math.isfinite(priority) and 0 < priority <= MAX_WEIGHT):
        raise MrhmmError(f"constraint {label}: priority must be a positive number, at most {MAX_WEIGHT:g}, got {priority!r}")


def pin(point: str, frame: int, target: Sequence[float], axes: tuple[int, ...] = (0, 1, 2), name: str = "",
        priority: float = 1.0, moves: tuple[str, ...] = ()) -> PointConstraint:
    """A joint or End Site (``"JOINT:end"``) at ``target`` (3,) at ``frame``."""
    if not isinstance(point, str):
        raise MrhmmError(f"pin: the point must be a joint name (\"JOINT\" or \"JOINT:end\"), got {point!r}")
    return PointConstraint((point,), (1.0,), frame, target, axes, name or f"{point}@{frame}", priority, moves)


def pins(point: str, frames: Sequence[int], targets: np.ndarray, axes: Sequence[tuple[int, ...]] | tuple[int, ...] = (0, 1, 2),
         names: Sequence[str] | None = None, priority: float = 1.0, moves: tuple[str, ...] = ()) -> list[PointConstraint]:
    """``pin`` at many frames at once: a joint or End Site at targets (n, 3) (or one (3,) for all) at frames (n,); ``axes`` one tuple for all or
    one per frame, ``names`` one per frame (default "POINT@FRAME"). The same checks as ``PointConstraint``'s, on the
    arrays at once (a catch's planted feet are a few hundred of these: one by one, their checks cost 0.9 ms)."""
    if not isinstance(point, str):
        raise MrhmmError(f"pins: the point must be a joint name (\"JOINT\" or \"JOINT:end\"), got {point!r}")
    if isinstance(moves, str) or not isinstance(moves, Iterable) or not all(isinstance(q, str) for q in moves):
        raise MrhmmError(f"pins on {point}: moves must be a tuple of joint names, got {moves!r}")
    if names is not None and (isinstance(names, str) or not all(isinstance(q, str) for q in names)):
        raise MrhmmError(f"pins on {point}: names must be a list of strings, one per frame, got {names!r:.80}")
    if not isinstance(frames, np.ndarray) and any(isinstance(f, (bool, np.bool_)) for f in frames):
        raise MrhmmError(f"pins on {point}: frames must be whole numbers, got {next(f for f in frames if isinstance(f, (bool, np.bool_)))!r}")
    fr = np.asarray(frames)
    if fr.ndim != 1 or fr.dtype.kind not in "iuf" or (fr.dtype.kind == "f" and not np.all(np.isfinite(fr) & (fr == np.round(fr)))):
        bad = next((f for f in np.ravel(fr).tolist() if not (isinstance(f, (int, float)) and not isinstance(f, bool)
                                                            and float(f).is_integer())), frames)
        raise MrhmmError(f"pins on {point}: frames must be whole numbers, got {bad!r}")
    frames = [int(f) for f in fr.tolist()]
    try:  # a read-only copy, as PointConstraint's: each pin's target a row of it
        targets = np.array(targets, dtype=float)
    except (TypeError, ValueError):
        raise MrhmmError(f"pins on {point}: targets must be numbers, {len(frames)} × 3") from None
    targets.flags.writeable = False
    if not frames and not targets.size:  # no frames, no points
        targets = np.zeros((0, 3))
    elif targets.shape == (3,):  # one point for every frame
        targets = np.broadcast_to(targets, (len(frames), 3))
    if targets.shape != (len(frames), 3):  # by shape, not size: a (3, n) array was reshaped into scrambled points
        raise MrhmmError(f"pins on {point}: {len(frames)} frames need targets of shape ({len(frames)}, 3) (or one (3,) point "
                         f"for all), got shape {targets.shape}")
    def plain(a) -> tuple:  # numpy's integers as Python's (JSON, equality), anything else left for the check below
        return tuple(int(q) if isinstance(q, np.integer) else q for q in a)

    if isinstance(axes, (int, np.integer)) and not isinstance(axes, (bool, np.bool_)):
        axes = (axes,)  # one axis for every frame
    one = not len(axes) or np.ndim(axes[0]) == 0  # one tuple for every frame, or one per frame
    if one:
        per = [plain(axes)] * len(frames)
    else:  # a few distinct tuples among many frames: each converted once
        given = [tuple(a) for a in axes]
        seen = {a: plain(a) for a in set(given)}
        per = [seen[a] for a in given]
    names = [""] * len(frames) if names is None else list(names)
    if len(per) != len(frames) or len(names) != len(frames):
        raise MrhmmError(f"pins on {point}: {len(frames)} frames, {len(per)} axes, {len(names)} names: one each per frame")
    names = [n or f"{point}@{f}" for n, f in zip(names, frames)]  # as pin's default
    _check_priority(priority, point)
    if len(frames):  # any bad one is built alone, so that its error is PointConstraint's own
        wrong = {a for a in set(per) if not a or any(q not in (0, 1, 2) for q in a)}
        bad = ~(np.isfinite(targets) & (np.abs(targets) < MAX_TARGET)).all(axis=1) | (np.array([a in wrong for a in per]) if wrong else False)
        if bad.any():
            i = int(np.argmax(bad))
            PointConstraint((point,), (1.0,), frames[i], targets[i], per[i], names[i], priority, tuple(moves))
    out = []
    base = {"points": (point,), "weights": (1.0,), "priority": priority, "moves": tuple(moves)}
    for f, t, a, name in zip(frames, targets, per, names):  # checked above: built without __post_init__'s per-object checks
        c = object.__new__(PointConstraint)
        c.__dict__.update(base, frame=f, target=t, axes=a, name=name)
        out.append(c)
    return out


def midpoint(a: str, b: str, frame: int, target: Sequence[float], name: str = "", moves: tuple[str, ...] = ()) -> PointConstraint:
    """The midpoint of two body points at ``target`` at ``frame``."""
    return PointConstraint((a, b), (0.5, 0.5), int(frame), np.asarray(target, dtype=float), (0, 1, 2), name or f"mid({a},{b})@{frame}",
                           1.0, tuple(moves))


def offset(a: str, b: str, frame: int, vector: Sequence[float], name: str = "", moves: tuple[str, ...] = ()) -> PointConstraint:
    """p_a − p_b = ``vector`` at ``frame``: one body point held at an offset from another."""
    return PointConstraint((a, b), (1.0, -1.0), int(frame), np.asarray(vector, dtype=float), (0, 1, 2), name or f"{a}-{b}@{frame}",
                           1.0, tuple(moves))


def point_row(skel: Skeleton, point: str) -> int:
    """Row of a body point in [joints | End Sites] positions (forward_kinematics' joints then ends)."""
    if point.endswith(END):
        return skel.n_joints + skel.end_site(point[: -len(END)])
    return skel.index(point)


def point_ancestors(skel: Skeleton, point: str) -> list[int]:
    """The joints whose rotation moves a body point: the chain above it (a joint's own rotation does not move it)."""
    r = point_row(skel, point)
    j = skel.end_parents[r - skel.n_joints] if r >= skel.n_joints else skel.parents[r]
    out = []
    while j >= 0:
        out.append(j)
        j = skel.parents[j]
    return out


def joint_dims(skel: Skeleton, joints: Sequence[int]) -> np.ndarray:
    """(D,) mask of the static values of ``joints``: three rotation values each, and for the root its position too
    (the static vector is [3 rotation values per joint | root position])."""
    D = 3 * skel.n_joints + 3
    mask = np.zeros(D, dtype=bool)
    for j in joints:
        mask[3 * j : 3 * j + 3] = True
        if skel.parents[j] < 0:
            mask[D - 3 :] = True
    return mask


# ----------------------------------------------------------------------------------------- kinematics


def _skew_vectors_euler(angles: np.ndarray, order: str) -> np.ndarray:
    """(n, 3 params, 3): for intrinsic Euler angles (degrees) R = E0 E1 E2, the vectors v_k with
    ∂R/∂θ_k = [v_k]× R (in the parent's frame), per degree: v_0 = e_0, v_1 = E0 e_1, v_2 = E0 E1 e_2."""
    n = angles.shape[0]
    out = np.empty((n, 3, 3))
    acc = np.broadcast_to(np.eye(3), (n, 3, 3))
    for k, ax in enumerate(order):
        out[:, k] = acc[:, :, AXIS[ax]]
        acc = acc @ elemental(AXIS[ax], angles[:, k])
    return out * (np.pi / 180.0)


def _skew_vectors_rotvec(rotvec_deg: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """(n, 3, 3) as _skew_vectors_euler for R = R_ref Exp(φ) (φ in degrees): v_k = R J_r(φ) e_k, with the right
    Jacobian J_r(φ) = I − (1 − cos θ)/θ² [φ]× + (θ − sin θ)/θ³ [φ]×², θ = |φ| (radians)."""
    phi = np.radians(rotvec_deg)
    th = np.linalg.norm(phi, axis=1)
    K = np.zeros((len(phi), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -phi[:, 2], phi[:, 1], -phi[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = phi[:, 2], -phi[:, 1], phi[:, 0]
    small = th < 1e-6
    ts = np.where(small, 1.0, th)
    a = np.where(small, 0.5 - th**2 / 24, (1 - np.cos(ts)) / ts**2)
    b = np.where(small, 1 / 6 - th**2 / 120, (ts - np.sin(ts)) / ts**3)
    Jr = np.eye(3) - a[:, None, None] * K + b[:, None, None] * (K @ K)
    R = (Rotation.from_quat(reference) * Rotation.from_rotvec(phi)).as_matrix()
    return np.transpose(R @ Jr, (0, 2, 1)) * (np.pi / 180.0)  # row k = column k of R J_r


@njit(cache=True)
def _euler_points(static, parents, offsets, axes, anchor, point_offset, chain, want_jac, pos, jac):
    """Forward kinematics of P points and (``want_jac``) their Jacobian for Euler-angle static vectors, compiled.

    static (n, D): rotations in degrees, three per joint in channel order (axes (J, 3): 0, 1, 2 = X, Y, Z), then the
    root position. A point is ``point_offset`` (P, 3) in the frame of joint ``anchor`` (P,) (−1: the root position);
    chain (P, J) marks the joints whose rotation moves it. pos (n, P, 3) and jac (n, P, 3, D) receive the results,
    as ``Kinematics._jacobian_numpy`` computes them: R_j = R_parent E0 E1 E2, p_j = p_parent + R_parent t_j,
    ∂p/∂θ_jk = ω_jk × (p − p_j) with ω_jk = R_parent E0 … E_{k−1} e_k (per degree).
    """
    n, D = static.shape
    J = len(parents)
    P = len(anchor)
    rw = np.zeros((J, 3, 3))
    pw = np.zeros((J, 3))
    om = np.zeros((J, 3, 3))
    loc = np.zeros((3, 3))
    deg = np.pi / 180.0
    need = np.zeros(J, dtype=np.bool_)  # the joints above some point: the others' transforms are never read
    for i in range(P):
        for j in range(J):
            need[j] = need[j] or chain[i, j]
    for f in range(n):
        for j in range(J):
            if not need[j]:
                continue
            for r in range(3):
                for q in range(3):
                    loc[r, q] = 1.0 if r == q else 0.0
            par = parents[j]
            for k in range(3):
                a = axes[j, k]
                if want_jac:
                    for r in range(3):  # ω before the rotation about axis a: the parent's frame times loc's column a
                        s = 0.0
                        for q in range(3):
                            s += (rw[par, r, q] if par >= 0 else (1.0 if r == q else 0.0)) * loc[q, a]
                        om[j, k, r] = s * deg
                th = static[f, 3 * j + k] * deg
                c, sn = np.cos(th), np.sin(th)
                i1, i2 = (a + 1) % 3, (a + 2) % 3
                for r in range(3):  # loc ← loc · E_a(θ)
                    x1, x2 = loc[r, i1], loc[r, i2]
                    loc[r, i1] = c * x1 + sn * x2
                    loc[r, i2] = -sn * x1 + c * x2
            if par < 0:
                for r in range(3):
                    pw[j, r] = static[f, D - 3 + r]
                    for q in range(3):
                        rw[j, r, q] = loc[r, q]
            else:
                for r in range(3):
                    pw[j, r] = pw[par, r]
                    for q in range(3):
                        pw[j, r] += rw[par, r, q] * offsets[j, q]
                        s = 0.0
                        for u in range(3):
                            s += rw[par, r, u] * loc[u, q]
                        rw[j, r, q] = s
        for i in range(P):
            a = anchor[i]
            for r in range(3):
                if a < 0:
                    pos[f, i, r] = static[f, D - 3 + r]
                else:
                    s = pw[a, r]
                    for q in range(3):
                        s += rw[a, r, q] * point_offset[i, q]
                    pos[f, i, r] = s
            if not want_jac:
                continue
            for r in range(3):
                for d in range(D):
                    jac[f, i, r, d] = 0.0
                jac[f, i, r, D - 3 + r] = 1.0
            for j in range(J):
                if not chain[i, j]:
                    continue
                ax, ay, az = pos[f, i, 0] - pw[j, 0], pos[f, i, 1] - pw[j, 1], pos[f, i, 2] - pw[j, 2]
                for k in range(3):
                    wx, wy, wz = om[j, k, 0], om[j, k, 1], om[j, k, 2]
                    jac[f, i, 0, 3 * j + k] = wy * az - wz * ay
                    jac[f, i, 1, 3 * j + k] = wz * ax - wx * az
                    jac[f, i, 2, 3 * j + k] = wx * ay - wy * ax


@dataclass(frozen=True, eq=False)
class Kinematics:
    """Positions of body points and their Jacobian with respect to the static vector, for one representation.

    rows: (P,) the points' rows in [joints | End Sites]; ancestors: (P, J) whether joint j's rotation moves point p.
    """

    representation: Representation
    points: tuple[str, ...]
    rows: np.ndarray = field(init=False)
    ancestors: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        sk = self.representation.skeleton
        rows = np.array([point_row(sk, p) for p in self.points], dtype=int)
        anc = np.zeros((len(rows), sk.n_joints), dtype=bool)
        for i, p in enumerate(self.points):
            anc[i, point_ancestors(sk, p)] = True
        object.__setattr__(self, "rows", rows)
        object.__setattr__(self, "ancestors", anc)

    def _compiled(self, static: np.ndarray, want_jac: bool) -> tuple[np.ndarray, np.ndarray]:
        sk = self.representation.skeleton
        if not hasattr(self, "_args"):
            anchor = np.array([sk.end_parents[r - sk.n_joints] if r >= sk.n_joints else sk.parents[r] for r in self.rows], dtype=np.int64)
            off = np.array([sk.end_offsets[r - sk.n_joints] if r >= sk.n_joints else sk.offsets[r] for r in self.rows]).reshape(-1, 3)
            axes = np.array([[AXIS[a] for a in sk.rotation_order(j)] for j in range(sk.n_joints)], dtype=np.int64)
            object.__setattr__(self, "_args", (np.array(sk.parents, dtype=np.int64), np.ascontiguousarray(sk.offsets, dtype=float),
                                               axes, anchor, off, self.ancestors))
        static = np.ascontiguousarray(static, dtype=float)
        n, D = static.shape
        pos = np.empty((n, len(self.rows), 3))
        jac = np.empty((n, len(self.rows), 3, D)) if want_jac else np.empty((0, 0, 0, 0))
        _euler_points(static, *self._args, want_jac, pos, jac)
        return pos, jac

    def positions(self, static: np.ndarray) -> np.ndarray:
        """(n, P, 3) positions of the points for static vectors (n, D)."""
        if self.representation.kind == "euler":
            return self._compiled(static, False)[0]
        m = self.representation.decode(static, 1.0)
        joints, ends, _ = forward_kinematics(m.skeleton, m.values)
        return np.concatenate([joints, ends], axis=1)[:, self.rows]

    def jacobian(self, static: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, P, 3) and the analytic Jacobian (n, P, 3, D) ∂p/∂c at static vectors c (n, D): compiled for
        Euler angles (``_euler_points``), else ``_jacobian_numpy``."""
        if self.representation.kind == "euler":
            return self._compiled(static, True)
        return self._jacobian_numpy(static)

    def _jacobian_numpy(self, static: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (n, P, 3) and the analytic Jacobian (n, P, 3, D) ∂p/∂c at static vectors c (n, D), in numpy.

        A rotation parameter θ of joint j turns every point below j about the world axis ω = R_parent(j) v
        (``_skew_vectors_*``): ∂p/∂θ = ω × (p − p_j); the root position moves every point one to one.
        """
        rep = self.representation
        sk = rep.skeleton
        n, D = static.shape
        m = rep.decode(static, 1.0)
        joints, ends, world_r = forward_kinematics(sk, m.values)
        p = np.concatenate([joints, ends], axis=1)[:, self.rows]
        omega = np.empty((n, sk.n_joints, 3, 3))  # (frame, joint, parameter, world vector)
        ang = m.values[:, 3:]
        for j in range(sk.n_joints):
            if rep.kind == "euler":
                v = _skew_vectors_euler(ang[:, 3 * j : 3 * j + 3], sk.rotation_order(j))
            else:
                v = _skew_vectors_rotvec(static[:, 3 * j : 3 * j + 3], np.asarray(rep.reference)[j])
            parent = sk.parents[j]
            omega[:, j] = v if parent < 0 else np.einsum("nab,nkb->nka", world_r[:, parent], v)
        jac = np.zeros((n, len(self.rows), 3, D))
        for i in range(len(self.rows)):
            js = np.flatnonzero(self.ancestors[i])
            arm = p[:, i, None, :] - joints[:, js]  # (n, a, 3)
            cr = np.cross(omega[:, js], arm[:, :, None, :])  # (n, a, 3 params, 3)
            cols = (3 * js[:, None] + np.arange(3)).ravel()
            jac[:, i, :, cols] = np.transpose(cr.reshape(n, -1, 3), (1, 0, 2))
            jac[:, i, :, D - 3 :] = np.eye(3)
        return p, jac


# ----------------------------------------------------------------------------------------- the solver


@njit(cache=True)
def _schur(J, col, frames, G, S):
    """S_ij = Σ_k J_ik J_jk (P_k⁻¹)[f_i, f_j] = Σ_k J_ik J_jk G[frames[col[j]], col[i], k] for J (m, A); S (m, m).

    Only the nonzero entries of row i are visited (a foot's row touches the root and one leg)."""
    m, A = J.shape
    nz = np.empty(A, dtype=np.int64)
    for i in range(m):
        n = 0
        for k in range(A):
            if J[i, k] != 0.0:
                nz[n] = k
                n += 1
        for j in range(i, m):
            g = G[frames[col[j]], col[i]]
            s = 0.0
            for q in range(n):
                k = nz[q]
                s += J[i, k] * J[j, k] * g[k]
            S[i, j] = s
            S[j, i] = s


@dataclass(frozen=True, eq=False)
class ConstrainedResult:
    """x: (T, D) the constrained trajectory; unconstrained: (T, D) MLPG's; remaining: (n,) each constraint's
    remaining distance (length unit); iterations: Gauss–Newton iterations taken; bounded: how many (frame,
    dimension) values the bounds penalised or pinned; warnings: one per constraint left further than ``warn_distance``."""

    x: np.ndarray
    unconstrained: np.ndarray
    remaining: np.ndarray
    iterations: int
    bounded: int
    warnings: tuple[str, ...]


class _Problem:
    """The constraint rows g(x) and J for point constraints plus the bounds' penalties and pins, for ``solve_constrained``; J's columns are
    those of the ``movable`` static values only (the others are held)."""

    def __init__(self, representation: Representation, constraints: Sequence[PointConstraint], movable: np.ndarray | None = None) -> None:
        self.constraints = cons = list(constraints)  # their frames within the motion (``solve_constrained`` checks)
        self.movable = np.ones(representation.dim, dtype=bool) if movable is None else movable  # (D,) what the solve may change
        n_c = len(cons)
        kinds: dict = {}  # (points, weights, moves) → kind: ``_split`` eliminates by kind
        kind = np.fromiter((kinds.setdefault((c.points, c.weights, c.moves), len(kinds)) for c in cons), int, n_c)
        names = sorted({p for key in kinds for p in key[0]})
        self.kin = Kinematics(representation, tuple(names))
        frame = np.fromiter((c.frame for c in cons), int, n_c)
        self.frames = np.unique(frame)
        pidx = {p: i for i, p in enumerate(names)}
        width = max((len(key[0]) for key in kinds), default=1)
        kpts, kwts = np.zeros((len(kinds), width), dtype=int), np.zeros((len(kinds), width))  # per kind, padded
        for (points, weights, _), q in kinds.items():
            kpts[q, : len(points)] = [pidx[p] for p in points]
            kwts[q, : len(points)] = weights
        self.n_axes = np.fromiter((len(c.axes) for c in cons), int, n_c)  # rows per constraint
        con = np.repeat(np.arange(n_c), self.n_axes)  # each row's constraint
        ax = np.fromiter((a for c in cons for a in c.axes), int, int(self.n_axes.sum()))
        self.n = len(con)
        self.row_kind = kind[con]
        self.row_scale = np.fromiter((c.priority for c in cons), float, n_c)[con]
        self.row_frame = frame[con]
        # row i: g_i = Σ_k w[i, k] · positions.flat[idx[i, k]] − target_i (positions (frames, points, 3) flattened)
        fi = np.searchsorted(self.frames, frame)
        self.idx = (fi[con, None] * len(names) + kpts[kind[con]]) * 3 + ax[:, None]
        self.w = self.row_scale[:, None] * kwts[kind[con]]
        self.target = self.row_scale * np.array([c.target for c in cons]).reshape(-1, 3)[con, ax] if self.n else np.zeros(0)
        self.drop_pins()  # the bounds' pins bounds_t, _d, _v: x[t, d] = v, rows weighted BOUND_WEIGHT
        self.drop_penalties()  # the bounds' penalties soft_t, _d, _v, _s: rows BOUND_WEIGHT (x[t, d] − v), S = soft_s

    def drop_penalties(self) -> None:
        self.soft_t, self.soft_d, self.soft_v, self.soft_s = np.zeros(0, int), np.zeros(0, int), np.zeros(0), np.zeros(0)

    def drop_pins(self) -> None:
        self.bounds_t, self.bounds_d, self.bounds_v = np.zeros(0, int), np.zeros(0, int), np.zeros(0)

    def _value_rows(self, x: np.ndarray) -> np.ndarray:
        if not (len(self.soft_t) or len(self.bounds_t)):
            return np.zeros(0)
        t, d = np.concatenate((self.soft_t, self.bounds_t)), np.concatenate((self.soft_d, self.bounds_d))
        return BOUND_WEIGHT * (x[t, d] - np.concatenate((self.soft_v, self.bounds_v)))

    def _points(self, x: np.ndarray, p: np.ndarray | None = None) -> np.ndarray:
        """(n,) the point constraints' rows at x (from the points' positions p (frames, P, 3) if given). The last x's are
        kept and reused: a solve evaluates its result up to four times (its last step, its bounds' check, the
        remaining distances, the group's)."""
        if not self.n:
            return np.zeros(0)
        last = self.__dict__.get("_last")
        if p is None and last is not None and np.array_equal(last[0], x):
            return last[1]
        if p is None:
            p = self.kin.positions(x[self.frames])
        g = np.einsum("ik,ik->i", p.ravel()[self.idx], self.w) - self.target
        g.flags.writeable = False
        self._last = (x.copy(), g)
        return g

    def residual(self, x: np.ndarray) -> np.ndarray:
        """(m,) the rows: the constraints' (n), the bounds' penalties, the bounds' pins (the order in which a solve
        adds them to a linearisation, ``_solve_group``)."""
        return np.concatenate([self._points(x), self._value_rows(x)])

    def linearise(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """g (m,), J (m, D) and each row's frame (m,)."""
        D = x.shape[1]
        if self.n:
            p, jac = self.kin.jacobian(x[self.frames])
            g = self._points(x, p)
            J = np.einsum("ikd,ik->id", jac.reshape(-1, D)[self.idx], self.w) * self.movable
        else:
            g, J = np.zeros(0), np.zeros((0, D))
        values = _value_jacobian(np.concatenate((self.soft_d, self.bounds_d)), D)
        return (np.concatenate([g, self._value_rows(x)]), np.concatenate([J, values]),
                np.concatenate([self.row_frame, self.soft_t, self.bounds_t]))

    def scales(self) -> np.ndarray:
        """(m,) what each of ``residual``'s rows is scaled by: its constraint's priority, or a bound's weight."""
        return np.concatenate([self.row_scale, np.full(len(self.bounds_t) + len(self.soft_t), BOUND_WEIGHT)])

    def kinds(self) -> np.ndarray:
        """(m,) the kind of each of ``linearise``'s rows; −2 for a bound's penalty, −1 for its pin."""
        return np.concatenate([self.row_kind, np.full(len(self.soft_t), -2), np.full(len(self.bounds_t), -1)])

    def soft(self) -> np.ndarray:
        """(m,) each row's S entry: 0 for an equality, > 0 for a penalty (``_Linearised``)."""
        return np.concatenate([np.zeros(self.n), self.soft_s, np.zeros(len(self.bounds_t))])

    def offsets(self, x: np.ndarray) -> np.ndarray:
        """(n constraints, 3) each point constraint's Σ w p − target at x on its axes, 0 on the others."""
        out = np.zeros((len(self.constraints), 3))
        if self.n:
            out[np.repeat(np.arange(len(self.constraints)), self.n_axes), [a for c in self.constraints for a in c.axes]] = \
                self._points(x) / self.row_scale
        return out

    def remaining(self, x: np.ndarray) -> np.ndarray:
        """Each point constraint's remaining distance |Σ w p − target| over its axes."""
        g = self._points(x) / self.row_scale if self.n else np.zeros(0)
        if not len(self.constraints):
            return np.zeros(0)
        return np.sqrt(np.add.reduceat(g * g, np.concatenate([[0], np.cumsum(self.n_axes)[:-1]])))


class _Linearised:
    """One linearisation of the constraints at x_k: rows J (m, A) on the active dimensions ``dims``, their frames'
    columns of P⁻¹ and the Cholesky factor of J P⁻¹ Jᵀ; ``solve`` gives the linearised problem's solution
    x_u + P⁻¹ Jᵀ (J P⁻¹ Jᵀ + S + εI)⁻¹ (J x_k − g − J x_u) for any (x_k, g), so that later iterations can reuse it. x_u is
    ``base`` (MLPG's solution by default; in a later group's solve, an earlier group's values where this one holds them).
    S = diag(``soft``) (m,): a row i with soft_i > 0 is a penalty, not an equality — its residual ε_i costs ½ ε_i²/soft_i
    in the objective (minimising ½ (x − x_u)ᵀ P (x − x_u) + ½ εᵀ S⁻¹ ε subject to J (x − x_k) + g = ε gives
    x = x_u + P⁻¹ Jᵀ λ with (J P⁻¹ Jᵀ + S) λ = J x_k − g − J x_u)."""

    def __init__(self, F: Factored, J: np.ndarray, frames: np.ndarray, cache: dict, base: np.ndarray | None = None,
                 soft: np.ndarray | None = None, factor: bool = True) -> None:
        self.F, self.base, self.J_all, self.cache = F, F.x if base is None else base, J, cache
        self.soft = np.zeros(len(J)) if soft is None else soft
        m = len(J)
        self.dims = np.flatnonzero(np.any(J != 0, axis=0))
        uniq, col = np.unique(frames, return_inverse=True)
        key = (uniq.tobytes(), self.dims.tobytes())
        if cache.get("key") != key:
            cache["key"], cache["G"] = key, F.inverse_columns(uniq, self.dims)
        self.G, self.col, self.frames = cache["G"], col.astype(np.int64), frames
        self.J = np.ascontiguousarray(J[:, self.dims])
        self.S = np.empty((m, m))  # J P⁻¹ Jᵀ
        _schur(self.J, self.col, uniq.astype(np.int64), self.G, self.S)
        self.n_frames = len(uniq)
        self.cho = _cholesky(self.S, self.soft) if factor else None  # not ``factor``: S and the columns only (``_Eliminated``)

    def with_soft(self, soft: np.ndarray) -> _Linearised:
        """This linearisation with other penalties S = diag(soft) (m,) on its rows (only the factor redone)."""
        out = copy.copy(self)
        out.soft, out.cho = soft, _cholesky(self.S, soft)
        return out

    def extended(self, rows: np.ndarray, frames: np.ndarray, soft: np.ndarray | None = None) -> _Linearised:
        """This linearisation with further rows (m', D) at ``frames`` (m',): what a round of the bounds adds. ``soft``
        (m + m',): every row's S after it (default: the rows' so far, and 0 — equalities — for the new ones)."""
        soft = np.concatenate([self.soft, np.zeros(len(rows))]) if soft is None else soft
        return _Linearised(self.F, np.concatenate([self.J_all, rows]), np.concatenate([self.frames, frames]), self.cache, self.base,
                           soft)

    def correct(self, out: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """out + P⁻¹ Jᵀ λ (on ``dims``), in place."""
        q = np.zeros((self.n_frames, len(self.dims)))
        np.add.at(q, self.col, self.J * lam[:, None])
        out[:, self.dims] += np.einsum("tak,ak->tk", self.G, q)
        return out

    def solve(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        xu, f, dims = self.base, self.frames, self.dims
        rhs = np.einsum("ik,ik->i", self.J, x[f][:, dims] - xu[f][:, dims]) - g
        return self.correct(xu.copy(), cho_solve(self.cho, rhs, check_finite=False))


def _gram(W: np.ndarray) -> np.ndarray:
    """Wᵀ W (m, m) for W (N, m): BLAS's syrk computes its upper triangle (W.T is Fortran-ordered: no copy), half a
    product's work, mirrored below."""
    if not W.size:
        return np.zeros((W.shape[1], W.shape[1]))
    upper = dsyrk(1.0, W.T)
    return np.triu(upper) + np.triu(upper, 1).T


def _ridged(S: np.ndarray) -> np.ndarray:
    """S (m, m) with a ridge of 10⁻¹⁰ of each diagonal entry (its row's own scale), for dependent rows."""
    S = S.copy()
    S[np.diag_indices(len(S))] *= 1.0 + 1e-10
    S[np.diag_indices(len(S))] += 1e-300
    return S


def _cholesky(S: np.ndarray, soft: np.ndarray | None = None):
    """cho_factor of ``_ridged(S)`` + diag(soft)."""
    S = _ridged(S)
    if soft is not None:
        S[np.diag_indices(len(S))] += soft
    with one_blas_thread():  # a few hundred rows: threads cost more than they gain, and oversubscribe a busy server
        return cho_factor(S, check_finite=False)


def _limit(step: np.ndarray, rot: np.ndarray, max_turn: float) -> np.ndarray:
    """The step scaled so that no rotation value changes by more than ``max_turn``."""
    big = float(np.abs(step[:, rot]).max()) if rot.any() else 0.0
    return step * (max_turn / big) if big > max_turn else step


def _norm(g: np.ndarray) -> float:
    return float(np.linalg.norm(g)) if np.all(np.isfinite(g)) else np.inf


def _error(g: np.ndarray) -> float:
    return float(np.abs(g).max()) if g.size and np.all(np.isfinite(g)) else (0.0 if not g.size else np.inf)


@njit(cache=True)
def _householder_basis(A, Q, Rinv):
    """For A (m, n), m < n: Aᵀ = Q₁ R by Householder reflections (Q (n, n) orthogonal, its first m columns Q₁ a basis of
    A's rows, the other n − m one of its null space; R (m, m) upper triangular) and Rinv = R⁻¹. Returns
    ‖R‖_F ‖R⁻¹‖_F, an upper bound on A's condition number σ₁/σ_m (inf where R is singular)."""
    m, n = A.shape
    B = A.T.copy()  # (n, m), reduced to R in place
    for r in range(n):
        for c in range(n):
            Q[r, c] = 1.0 if r == c else 0.0
    v = np.empty(n)
    for j in range(m):
        norm = 0.0
        for r in range(j, n):
            norm += B[r, j] * B[r, j]
        norm = np.sqrt(norm)
        alpha = -norm if B[j, j] >= 0.0 else norm  # the sign that avoids cancellation in v₀ = x₀ − α
        vv = 0.0
        for r in range(j, n):
            v[r] = B[r, j]
        v[j] -= alpha
        for r in range(j, n):
            vv += v[r] * v[r]
        if vv == 0.0:  # the column is zero below the diagonal already
            continue
        for c in range(j, m):  # B ← H B, H = I − 2 v vᵀ / vᵀv
            s = 0.0
            for r in range(j, n):
                s += v[r] * B[r, c]
            s *= 2.0 / vv
            for r in range(j, n):
                B[r, c] -= s * v[r]
        for r in range(n):  # Q ← Q H
            s = 0.0
            for q in range(j, n):
                s += Q[r, q] * v[q]
            s *= 2.0 / vv
            for q in range(j, n):
                Q[r, q] -= s * v[q]
    nr, ni = 0.0, 0.0
    for j in range(m - 1, -1, -1):  # R⁻¹ by back substitution, column by column
        if B[j, j] == 0.0:
            return np.inf
        for c in range(m):
            s = 1.0 if c == j else 0.0
            for q in range(j + 1, m):
                s -= B[j, q] * Rinv[q, c]
            Rinv[j, c] = s / B[j, j] if c >= j else 0.0
    for r in range(m):
        for c in range(r, m):
            nr += B[r, c] * B[r, c]
            ni += Rinv[r, c] * Rinv[r, c]
    return np.sqrt(nr * ni)


@njit(cache=True)
def _frame_nullspaces(At, counts, frames, pinv, Zt, k):
    """Per frame c with rows A = At[c, :counts[c]] (m, n): A's rank r (singular values below 10⁻¹⁰ of the largest count
    as zero), pinv[c, :, :m] = A⁺ (V_r S_r⁻¹ U_rᵀ for A = U S Vᵀ), and for t = frames[c] an orthonormal basis of A's null
    space, Zt[t, i] (i < n − r; later rows zero), k[t] = n − r. Other frames keep Zt and k as given.

    Fast path (m < n, as a planted foot's 2–6 rows on ~18 values): Aᵀ = Q₁ R by Householder (``_householder_basis``);
    where ‖R‖_F ‖R⁻¹‖_F < 10⁹ — a bound on σ₁/σ_m, so the SVD's rule gives r = m — A⁺ = Q₁ R⁻ᵀ and the null space is
    spanned by Q's other columns: the SVD's A⁺ and null space (another basis of it), at a third of its cost (1.41 →
    0.47 ms for the built-in catch's 100 frames). Otherwise (rank-deficient or nearly: the same point pinned twice)
    the SVD, as the rule is stated. ``_reference.frame_nullspaces`` is the reference."""
    n = At.shape[2]
    Q = np.empty((n, n))
    Rinv = np.empty((n, n))
    for c in range(len(frames)):
        m = counts[c]
        t = frames[c]
        if m < n and _householder_basis(np.ascontiguousarray(At[c, :m]), Q, Rinv[:m, :m]) < 1e9:
            for a in range(n):
                for b in range(m):
                    acc = 0.0
                    for q in range(b, m):  # R⁻ᵀ[q, b] = R⁻¹[b, q], zero for q < b
                        acc += Q[a, q] * Rinv[b, q]
                    pinv[c, a, b] = acc
            k[t] = n - m
            for i in range(n):
                for d in range(n):
                    Zt[t, i, d] = Q[d, m + i] if i < n - m else 0.0
            continue
        U, sv, Vt = np.linalg.svd(np.ascontiguousarray(At[c, :m]))
        r = 0
        while r < len(sv) and sv[r] > 1e-10 * sv[0]:
            r += 1
        for a in range(n):
            for b in range(m):
                acc = 0.0
                for q in range(r):
                    acc += Vt[q, a] * U[b, q] / sv[q]
                pinv[c, a, b] = acc
        k[t] = n - r
        for i in range(n):
            for d in range(n):
                Zt[t, i, d] = Vt[r + i, d] if i < n - r else 0.0


@njit(cache=True, fastmath=_FAST)
def _reduced_banded(Zt, k, off, p0, p1, p2, cb):
    """Zᵀ P Z in LAPACK's lower banded form transposed: cb[c, r − c] = H[r, c] for r ≥ c, where frame t's unknowns are
    off[t] … off[t] + k[t] − 1 and the block (t, t − o) is Σ_d Zt[t, i, d] P_d[t, t − o] Zt[t − o, j, d] (o = 0, 1, 2;
    P's bands p0 = P[t, t], p1 = P[t, t − 1], p2 = P[t, t − 2], each (T, n)). Zt: (T, n, n), frame t's basis vectors
    in its first k[t] rows."""
    T, n = p0.shape
    zb = np.empty(n)
    for t in range(T):
        for o in range(3):
            s = t - o
            if s < 0:
                break
            band = p0 if o == 0 else (p1 if o == 1 else p2)
            for i in range(k[t]):
                r = off[t] + i
                for d in range(n):
                    zb[d] = Zt[t, i, d] * band[t, d]
                for jj in range(k[s] if o else i + 1):
                    acc = 0.0
                    for d in range(n):
                        acc += zb[d] * Zt[s, jj, d]
                    cb[off[s] + jj, r - off[s] - jj] = acc


@njit(cache=True)
def _reduced_columns(CE, fc, Zt, k, off, order, W):
    """W[:, j] = Zᵀ c_i for i = order[j]: row i of C_E (on the eliminated values, at frame fc[i]) in the reduced
    unknowns, W[off[t] + a, j] = Σ_d CE[i, d] Zt[t, a, d] for a < k[t], t = fc[i] (W zero elsewhere on entry)."""
    n = CE.shape[1]
    for j in range(len(order)):
        i = order[j]
        t = fc[i]
        for a in range(k[t]):
            acc = 0.0
            for d in range(n):
                acc += CE[i, d] * Zt[t, a, d]
            W[off[t] + a, j] = acc


@njit(cache=True, fastmath=_FAST)
def _forward_banded(cb, W, start):
    """L W = R in place (W holds R on entry) for L lower triangular in LAPACK's banded form transposed (cb[c, r − c] =
    L[r, c], so that a column of L is contiguous),
    column by column of L; W's columns sorted by ``start``, the first row at which each is nonzero, so that rows before
    a column's start are skipped (a hand's row at frame t has no reduced unknowns before frame t)."""
    N, u1 = cb.shape
    m = W.shape[1]
    a = 0
    row = np.empty(m)  # row c, apart from W, so that the updates below vectorise
    for c in range(N):
        while a < m and start[a] <= c:
            a += 1
        piv = 1.0 / cb[c, 0]
        for j in range(a):
            row[j] = W[c, j] * piv
            W[c, j] = row[j]
        for q in range(1, min(u1 - 1, N - 1 - c) + 1):
            lq = cb[c, q]
            if lq != 0.0:
                target = W[c + q]
                for j in range(a):
                    target[j] -= lq * row[j]


@njit(cache=True, fastmath=_FAST)
def _m_apply(Zt, k, off, cb, v, out):
    """out = M v = Z H⁻¹ Zᵀ v for v (T, n), with H = L Lᵀ, L in LAPACK's lower banded form transposed (cb[c, r − c] =
    L[r, c]); Zt (T, n, n): frame t's basis vectors in its first k[t] rows (contiguous, so that both products run
    along them)."""
    T, n = v.shape
    N, u1 = cb.shape
    z = np.empty(N)
    for t in range(T):
        for i in range(k[t]):
            acc = 0.0
            for d in range(n):
                acc += Zt[t, i, d] * v[t, d]
            z[off[t] + i] = acc
    for c in range(N):  # L w = Zᵀ v
        zc = z[c] / cb[c, 0]
        z[c] = zc
        for q in range(1, min(u1 - 1, N - 1 - c) + 1):
            z[c + q] -= cb[c, q] * zc
    for c in range(N - 1, -1, -1):  # Lᵀ z = w
        acc = z[c]
        for q in range(1, min(u1 - 1, N - 1 - c) + 1):
            acc -= cb[c, q] * z[c + q]
        z[c] = acc / cb[c, 0]
    for t in range(T):
        for d in range(n):
            out[t, d] = 0.0
        for i in range(k[t]):
            zi = z[off[t] + i]
            for d in range(n):
                out[t, d] += zi * Zt[t, i, d]


@njit(cache=True, fastmath=_FAST)
def _eliminated_solve(x, g, base, dims, rows_e, fa, A, order, first, slot, uniq, pinv, p0, p1, p2, Zt, k, off, cb,
                      rows_c, fc, C, CE, Lc, col, JO, dims_o, G, out):
    """``_Eliminated.solve`` compiled (the numpy version, ``_Eliminated.solve_numpy``, is its reference): out (T, D) =
    base + y with y_A = y⁰ − M P y⁰ and, for the rows by multipliers (none when rows_c is empty), λ from
    L_c L_cᵀ λ = c − C y_A and y = y_A + M C_Eᵀ λ (+ P⁻¹ C_Oᵀ λ through the columns G on the other values)."""
    T, n = p0.shape
    y0 = np.zeros((T, n))
    af = np.zeros(pinv.shape[2])
    for c in range(len(uniq)):  # y⁰_t = A_t⁺ a_t, a = A (x − base) − g on the eliminated rows (frame c's: first[c] …)
        af[:] = 0.0
        for r in range(first[c], first[c + 1]):
            i = order[r]
            acc = -g[rows_e[i]]
            for q in range(n):
                acc += A[i, q] * (x[fa[i], dims[q]] - base[fa[i], dims[q]])
            af[slot[r]] = acc
        t = uniq[c]
        for a in range(n):
            acc = 0.0
            for b in range(pinv.shape[2]):
                acc += pinv[c, a, b] * af[b]
            y0[t, a] = acc
    py = np.empty((T, n))
    for t in range(T):
        for d in range(n):
            acc = p0[t, d] * y0[t, d]
            if t >= 1:
                acc += p1[t, d] * y0[t - 1, d]
            if t + 1 < T:
                acc += p1[t + 1, d] * y0[t + 1, d]
            if t >= 2:
                acc += p2[t, d] * y0[t - 2, d]
            if t + 2 < T:
                acc += p2[t + 2, d] * y0[t + 2, d]
            py[t, d] = -acc
    y = np.empty((T, n))
    _m_apply(Zt, k, off, cb, py, y)
    for t in range(T):
        for d in range(n):
            y[t, d] += y0[t, d]
    out[:, :] = base
    mc = len(rows_c)
    if mc:
        lam = np.empty(mc)
        D = x.shape[1]
        for i in range(mc):
            acc = -g[rows_c[i]]
            for d in range(D):
                if C[i, d] != 0.0:
                    acc += C[i, d] * (x[fc[i], d] - base[fc[i], d])
            for q in range(n):
                acc -= CE[i, q] * y[fc[i], q]
            lam[i] = acc
        for i in range(mc):  # L_c L_cᵀ λ = rhs
            acc = lam[i]
            for j in range(i):
                acc -= Lc[i, j] * lam[j]
            lam[i] = acc / Lc[i, i]
        for i in range(mc - 1, -1, -1):
            acc = lam[i]
            for j in range(i + 1, mc):
                acc -= Lc[j, i] * lam[j]
            lam[i] = acc / Lc[i, i]
        v = np.zeros((T, n))
        for i in range(mc):
            for q in range(n):
                v[fc[i], q] += CE[i, q] * lam[i]
        w = np.empty((T, n))
        _m_apply(Zt, k, off, cb, v, w)
        for t in range(T):
            for d in range(n):
                y[t, d] += w[t, d]
        no = len(dims_o)
        if no:
            q = np.zeros((G.shape[1], no))
            for i in range(mc):
                for j in range(no):
                    q[col[i], j] += JO[i, j] * lam[i]
            acc = np.empty(no)
            for t in range(T):  # along G's rows, contiguous
                acc[:] = 0.0
                for a in range(G.shape[1]):
                    for j in range(no):
                        acc[j] += G[t, a, j] * q[a, j]
                for j in range(no):
                    out[t, dims_o[j]] += acc[j]
    for t in range(T):
        for q in range(n):
            out[t, dims[q]] += y[t, q]


class _Eliminated:
    """One linearisation solved with some of its rows (``elim``) eliminated frame by frame — the null-space method, for
    many rows on few dimensions, such as planted feet (two or three rows at every frame, on the root and the legs) —
    and the others (the hands') by Lagrange multipliers on top. Exact: the same solution as ``_Linearised``'s.

    In y = x − x_u the linearised problem is: minimise ½ yᵀ P y subject to A y = a (the eliminated rows, on the n
    dimensions ``dims``) and C y = c (the others). Each row lives at one frame. Per frame A_t = U S Vᵀ (an SVD; singular
    values below 10⁻¹⁰ of the largest count as zero, so repeated or contradictory rows are met in the least-squares
    sense): the y_t meeting it are y_t = A_t⁺ a_t + Z_t z_t, A_t⁺ = V_r S_r⁻¹ U_rᵀ and Z_t the other n − r_t columns of
    V (Z_t = I at frames without such rows; by a Householder QR where that gives the same, ``_frame_nullspaces``).
    With H = Zᵀ P Z — positive definite and block-pentadiagonal, since P
    couples frame t with t ± 1 and t ± 2 one dimension at a time: a banded Cholesky factorisation, O(T n³) where
    J P⁻¹ Jᵀ over all m rows costs O(m³) — and M = Z H⁻¹ Zᵀ on ``dims`` (P⁻¹ on the others):
        y_A = y⁰ − M P y⁰,  y⁰_t = A_t⁺ a_t     (the most likely y meeting A y = a),
        y   = y_A + M Cᵀ λ,  (C M Cᵀ) λ = c − C y_A.
    P's bands come from MLPG's factors P_d = L Δ Lᵀ: P[t, t] = δ_t + l1_t² δ_{t−1} + l2_t² δ_{t−2},
    P[t, t−1] = l1_t δ_{t−1} + l2_t l1_{t−1} δ_{t−2}, P[t, t−2] = l2_t δ_{t−2}. ``solve`` has ``_Linearised.solve``'s meaning."""

    def __init__(self, F: Factored, J: np.ndarray, frames: np.ndarray, base: np.ndarray, elim: np.ndarray, cache: dict,
                 reuse: _Eliminated | None = None, soft: np.ndarray | None = None, grown: bool = False) -> None:
        self.F, self.J_all, self.base, self.frames, self.elim, self.cache = F, J, base, frames, elim, cache
        self.soft = np.zeros(len(J)) if soft is None else soft  # penalty rows (``_Linearised``), never eliminated
        if np.any(elim & (self.soft > 0)):
            raise MrhmmError("a penalty row cannot be eliminated")
        if reuse is not None:  # the same eliminated rows: their factorisation is reused
            for name in ("A", "dims", "order", "uniq", "first", "cidx", "slot", "pinv", "Zt", "k", "off", "used", "bands", "chol",
                         "cholT"):
                setattr(self, name, getattr(reuse, name))
        else:
            self._eliminate(F, J[elim], frames[elim])
        self.lagrange = None
        if np.all(elim):
            return
        dims = self.dims
        C, fc = J[~elim], frames[~elim]
        CE = C[:, dims]
        other = np.ones(J.shape[1], dtype=bool)
        other[dims] = False
        CO = np.where(other, C, 0.0)
        lag = _Linearised(F, CO, fc, cache, base, factor=False) if np.any(CO != 0) else None
        S = np.zeros((len(C), len(C))) if lag is None else lag.S
        # ``grown`` (``extended``): ``reuse`` with rows appended, whose multipliers' rows come first here. Only the new rows'
        # columns of W are computed, and their products with the old ones; the old rows' block of Wᵀ W is reused
        # (a bounds' round adds 1–60 rows to ~70: it cost as much as the first linearisation's multipliers, ~2 ms)
        m0 = len(reuse._wtw) if grown and reuse.lagrange is not None else 0
        W, cols, s0 = self._columns(CE[m0:], fc[m0:])  # L W = Zᵀ C_Eᵀ, so that C_E M C_Eᵀ = Wᵀ W
        SE = np.empty_like(S)
        blocks = reuse._w if m0 else []  # W's columns so far, a block an extension: (W, its rows' indices, first row)
        with one_blas_thread():
            SE[np.ix_(m0 + cols, m0 + cols)] = _gram(W[s0:])  # rows before the first column's start are zero
            if m0:
                SE[:m0, :m0] = reuse._wtw
            for W0, cols0, s00 in blocks:
                r = max(s0, s00)
                cross = W0[r:].T @ W[r:]
                SE[np.ix_(cols0, m0 + cols)] = cross
                SE[np.ix_(m0 + cols, cols0)] = cross.T
        self._w, self._wtw = blocks + [(W, m0 + cols, s0)], SE  # for a later ``extended``
        self._K = _ridged(S + SE)  # C M Cᵀ, ridged (``with_soft`` adds another S)
        self.lagrange = (C, CE, fc, lag, self._factor())

    def _columns(self, CE: np.ndarray, fc: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """W (N, m) with L W = Zᵀ C_Eᵀ for rows C_E (m, n) at frames fc (m,), its columns sorted by the frame they start
        at (``_forward_banded``): W[:, j] is row cols[j]'s; and the first row at which any column is nonzero."""
        start = self.off[fc]
        cols = np.argsort(start, kind="stable")
        W = np.zeros((int(self.k.sum()), len(CE)))  # row i's column lives at its frame's reduced unknowns
        _reduced_columns(CE, fc.astype(np.int64), self.Zt, self.k, self.off, cols, W)
        _forward_banded(self.cholT, W, start[cols].astype(np.int64))
        return W, cols, int(start.min()) if len(start) else len(W)

    def _factor(self) -> np.ndarray:
        """L_c with C M Cᵀ + S = L_c L_cᵀ (S = diag(soft) on the rows left to multipliers)."""
        K = self._K.copy()
        K[np.diag_indices(len(K))] += self.soft[~self.elim]
        with one_blas_thread():
            return np.linalg.cholesky(K)

    def with_soft(self, soft: np.ndarray) -> _Eliminated:
        """This linearisation with other penalties S = diag(soft) (m,) on its rows (only the multipliers' factor redone)."""
        out = copy.copy(self)
        out.soft = soft
        out.__dict__.pop("_args", None)  # the compiled solve's arguments hold the old factor
        if self.lagrange is not None:
            out.lagrange = self.lagrange[:4] + (out._factor(),)
        return out

    def _eliminate(self, F: Factored, A: np.ndarray, fa: np.ndarray) -> None:
        """The eliminated rows' part: per-frame null spaces, P's bands, H = Zᵀ P Z and its banded Cholesky factor."""
        T = F.x.shape[0]
        self.dims = dims = np.flatnonzero(np.any(A != 0, axis=0))
        n = len(dims)
        self.A = np.ascontiguousarray(A[:, dims])
        order = np.argsort(fa, kind="stable")
        uniq, first, counts = np.unique(fa[order], return_index=True, return_counts=True)
        self.order, self.uniq = order, uniq
        self.first = np.append(first, len(order)).astype(np.int64)  # frame c's rows: order[first[c] : first[c + 1]]
        self.cidx, self.slot = np.repeat(np.arange(len(uniq)), counts), np.arange(len(order)) - np.repeat(first, counts)
        At = np.zeros((len(uniq), counts.max(), n))
        At[self.cidx, self.slot] = self.A[order]
        self.pinv = np.zeros((len(uniq), n, At.shape[1]))  # (frames, n, rows) A_t⁺ = V_r S_r⁻¹ U_rᵀ
        Zt = np.zeros((T, n, n))
        Zt[:] = np.eye(n)
        k = np.full(T, n, dtype=np.int64)
        _frame_nullspaces(At, counts.astype(np.int64), uniq.astype(np.int64), self.pinv, Zt, k)
        self.Zt, self.k = Zt, k  # Zt[t] (n, n): frame t's basis vectors in its first k[t] rows
        self.off = off = np.concatenate([[0], np.cumsum(k)[:-1]]).astype(np.int64)
        self.used = (np.arange(n)[None, :] < k[:, None]).ravel()  # (T·n,) the reduced unknowns among n a frame
        dl = 1.0 / F.dinv[:T, dims]
        l1, l2 = F.l1[:T, dims], F.l2[:T, dims]
        d1, d2, l1p = np.zeros_like(dl), np.zeros_like(dl), np.zeros_like(dl)
        d1[1:], d2[2:], l1p[1:] = dl[:-1], dl[:-2], l1[:-1]
        self.bands = (dl + l1**2 * d1 + l2**2 * d2, l1 * d1 + l2 * l1p * d2, l2 * d2)  # P[t, t], P[t, t−1], P[t, t−2]
        kk = np.concatenate([[0, 0], k])
        u = int((kk[2:] + kk[1:-1] + kk[:-2]).max()) - 1
        cb = np.zeros((int(k.sum()), u + 1))  # (N, u + 1): the compiled substitutions read L by columns
        _reduced_banded(Zt, k, off, *self.bands, cb)
        with one_blas_thread():  # cb.T is LAPACK's lower banded form in column-major order: no copy either way
            self.chol = cholesky_banded(cb.T, lower=True, overwrite_ab=True, check_finite=False)
        self.cholT = np.ascontiguousarray(self.chol.T)

    def extended(self, rows: np.ndarray, frames: np.ndarray, soft: np.ndarray | None = None) -> _Eliminated:
        """This linearisation with further rows (m', D) at ``frames`` (m',) — what a round of the bounds adds — taken by
        multipliers, so that the eliminated rows' factorisation is reused; ``soft`` as in ``_Linearised.extended``."""
        soft = np.concatenate([self.soft, np.zeros(len(rows))]) if soft is None else soft
        return _Eliminated(self.F, np.concatenate([self.J_all, rows]), np.concatenate([self.frames, frames]), self.base,
                           np.concatenate([self.elim, np.zeros(len(rows), dtype=bool)]), self.cache, reuse=self, soft=soft, grown=True)

    def _zt(self, v: np.ndarray) -> np.ndarray:
        """Zᵀ v per frame for v (…, T, n): the reduced unknowns (N, …)."""
        zt = np.einsum("tid,...td->ti...", self.Zt, v)
        return zt.reshape((-1,) + zt.shape[2:])[self.used]

    def _m(self, v: np.ndarray) -> np.ndarray:
        """M v = Z H⁻¹ Zᵀ v for v (T, n)."""
        z = np.zeros(self.used.shape)
        z[self.used] = cho_solve_banded((self.chol, True), self._zt(v), check_finite=False)
        return np.einsum("tid,ti->td", self.Zt, z.reshape(len(self.Zt), -1))

    def solve(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        """The linearised problem's solution for (x_k, g), compiled (``_eliminated_solve``)."""
        if not hasattr(self, "_args"):
            T, D = x.shape
            e = np.flatnonzero(self.elim).astype(np.int64)
            c = np.flatnonzero(~self.elim).astype(np.int64)
            none2, none3 = np.zeros((0, 0)), np.zeros((0, 0, 0))
            if self.lagrange is None:
                lag_args = (c, np.zeros(0, np.int64), np.zeros((0, D)), np.zeros((0, len(self.dims))), none2,
                            np.zeros(0, np.int64), none2, np.zeros(0, np.int64), none3)
            else:
                C, CE, fc, lag, _ = self.lagrange
                if lag is None:
                    lo = (np.zeros(len(c), np.int64), np.zeros((len(c), 0)), np.zeros(0, np.int64), np.zeros((T, 1, 0)))
                else:
                    lo = (lag.col, lag.J, lag.dims.astype(np.int64), lag.G)
                lag_args = (c, fc.astype(np.int64), np.ascontiguousarray(C), np.ascontiguousarray(CE), self.lagrange[4], *lo)
            self._args = (self.dims.astype(np.int64), e, self.frames[self.elim].astype(np.int64), self.A, self.order.astype(np.int64),
                          self.first, self.slot.astype(np.int64),
                          self.uniq.astype(np.int64), self.pinv, *self.bands,
                          self.Zt, self.k, self.off, self.cholT, *lag_args)
        out = np.empty_like(x)
        _eliminated_solve(np.ascontiguousarray(x), g, self.base, *self._args, out)
        return out

    def solve_numpy(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        """``solve`` in numpy: the reference the compiled kernel is tested against."""
        T, n = len(self.Zt), len(self.dims)
        base, f, dims = self.base, self.frames, self.dims
        fa = f[self.elim]
        a = np.einsum("ik,ik->i", self.A, x[fa][:, dims] - base[fa][:, dims]) - g[self.elim]
        af = np.zeros(self.pinv.shape[::2])
        af[self.cidx, self.slot] = a[self.order]
        y0 = np.zeros((T, n))
        y0[self.uniq] = np.einsum("cnm,cm->cn", self.pinv, af)
        p0, p1, p2 = self.bands
        py = p0 * y0
        py[1:] += p1[1:] * y0[:-1]
        py[:-1] += p1[1:] * y0[1:]
        py[2:] += p2[2:] * y0[:-2]
        py[:-2] += p2[2:] * y0[2:]
        y = y0 - self._m(py)
        out = base.copy()
        if self.lagrange is not None:
            C, CE, fc, lag, Lc = self.lagrange
            c = np.einsum("id,id->i", C, x[fc] - base[fc]) - g[~self.elim]
            lam = cho_solve((Lc, True), c - np.einsum("id,id->i", CE, y[fc]), check_finite=False)
            v = np.zeros((T, n))
            np.add.at(v, fc, CE * lam[:, None])
            y += self._m(v)
            if lag is not None:
                out = lag.correct(out, lam)
        out[:, dims] += y
        return out


def _split(J: np.ndarray, kinds: np.ndarray, T: int) -> np.ndarray:
    """Which rows ``_Eliminated`` eliminates frame by frame: the kinds of constraint (kinds (m,), −1 for a bound's row)
    whose elimination the cost model says is cheapest — about 9 T n³ for the n dimensions eliminated, m_L³/3 + 12 m_L²
    for the m_L rows left to Lagrange multipliers, and 12 T n² m_L for their columns of M. A bound's row goes with the
    eliminated rows if its dimension is among theirs. No row eliminated: ``_Linearised`` alone."""
    m, D = J.shape
    nz = J != 0
    mine = kinds >= 0
    ids, kidx = np.unique(kinds[mine], return_inverse=True)
    order = np.argsort(kidx, kind="stable")
    starts = np.searchsorted(kidx[order], np.arange(len(ids)))
    dims = np.logical_or.reduceat(nz[mine][order], starts, axis=0) if len(ids) else np.zeros((0, D), dtype=bool)  # (kinds, D)
    rows = np.bincount(kidx, minlength=len(ids))
    bdim = np.argmax(nz, axis=1)
    bounds_on = np.bincount(bdim[kinds == -1], minlength=D)  # bound pins per dimension (penalties stay)
    k = len(ids)
    if k <= 6:  # every subset of the kinds, subset s holding kind b where bit b of s is set
        subsets = (np.arange(1 << k)[:, None] >> np.arange(k)) & 1 == 1
    else:  # many kinds: the kinds with the most rows, as many as pay
        rank = np.empty(k, dtype=int)
        rank[np.argsort(-rows, kind="stable")] = np.arange(k)
        subsets = np.arange(k + 1)[:, None] > rank[None, :]
    dE = (subsets.astype(float) @ dims) > 0  # (subsets, D) the dimensions each would eliminate
    n = dE.sum(axis=1).astype(float)
    mL = m - (subsets @ rows + dE @ bounds_on).astype(float)
    cost = 9.0 * T * n**3 + mL**3 / 3 + 12.0 * mL**2 + 12.0 * T * n * n * mL * (n > 0)
    cost[subsets.any(axis=1) & (n == 0)] = np.inf  # rows on no value (a constraint its moves cannot move): nothing to eliminate
    pick = int(np.argmin(cost))  # the first of the cheapest
    if not subsets[pick].any():
        return np.zeros(m, dtype=bool)
    return np.isin(kinds, ids[subsets[pick]]) | ((kinds == -1) & dE[pick][bdim])


def _linearisation(F: Factored, J: np.ndarray, frames: np.ndarray, kinds: np.ndarray, base: np.ndarray, cache: dict,
                   method: str, soft: np.ndarray | None = None) -> _Linearised | _Eliminated:
    """The linearisation's exact solver: rows eliminated frame by frame where the cost model (``_split``) says it pays,
    the others by Lagrange multipliers; ``method`` "lagrange" eliminates none, "nullspace" all but penalties (soft > 0)."""
    soft = np.zeros(len(J)) if soft is None else soft
    if method == "auto":
        elim = _split(J, kinds, len(F.x))
    elif method in ("lagrange", "nullspace"):
        elim = np.full(len(J), method == "nullspace") & (soft == 0)
    else:
        raise MrhmmError(f"method must be 'auto', 'lagrange' or 'nullspace', got {method!r}")
    if not elim.any():
        return _Linearised(F, J, frames, cache, base, soft)
    return _Eliminated(F, J, frames, base, elim, cache, soft=soft)


def constraint_groups(skel: Skeleton, constraints: Sequence[PointConstraint]) -> list[tuple[list[int], np.ndarray]]:
    """The constraints split into problems that can be solved one after another: (indices, movable mask (D,)) each.

    A constraint may move the static values of its ``moves`` (``joint_dims``; by default every joint above its points and
    the root's position) and depends on those of every joint above its points and the root's position. Constraints
    whose movable values overlap are one problem; a problem comes after every problem whose movable values it depends
    on (then no later solve disturbs an earlier one's constraints), and problems that depend on each other are merged.
    Constraints on disjoint parts of the body are thus solved separately, each its own exact problem."""
    kinds: dict = {}  # (points, moves) → constraint indices: a task has few kinds and many frames of each
    for i, c in enumerate(constraints):
        kinds.setdefault((c.points, c.moves), []).append(i)
    groups = []  # [indices, movable, depends]
    for (points, moves), idx in kinds.items():
        anc = sorted({j for p in points for j in point_ancestors(skel, p)})
        dep = joint_dims(skel, anc)
        dep[-3:] = True
        unknown = [j for j in moves if j not in skel.names]
        if unknown:
            c = constraints[idx[0]]
            raise MrhmmError(f"constraint {c.label}: moves names {unknown[0]!r}, not a joint of the skeleton; joints: {', '.join(skel.names)}")
        mov = joint_dims(skel, [skel.index(j) for j in moves]) if moves else dep
        if not (mov & dep).any():
            c = constraints[idx[0]]
            above = ", ".join(skel.names[j] for j in anc) or "none (only the root's position)"
            raise MrhmmError(f"constraint {c.label}: none of its moves {list(moves)} moves its points (a joint's own rotation "
                             f"does not move it); the joints above them: {above}")
        hit = [g for g in groups if (g[1] & mov).any()]
        for g in hit:
            idx, mov, dep = idx + g[0], mov | g[1], dep | g[2]
        groups = [g for g in groups if not any(g is h for h in hit)] + [[idx, mov, dep]]
    # order: group b after group a where b depends on a's movable values; groups on a cycle (each reaches the
    # other) are merged into one — the strongly connected components of that graph, by its transitive closure
    n = len(groups)
    reach = np.array([[a != b and bool((groups[b][2] & groups[a][1]).any()) for b in range(n)] for a in range(n)]).reshape(n, n)
    for m in range(n):
        reach |= reach[:, m : m + 1] & reach[m : m + 1, :]
    comp = list(range(n))
    for a in range(n):
        for b in range(a):
            if reach[a, b] and reach[b, a]:
                comp[a] = comp[b]
                break
    merged: dict = {}
    for a in range(n):
        i, mv, dp = merged.get(comp[a], ([], np.zeros_like(groups[a][1]), np.zeros_like(groups[a][2])))
        merged[comp[a]] = (i + groups[a][0], mv | groups[a][1], dp | groups[a][2])
    # a component before another it reaches: fewer components ahead of it first (the closure is a partial order)
    order = sorted(merged, key=lambda a: sum(reach[b, a] and not reach[a, b] for b in merged))
    return [(sorted(merged[a][0]), merged[a][1]) for a in order]


def solve_constrained(means: np.ndarray, variances: np.ndarray, representation: Representation,
                      constraints: Sequence[PointConstraint], lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                      iterations: int = 12, tolerance: float = 1e-6, warn_distance: float = 1e-3,
                      max_turn: float = 30.0, method: str = "auto", *, cancel: threading.Event | None = None, progress: Callable[[str], None] | None = None,
                      unit_cm: float | None = None) -> ConstrainedResult:
    """The most likely static trajectory (T, D) under MLPG that meets ``constraints`` (see the module doc).

    Parameters
    ----------
    means, variances : (T, 3D) arrays
        MLPG's per-frame Gaussians ([static | Δ | Δ²]).
    representation : Representation
        How a static vector becomes a pose (forward kinematics of the constrained points).
    constraints : sequence of PointConstraint
        Empty: the result is ``mlpg(means, variances)`` exactly. Split by ``constraint_groups`` into problems on
        disjoint static values (by their ``moves``), solved in turn; constraints with the default ``moves`` that share
        the root, as a catch's do, are one problem.
    lower, upper : (D,) arrays, optional
        Bounds on the static values (the training range; the rotations only, not the root's position); a value MLPG itself
        puts outside may stay where MLPG put it. Kept in two stages (``_solve_group``): a value pushed past its bound
        is penalised towards it in the objective and the problem solved again (up to SOFT_ROUNDS rounds); one still
        outside is pinned at the bound by a constraint row weighted ``BOUND_WEIGHT`` (up to BOUND_ROUNDS rounds);
        values still outside after that (only where the constraints cannot all be met) are clipped to the bounds.
    iterations, tolerance : Gauss–Newton iterations at most, and the largest |g| (length unit) at which it stops.
    warn_distance : a constraint left further than this (length unit) gets a warning.
    max_turn : the largest change of a rotation value (degrees) one iteration may take (step control only).
    method : how each linearisation is solved: "auto" (the cheaper), "lagrange" (J P⁻¹ Jᵀ) or "nullspace" (``_Eliminated``).
    cancel : an object with ``is_set()`` (a ``threading.Event``), optional
        Checked before every Gauss–Newton iteration: once set, ``errors.Cancelled`` is raised (within one iteration,
        a few ms; an unreachable request otherwise runs for seconds). The viewer sets it for a request whose client
        has gone.
    progress : callable, optional
        Called before every Gauss–Newton iteration (and each solve's last convergence check) with the phase:
        "solve", or "reach" once the constraints are known not to be all reachable and the nearest motion is searched
        for (``_reach``: seconds). ``mrhmm generate`` draws it as a progress bar when that takes more than a second.
    unit_cm : the length unit in cm, for the warnings ("4.2 cm remain"; "86.79 length units of 5.6444 cm (489.9 cm)
        remain" for a CMU model); None: "length units".
    """
    check_cancel(cancel)
    F = mlpg_factored(means, variances)
    xu = F.x
    if not constraints:
        return ConstrainedResult(xu.copy(), xu, np.zeros(0), 0, 0, ())
    T = xu.shape[0]
    for c in constraints:
        if not isinstance(c, PointConstraint):
            raise MrhmmError(f"constraints must be PointConstraints (mrhmm.pin, mrhmm.pins, …), got {type(c).__name__} {str(c)[:60]!r}")
        if not 0 <= c.frame < T:
            raise MrhmmError(f"constraint {c.label}: frame {c.frame} is outside the motion's 0 .. {T - 1}")
    lo = None if lower is None else np.minimum(np.asarray(lower, dtype=float)[None], xu)
    hi = None if upper is None else np.maximum(np.asarray(upper, dtype=float)[None], xu)
    if (lo is None) != (hi is None):  # one side only: the other unbounded
        lo = np.full_like(xu, -np.inf) if lo is None else lo
        hi = np.full_like(xu, np.inf) if hi is None else hi
    phase = "solve"  # "reach" once ``_reach`` starts (read by ``tick`` when it runs)

    def tick() -> None:  # before every Gauss–Newton iteration (``_newton``)
        if cancel is not None and cancel.is_set():
            raise Cancelled("constrained generation cancelled by its caller")
        if progress is not None:
            progress(phase)

    def problems(cons: Sequence[PointConstraint], groups: Callable | None = None) -> list[tuple[list[int], _Problem]]:
        """``cons`` as problems: (indices, _Problem) by ``constraint_groups``, or by ``groups`` (``_by_level``'s)."""
        split = (lambda c: constraint_groups(representation.skeleton, c)) if groups is None else groups
        return [(idx, _Problem(representation, [cons[i] for i in idx], movable)) for idx, movable in split(cons)]

    def remaining_of(probs: list[tuple[list[int], _Problem]], x: np.ndarray) -> np.ndarray:
        remaining = np.zeros(sum(len(idx) for idx, _ in probs))
        for idx, prob in probs:
            remaining[idx] = prob.remaining(x)
        return remaining

    def solve(cons: Sequence[PointConstraint], start: np.ndarray | None = None, probe: bool = False,
              rough: bool = False, alone_within: float = np.inf, groups: Callable | None = None) -> tuple[np.ndarray, np.ndarray, int, int, bool]:
        """The motion, each constraint's remaining distance, the iterations, the values the bounds held, and whether a
        group left its "active set alone" stage out (``_solve_group``'s ``alone_within``); ``groups`` as ``problems``'."""
        x, total, bounded, skipped, probs = (xu if start is None else start).copy(), 0, 0, False, problems(cons, groups)
        for _, prob in probs:
            x, steps, held, skip = _solve_group(means, variances, F, prob, x, lo, hi, iterations, tolerance, max_turn, method, probe,
                                                rough, tick, alone_within)
            total += steps
            bounded += held
            skipped |= skip
        return x, remaining_of(probs, x), total, bounded, skipped

    constraints = list(constraints)

    # The first solve (its rough rounds here only, not in ``_reach``'s solves), and where it leaves constraints unmet by
    # more than ``warn_distance`` and their priorities differ, the nearest motion that meets the higher ones exactly
    # (``_reach``). A group whose penalty stage leaves its constraints that far off leaves the bounds' "active set alone"
    # stage out at first (``_solve_group``'s ``alone_within``): ``_reach`` then runs, and where it finds a motion, that
    # motion replaces the first solve's, of which only the remaining distances are read (to order the unmet
    # constraints); out of reach, that stage's stalled steps were 12–15 % of a catch's fresh linearisations. Where
    # ``_reach`` finds nothing, the first solve's motion is the one returned: it is solved again with that stage, as it
    # always was, and ``_reach`` run from it.
    def first(alone_within: float):
        nonlocal phase
        x, remaining, total, bounded, skipped = solve(constraints, rough=True, alone_within=alone_within)
        reached = None
        if remaining.max() > warn_distance:
            phase = "reach"
            reached = (_reach(solve, representation, constraints, xu, remaining, warn_distance) if len(levels) < 3 else
                       _by_level(solve, representation, constraints, xu, warn_distance))
        return x, remaining, total, bounded, skipped, reached

    # (only where the priorities differ: with one priority ``_reach`` finds nothing, and the stage would be run again)
    levels = sorted({c.priority for c in constraints}, reverse=True)
    differ = len(levels) > 1
    x, remaining, total, bounded, skipped, reached = first(alone_within=warn_distance if differ else np.inf)
    if reached is None and skipped:
        x, remaining, steps, bounded, _, reached = first(alone_within=np.inf)
        total += steps
    if reached is not None:  # measured against the constraints' own targets
        x, _, steps, bounded = reached
        total += steps
        remaining = remaining_of(problems(constraints), x)
    shared = {k for k, n in Counter(c.label for c in constraints).items() if n > 1}  # two pins of one point at one frame:
    # the highest priorities given up first, then the furthest off (a pin above the feet's priority can move them)
    unmet = sorted(((c.priority, r, c.label + (f" (target {', '.join(f'{v:.4g}' for v in c.target)})" if c.label in shared else ""))  # which is which
                    for c, r in zip(constraints, remaining) if r > warn_distance), reverse=True)
    warnings = tuple(f"{unmet_prefix(label)}{length_text(r, unit_cm)} remain (the nearest motion found is returned)"
                     for _, r, label in unmet[:3])
    if len(unmet) > 3:
        warnings += (f"constraints: {len(unmet) - 3} more cannot be met (up to {length_text(max(r for _, r, _ in unmet[3:]), unit_cm)} remain)",)
    return ConstrainedResult(x, xu, remaining, total, bounded, warnings)


def unmet_prefix(label: str) -> str:
    """How the warning for the constraint ``label`` left unmet begins ("constraint LABEL cannot be met: "), here and
    where a caller restates it (the aimed catch, ``catch.generate``), so that it can find and replace this one."""
    return f"constraint {label} cannot be met: "


def _reach(solve: Callable, representation: Representation, constraints: list[PointConstraint], x_start: np.ndarray,
           remaining: np.ndarray, met: float, steps: int = REACH_STEPS):
    """Where constraints of different priorities cannot all be met: a motion that meets the highest-priority ones
    exactly, and every lower one it can, and brings the rest as far towards their targets as they go; or None (one
    priority only, or nothing feasible found).

    The lower constraints left unmet (``remaining`` > ``met``) are taken in order of their remaining distance; the
    fewest of them that, held at their values v in a start motion with every other constraint at its target, leave a
    feasible problem are the ones moved: each to v + α (g − v), g its goal — its own target if it moves alone, else
    what it reaches when the lower constraints are solved on their own (their least-squares compromise: a hand pinned
    far from the ball it must hold) — with α ∈ [0, 1] the largest at which ``solve`` meets every constraint, by
    bisection (``steps`` halvings). The start motion is ``x_start`` (MLPG's; in ``_by_level`` the last level's motion
    where MLPG's finds nothing), from which the tries at α = 0, the lower ones' own compromise and the motion without
    the moved ones are solved; where no set of them held there is feasible
    (MLPG's head with the hands on the ball), or where more than one had to move and the result is nowhere nearer than
    the motion that meets every constraint but the first (solved as the bisection's tries are), that motion is the
    start (or, where nothing was found, the motion without the first two, …): held there, the moved ones are met at
    α = 0 by construction, so the search ends no further from any constraint than that motion (before, a head pinned
    2 cm above where the catch has it left the planted feet 0.3 cm off: nothing found, the first solve's compromise
    kept; and a wrist pinned out of reach at the contact frame left both the pin and the contact further off than the
    catch alone). One weighted compromise over all of them at once, instead, lets a hand pinned metres out of reach
    drag the planted feet off the floor: a body that hops (141 cm at the contact frame of the built-in model, with the
    feet's rows 100 × the hand's). Each try is a whole solve (the bisection's from the last
    feasible motion, its first stage only): an unreachable catch or pin took 2–9 s here when this was written (4–6 s
    for the cases measured then), against ~1.5 s for the compromise alone; a catch out of reach now takes 7–20 s in
    all, with the floor's rounds and the aimed solve (README, "Aimed at the nearest reach"; `make bench` times one)."""
    top = max(c.priority for c in constraints)
    lower = [i for i, c in enumerate(constraints) if c.priority < top]
    unmet = sorted((i for i in lower if remaining[i] > met), key=lambda i: -remaining[i])
    if not unmet:
        return None
    offsets = _Problem(representation, [constraints[i] for i in lower]).offsets  # (len(lower), 3): value − target at x
    where = {i: j for j, i in enumerate(lower)}

    zero = np.zeros((len(lower), 3))
    total = 0

    def at(moving: list[int], start: np.ndarray, goal: np.ndarray, alpha: float) -> list[PointConstraint]:  # v − t, g − t
        out = list(constraints)
        for i in moving:
            c, j = constraints[i], where[i]
            out[i] = replace(c, target=c.target + (1.0 - alpha) * start[j] + alpha * goal[j])
        return out

    def search(moving: list[int], start: np.ndarray, best: tuple) -> tuple:
        """From ``best`` (feasible with ``moving`` held at ``start``), the bisection on α."""
        nonlocal total
        goal = zero  # a lone constraint aims at its target
        if len(moving) > 1:  # several, which may contradict each other: at what they reach on their own
            x_low, left, steps_alone = solve([constraints[i] for i in lower], x_start)[:3]
            total += steps_alone
            goal = offsets(x_low)
            goal[left <= met] = 0.0
        a, b = 0.0, 1.0
        for _ in range(steps):
            mid = 0.5 * (a + b)
            trial = solve(at(moving, start, goal, mid), best[0], probe=True)  # from the last feasible motion: a few steps away
            total += trial[2]
            if trial[1].max() <= met:
                a, best = mid, trial
            else:
                b = mid
        return best

    # the fewest to move, each try at α = 0: the first, the first two, …, then (many) every unmet one at once
    tries = [unmet[:k] for k in range(1, min(len(unmet), MAX_REACH_TRIES) + 1)]
    tries += [unmet] if len(unmet) > MAX_REACH_TRIES else []
    from_start = offsets(x_start)
    found, moved = None, []
    for moving in tries:  # held where the start motion has them
        trial = solve(at(moving, from_start, zero, 0.0), x_start)
        total += trial[2]
        if trial[1].max() <= met:
            found, moved = search(moving, from_start, trial), moving
            break
    # held where the motion that meets every constraint but them has them (met there at α = 0): where nothing was
    # found, or where more than the first had to move (moving the first alone already meets every other one exactly)
    for moving in tries if found is None else tries[:1] if len(moved) > 1 else ():
        others = solve([c for i, c in enumerate(constraints) if i not in moving], x_start, probe=True)  # as the bisection's tries
        total += others[2]
        if others[1].max() > met:
            continue
        if found is not None:  # kept unless that motion is as near on every constraint and nearer on some
            whole = _Problem(representation, constraints)
            r_found, r_others = whole.remaining(found[0]), whole.remaining(others[0])
            if not (np.all(r_others <= r_found + met) and r_others.sum() < r_found.sum() - met):
                break
        found = search(moving, offsets(others[0]), others)
        break
    if found is None:
        return None
    return found[0], found[1], total, found[3]


def _by_level(solve: Callable, representation: Representation, constraints: list[PointConstraint], xu: np.ndarray,
              met: float) -> tuple[np.ndarray, None, int, int]:
    """Where constraints of three or more priorities cannot all be met: the priorities in turn, highest first, each
    brought as near as the search finds without giving up what the higher ones reached — a strict order, as in a
    robot's stack of tasks. Returns the last level's motion, its iterations in all and the values its bounds held
    (``_reach``'s shape; no remaining distances: the caller measures them).

    The top priority is solved alone, from MLPG's motion (its own compromise where it cannot be met: on a review's 201
    random problems further off than the solve of all at once left it in 22, nearer in 122; started from that motion
    instead, it stalled short of pins it meets from MLPG's in 6 of the test's 87 chains). Each lower level ℓ is solved
    with every higher level held where the last level's motion x has it — a constraint met there (within ``met``) at
    its target, one left short at the value x gives it — at the top priority, from x; where level ℓ is left unmet, by
    ``_reach`` (two priorities: the held ones exact, level ℓ moved the least it must), from MLPG's motion as the search
    over all constraints is, or, where that finds nothing, from x (where the held ones and level ℓ's, held where x has
    them, are met at α = 0 by construction; from x first, a catch's right hand pinned at priority 50 gave up all 24 of
    the ball's rows instead of one). A level that cannot be had without giving up a held one ends the order, with x.
    Every solve here splits the constraints into the whole problem's groups (``constraint_groups`` of all of them), so
    that a level may move what its group may, not only what its own ``moves`` name. Two priorities are ``_reach``
    alone over all of them, which gives way on the lower constraints furthest off first, whatever their priorities
    (``test_three_priorities_give_way_in_their_order``)."""
    full = constraint_groups(representation.skeleton, constraints)
    home = {(constraints[i].points, constraints[i].moves): g for g, (idx, _) in enumerate(full) for i in idx}

    def within(cons: Sequence[PointConstraint]) -> list[tuple[list[int], np.ndarray]]:  # the whole problem's groups, in its order
        members: dict[int, list[int]] = {}
        for i, c in enumerate(cons):  # (a held copy keeps its points and moves)
            members.setdefault(home[c.points, c.moves], []).append(i)
        return [(members[g], full[g][1]) for g in range(len(full)) if g in members]

    def grouped(cons, *args, **kw):
        return solve(cons, *args, groups=within, **kw)

    levels = sorted({c.priority for c in constraints}, reverse=True)
    held: list[PointConstraint] = []  # the levels so far, at the top priority, where x has them
    x, total, bounded = xu, 0, 0
    for priority in levels:
        mine = [c for c in constraints if c.priority == priority]
        cons = held + mine
        x_l, remaining, steps, bounded_l, _ = grouped(cons, x, rough=True)
        total += steps
        if held and remaining.max() > met:
            reached = (_reach(grouped, representation, cons, xu, remaining, met)
                       or _reach(grouped, representation, cons, x, remaining, met))
            if reached is not None:
                x_l, _, steps, bounded_l = reached
                total += steps
                remaining = _Problem(representation, cons).remaining(x_l)
        if held and remaining[: len(held)].max() > met:  # this level only at a higher one's cost: the order ends here
            break
        x, bounded = x_l, bounded_l
        if priority == levels[-1]:
            break
        for c, r, d in zip(mine, remaining[len(held) :], _Problem(representation, mine).offsets(x)):
            held.append(replace(c, target=c.target + d if r > met else c.target, priority=levels[0]))  # unmet: where it got to
    return x, None, total, bounded


def _solve_group(means: np.ndarray, variances: np.ndarray, F: Factored, prob: _Problem, x: np.ndarray,
                 lo: np.ndarray | None, hi: np.ndarray | None, iterations: int, tolerance: float, max_turn: float,
                 method: str, probe: bool = False, rough: bool = False, tick: Callable[[], None] | None = None,
                 alone_within: float = np.inf) -> tuple[np.ndarray, int, int, bool]:
    """One group of constraints (``prob``) met from x, changing only ``prob.movable``: Gauss–Newton (``_newton``),
    then the bounds lo ≤ x ≤ hi (T, D) kept in two stages.

    Penalty: a value the solution puts past its bound b is observed at b as well, with w = SOFT_WEIGHT times its own
    static precision p, i.e. the objective gains −½ w p (x − b)², and the problem is solved again with the
    constraints exact, for up to SOFT_ROUNDS rounds (with ``rough``, within the rounds of both stages the
    constraints are met to ROUND_TOLERANCE only and the last round's motion then to ``tolerance``, the stage run again
    as without it where that falls short: on the benchmark's 20 random catches of the built-in model half the
    iterations, the same values held, the motions within 6·10⁻⁵ degrees of meeting them exactly each round).
    This finds which values the bounds must hold and moves the others to make room: pinning every value the
    unbounded solution puts outside at once (the active set alone) over-constrains a catch below the training range, whose knees, hips and spine must share the crouch — its
    feet slid by up to 6 cm where a motion within the range meets every constraint. The penalty enters either as
    rows with a diagonal S added to their multipliers' system (``_Linearised``: the last linearisation extended,
    its factorisation reused — for up to MAX_EXTEND values a round) or, for more, in MLPG itself (``_penalised``,
    then a fresh linearisation); the two are the same objective.
    Active set: a value still past its bound (by a fraction of a degree after the penalty; by a lot where the
    constraints cannot be met within the range, such as a point out of reach) is pinned at the bound by a
    constraint row (weight BOUND_WEIGHT, so that the bound wins a conflict), for up to BOUND_ROUNDS rounds, and what
    is left outside clipped. Safeguards: a penalised value that the others have made room for (inside its range:
    the penalty pulls it outwards) is released (as a row: its S made infinite, only the multipliers' factor redone,
    ``with_soft``; in MLPG: re-factorised); and if the two stages leave the constraints unmet, the active
    set alone is run from the unbounded solution as well and the result nearer to meeting them kept — so the result
    is never further from the constraints than the active set alone (on 600 random problems of a 4-joint chain with
    random bounds and reachable or unreachable points: met where feasible in 323 of 352, the active set alone in 282,
    never the reverse). ``probe`` (``_reach``'s tries): the first stage only, an unmet result taken as infeasible.
    ``rough``: the rounds to ROUND_TOLERANCE (above); ``solve_constrained``'s first solve only, not ``_reach``'s.
    ``alone_within``: the active set alone is run only where the penalty stage leaves the constraints (|g|/scale) at most
    this far off (``solve_constrained``'s first solve: ``warn_distance``, beyond which its search for the nearest motion
    takes over). Returns the trajectory, the iterations taken, how many values the bounds held, and whether the active
    set alone was left out.
    ``tick``: called before every iteration (``solve_constrained``'s cancel and progress)."""
    D = x.shape[1]
    free = prob.movable & (np.arange(D) < D - 3)  # the root's position is not bounded (a task pins the feet instead)
    x0 = x.copy()

    def base(F: Factored) -> np.ndarray:  # the linearised solves' x_u: MLPG's on the movable values, x's elsewhere
        b = x0.copy()
        b[:, prob.movable] = F.x[:, prob.movable]
        return b

    def newton(F, x, cache, lin=None, first=False, tol=tolerance):
        return _newton(F, prob, x, base(F), cache, iterations, tol, max_turn, method, lin=lin, first=first, tick=tick)

    cache: dict = {}  # columns of P⁻¹, for one F
    x, lin, total, _ = newton(F, x, cache)
    if lo is None:
        return x, total, 0, False
    start = x, lin, cache

    def stage(penalty: bool, rounds: float) -> tuple[np.ndarray, np.ndarray, int, np.ndarray | None]:
        """The penalty stage (``penalty``) and then the active set, or the active set alone, from ``start``; the
        constraints met to ``rounds`` within the rounds, the last round's motion then to ``tolerance``. Returns the
        motion before the clip, what the bounds hold (T, D), the iterations, and — where ``rounds`` > ``tolerance``
        and no round's solve came within ``rounds`` of meeting the constraints, so that every solve to a finer
        tolerance takes the same steps (``_newton``'s ``closest``) — the last round's motion, which the stage run
        with ``rounds`` = ``tolerance`` would return; else None."""
        x, lin, cache = start
        steps_all = 0
        closest = np.inf  # the rounds' solves' nearest stop check
        Fk = F
        soft = np.zeros(x.shape, dtype=bool)  # penalised, as rows or in Fk
        in_F = np.zeros(x.shape, dtype=bool)  # penalised in Fk
        at = np.zeros(x.shape)
        prob.drop_penalties()
        prob.drop_pins()
        for _ in range(SOFT_ROUNDS if penalty else 0):
            below, above = (x < lo - 1e-6) & free & ~soft, (x > hi + 1e-6) & free & ~soft
            inside = soft & (x > lo) & (x < hi)  # penalised, but the others have made room: the penalty pulls it outwards
            if not (below.any() or above.any() or inside.any()):
                break
            at[below], at[above] = lo[below], hi[above]
            soft = (soft & ~inside) | below | above  # released: inside; added: newly outside
            t, d = np.nonzero(below | above)
            if lin is not None and len(t) <= MAX_EXTEND and not (inside & in_F).any():  # as rows: r = β (x − b) costs
                # ½ w p (x − b)² = ½ r² / S with S = β²/(w p); a released row's S made (as good as) infinite
                prob.soft_s = np.where(inside[prob.soft_t, prob.soft_d], RELEASED, prob.soft_s)
                prob.soft_t, prob.soft_d = np.r_[prob.soft_t, t], np.r_[prob.soft_d, d]
                prob.soft_v = np.r_[prob.soft_v, at[t, d]]
                prob.soft_s = np.r_[prob.soft_s, BOUND_WEIGHT**2 * variances[t, d] / SOFT_WEIGHT]
                # the last linearisation extended by the new rows, or (releases only) its multipliers' factor redone
                lin = lin.extended(_value_jacobian(d, D), t, prob.soft()) if len(t) else lin.with_soft(prob.soft())
            else:  # in MLPG: every value still penalised, the rows dropped, a fresh linearisation
                prob.drop_penalties()
                in_F = soft.copy()
                Fk, cache, lin = _penalised(means, variances, in_F, at), {}, None
            x, lin, steps, near = newton(Fk, x, cache, lin, first=True, tol=rounds)
            steps_all, closest = steps_all + steps, min(closest, near)
        for _ in range(BOUND_ROUNDS):
            below = (x < lo - 1e-6) & free
            above = (x > hi + 1e-6) & free
            below[prob.bounds_t, prob.bounds_d] = above[prob.bounds_t, prob.bounds_d] = False  # pinned already: a conflict
            if not (below.any() or above.any()):
                break
            t, d = np.nonzero(below | above)
            prob.bounds_t = np.concatenate([prob.bounds_t, t])
            prob.bounds_d = np.concatenate([prob.bounds_d, d])
            prob.bounds_v = np.concatenate([prob.bounds_v, np.where(below[t, d], lo[t, d], hi[t, d])])
            # the first steps: the last linearisation with the new rows added by multipliers (many of them: a fresh
            # linearisation instead, which eliminates those on the feet's values frame by frame)
            lin = lin.extended(_value_jacobian(d, D), t) if lin is not None and len(t) <= MAX_EXTEND else None
            x, lin, steps, near = newton(Fk, x, cache, lin, tol=rounds)
            steps_all, closest = steps_all + steps, min(closest, near)
        same = x if rounds > tolerance and closest > rounds else None
        if rounds > tolerance:  # the last round's motion brought to the constraints (a few chord steps)
            x, lin, steps, _ = newton(Fk, x, cache, lin)
            steps_all += steps
        soft[prob.bounds_t, prob.bounds_d] = True  # what the bounds hold: penalised, or pinned (each value once)
        return x, soft, steps_all, same

    # ``rough``: within the rounds the constraints to ROUND_TOLERANCE only (each round only finds which values the next
    # must hold); where that ends short of ``tolerance`` (constraints that cannot all be met), the stage again with
    # every round to ``tolerance``, as without ``rough``. ``_reach``'s solves never: its bisection's verdicts of
    # feasible or not turn on the last digits of each try (a point out of reach moved 1.9° elsewhere). Where no round
    # of the rough stage came within ROUND_TOLERANCE (out of reach, as a rule), the stage again to ``tolerance`` would
    # repeat its every step: its result is the rough stage's before its last solve (``stage``'s ``same``), not run again
    schedule = (ROUND_TOLERANCE, tolerance) if rough and not probe and ROUND_TOLERANCE > tolerance else (tolerance,)
    tried, skipped = [], False
    for penalty in (True,) if probe else (True, False):  # the penalty stage, then the active set; if that leaves the constraints unmet,
        if not penalty and tried[0][0] > alone_within:  # so far off that the caller's search takes over: left out
            skipped = True
            break
        same = None
        for rounds in schedule:  # the active set alone (from the unbounded solution) as well, and the better kept
            if same is not None:  # the stage to ``tolerance``, known (its rounds end as the rough ones did: the same bounds)
                x = same
            else:
                x, soft, steps, same = stage(penalty, rounds)
                total += steps
            x = np.where(free, np.clip(x, lo, hi), x)  # what the rounds left outside (only where constraints conflict): clipped
            error = _error(prob._points(x) / prob.row_scale)
            if error <= tolerance:
                break
        tried.append((error, x, int(soft.sum())))
        if error <= tolerance:
            break
    _, x, held = min(tried, key=lambda r: r[0])
    return x, total, held, skipped


def _newton(F: Factored, prob: _Problem, x: np.ndarray, base: np.ndarray, cache: dict, iterations: int,
            tolerance: float, max_turn: float, method: str, lin=None, first: bool = False, tick: Callable[[], None] | None = None):
    """Gauss–Newton with step control on ``prob``'s constraints from x: each step the linearised problem's exact
    solution, from the last linearisation while that converges fast (a chord step: half the error gone or more),
    else from a fresh one, halved until it reduces ‖g‖ over the equality rows; stops at |g|/scale ≤ tolerance on
    them or when no step reduces ‖g‖ (the nearest the iteration gets). ``first``: take the first step whole (from
    ``lin`` if given, else a fresh linearisation), even from a point that meets the constraints — the objective
    changed (a bound's penalty); the next steps restore them. ``tick``: called before every iteration (it may raise:
    ``solve_constrained``'s cancel). Returns x, the last linearisation, the iterations, and ``closest``: the smallest
    error at which it checked whether to stop (inf if it never did) — from the same x, a run to any tolerance below
    ``closest`` takes the same steps (the check is the one place the tolerance enters)."""
    rot = np.arange(x.shape[1]) < x.shape[1] - 3
    hard = prob.soft() == 0  # penalties' residuals are not meant to vanish
    g = prob.residual(x)
    scale = prob.scales()[hard]

    def fresh():
        _, J, frames = prob.linearise(x)
        return _linearisation(F, J, frames, prob.kinds(), base, cache, method, prob.soft())

    total, closest = 0, np.inf
    for _ in range(iterations):
        if tick is not None:
            tick()
        if not first:
            closest = min(closest, _error(g[hard] / scale))
            if closest <= tolerance:
                break
        size = _norm(g[hard])
        total += 1
        if first:
            lin = fresh() if lin is None else lin
            x = x + _limit(lin.solve(x, g) - x, rot, max_turn)
            g = prob.residual(x)
            first = False
            continue
        found = None
        if lin is not None:
            cand = x + _limit(lin.solve(x, g) - x, rot, max_turn)
            gc = prob.residual(cand)
            if _norm(gc[hard]) < 0.5 * size:
                found = cand, gc
        if found is None:
            lin = fresh()
            step = _limit(lin.solve(x, g) - x, rot, max_turn)
            for _ in range(8):  # halve the step until it reduces the constraint error
                gc = prob.residual(x + step)
                if _norm(gc[hard]) < (1 - 1e-6) * size:
                    found = x + step, gc
                    break
                step = 0.5 * step
        if found is None:
            break  # no step reduces the constraint error: the nearest the iteration gets
        x, g = found
    return x, lin, total, closest


def _value_jacobian(d: np.ndarray, D: int) -> np.ndarray:
    """(len(d), D) the rows BOUND_WEIGHT · x[t, d[i]] of the bounds' pins and penalties, one per value."""
    rows = np.zeros((len(d), D))
    rows[np.arange(len(d)), d] = BOUND_WEIGHT
    return rows


def _penalised(means: np.ndarray, variances: np.ndarray, mask: np.ndarray, at: np.ndarray) -> Factored:
    """MLPG's factors with soft bounds: every masked static value x_td (mask (T, D)) also observed at ``at`` b_td with
    w = SOFT_WEIGHT times its static precision p_td = 1/σ²_td. Two Gaussian observations of one value are one,

        p' = (1 + w) p,   μ' = (μ + w b) / (1 + w),

    so the objective gains −½ w p_td (x_td − b_td)² and the solve stays MLPG's banded one."""
    D = means.shape[1] // 3
    w = SOFT_WEIGHT * mask
    m, v = means.copy(), variances.copy()
    m[:, :D] = (means[:, :D] + w * at) / (1.0 + w)
    v[:, :D] = variances[:, :D] / (1.0 + w)
    return mlpg_factored(m, v)


ConstraintSource = Sequence[PointConstraint] | Callable[..., Sequence[PointConstraint]]

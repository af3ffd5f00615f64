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
least-squares sense. Optional bounds on the static values (the training data's joint-angle range) are kept by
an active set: a value pushed past its bound is pinned there and the problem solved again (what is left
outside after three rounds, which happens only where the constraints cannot all be met, is clipped).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from scipy.linalg import cho_factor, cho_solve
from scipy.spatial.transform import Rotation

from ..errors import MrhmmError
from ..motion.features import Representation
from ..motion.skeleton import AXIS, Skeleton, elemental, forward_kinematics
from .mlpg import Factored, mlpg_factored

END = ":end"  # "LeftHand:end" is the End Site below LeftHand
BOUND_WEIGHT = 1000.0  # a bound's row counts this much more than a constraint's where they cannot all be met


@dataclass(frozen=True, eq=False)
class PointConstraint:
    """Σ_k weights[k] · p_k(frame) = target, coordinates ``axes`` only, for body points p_k.

    points: joint names, or ``"JOINT:end"`` for the End Site below a joint; weights: one per point;
    frame: the frame (0 ≤ frame < T); target: (3,) in the motion's length unit, world coordinates;
    axes: the coordinates constrained (0, 1, 2 = X, Y, Z); name: what warnings call it; priority: how much the
    constraint counts where constraints cannot all be met (its rows are scaled by it; irrelevant when they can).
    """

    points: tuple[str, ...]
    weights: tuple[float, ...]
    frame: int
    target: np.ndarray
    axes: tuple[int, ...] = (0, 1, 2)
    name: str = ""
    priority: float = 1.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "target", np.asarray(self.target, dtype=float).reshape(3))
        if len(self.points) != len(self.weights) or not self.points:
            raise MrhmmError(f"constraint {self.label}: needs one weight per point, got {len(self.points)} points, {len(self.weights)} weights")
        if not np.all(np.isfinite(self.target)):
            raise MrhmmError(f"constraint {self.label}: target {self.target.tolist()} is not finite")
        if not self.axes or any(a not in (0, 1, 2) for a in self.axes):
            raise MrhmmError(f"constraint {self.label}: axes must be among 0, 1, 2, got {self.axes}")
        if not (np.isfinite(self.priority) and self.priority > 0):
            raise MrhmmError(f"constraint {self.label}: priority must be a positive number, got {self.priority}")

    @property
    def label(self) -> str:
        return self.name or f"{'+'.join(self.points)}@{self.frame}"


def pin(point: str, frame: int, target: Sequence[float], axes: tuple[int, ...] = (0, 1, 2), name: str = "",
        priority: float = 1.0) -> PointConstraint:
    """A joint or End Site (``"JOINT:end"``) at ``target`` (3,) at ``frame``."""
    return PointConstraint((point,), (1.0,), int(frame), np.asarray(target, dtype=float), axes, name or f"{point}@{frame}", priority)


def midpoint(a: str, b: str, frame: int, target: Sequence[float], name: str = "") -> PointConstraint:
    """The midpoint of two body points at ``target`` at ``frame``."""
    return PointConstraint((a, b), (0.5, 0.5), int(frame), np.asarray(target, dtype=float), (0, 1, 2), name or f"mid({a},{b})@{frame}")


def offset(a: str, b: str, frame: int, vector: Sequence[float], name: str = "") -> PointConstraint:
    """p_a − p_b = ``vector`` at ``frame``: one body point held at an offset from another."""
    return PointConstraint((a, b), (1.0, -1.0), int(frame), np.asarray(vector, dtype=float), (0, 1, 2), name or f"{a}-{b}@{frame}")


def point_row(skel: Skeleton, point: str) -> int:
    """Row of a body point in [joints | End Sites] positions (forward_kinematics' joints then ends)."""
    if point.endswith(END):
        return skel.n_joints + skel.end_site(point[: -len(END)])
    return skel.index(point)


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
    for f in range(n):
        for j in range(J):
            for r in range(3):
                for q in range(3):
                    loc[r, q] = 1.0 if r == q else 0.0
            par = parents[j]
            for k in range(3):
                a = axes[j, k]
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
        for i, r in enumerate(rows):
            j = sk.end_parents[r - sk.n_joints] if r >= sk.n_joints else sk.parents[r]  # a joint's own rotation does not move it
            while j >= 0:
                anc[i, j] = True
                j = sk.parents[j]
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
    dimension) values the bounds pinned; warnings: one per constraint left further than ``warn_distance``."""

    x: np.ndarray
    unconstrained: np.ndarray
    remaining: np.ndarray
    iterations: int
    bounded: int
    warnings: tuple[str, ...]


class _Problem:
    """The constraint rows g(x) and J for point constraints plus bound pins, for ``solve_constrained``."""

    def __init__(self, representation: Representation, constraints: Sequence[PointConstraint], T: int) -> None:
        for c in constraints:
            if not 0 <= c.frame < T:
                raise MrhmmError(f"constraint {c.label}: frame {c.frame} is outside the motion's 0 .. {T - 1}")
        self.constraints = list(constraints)
        names = sorted({p for c in constraints for p in c.points})
        self.kin = Kinematics(representation, tuple(names))
        self.frames = np.array(sorted({c.frame for c in constraints}), dtype=int)
        fidx = {f: i for i, f in enumerate(self.frames)}
        pidx = {p: i for i, p in enumerate(names)}
        rows = []  # (frame index, point indices, weights, axis, target)
        for c in constraints:
            for ax in c.axes:
                rows.append((fidx[c.frame], [pidx[p] for p in c.points], [c.priority * w for w in c.weights], ax, c.priority * c.target[ax]))
        self.row_frame = np.array([self.frames[r[0]] for r in rows], dtype=int)
        self.n = len(rows)
        # row i: g_i = Σ_k w[i, k] · positions.flat[idx[i, k]] − target_i (positions (frames, points, 3) flattened)
        P = len(names)
        width = max((len(r[1]) for r in rows), default=1)
        self.idx = np.zeros((self.n, width), dtype=int)
        self.w = np.zeros((self.n, width))
        for i, (fi, ps, ws, ax, _) in enumerate(rows):
            self.idx[i, : len(ps)] = [(fi * P + p) * 3 + ax for p in ps]
            self.w[i, : len(ps)] = ws
        self.target = np.array([r[4] for r in rows])
        self.bounds_t = np.zeros(0, dtype=int)
        self.bounds_d = np.zeros(0, dtype=int)
        self.bounds_v = np.zeros(0)

    def residual(self, x: np.ndarray) -> np.ndarray:
        g = np.einsum("ik,ik->i", self.kin.positions(x[self.frames]).ravel()[self.idx], self.w) - self.target if self.n else np.zeros(0)
        return np.concatenate([g, BOUND_WEIGHT * (x[self.bounds_t, self.bounds_d] - self.bounds_v)])

    def linearise(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """g (m,), J (m, D) and each row's frame (m,)."""
        D = x.shape[1]
        if self.n:
            p, jac = self.kin.jacobian(x[self.frames])
            g = np.einsum("ik,ik->i", p.ravel()[self.idx], self.w) - self.target
            J = np.einsum("ikd,ik->id", jac.reshape(-1, D)[self.idx], self.w)
        else:
            g, J = np.zeros(0), np.zeros((0, D))
        nb = len(self.bounds_t)
        Jb = np.zeros((nb, D))
        Jb[np.arange(nb), self.bounds_d] = BOUND_WEIGHT
        return (np.concatenate([g, BOUND_WEIGHT * (x[self.bounds_t, self.bounds_d] - self.bounds_v)]), np.concatenate([J, Jb]),
                np.concatenate([self.row_frame, self.bounds_t]))

    def remaining(self, x: np.ndarray) -> np.ndarray:
        """Each point constraint's remaining distance |Σ w p − target| over its axes."""
        g = self.residual(x)[: self.n]
        out, i = [], 0
        for c in self.constraints:
            out.append(float(np.linalg.norm(g[i : i + len(c.axes)])) / c.priority)
            i += len(c.axes)
        return np.array(out)


_BLAS = None


def _one_blas_thread():
    """A context in which BLAS/LAPACK use one thread (threadpoolctl; the controller is made once)."""
    global _BLAS
    if _BLAS is None:
        from threadpoolctl import ThreadpoolController

        _BLAS = ThreadpoolController()
    return _BLAS.limit(limits=1, user_api="blas")


class _Linearised:
    """One linearisation of the constraints at x_k: rows J (m, A) on the active dimensions ``dims``, their frames'
    columns of P⁻¹ and the Cholesky factor of J P⁻¹ Jᵀ; ``solve`` gives the linearised problem's solution
    x_u + P⁻¹ Jᵀ (J P⁻¹ Jᵀ + εI)⁻¹ (J x_k − g − J x_u) for any (x_k, g), so that later iterations can reuse it."""

    def __init__(self, F: Factored, J: np.ndarray, frames: np.ndarray, cache: dict) -> None:
        self.F = F
        m = len(J)
        self.dims = np.flatnonzero(np.any(J != 0, axis=0))
        uniq, col = np.unique(frames, return_inverse=True)
        key = (uniq.tobytes(), self.dims.tobytes())
        if cache.get("key") != key:
            cache["key"], cache["G"] = key, F.inverse_columns(uniq, self.dims)
        self.G, self.col, self.frames = cache["G"], col.astype(np.int64), frames
        self.J = np.ascontiguousarray(J[:, self.dims])
        S = np.empty((m, m))
        _schur(self.J, self.col, uniq.astype(np.int64), self.G, S)
        S[np.diag_indices(m)] *= 1.0 + 1e-10  # a ridge relative to each row's own scale, for dependent rows
        S[np.diag_indices(m)] += 1e-300
        with _one_blas_thread():  # a few hundred rows: threads cost more than they gain, and oversubscribe a busy server
            self.cho = cho_factor(S, check_finite=False)
        self.n_frames = len(uniq)

    def solve(self, x: np.ndarray, g: np.ndarray) -> np.ndarray:
        xu, f, dims = self.F.x, self.frames, self.dims
        rhs = np.einsum("ik,ik->i", self.J, x[f][:, dims] - xu[f][:, dims]) - g
        lam = cho_solve(self.cho, rhs, check_finite=False)
        q = np.zeros((self.n_frames, len(dims)))
        np.add.at(q, self.col, self.J * lam[:, None])
        out = xu.copy()
        out[:, dims] += np.einsum("tak,ak->tk", self.G, q)
        return out


def _limit(step: np.ndarray, rot: np.ndarray, max_turn: float) -> np.ndarray:
    """The step scaled so that no rotation value changes by more than ``max_turn``."""
    big = float(np.abs(step[:, rot]).max()) if rot.any() else 0.0
    return step * (max_turn / big) if big > max_turn else step


def _norm(g: np.ndarray) -> float:
    return float(np.linalg.norm(g)) if np.all(np.isfinite(g)) else np.inf


def _error(g: np.ndarray) -> float:
    return float(np.abs(g).max()) if g.size and np.all(np.isfinite(g)) else (0.0 if not g.size else np.inf)


def solve_constrained(means: np.ndarray, variances: np.ndarray, representation: Representation,
                      constraints: Sequence[PointConstraint], lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                      iterations: int = 12, tolerance: float = 1e-6, warn_distance: float = 1e-3,
                      max_turn: float = 30.0) -> ConstrainedResult:
    """The most likely static trajectory (T, D) under MLPG that meets ``constraints`` (see the module doc).

    Parameters
    ----------
    means, variances : (T, 3D) arrays
        MLPG's per-frame Gaussians ([static | Δ | Δ²]).
    representation : Representation
        How a static vector becomes a pose (forward kinematics of the constrained points).
    constraints : sequence of PointConstraint
        Empty: the result is ``mlpg(means, variances)`` exactly.
    lower, upper : (D,) arrays, optional
        Bounds on the static values (the training range; the rotations only, not the root's position); a value MLPG itself
        puts outside may stay where MLPG put it. Kept by an active set: a value pushed past its bound is pinned there
        (a constraint row weighted ``BOUND_WEIGHT``) and the problem solved again, for up to three rounds; values
        still outside after that (only where the constraints cannot all be met) are clipped to the bounds.
    iterations, tolerance : Gauss–Newton iterations at most, and the largest |g| (length unit) at which it stops.
    warn_distance : a constraint left further than this (length unit) gets a warning.
    max_turn : the largest change of a rotation value (degrees) one iteration may take (step control only).
    """
    F = mlpg_factored(means, variances)
    xu = F.x
    if not constraints:
        return ConstrainedResult(xu.copy(), xu, np.zeros(0), 0, 0, ())
    T, D = xu.shape
    prob = _Problem(representation, constraints, T)
    lo = None if lower is None else np.minimum(np.asarray(lower, dtype=float)[None], xu)
    hi = None if upper is None else np.maximum(np.asarray(upper, dtype=float)[None], xu)
    rot = np.arange(D) < D - 3
    x = xu.copy()
    cache: dict = {}
    total = 0
    for _ in range(3):  # active-set rounds for the bounds
        g = prob.residual(x)
        lin = None
        for _ in range(iterations):
            if _error(g) <= tolerance:
                break
            size = float(np.linalg.norm(g))
            total += 1
            found = None
            if lin is not None:  # a chord step: the last linearisation, while it converges fast
                cand = x + _limit(lin.solve(x, g) - x, rot, max_turn)
                gc = prob.residual(cand)
                if _norm(gc) < 0.5 * size:
                    found = cand, gc
            if found is None:
                _, J, frames = prob.linearise(x)
                lin = _Linearised(F, J, frames, cache)
                step = _limit(lin.solve(x, g) - x, rot, max_turn)
                for _ in range(8):  # halve the step until it reduces the constraint error
                    gc = prob.residual(x + step)
                    if _norm(gc) < (1 - 1e-6) * size:
                        found = x + step, gc
                        break
                    step = 0.5 * step
            if found is None:
                break  # no step reduces the constraint error: the nearest the iteration gets
            x, g = found
        if lo is None and hi is None:
            break
        below = (x < lo - 1e-6) if lo is not None else np.zeros_like(x, dtype=bool)
        above = (x > hi + 1e-6) if hi is not None else np.zeros_like(x, dtype=bool)
        below[:, ~rot] = above[:, ~rot] = False  # the root's position is not bounded (a task pins the feet instead)
        if not (below.any() or above.any()):
            break
        t, d = np.nonzero(below | above)
        value = np.where(below[t, d], lo[t, d] if lo is not None else 0.0, hi[t, d] if hi is not None else 0.0)
        prob.bounds_t = np.concatenate([prob.bounds_t, t])
        prob.bounds_d = np.concatenate([prob.bounds_d, d])
        prob.bounds_v = np.concatenate([prob.bounds_v, value])
    if lo is not None or hi is not None:  # what the rounds left outside (only where constraints conflict): clipped
        x[:, rot] = np.clip(x, lo if lo is not None else -np.inf, hi if hi is not None else np.inf)[:, rot]
    remaining = prob.remaining(x)
    unmet = sorted(((r, c.label) for c, r in zip(prob.constraints, remaining) if r > warn_distance), reverse=True)
    warnings = tuple(f"constraint {label} cannot be met: {r:.4g} length units remain (the nearest motion found is returned)"
                     for r, label in unmet[:3])
    if len(unmet) > 3:
        warnings += (f"constraints: {len(unmet) - 3} more cannot be met (up to {unmet[3][0]:.4g} length units remain)",)
    return ConstrainedResult(x, xu, remaining, total, len(prob.bounds_t), warnings)


ConstraintSource = Sequence[PointConstraint] | Callable[..., Sequence[PointConstraint]]

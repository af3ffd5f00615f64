"""The nearest one pose comes to point targets, within bounds: a static oracle beside the constrained solve.

``solve_constrained`` finds the most likely motion that meets point constraints; where they cannot all be met it
returns the nearest motion its search finds. ``nearest_pose`` asks the static question under it — how near can a
single pose x (D,) bring the points at all? —

    min_x  ‖r_o(x)‖²                          r_o: the ``objective`` constraints' rows Σ_k w_k p_k(x) − target
    s.t.   r_e(x) = 0                         the ``equal`` constraints' rows (a pose that keeps them)
           y_p(x) ≥ h                         each (point, h) of ``above``: a point's height (Y) at least h
           lower_d ≤ x_d ≤ upper_d            every rotation value (the root's position, the last 3, unbounded)

by SLSQP (scipy.optimize, with the analytic Jacobians of ``Kinematics``) from each of ``starts``; the best pose that
ends feasible is kept. Nothing of the model's likelihood, nor of other frames: its optimum bounds from below what any
motion keeping the same rules at that frame can reach (up to SLSQP's local minima, which several starts guard
against). The constraints' ``frame`` is not read.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import MrhmmError
from ..motion.features import Representation
from .constrained import Kinematics, PointConstraint

MAX_ITERATIONS = 300  # SLSQP's iterations per start (the evaluation's catches take 85–120)
FEASIBLE = 1e-4  # an end whose ``equal`` or ``above`` rows are off by more than this (length units) is not feasible


@dataclass(frozen=True, eq=False)
class NearestPose:
    """``x`` (D,) the best feasible pose found (None: no start ended feasible); ``distance`` ‖r_o(x)‖ (length units;
    inf without x); ``feasible`` how many starts ended feasible."""

    x: np.ndarray | None
    distance: float
    feasible: int


class _Rows:
    """The rows of point constraints at one pose, and their Jacobian, from one forward kinematics of their points."""

    def __init__(self, representation: Representation, groups: Sequence[Sequence[PointConstraint]], heights: Sequence[str]) -> None:
        names = sorted({p for g in groups for c in g for p in c.points} | set(heights))
        self.kin = Kinematics(representation, tuple(names))
        self.index = {p: i for i, p in enumerate(names)}
        self.heights = [self.index[p] for p in heights]
        self._at: tuple[bytes, np.ndarray, np.ndarray] | None = None

    def _fk(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # (P, 3), (P, 3, D); SLSQP asks f and its Jacobian at one x in turn
        key = x.tobytes()
        if self._at is None or self._at[0] != key:
            P, J = self.kin.jacobian(x[None])
            self._at = (key, P[0], J[0])
        return self._at[1], self._at[2]

    def rows(self, x: np.ndarray, cons: Sequence[PointConstraint]) -> tuple[np.ndarray, np.ndarray]:
        """(m,) rows Σ_k w_k p_k(x) − target on each constraint's axes, and (m, D) their Jacobian."""
        if not cons:
            return np.zeros(0), np.zeros((0, len(x)))
        P, J = self._fk(x)
        r, jr = [], []
        for c in cons:
            axes = list(c.axes)
            r.append(sum(w * P[self.index[p]] for p, w in zip(c.points, c.weights))[axes] - c.target[axes])
            jr.append(sum(w * J[self.index[p]] for p, w in zip(c.points, c.weights))[axes])
        return np.concatenate(r), np.concatenate(jr)

    def height(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H,) the ``heights`` points' Y and (H, D) its Jacobian."""
        P, J = self._fk(x)
        return P[self.heights, 1], J[self.heights, 1]


def nearest_pose(representation: Representation, objective: Sequence[PointConstraint], starts: Sequence[np.ndarray],
                 equal: Sequence[PointConstraint] = (), above: Sequence[tuple[str, float]] = (),
                 lower: np.ndarray | None = None, upper: np.ndarray | None = None,
                 iterations: int = MAX_ITERATIONS, tick: Callable[[], None] | None = None) -> NearestPose:
    """The pose nearest to meeting ``objective`` under ``equal``, ``above`` and the bounds (see the module doc).

    starts: poses (D,) to start SLSQP from (at least one); lower, upper: (D,) bounds of the rotation values (the
    root's position is never bounded), None for none; iterations: SLSQP's at most, per start; tick: called before
    each start (it may raise: ``errors.Cancelled`` for a caller gone)."""
    from scipy.optimize import minimize

    D = representation.dim
    if not objective:
        raise MrhmmError("nearest_pose: `objective` needs at least one constraint")
    starts = [np.asarray(s, dtype=float) for s in starts]
    if not starts or any(s.shape != (D,) or not np.all(np.isfinite(s)) for s in starts):
        raise MrhmmError(f"nearest_pose: `starts` must be one or more finite poses of {D} values")
    for name, bound in (("lower", lower), ("upper", upper)):
        try:
            shape = None if bound is None else np.asarray(bound, dtype=float).shape
        except (TypeError, ValueError):  # ragged, or not numbers
            shape = "not an array of numbers"
        if shape not in (None, (D,)):
            raise MrhmmError(f"nearest_pose: `{name}` must be {D} values (one per value of the pose), got {shape}")
    rot = np.arange(D) < D - 3
    lo = np.where(rot, -np.inf if lower is None else np.asarray(lower, dtype=float), -np.inf)
    hi = np.where(rot, np.inf if upper is None else np.asarray(upper, dtype=float), np.inf)
    if np.any(lo > hi):
        raise MrhmmError("nearest_pose: `lower` is above `upper` for a value")
    rows = _Rows(representation, [objective, equal], [p for p, _ in above])
    floor = np.array([h for _, h in above], dtype=float)

    def f(x):
        r, J = rows.rows(x, objective)
        return float(r @ r), 2.0 * J.T @ r

    rules = []
    if len(above):
        rules.append({"type": "ineq", "fun": lambda x: rows.height(x)[0] - floor, "jac": lambda x: rows.height(x)[1]})
    if equal:
        rules.append({"type": "eq", "fun": lambda x: rows.rows(x, equal)[0], "jac": lambda x: rows.rows(x, equal)[1]})

    def feasible(x) -> bool:
        return bool((not len(above) or np.all(rows.height(x)[0] >= floor - FEASIBLE))
                    and (not equal or np.abs(rows.rows(x, equal)[0]).max() <= FEASIBLE))

    best, best_f, count = None, np.inf, 0
    for x0 in starts:
        if tick is not None:
            tick()
        x = minimize(f, np.clip(x0, lo, hi), jac=True, method="SLSQP", bounds=list(zip(lo, hi)), constraints=rules,
                     options={"maxiter": iterations, "ftol": 1e-12}).x
        x = np.clip(x, lo, hi)
        if not (np.all(np.isfinite(x)) and feasible(x)):
            continue
        count += 1
        if f(x)[0] < best_f:
            best, best_f = x, f(x)[0]
    return NearestPose(best, float(np.sqrt(best_f)), count)


def distance_rows(representation: Representation, constraints: Sequence[PointConstraint], x: np.ndarray) -> np.ndarray:
    """r(x) (m,): the constraints' rows Σ_k w_k p_k(x) − target at the pose x (D,) (length units; their ``frame`` not
    read): for one constraint on all three axes, its point less its target."""
    return _Rows(representation, [constraints], []).rows(np.asarray(x, dtype=float), constraints)[0]


def distance(representation: Representation, constraints: Sequence[PointConstraint], x: np.ndarray) -> float:
    """‖r(x)‖: the constraints' rows at the pose x (D,) (length units; their ``frame`` not read)."""
    return float(np.linalg.norm(distance_rows(representation, constraints, x)))

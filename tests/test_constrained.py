"""Constrained parameter generation: the linearised solve against a dense KKT solve, the analytic Jacobian against
finite differences, the kernels against their references, and the catch's constraints on the built-in model."""

import itertools
import re
from dataclasses import replace

import numpy as np
import pytest
from _helpers import LOWER_BALL
from scipy.spatial.transform import Rotation

import mrhmm
from mrhmm import _reference as ref
from mrhmm.catch.constraints import (
    FEET_PRIORITY,
    FLOOR_CM,
    FLOOR_ROUNDS,
    MAX_STANCE_FRAMES,
    PLANTED_CM,
    STEP_CM,
    STEP_FRAMES,
    STEP_HOLD,
    STEP_LIFT_CM,
    feet_constraints,
    floor_constraints,
    planted_runs,
    stances,
)
from mrhmm.catch.factors import catch_of
from mrhmm.catch.generate import generate_catch
from mrhmm.catch.hands import hand_points
from mrhmm.errors import Cancelled, MrhmmError
from mrhmm.eval.metrics import contact_distance, foot_skating, hold_gap
from mrhmm.generation.constrained import (
    BOUND_WEIGHT,
    RELEASED,
    SOFT_WEIGHT,
    Kinematics,
    PointConstraint,
    _Eliminated,
    _Linearised,
    _penalised,
    _Problem,
    _schur,
    _split,
    constraint_groups,
    joint_dims,
    midpoint,
    offset,
    pin,
    solve_constrained,
)
from mrhmm.generation.generate import generate as plain_generate
from mrhmm.generation.mlpg import mlpg, mlpg_factored
from mrhmm.motion.features import Representation, deltas
from mrhmm.motion.skeleton import Skeleton, forward_kinematics


def tiny_skeleton() -> Skeleton:
    """A root with three rotating joints in a chain and an End Site: 4 joints, D = 15."""
    return Skeleton(names=("Root", "A", "B", "C"), parents=(-1, 0, 1, 2),
                    offsets=np.array([[0, 0, 0], [0, 10, 0], [0, 8, 2], [0, 6, 0.0]]),
                    channels=(("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),
                              ("Zrotation", "Xrotation", "Yrotation"), ("Xrotation", "Yrotation", "Zrotation"),
                              ("Yrotation", "Zrotation", "Xrotation")),
                    end_parents=(3,), end_offsets=np.array([[1.0, 4.0, 0.5]]))


def tiny_problem(rng, T=14):
    sk = tiny_skeleton()
    D = 3 * sk.n_joints + 3
    static = np.cumsum(rng.normal(0, 3, (T, D)), axis=0) + rng.normal(0, 20, D)
    means = deltas(static) + rng.normal(0, 1, (T, 3 * D))
    var = rng.uniform(0.5, 4.0, (T, 3 * D))
    return Representation("euler", sk), means, var


def point_at(rep, point: str, pose: np.ndarray) -> np.ndarray:
    """(3,) where ``point`` (a joint, or "JOINT:end") is in one static vector ``pose`` (1, D)."""
    return Kinematics(rep, (point,)).positions(pose)[0, 0]


def dense_kkt(means, var, J, frames, b, w=None, at=None):
    """The oracle: min ½ xᵀPx − rᵀx (+ ½ Σ w (x − at)², w and at (T, D), if given) s.t. J x = b, with P and r built
    densely, by one solve of the full KKT system."""
    P_band, r = ref.banded_system(means, var)
    D, _, T = P_band.shape
    P = np.zeros((T * D, T * D))  # x flattened frame-major: index t·D + d
    for d in range(D):
        for j in range(3):
            for t in range(j, T):
                P[t * D + d, (t - j) * D + d] = P[(t - j) * D + d, t * D + d] = P_band[d, 2 - j, t]
    r = r.ravel()
    if w is not None:
        P, r = P + np.diag(w.ravel()), r + (w * at).ravel()
    m = len(J)
    Jd = np.zeros((m, T * D))
    for i in range(m):
        Jd[i, frames[i] * D : (frames[i] + 1) * D] = J[i]
    K = np.block([[P, Jd.T], [Jd, np.zeros((m, m))]])
    sol = np.linalg.solve(K, np.concatenate([r, b]))
    return sol[: T * D].reshape(T, D)


@pytest.mark.parametrize("kind", ["euler", "rotvec"])
def test_jacobian_matches_finite_differences(rng, kind):
    rep, means, _ = tiny_problem(rng)
    if kind == "rotvec":
        rep = Representation("rotvec", rep.skeleton, Rotation.random(4, random_state=3).as_quat())
    kin = Kinematics(rep, ("C:end", "B", "A", "Root"))
    x = means[:3, : rep.dim] * 0.5
    p, J = kin.jacobian(x)
    np.testing.assert_allclose(p, kin.positions(x), atol=1e-12)
    h = 1e-6
    fd = np.stack([(kin.positions(x + h * e) - kin.positions(x - h * e)) / (2 * h) for e in np.eye(rep.dim)], axis=-1)
    np.testing.assert_allclose(J, fd, atol=1e-6)
    assert np.all(J[:, 3, :, :-3] == 0)  # the root's own rotation does not move the root


def test_compiled_kinematics_match_numpy(builtin_model, builtin_corpus_dir):
    rep = builtin_model.representation
    x = rep.encode(mrhmm.Corpus.load(builtin_corpus_dir).takes[0].motion)[:40]
    kin = Kinematics(rep, ("LeftHand:end", "RightHand:end", "LeftFoot", "RightFoot", "Hips", "Head"))
    p, J = kin.jacobian(x)
    p_ref, J_ref = kin._jacobian_numpy(x)
    np.testing.assert_allclose(p, p_ref, atol=1e-10)
    np.testing.assert_allclose(J, J_ref, atol=1e-12)
    m = rep.decode(x, 1.0)
    joints, ends, _ = forward_kinematics(m.skeleton, m.values)
    np.testing.assert_allclose(kin.positions(x), np.concatenate([joints, ends], axis=1)[:, kin.rows], atol=1e-10)


def test_hold_gap_measures_the_palms_on_the_ball(builtin_corpus_dir):
    take = mrhmm.Corpus.load(builtin_corpus_dir).takes[0]
    keep = next(s for s in take.segments if s.name == "keep")
    catch, _ = catch_of(mrhmm.Corpus.load(builtin_corpus_dir).factor_names, take.factors)
    assert hold_gap(take.motion, (keep.start, keep.end), catch) < 1.0  # the performer's palms stay on the ball
    assert hold_gap(take.motion, (keep.start, keep.end), catch + [0, 5.0, 0]) > 4.0  # a ball 5 cm off is not held


def test_linearised_solve_equals_dense_kkt(rng):
    rep, means, var = tiny_problem(rng)
    cons = [pin("C:end", 5, [3.0, 20.0, 4.0]), midpoint("B", "C:end", 9, [-2.0, 18.0, 1.0]),
            PointConstraint(("A",), (1.0,), 0, np.array([1.0, 2.0, 3.0]), axes=(0, 2))]
    prob = _Problem(rep, cons)
    F = mlpg_factored(means, var)
    x0 = F.x + rng.normal(0, 2, F.x.shape)  # linearise somewhere other than the unconstrained optimum
    g, J, frames = prob.linearise(x0)
    got = _Linearised(F, J, frames, {}).solve(x0, g)
    b = np.einsum("id,id->i", J, x0[frames]) - g
    np.testing.assert_allclose(got, dense_kkt(means, var, J, frames, b), rtol=1e-7, atol=1e-7)


def test_eliminated_solve_equals_dense_kkt(rng):
    """The frame-by-frame elimination solves the same linearised problem, all rows eliminated or some (the others by
    multipliers on top): rows at several frames, four at frame 5 (a point's three coordinates and another's height), a
    frame with two, and frames 0 and T − 1."""
    rep, means, var = tiny_problem(rng)
    T = len(means)
    cons = [pin("C:end", 5, [3.0, 20.0, 4.0]), pin("B", 5, [0.0, 9.0, 1.0], axes=(1,)), midpoint("B", "C:end", 9, [-2.0, 18.0, 1.0]),
            PointConstraint(("A",), (1.0,), 0, np.array([1.0, 2.0, 3.0]), axes=(0, 2)), pin("C:end", T - 1, [1.0, 21.0, 0.0])]
    prob = _Problem(rep, cons)
    F = mlpg_factored(means, var)
    x0 = F.x + rng.normal(0, 2, F.x.shape)
    g, J, frames = prob.linearise(x0)
    b = np.einsum("id,id->i", J, x0[frames]) - g
    want = dense_kkt(means, var, J, frames, b)
    every = np.ones(len(J), dtype=bool)
    some = np.isin(np.arange(len(J)), [0, 1, 2, 5, 6])  # frame 5's rows and the first frame's; the others by multipliers
    root_only = np.isin(np.arange(len(J)), [7, 8])  # A's rows move only the root: the others' other values by P⁻¹ columns
    for elim in (every, some, root_only):
        e = _Eliminated(F, J, frames, F.x, elim, {})
        tol = 1e-7 if elim is every else 1e-5  # the multipliers' ridge (10⁻¹⁰ of S's diagonal) moves frame 5's four rows ~1e-6
        np.testing.assert_allclose(e.solve(x0, g), want, rtol=tol, atol=tol)
        np.testing.assert_allclose(e.solve(x0, g), e.solve_numpy(x0, g), rtol=1e-10, atol=1e-10)  # the kernel and numpy


def test_split_eliminates_feet_like_rows(rng):
    """Many rows of one kind on few dimensions are eliminated; a few rows on many dimensions are left to multipliers."""
    T, D = 100, 45
    J = np.zeros((400 + 48, D))
    J[:400, :18] = rng.normal(size=(400, 18))  # two feet: four rows a frame on the root's and the legs' 18 dimensions
    J[400:, 12:] = rng.normal(size=(48, 33))  # the hands: 48 rows on 33, the root's among them
    kinds = np.r_[np.zeros(400, dtype=int), np.ones(48, dtype=int)]
    np.testing.assert_array_equal(_split(J, kinds, T), kinds == 0)
    assert not _split(J[400:], kinds[400:], T).any()


def test_nullspace_solve_meets_repeated_rows_in_the_least_squares_sense(rng):
    """The same point pinned twice at one frame to two targets: met at their mean, as the Lagrange solve (with its ridge) does."""
    rep, means, var = tiny_problem(rng)
    cons = [pin("C:end", 6, [3.0, 20.0, 4.0]), pin("C:end", 6, [5.0, 20.0, 4.0])]
    a = solve_constrained(means, var, rep, cons, method="nullspace")
    b = solve_constrained(means, var, rep, cons, method="lagrange")
    p = point_at(rep, "C:end", a.x[6:7])
    np.testing.assert_allclose(p, [4.0, 20.0, 4.0], atol=1e-3)  # Gauss–Newton stops where no step lowers |g| further
    np.testing.assert_allclose(point_at(rep, "C:end", b.x[6:7]), p, atol=1e-3)
    assert np.all(np.isfinite(a.x)) and a.warnings


def split_by_enumeration(J, kinds, T):
    """``_split``'s rule subset by subset, in plain Python: the oracle of its vectorised form."""
    m, D = J.shape
    nz = J != 0
    ids = sorted({int(q) for q in kinds if q >= 0})
    dims = {q: nz[kinds == q].any(axis=0) for q in ids}
    rows = {q: int((kinds == q).sum()) for q in ids}
    bdim = np.argmax(nz, axis=1)
    if len(ids) <= 6:
        subsets = [[q for b, q in enumerate(ids) if mask >> b & 1] for mask in range(1 << len(ids))]
    else:
        by = sorted(ids, key=lambda q: -rows[q])
        subsets = [by[:i] for i in range(len(by) + 1)]
    best, pick = np.inf, []
    for sub in subsets:
        dE = np.zeros(D, dtype=bool)
        for q in sub:
            dE |= dims[q]
        n = int(dE.sum())
        if sub and n == 0:
            continue
        mL = m - (sum(rows[q] for q in sub) + sum(1 for i in range(m) if kinds[i] == -1 and dE[bdim[i]]) if sub else 0)
        cost = 9.0 * T * n**3 + mL**3 / 3 + 12.0 * mL**2 + 12.0 * T * n * n * mL * (n > 0)
        if cost < best:
            best, pick = cost, sub
    dE = np.zeros(D, dtype=bool)
    for q in pick:
        dE |= dims[q]
    return np.array([kinds[i] in pick or (kinds[i] == -1 and dE[bdim[i]]) for i in range(m)], dtype=bool)


def test_split_is_its_rule_by_enumeration(rng):
    for _ in range(300):
        T, D, k = int(rng.integers(5, 120)), int(rng.integers(3, 40)), int(rng.integers(0, 9))
        m = int(rng.integers(1, 300))
        kinds = rng.integers(-2 if rng.random() < 0.5 else 0, max(k, 1), m)
        width = {q: rng.random(D) < rng.uniform(0.05, 0.6) for q in range(max(k, 1))}
        J = np.zeros((m, D))
        for i, q in enumerate(kinds):
            if q >= 0:
                J[i] = rng.normal(0, 1, D) * width[q] * (rng.random(D) < 0.8)
            else:  # a bound's row: one value
                J[i, rng.integers(D)] = 1000.0
        np.testing.assert_array_equal(_split(J, kinds, T), split_by_enumeration(J, kinds, T))


def test_groups_split_disjoint_parts_and_order_them(rng):
    """A constraint moving only the last joint is solved after one moving the root and the first joint, as its point
    depends on those; each is met, and the values a group does not move are held at what the earlier group left."""
    rep, means, var = tiny_problem(rng)
    sk = rep.skeleton
    first = pin("B", 4, [0.5, 10.0, 0.5], moves=("Root", "A"))
    x = solve_constrained(means, var, rep, [first]).x[4:5].copy()
    x[0, 9:12] += [20.0, -15.0, 10.0]  # where joint C alone, turned, puts its End Site: reachable by C
    last = pin("C:end", 4, point_at(rep, "C:end", x), moves=("C",))
    groups = constraint_groups(sk, [last, first])
    assert [g[0] for g in groups] == [[1], [0]]
    np.testing.assert_array_equal(groups[1][1], joint_dims(sk, [3]))
    res = solve_constrained(means, var, rep, [last, first])
    kin = Kinematics(rep, ("B", "C:end"))
    p = kin.positions(res.x[4:5])[0]
    np.testing.assert_allclose(p[0], first.target, atol=1e-6)
    np.testing.assert_allclose(p[1], last.target, atol=1e-6)
    np.testing.assert_array_equal(res.x[:, 6:9], res.unconstrained[:, 6:9])  # joint B: moved by neither
    assert len(constraint_groups(sk, [pin("C:end", 4, [0, 0, 0]), last])) == 1  # overlapping movables: one problem
    cyc = [pin("B", 2, [0, 0, 0], moves=("Root",)), pin("C:end", 2, [0, 0, 0], moves=("A",))]
    assert len(constraint_groups(sk, cyc)) == 1  # each moves what the other depends on: merged
    with pytest.raises(MrhmmError, match=r"constraint B@2: moves names 'Elbow', not a joint"):
        solve_constrained(means, var, rep, [pin("B", 2, [0, 0, 0], moves=("Elbow",))])
    with pytest.raises(MrhmmError, match=r"constraint B@2: none of its moves \['B'\] moves its points"):
        solve_constrained(means, var, rep, [pin("B", 2, [0, 0, 0], moves=("B",))])  # a joint's own rotation


def test_groups_merge_only_a_cycle(builtin_model):
    """A left hand moving the hips and a head moving the spine each move what the other's point hangs from: one
    problem. A right hand moving its forearm hangs from both but neither from it: a problem of its own, after them."""
    sk = builtin_model.representation.skeleton
    cons = [pin("RightHand:end", 3, [0, 0, 0], moves=("RightForeArm",)), pin("LeftHand:end", 2, [0, 0, 0], moves=("Hips",)),
            pin("Head", 2, [0, 0, 0], moves=("Spine",))]
    assert [g[0] for g in constraint_groups(sk, cons)] == [[1, 2], [0]]


def test_rows_on_no_value_warn_instead_of_failing(rng):
    """A constraint whose rows move with nothing (a point's offset from itself) is left to the multipliers, which
    report it cannot be met; the cost model never eliminates it."""
    rep, means, var = tiny_problem(rng)
    res = solve_constrained(means, var, rep, [offset("C", "C", 3, [1.0, 0.0, 0.0]), pin("C:end", 5, [3.0, 20.0, 4.0])])
    assert np.all(np.isfinite(res.x)) and any("C-C@3" in w for w in res.warnings) and res.remaining[1] < 1e-3


def test_kernels_match_references(rng):
    _, means, var = tiny_problem(rng, T=40)
    F = mlpg_factored(means, var)
    np.testing.assert_array_equal(F.x, mlpg(means, var))
    frames, dims = np.array([0, 3, 17, 39]), np.array([1, 4, 14])
    G = F.inverse_columns(frames, dims)
    np.testing.assert_allclose(G, ref.inverse_columns(means, var, frames, dims), rtol=1e-9, atol=1e-12)
    J = rng.normal(0, 1, (7, 3)) * (rng.random((7, 3)) > 0.3)
    col = rng.integers(0, 4, 7)
    S = np.empty((7, 7))
    _schur(J, col, frames, G, S)
    np.testing.assert_allclose(S, ref.schur(J, col, frames, G), rtol=1e-12, atol=1e-12)


def test_frame_nullspaces_match_the_svd(rng):
    """The Householder fast path and the SVD fallback against numpy's SVD: the same A⁺, rank and null space (an
    orthonormal basis of it, any one), on full-rank frames, repeated and nearly repeated rows, a zero frame, m ≥ n."""
    from mrhmm.generation.constrained import _frame_nullspaces

    for n, rows in ((18, (3, 6, 1, 5, 6, 6, 0, 4)), (4, (5, 4, 2))):
        At = np.zeros((len(rows), max(rows) or 1, n))
        for c, m in enumerate(rows):
            At[c, :m] = rng.normal(0, 1, (m, n)) * rng.uniform(0.1, 100)
        if n == 18:
            At[4, 5] = At[4, 2]  # the same row twice: rank 5
            At[5, 5] = At[5, 1] + 1e-13 * rng.normal(0, 1, n)  # nearly: below the rule's 10⁻¹⁰
            At[3, :, 4:] = 0.0  # five rows on four values: rank 4
            At[7, :, 8:] = 0.0  # four rows on eight values, as a foot's: full rank
        counts = np.array([max(m, 1) if m else 0 for m in rows], dtype=np.int64)
        counts[counts == 0] = 1  # the zero frame: one zero row
        frames = np.arange(len(rows), dtype=np.int64) * 2
        T = 2 * len(rows)
        pinv = np.zeros((len(rows), n, At.shape[1]))
        Zt = np.broadcast_to(np.eye(n), (T, n, n)).copy()
        k = np.full(T, n, dtype=np.int64)
        _frame_nullspaces(At, counts, frames, pinv, Zt, k)
        want_pinv, bases = ref.frame_nullspaces(At, counts)
        np.testing.assert_allclose(pinv, want_pinv, rtol=1e-9, atol=1e-9 * np.abs(want_pinv).max())
        for c, t in enumerate(frames):
            assert k[t] == bases[c].shape[1]
            m = counts[c]
            if n == 18 and c in (0, 1, 2, 7):  # well conditioned, m < n: the fast path, whose basis is Householder's
                Q = np.linalg.qr(At[c, :m].T, mode="complete")[0]  # LAPACK's reflectors: the same signs
                np.testing.assert_allclose(Zt[t, : n - m], Q[:, m:].T, atol=1e-12)
            Z = Zt[t, : k[t]].T
            np.testing.assert_allclose(Z.T @ Z, np.eye(k[t]), atol=1e-12)
            np.testing.assert_allclose(Z @ Z.T, bases[c] @ bases[c].T, atol=1e-9)
            assert not Zt[t, k[t] :].any()
        assert (k[1::2] == n).all() and (Zt[1::2] == np.eye(n)).all()  # frames without rows untouched


def test_constraints_are_met_when_reachable(rng):
    rep, means, var = tiny_problem(rng)
    free = point_at(rep, "C:end", mlpg(means, var)[[6]])
    target = free + [2.0, -1.5, 1.0]  # a few cm from where MLPG puts it: within reach
    res = solve_constrained(means, var, rep, [pin("C:end", 6, target)])
    np.testing.assert_allclose(point_at(rep, "C:end", res.x[[6]]), target, atol=1e-6)
    assert res.warnings == () and res.remaining.max() < 1e-6


def test_no_constraints_is_plain_mlpg(rng, builtin_model):
    rep, means, var = tiny_problem(rng)
    np.testing.assert_array_equal(solve_constrained(means, var, rep, []).x, mlpg(means, var))
    f = {"catch_x": 10.0, "catch_y": 120.0}
    np.testing.assert_array_equal(mrhmm.generate(builtin_model, f, frames=90, constraints=False).values,
                                  plain_generate(builtin_model, f, frames=90).values)
    gen = generate_catch(builtin_model, f, frames=90, constraints=False)
    assert gen.constraints == () and gen.unconstrained is None


def test_pins_are_pin_at_each_frame():
    from mrhmm.generation.constrained import pins

    targets = np.arange(12.0).reshape(4, 3)
    axes = [(0, 1, 2), (1,), (0, 2), (2,)]
    many = pins("C:end", [3, 1, 4, 1], targets, axes, [f"n{i}" for i in range(4)], priority=7.0, moves=("B",))
    one = [pin("C:end", f, t, axes=a, name=f"n{i}", priority=7.0, moves=("B",)) for i, (f, t, a) in enumerate(zip([3, 1, 4, 1], targets, axes))]
    for a, b in zip(many, one, strict=True):
        assert (a.points, a.weights, a.frame, a.axes, a.name, a.priority, a.moves) == (b.points, b.weights, b.frame, b.axes, b.name, b.priority, b.moves)
        np.testing.assert_array_equal(a.target, b.target)
    assert [c.name for c in pins("A", [2, 3], [[0, 0, 0]] * 2, names=["", "b"])] == ["A@2", "b"]  # pin's default name
    assert pins("A", [], np.zeros((0, 3))) == []
    assert pins("A", [1], [[0, 0, 0]], np.array([0, 2]))[0].axes == (0, 2) and type(pins("A", [1], [[0, 0, 0]], np.array([1]))[0].axes[0]) is int
    bad = targets.copy()
    bad[2, 1] = np.inf
    with pytest.raises(MrhmmError, match=r"constraint n2: target .* is not finite"):  # the bad frame's own error, as pin's
        pins("C:end", [0, 1, 2, 3], bad, names=["n0", "n1", "n2", "n3"])
    with pytest.raises(MrhmmError, match="axes must be among 0, 1, 2, got \\(3,\\)"):
        pins("C:end", [0, 1], targets[:2], [(0,), (3,)])
    with pytest.raises(MrhmmError, match="priority must be a positive number"):
        pins("C:end", [0], targets[:1], priority=0.0)
    with pytest.raises(MrhmmError, match="priority must be a positive number"):
        pins("C:end", [], np.zeros((0, 3)), priority=-1.0)
    with pytest.raises(MrhmmError, match="axes must be among 0, 1, 2"):
        pins("C:end", [0], targets[:1], (0.5,))
    with pytest.raises(MrhmmError, match="2 frames, 1 axes"):
        pins("C:end", [0, 1], targets[:2], [(0,)])
    with pytest.raises(MrhmmError, match=r"4 frames need targets of shape \(4, 3\) .*, got shape \(2, 3\)"):
        pins("C:end", [0, 1, 2, 3], targets[:2])
    four = np.arange(12.0).reshape(4, 3)  # a (3, n) array, or 3n numbers, was reshaped into scrambled points
    for wrong in (four.T, four.ravel(), four.ravel().tolist()):
        with pytest.raises(MrhmmError, match=r"4 frames need targets of shape \(4, 3\)"):
            pins("C:end", [0, 1, 2, 3], wrong)
    assert all(np.array_equal(c.target, [1, 2, 3]) for c in pins("C:end", [0, 1, 2], [1, 2, 3]))  # one point for all
    with pytest.raises(MrhmmError, match="frames must be whole numbers, got 1.5"):
        pins("C:end", [0, 1.5], targets[:2])
    assert [c.frame for c in pins("C:end", np.array([0.0, 2.0]), targets[:2])] == [0, 2]
    with pytest.raises(MrhmmError, match=r"target .* is not finite or beyond 1e\+09"):
        pins("C:end", [0], [[1e300, 0, 0]])


@pytest.mark.parametrize("make, message", [
    (lambda: pin("A", 60.5, (0, 0, 0)), "frame must be a whole number, got 60.5"),
    (lambda: pin("A", True, (0, 0, 0)), "frame must be a whole number, got True"),
    (lambda: pin("A", "60", (0, 0, 0)), "frame must be a whole number, got '60'"),
    (lambda: pin("A", 6, (20, 130)), r"target must be 3 numbers \(X, Y, Z\), got \(20, 130\)"),
    (lambda: pin("A", 6, (1e308, 0, 0)), r"not finite or beyond 1e\+09 length units"),
    (lambda: pin("A", 6, (0, 0, 0), priority=1e300), r"priority must be a positive number, at most 1e\+06"),
    (lambda: pin(None, 6, (0, 0, 0)), "the point must be a joint name"),
    (lambda: pin("A", 6, (0, 0, 0), moves="LeftArm"), "moves must be a tuple of joint names"),
    (lambda: PointConstraint("LeftHand", (1.0,), 6, (0, 0, 0)), "points must be a tuple of joint names .*got 'LeftHand'"),
    (lambda: PointConstraint(("A",), (float("nan"),), 6, (0, 0, 0)), "weights must be finite"),
    (lambda: PointConstraint(("A", "B"), (0.0, 0.0), 6, (0, 0, 0)), "not all zero"),
    (lambda: PointConstraint(("A",), (1e300,), 6, (0, 0, 0)), r"at most 1e\+06 in size"),
    (lambda: PointConstraint(("A", "B"), "12", 6, (0, 0, 0)), "weights must be numbers, one per point"),
    (lambda: PointConstraint(None, (1.0,), 6, (0, 0, 0)), "points must be a tuple of joint names"),
    (lambda: PointConstraint(("A",), (1.0,), 6, (0, 0, 0), name=5), "its name must be a string"),
    (lambda: pin("A", 6, (0, 0, 0), axes=(True,)), "axes must be among 0, 1, 2"),
    (lambda: pin("A", 6, (0, 0, 0), priority=True), "priority must be a positive number"),
    (lambda: mrhmm.pins("A", [0, True], np.zeros((2, 3))), "frames must be whole numbers, got True"),
    (lambda: mrhmm.pins("A", [0, 1], np.zeros((2, 3)), names="ab"), "names must be a list of strings"),
    (lambda: mrhmm.pins("A", [0], np.zeros((1, 3)), moves=[1]), "moves must be a tuple of joint names"),
])
def test_a_constraint_that_means_nothing_is_refused_by_name(make, message):
    """A constraint the solve could only turn into NaN or silence (a NaN or zero weight, a priority or target that
    overflows), or that would be read wrongly (a fractional or boolean frame, a joint name as a string of letters,
    two coordinates), is refused when it is made, naming it — not after the solve (found by an adversarial pass: a NaN
    weight dropped every catch constraint without a warning)."""
    with pytest.raises(MrhmmError, match=message):
        make()


def test_generate_refuses_what_is_not_a_constraint_and_warns_of_the_range(builtin_model):
    with pytest.raises(MrhmmError, match="constraints must be True, False or a list of PointConstraints"):
        mrhmm.generate(builtin_model, constraints=None)
    with pytest.raises(MrhmmError, match="constraints must be PointConstraints .*got str 'x'"):
        mrhmm.generate(builtin_model, constraints=["x"])
    with pytest.raises(MrhmmError, match=r"cancel must have an is_set\(\) method"):
        mrhmm.generate(builtin_model, cancel=object())
    with pytest.raises(MrhmmError, match=r"cancel must have an is_set\(\) method"):  # even where no solve would read it
        mrhmm.generate(builtin_model, constraints=False, cancel=object())
    assert pin("A", 6, (0, 0, 0), axes=2).axes == (2,) and pin("A", 6, (0, 0, 0), axes=np.array([0, 1])).axes == (0, 1)
    assert mrhmm.pins("A", [0], np.zeros((1, 3)), axes=1)[0].axes == (1,)
    one = pin("LeftHand:end", 40, (20.0, 120.0, 40.0))
    np.testing.assert_array_equal(mrhmm.generate(builtin_model, frames=90, constraints=one).values,
                                  mrhmm.generate(builtin_model, frames=90, constraints=[one]).values)
    hi = float(builtin_model.factor_max[0]) + 0.1 * float(builtin_model.factor_max[0] - builtin_model.factor_min[0])
    for constraints in (False, True):  # the factors' range warned by both paths, as the CLI and generate_detailed do
        with pytest.warns(UserWarning, match=f"{builtin_model.factor_names[0]} = .* is outside the training range"):
            mrhmm.generate(builtin_model, {builtin_model.factor_names[0]: hi}, frames=90, constraints=constraints)


def test_bad_constraints_are_refused(rng):
    rep, means, var = tiny_problem(rng)
    with pytest.raises(MrhmmError, match="frame 99 is outside"):
        solve_constrained(means, var, rep, [pin("C:end", 99, [0, 0, 0])])
    with pytest.raises(MrhmmError, match="not finite"):
        pin("C", 1, [0, np.nan, 0])
    with pytest.raises(MrhmmError, match="no joint named 'Tail'"):
        solve_constrained(means, var, rep, [pin("Tail", 1, [0, 0, 0])])


def test_catch_is_constrained_by_default(builtin_model):
    f = {"catch_x": -20.0, "catch_y": 150.0, "catch_z": 50.0}
    gen = generate_catch(builtin_model, f, frames=100)
    catch, _ = catch_of(builtin_model.factor_names, np.array(list(gen.factors.values())))
    c = gen.contact_frame
    keep = next(s for s in gen.segments if s.name == "keep")
    assert contact_distance(gen.unconstrained, c, catch) > 1.0  # the paper's MLPG misses ...
    assert contact_distance(gen.motion, c, catch) < 1e-5  # ... the constrained motion does not
    assert gen.remaining.max() < 1e-5 and not [w for w in gen.warnings if w.startswith("constraint")]
    assert hold_gap(gen.motion, (keep.start, keep.end), catch) < 1e-4 < hold_gap(gen.unconstrained, (keep.start, keep.end), catch)
    hands = hand_points(gen.motion)
    np.testing.assert_allclose(np.linalg.norm(hands[c, 0] - hands[c, 1]), 22.0, atol=1e-5)  # a ball's diameter apart
    np.testing.assert_allclose(gen.ball[c], catch, atol=1e-9)
    assert np.abs(np.diff(gen.ball[c : keep.end], axis=0)).max() < 5.0  # no jump: the ball moves with the hands
    assert foot_skating(gen.motion) < foot_skating(gen.unconstrained)
    np.testing.assert_array_equal(mrhmm.generate(builtin_model, f, frames=100).values, gen.motion.values)


def test_long_catch_is_constrained_and_longer_ones_warn(builtin_model, monkeypatch):
    """600 frames (a long wait before the ball): met, feet planted at every frame; a motion over the limit is the
    plain MLPG motion with a warning that says so."""
    import mrhmm.generation.generate as generation

    f = {"catch_x": 10.0, "catch_y": 140.0, "catch_z": 45.0}
    gen = generate_catch(builtin_model, f, frames=600)
    assert gen.motion.n_frames == 600 and gen.remaining.max() < 1e-5 and foot_skating(gen.motion) < 1e-3
    monkeypatch.setattr(generation, "MAX_CONSTRAINED_FRAMES", 500)
    gen = generate_catch(builtin_model, f, frames=600)
    assert gen.unconstrained is None and any("at most 500 frames" in w for w in gen.warnings)


def test_planted_feet_do_not_move(builtin_model):
    gen = generate_catch(builtin_model, {"catch_x": 30.0, "catch_y": 100.0}, frames=110)
    sk = gen.motion.skeleton
    for foot in ("LeftFoot", "RightFoot"):
        free = gen.unconstrained.positions()[:, sk.index(foot)]
        now = gen.motion.positions()[:, sk.index(foot)]
        runs = planted_runs(free[:, 1], PLANTED_CM)
        assert runs
        for a, b in runs:  # each stance of the stretch still: at every frame but the steps' between two stances
            pieces = [(a + p, a + q) for p, q in stances(free[a:b][:, [0, 2]], STEP_CM)]
            for i, (p, q) in enumerate(pieces):
                lo, hi = p + (STEP_FRAMES if i > 0 else 0), q - (STEP_FRAMES if i < len(pieces) - 1 else 0)
                if hi > lo:
                    np.testing.assert_allclose(now[lo:hi, [0, 2]], np.broadcast_to(now[lo, [0, 2]], (hi - lo, 2)), atol=1e-5)
    # a user's pins: the left foot held at one point over frames 20-40
    target = gen.motion.positions()[20, sk.index("LeftFoot")] + [3.0, 0.0, -2.0]
    motion = generate_catch(builtin_model, {"catch_x": 30.0}, frames=110, constraints=False,
                            pins=[pin("LeftFoot", t, target) for t in range(20, 41)]).motion
    np.testing.assert_allclose(motion.positions()[20:41, sk.index("LeftFoot")], np.broadcast_to(target, (21, 3)), atol=1e-5)


def test_stances_are_the_least_squares_split_of_the_fewest_pieces():
    """Against brute force over every split: the fewest pieces (at most 3) whose points stay within the tolerance of
    their mean, split where the squared deviation is least."""
    rng = np.random.default_rng(0)

    def brute(xz, tol, most=3):
        n = len(xz)
        sse = lambda pieces: sum(float(((xz[a:b] - xz[a:b].mean(axis=0)) ** 2).sum()) for a, b in pieces)
        for j in range(1, most + 1):
            splits = [list(zip((0, *c), (*c, n))) for c in itertools.combinations(range(1, n), j - 1)]
            best = min(splits, key=sse)
            if j == most or all(np.abs(xz[a:b] - xz[a:b].mean(axis=0)).max() <= tol for a, b in best):
                return best

    for _ in range(150):
        xz = np.cumsum(rng.normal(size=(int(rng.integers(1, 13)), 2)), axis=0) * rng.uniform(0.1, 3.0)
        tol = rng.uniform(0.2, 3.0)
        assert stances(xz, tol) == brute(xz, tol)
    still = np.zeros((40, 2))
    assert stances(still, 1.0) == [(0, 40)]
    step = np.r_[np.zeros((20, 2)), np.tile([15.0, 0.0], (20, 1))]
    assert stances(step, 1.0) == [(0, 20), (20, 40)]
    long = np.r_[np.zeros((1500, 2)), np.tile([15.0, 0.0], (1501, 1))]  # past MAX_STANCE_FRAMES: on a coarser grid
    (a, b), (c, d) = stances(long, 1.0)
    assert a == 0 and b == c and d == len(long) and abs(b - 1500) <= -(-len(long) // MAX_STANCE_FRAMES)
    # a long stretch is judged on its coarse grid only (the whole stretch within the tolerance does not shortcut that):
    # the whole, ±1 around 0, is within 1.05 of its mean; its every other frame is −1 but the first (+1), 1.99 from theirs
    wobble = np.zeros((402, 2))
    wobble[1::2, 0], wobble[0::2, 0], wobble[0, 0] = 1.0, -1.0, 1.0
    assert stances(wobble, 1.05) == [(0, 2), (2, 402)]


def test_a_sliding_foot_steps(builtin_model):
    """A planted stretch whose foot slides far is pinned as stances with a lifted step between them."""
    gen = generate_catch(builtin_model, frames=110, constraints=False)
    values = gen.motion.values.copy()
    slide = np.linspace(0.0, 12.0, len(values))  # the root slides 12 cm sideways while the feet stay low
    values[:, 0] += slide
    cons = feet_constraints(replace(gen.motion, values=values))
    steps = [c for c in cons if "stepping" in c.name and c.points == ("LeftFoot",)]
    planted = [c for c in cons if "planted" in c.name and c.points == ("LeftFoot",)]
    stands = {tuple(np.round(c.target, 6)) for c in planted}
    assert len(stands) >= 2 and steps  # more than one stance, and a step between
    frames = sorted(c.frame for c in planted + steps)
    assert frames == list(range(frames[0], frames[-1] + 1))  # every frame of the stretch: a stance or a step
    for c in steps:  # off the floor: above the line between the stances on either side; over them at its ends
        before = max((k for k in planted if k.frame < c.frame), key=lambda k: k.frame)
        after = min((k for k in planted if k.frame > c.frame), key=lambda k: k.frame)
        f = (c.frame - before.frame) / (after.frame - before.frame)
        line = before.target[1] + f * (after.target[1] - before.target[1])
        assert np.isclose(c.target[1], line + STEP_LIFT_CM * np.sin(np.pi * f))
        if c.frame - before.frame <= STEP_HOLD:
            assert c.axes == (0, 1, 2) and np.allclose(c.target[[0, 2]], before.target[[0, 2]])
        elif after.frame - c.frame <= STEP_HOLD:
            assert c.axes == (0, 1, 2) and np.allclose(c.target[[0, 2]], after.target[[0, 2]])
        else:
            assert c.axes == (1,)


def test_a_short_lift_between_two_stretches_is_a_step(builtin_model):
    """A ball inside the training range (a helper's audit) for which the model lifts the left foot for 3 frames
    between two planted stretches 10 cm apart: the free frames are widened to a step's and the foot steps over them,
    off the floor. Left free, it slid 10 cm along the floor in those 3 frames (2.7 cm/frame within 2 cm of it)."""
    f = dict(zip(builtin_model.factor_names, [38.9, 159.9, 47.1, -0.66, -4.03, -8.01]))
    gen = generate_catch(builtin_model, f)
    k = gen.motion.skeleton.index("LeftFoot")
    free, now = gen.unconstrained.positions()[:, k], gen.motion.positions()[:, k]
    (_, b0), (a1, _) = planted_runs(free[:, 1], PLANTED_CM)[:2]
    assert 0 < a1 - b0 < 2 * STEP_FRAMES  # the case: a lift of fewer frames than a step
    mine = [c for c in gen.constraints if c.points == ("LeftFoot",)]
    steps = [t for t in sorted(c.frame for c in mine if "stepping" in c.name) if t < a1 + 2 * STEP_FRAMES]  # (a later step too)
    assert len(steps) == 2 * STEP_FRAMES and steps[0] < b0 and steps[-1] >= a1 - 1
    assert sorted(c.frame for c in mine) == list(range(min(c.frame for c in mine), max(c.frame for c in mine) + 1))
    assert np.abs(now[a1 + 5, [0, 2]] - now[b0 - 5, [0, 2]]).max() > 5.0  # it does move: a step, not a stand
    low = now[:, 1] <= now[:, 1].min() + 2.0  # eval.metrics.foot_skating's band
    speed = np.linalg.norm(np.diff(now[:, [0, 2]], axis=0), axis=1)
    assert speed[low[1:] & low[:-1]].max() < 0.1
    assert now[steps[0] : steps[-1] + 1, 1].max() > now[:, 1].min() + 2.0  # lifted clear of it
    assert max(gen.remaining) < 1e-5


def test_feet_constraints_over_random_lifts_and_slides():
    """Feet planted with random short lifts (1–5 frames, so stretches of 1–11 frames between them) and random sideways
    jumps, on a skeleton of the feet alone: every pin inside the motion, one a frame, its target finite; between two
    stances either no frame free or a whole step's; no step over a stance. (With a stance allowed to lose all its
    frames to the steps beside it, a target was the mean of no frames: NaN — a review's fuzz.)"""
    from types import SimpleNamespace

    sk = SimpleNamespace(names=["Hips", "LeftFoot", "RightFoot"], index=["Hips", "LeftFoot", "RightFoot"].index)
    rng = np.random.default_rng(1)
    for _ in range(400):
        n = int(rng.integers(3, 120))
        pos = np.zeros((n, 3, 3))
        for k in (1, 2):
            h, t = rng.uniform(0, 1, n), 0
            while t < n:
                t += int(rng.integers(1, 12))
                lift = int(rng.integers(1, 6))
                h[t : t + lift] = rng.uniform(6, 15)
                t += lift
            pos[:, k, 1] = h
            jumps = np.cumsum(rng.normal(0, 1, (n, 2)) * (rng.random((n, 1)) < 0.2) * 8, axis=0)
            pos[:, k, 0], pos[:, k, 2] = jumps[:, 0], jumps[:, 1]
        cons = feet_constraints(SimpleNamespace(skeleton=sk, positions=lambda pos=pos: pos))
        for foot in ("LeftFoot", "RightFoot"):
            mine = [c for c in cons if c.points == (foot,)]
            frames = [c.frame for c in mine]
            assert all(0 <= f < n for f in frames) and len(frames) == len(set(frames))
            assert all(np.all(np.isfinite(c.target)) for c in mine)
            planted = sorted(c.frame for c in mine if "planted" in c.name)
            stepping = {c.frame for c in mine if "stepping" in c.name}
            assert not stepping & set(planted)
            for p, q in itertools.pairwise(planted):
                free = [t for t in range(p + 1, q) if t not in frames]
                assert not free or (len(free) == q - p - 1 and len(free) >= 2 * STEP_FRAMES), (p, q, free)


def test_feet_constraints_stay_inside_the_motion(builtin_model):
    """Random sideways jumps of the root (short stances, steps at a motion's end, motions cut short): every pin of a
    foot is at a frame of the motion, one per frame. (A step past a short last stance once pinned frame 70 of a
    70-frame take.)"""
    gen = generate_catch(builtin_model, frames=70, constraints=False)
    rng = np.random.default_rng(0)
    for _ in range(100):
        values = gen.motion.values.copy()
        for _ in range(int(rng.integers(1, 4))):
            values[int(rng.integers(0, len(values))):, 0] += rng.uniform(-20.0, 20.0)
        n = int(rng.integers(8, len(values) + 1))
        cons = feet_constraints(replace(gen.motion, values=values[:n]))
        for foot in ("LeftFoot", "RightFoot"):
            frames = [c.frame for c in cons if c.points == (foot,)]
            assert frames and all(0 <= f < n for f in frames) and len(frames) == len(set(frames))


def test_unreachable_point_warns_and_returns_a_finite_motion(builtin_model):
    gen = generate_catch(builtin_model, frames=100, constraints=False)
    c = gen.contact_frame
    with pytest.warns(UserWarning) as caught:  # the pin, and the catch's own constraints it drags out of reach
        motion = mrhmm.generate(builtin_model, frames=100, constraints=[pin("RightHand:end", c, [0.0, 400.0, 40.0])])
    texts = [str(w.message) for w in caught]
    assert any(re.search(r"cannot be met: \d+(\.\d+)? cm remain", t) for t in texts), texts  # the model's unit by name
    assert np.all(np.isfinite(motion.values))
    # contradictory pins: the same point at two places at once
    two = generate_catch(builtin_model, frames=100, constraints=False,
                         pins=[pin("LeftHand:end", c, [20, 120, 40]), pin("LeftHand:end", c, [30, 120, 40])])
    assert np.all(np.isfinite(two.motion.values)) and sum("cannot be met" in w for w in two.warnings) == 2
    assert {w.split(" cannot")[0] for w in two.warnings} == {f"constraint LeftHand:end@{c} (target 20, 120, 40)",
                                                             f"constraint LeftHand:end@{c} (target 30, 120, 40)"}  # which is which
    p = hand_points(two.motion)[c, 0]
    np.testing.assert_allclose(p, [25, 120, 40], atol=0.05)  # the least-squares compromise


class _Countdown:
    """``is_set()`` false for its first n calls, then true: a caller that gives up in the middle of a solve."""

    def __init__(self, n: int) -> None:
        self.n, self.calls = n, 0

    def is_set(self) -> bool:
        self.calls += 1
        return self.calls > self.n


def test_a_cancelled_solve_stops_at_its_next_iteration(builtin_model):
    """``cancel`` is checked before every Gauss–Newton iteration: set after 5 checks, the solve of an unreachable pin
    (hundreds of iterations) raises Cancelled at the 6th; never set, the motion is the same as without it."""
    c = generate_catch(builtin_model, frames=100, constraints=False).contact_frame
    cancel = _Countdown(5)
    with pytest.raises(Cancelled):
        generate_catch(builtin_model, frames=100, pins=[pin("RightHand:end", c, [0.0, 400.0, 40.0])], cancel=cancel)
    assert cancel.calls == 6
    never = _Countdown(10**9)
    a, b = generate_catch(builtin_model, frames=100, cancel=never), generate_catch(builtin_model, frames=100)
    assert never.calls > 0
    np.testing.assert_array_equal(a.motion.values, b.motion.values)
    with pytest.raises(Cancelled):  # the public mrhmm.generate passes it on
        mrhmm.generate(builtin_model, frames=100, cancel=_Countdown(0))
    phases = []
    mrhmm.generate(builtin_model, frames=100, progress=phases.append)
    assert phases and set(phases) == {"solve"}


def test_progress_is_told_every_iteration_and_the_search_for_the_nearest_motion(builtin_model):
    """``progress(phase)`` before every Gauss–Newton iteration: "solve" only for a catch that can be met; for a pin out
    of reach "solve" and then "reach", the search for the nearest motion (what ``mrhmm generate`` draws as a bar)."""
    phases = []
    gen = generate_catch(builtin_model, frames=100, progress=phases.append)
    assert set(phases) == {"solve"} and len(phases) >= 2  # several iterations
    c = gen.contact_frame
    phases.clear()
    far = generate_catch(builtin_model, frames=100, pins=[pin("RightHand:end", c, [0.0, 400.0, 40.0])], progress=phases.append)
    assert any("cannot be met" in w for w in far.warnings)
    first = phases.index("reach")
    assert first > 0 and set(phases[:first]) == {"solve"} and set(phases[first:]) == {"reach"}


def test_a_hand_pinned_out_of_reach_leaves_the_feet_on_the_floor(builtin_model):
    """Constraints of different priorities that cannot all be met: the feet (the catch's highest) are met exactly —
    the body does not hop to reach — and the hand gets as far as it can towards the pin, with the warning."""
    plain = generate_catch(builtin_model, frames=100)
    c = plain.contact_frame
    sk = plain.motion.skeleton
    gen = generate_catch(builtin_model, frames=100, pins=[pin("RightHand:end", c, [0.0, 500.0, 40.0])])
    assert any("RightHand:end" in w and "cannot be met" in w for w in gen.warnings)
    feet = [r for k, r in zip(gen.constraints, gen.remaining) if k.points in (("LeftFoot",), ("RightFoot",))]
    assert feet and max(feet) < 1e-5
    for foot in ("LeftFoot", "RightFoot"):
        np.testing.assert_allclose(gen.motion.positions()[:, sk.index(foot)], plain.motion.positions()[:, sk.index(foot)], atol=1e-4)
    assert abs(gen.motion.positions()[c, 0, 1] - plain.motion.positions()[c, 0, 1]) < 10.0  # the hips stay at their height
    hand = gen.remaining[[k.name == f"RightHand:end@{c}" for k in gen.constraints]][0]
    reached = gen.motion.positions()[c]
    assert 200.0 < hand < 500.0 - plain.motion.positions()[c, :, 1].max()  # it rose, as far as a standing body can
    assert np.all(np.isfinite(reached))


def test_an_unreachable_pin_spoils_no_constraint_that_can_be_met(builtin_model):
    """A hand pinned out of reach at one frame: the other pins, the contact and the holding (all reachable with the
    feet planted) are met exactly, only the far pin is not."""
    plain = generate_catch(builtin_model, frames=100)
    sk = plain.motion.skeleton
    near = pin("LeftHand", 80, plain.motion.positions()[80, sk.index("LeftHand")] + [0.0, 8.0, 5.0])
    far = pin("RightHand:end", 10, [0.0, 500.0, 40.0])
    gen = generate_catch(builtin_model, frames=100, pins=[far, near])
    left = dict(zip([k.label for k in gen.constraints], gen.remaining))
    assert left[far.label] > 200.0
    assert max(r for name, r in left.items() if name != far.label) < 1e-4


def test_a_pin_that_cannot_be_met_ends_no_further_than_the_catch_without_it(builtin_model):
    """Where holding a lower constraint where MLPG's motion has it is infeasible, the search starts from the motion that
    meets every other constraint: the head pinned 2 cm above where the catch has it at the last frame leaves the feet
    planted (the first solve's compromise had them 0.3 cm off: ``_reach`` found nothing), and a wrist pinned out of
    reach at the contact frame ends no further off than in the catch without it, the contact met (the search from
    MLPG's motion moved the contact too, and left both further off than the catch alone)."""
    plain = generate_catch(builtin_model, frames=100)
    sk, c = plain.motion.skeleton, plain.contact_frame
    head = plain.motion.positions()[99, sk.index("Head")]
    for p, others_met in ((pin("Head", 99, head + [0.0, 2.0, 0.0]), "feet"), (pin("RightHand", c, [0.0, 200.0, 40.0]), "all")):
        before = float(np.linalg.norm(plain.motion.positions()[p.frame, sk.index(p.points[0])] - p.target))
        gen = generate_catch(builtin_model, frames=100, pins=[p])
        left = dict(zip([k.label for k in gen.constraints], gen.remaining))
        assert left.pop(p.label) <= before + 1e-6, p.label
        feet = [r for k, r in zip(gen.constraints, gen.remaining) if k.points in (("LeftFoot",), ("RightFoot",))]
        assert feet and max(feet) < 1e-5, p.label
        if others_met == "all":
            assert max(left.values()) < 1e-5, p.label


def three_priorities(seed: int):
    """The tiny chain of ``seed`` (10 frames) and three pins at frame 5: joint A where MLPG has it (priority 100), B
    where a random pose puts it (priority 10), and the End Site where another puts it, a little off (priority 2), which
    as a rule contradicts B's. Returns (rep, means, var, the three pins)."""
    rng = np.random.default_rng(seed)
    rep, means, var = tiny_problem(rng, T=10)
    xu = mlpg(means, var)
    poses = xu[[5, 5]] + rng.normal(0, 25, (2, xu.shape[1]))
    poses[:, :3], poses[:, -3:] = xu[5, :3], xu[5, -3:]  # the root where MLPG has it: A is held there
    return rep, means, var, [pin("A", 5, point_at(rep, "A", xu[[5]]), priority=100.0), pin("B", 5, point_at(rep, "B", poses[:1]), priority=10.0),
                             pin("C:end", 5, point_at(rep, "C:end", poses[1:]) + rng.normal(0, 3, 3), priority=2.0)]


def test_three_priorities_give_way_in_their_order(monkeypatch):
    """Three priorities are a strict order (``_by_level``): wherever the priority-10 pin can be met beside the top one
    (solved without the priority-2 pin), both are met, and the priority-2 pin ends no further off than that motion
    leaves it, to within the search's resolution (its bisection's last step: REACH_STEPS halvings of the way). The search over all three at once (``_reach``, two priorities: the lower ones furthest off give way
    first) left the priority-10 pin more than 10⁻³ off in 46 of 87 such chains (seeds 0–99), this in none. Four
    priorities with two pins each, some out of reach, with and without bounds: the top ones as near as alone, nothing
    NaN, the warnings of unmet ones only. A top pin whose own ``moves`` cannot reach its target, in one group with a
    lower pin that may move more: met (each level moves what its group may). Two priorities never take this path."""
    import mrhmm.generation.constrained as C

    checked = 0
    for seed in range(30):
        rep, means, var, cons = three_priorities(seed)
        alone = solve_constrained(means, var, rep, cons[:2])
        ignored = _Problem(rep, cons).remaining(alone.x)[2]  # the priority-2 pin where that motion leaves it
        if alone.remaining.max() > 1e-6 or ignored < 1e-3:
            continue
        ours = solve_constrained(means, var, rep, cons)
        assert ours.remaining[:2].max() < 1e-4 and ours.remaining[2] <= ignored * (1 + 2.0**-C.REACH_STEPS), (seed, ours.remaining)
        assert ours.remaining[2] < 1e-3 or ours.warnings[0].startswith(f"constraint {cons[2].label} cannot be met"), ours.warnings
        checked += 1
    assert checked >= 20
    # four priorities, two pins each at one frame, some out of reach, with and without bounds; the second level's two
    # pins one point at two places (both moved at once: their own compromise is the search's goal). The top ones
    # end where they end alone (the order's first level is them alone), nothing is NaN, and each warning names one
    # constraint left further than the warning distance
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        rep, means, var = tiny_problem(rng, T=10)
        xu = mlpg(means, var)
        span = xu.max(0) - xu.min(0) + 1e-3
        lo, hi = (xu.min(0) + 0.25 * span, xu.max(0) - 0.25 * span) if seed % 2 else (None, None)
        poses = xu[[5] * 8] + rng.normal(0, 25, (8, xu.shape[1]))
        poses[:, -3:] = xu[5, -3:]
        points = ["A", "C:end", "C", "C", "B", "C:end", "C:end", "B"]
        targets = [point_at(rep, p, poses[[k]]) + (rng.normal(0, 40, 3) if k in (1, 5) else 0.0)
                   for k, p in enumerate(points)]
        cons = [pin(p, 5, t, priority=float(q), name=f"{p}#{k}") for k, (p, t, q) in enumerate(zip(points, targets, [100, 100, 20, 20, 5, 5, 1, 1]))]
        ours = solve_constrained(means, var, rep, cons, lo, hi)
        alone = solve_constrained(means, var, rep, cons[:2], lo, hi)
        assert np.all(np.isfinite(ours.x)) and ours.remaining[:2].max() <= alone.remaining.max() + 1e-3, (seed, ours.remaining, alone.remaining)
        named = {w.split(" cannot be met")[0].removeprefix("constraint ") for w in ours.warnings if w.startswith("constraint ")}
        assert named <= {c.label for c, r in zip(cons, ours.remaining) if r > 1e-3}, (named, ours.remaining)
        said = [next(c.priority for c in cons if w.startswith(f"constraint {c.label} ")) for w in ours.warnings if w.startswith("constraint ")]
        assert said == sorted(said, reverse=True)  # the highest priorities given up are said first
    # a top pin whose own moves (C) cannot reach its target, in one problem with a lower pin that may move B and C:
    # as one group they may both move B and C, so the top one is met (solved alone, with its own moves only, it was not)
    met = 0
    for seed in range(6):
        rng = np.random.default_rng(200 + seed)
        rep, means, var = tiny_problem(rng, T=10)
        xu = mlpg(means, var)
        pose = xu[[5]].copy()
        pose[0, 6:12] += rng.normal(0, 30, 6)  # B's and C's rotations turned
        cons = [pin("C:end", 5, point_at(rep, "C:end", pose), moves=("C",), priority=100.0),
                pin("C", 5, point_at(rep, "C", pose), moves=("B", "C"), priority=10.0),
                pin("C:end", 5, point_at(rep, "C:end", xu[[5]]) + [200.0, 0.0, 0.0], moves=("B", "C"), priority=2.0)]  # out of reach
        assert solve_constrained(means, var, rep, cons[:1]).remaining[0] > 0.05  # alone, with its own moves
        ours = solve_constrained(means, var, rep, cons)
        assert ours.remaining[0] < 1e-3 and ours.remaining[2] > 150.0, (seed, ours.remaining)
        met += bool(ours.remaining[:2].max() < 1e-4)
    assert met >= 5
    levels = []
    monkeypatch.setattr(C, "_by_level", lambda *a: levels.append(a) or None)
    rep, means, var, cons = three_priorities(0)
    assert solve_constrained(means, var, rep, [cons[0], cons[2]]).remaining[1] > 1.0 and not levels  # two: ``_reach``
    solve_constrained(means, var, rep, cons)
    assert len(levels) == 1


def test_joint_angles_stay_in_the_training_range(builtin_model):
    rep = builtin_model.representation
    lo, hi = builtin_model.static_bounds()
    gen = generate_catch(builtin_model, frames=100, constraints=False)
    c = gen.contact_frame
    free = rep.encode(gen.motion)
    with pytest.warns(UserWarning):  # far out of reach: the arms straighten as far as the data has them, no further
        motion = mrhmm.generate(builtin_model, frames=100, constraints=[pin("RightHand:end", c, [-60.0, 260.0, 120.0]),
                                                                        pin("LeftHand:end", c, [60.0, 260.0, 120.0])])
    x = rep.encode(motion)
    names = rep.column_names()
    for joint in ("LeftForeArm", "RightForeArm", "LeftLeg", "RightLeg", "Hips"):
        cols = [k for k, n in enumerate(names) if n.startswith(joint + ".") and "rotation" in n]
        assert np.all(x[:, cols] >= np.minimum(lo[cols], free[:, cols]) - 1e-6), joint
        assert np.all(x[:, cols] <= np.maximum(hi[cols], free[:, cols]) + 1e-6), joint
    assert np.all(np.isfinite(motion.values))


def test_soft_bound_is_the_penalised_objective(rng):
    """_penalised's MLPG solution is the dense minimiser of ½ xᵀPx − rᵀx + ½ Σ_masked w p (x − b)²."""
    _, means, var = tiny_problem(rng, T=9)
    T, D = means.shape[0], means.shape[1] // 3
    mask = rng.uniform(size=(T, D)) < 0.3
    at = rng.normal(0, 30, (T, D))
    x = dense_kkt(means, var, np.zeros((0, D)), np.zeros(0, dtype=int), np.zeros(0), SOFT_WEIGHT * mask / var[:, :D], at)
    np.testing.assert_allclose(_penalised(means, var, mask, at).x, x, rtol=1e-7, atol=1e-7)


def test_bound_penalty_as_rows_is_the_penalised_objective(rng):
    """A bound's penalty taken as rows of the linearisation (S added to their multipliers' system, the factorisation of
    the eliminated rows reused) and taken in MLPG (``_penalised``) solve the same problem: the dense KKT solve of
    min ½ xᵀ(P + W)x − (r + W b)ᵀx subject to the linearised constraints, W = w p on the penalised values."""
    rep, means, var = tiny_problem(rng, T=10)
    T, D = means.shape[0], means.shape[1] // 3
    cons = [pin("C:end", 4, [3.0, 20.0, 4.0]), midpoint("B", "C:end", 7, [-2.0, 18.0, 1.0])]
    prob = _Problem(rep, cons)
    F = mlpg_factored(means, var)
    x0 = F.x + rng.normal(0, 2, F.x.shape)
    g, J, frames = prob.linearise(x0)
    mask = np.zeros((T, D), dtype=bool)
    mask[rng.integers(0, T, 6), rng.integers(0, D - 3, 6)] = True
    at = x0 + rng.normal(0, 5, x0.shape)
    t, d = np.nonzero(mask)
    b = np.einsum("id,id->i", J, x0[frames]) - g
    want = dense_kkt(means, var, J, frames, b, SOFT_WEIGHT * mask / var[:, :D], at)
    rows = np.zeros((len(t), D))
    rows[np.arange(len(t)), d] = BOUND_WEIGHT
    soft = BOUND_WEIGHT**2 * var[t, d] / SOFT_WEIGHT
    g2 = np.concatenate([g, BOUND_WEIGHT * (x0[t, d] - at[t, d])])
    every = np.concatenate([np.zeros(len(J)), soft])  # the rows' S after the extension: equalities, then penalties
    as_rows = _Linearised(F, J, frames, {}).extended(rows, t, every).solve(x0, g2)
    elim = _Eliminated(F, J, frames, F.x, np.arange(len(J)) < 3, {}).extended(rows, t, every)
    F2 = _penalised(means, var, mask, at)
    in_mlpg = _Linearised(F2, J, frames, {}, F2.x).solve(x0, g)
    for got in (as_rows, elim.solve(x0, g2), elim.solve_numpy(x0, g2), in_mlpg):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    # a penalty released (its S made infinite, only the multipliers' factor redone) is no penalty
    kept = mask.copy()
    kept[t[0], d[0]] = False
    want = dense_kkt(means, var, J, frames, b, SOFT_WEIGHT * kept / var[:, :D], at)
    soft2 = np.concatenate([np.zeros(len(J)), np.where(np.arange(len(t)) == 0, RELEASED, soft)])
    lin = _Linearised(F, J, frames, {}).extended(rows, t, every).with_soft(soft2)
    elim = elim.with_soft(soft2)
    for got in (lin.solve(x0, g2), elim.solve(x0, g2), elim.solve_numpy(x0, g2)):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)



def test_extended_reuses_its_multipliers_and_equals_a_fresh_build(rng):
    """``extended`` computes only the new rows' columns of the multipliers' system and reuses the old block: twice in a
    row (new rows on the eliminated values and on others, at frames with and without rows, with penalties), the
    system and the solution equal those of one ``_Eliminated`` built with every row at once."""
    rep, means, var = tiny_problem(rng, T=12)
    D = means.shape[1] // 3
    cons = [pin("C:end", 4, [3.0, 20.0, 4.0]), midpoint("B", "C:end", 7, [-2.0, 18.0, 1.0]),
            PointConstraint(("A",), (1.0,), 2, np.array([1.0, 2.0, 3.0]), axes=(0, 2))]
    prob = _Problem(rep, cons)
    F = mlpg_factored(means, var)
    x0 = F.x + rng.normal(0, 2, F.x.shape)
    g, J, frames = prob.linearise(x0)
    elim = np.arange(len(J)) >= len(J) - 2  # A's rows, on the root: the others' other values by P⁻¹ columns
    e = _Eliminated(F, J, frames, F.x, elim, {})
    assert e.lagrange is not None
    # (frames, values), not in frame order: the columns' order by frame is a permutation (``_columns``)
    steps = [(np.array([11, 0, 4]), np.array([D - 4, 0, 5])), (np.array([9, 4, 1]), np.array([2, 7, 1]))]
    rows_all, t_all, soft = [J], [frames], [np.zeros(len(J))]
    grown = e
    for t, d in steps:
        rows = np.zeros((len(t), D))
        rows[np.arange(len(t)), d] = BOUND_WEIGHT
        rows_all.append(rows)
        t_all.append(t)
        soft.append(rng.uniform(0.0, 2.0, len(t)) * (np.arange(len(t)) % 2))  # penalties and equalities
        grown = grown.extended(rows, t, np.concatenate(soft))
    assert len(grown._w) == 3  # a block of W for the first rows and one for each extension: the old ones reused
    Jn, fn, sn = np.concatenate(rows_all), np.concatenate(t_all), np.concatenate(soft)
    fresh = _Eliminated(F, Jn, fn, F.x, np.concatenate([elim, np.zeros(len(Jn) - len(J), dtype=bool)]), {}, soft=sn)
    np.testing.assert_allclose(grown._K, fresh._K, rtol=1e-12, atol=1e-12 * np.abs(fresh._K).max())
    g2 = np.concatenate([g, rng.normal(0, 1, len(Jn) - len(J))])
    np.testing.assert_allclose(grown.solve(x0, g2), fresh.solve(x0, g2), rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(grown.solve_numpy(x0, g2), fresh.solve(x0, g2), rtol=1e-9, atol=1e-9)

def bounded_chain(rng):
    """A random chain whose bounds MLPG violates (the middle half of each value's range over its motion) and two points
    reachable within them (a pose inside the bounds moved by forward kinematics): rep, means, var, MLPG's x, lo, hi and
    the constraints."""
    rep, means, var = tiny_problem(rng, T=int(rng.integers(6, 16)))
    T, D = means.shape[0], means.shape[1] // 3
    xu = mlpg(means, var)
    span = xu.max(0) - xu.min(0) + 1e-3
    lo, hi = xu.min(0) + 0.25 * span, xu.max(0) - 0.25 * span
    frames = rng.choice(T, 2, replace=False)
    pose = np.clip(xu[frames] + rng.normal(0, 5, (2, D)), lo, hi)
    cons = [pin("C:end", int(f), point_at(rep, "C:end", pose[k : k + 1])) for k, f in enumerate(frames)]
    return rep, means, var, xu, lo, hi, cons


def test_bounds_never_leave_constraints_further_than_the_active_set_alone(rng, monkeypatch):
    """Random chains with random bounds that MLPG violates and points reachable within them (a pose inside the bounds
    moved by forward kinematics): the two-stage bounds meet them at least as closely as the active set alone, keep
    every value within its range, and count each value they hold once."""
    import mrhmm.generation.constrained as C

    def solve(means, var, rep, cons, lo, hi, rounds):
        monkeypatch.setattr(C, "SOFT_ROUNDS", rounds)
        return solve_constrained(means, var, rep, cons, lo, hi)

    for _ in range(12):
        rep, means, var, xu, lo, hi, cons = bounded_chain(rng)
        T, D = xu.shape
        both, alone = solve(means, var, rep, cons, lo, hi, 3), solve(means, var, rep, cons, lo, hi, 0)
        assert both.remaining.max() <= max(alone.remaining.max(), 1e-6)  # (the tolerance: both met)
        rot = np.arange(D) < D - 3
        assert np.all(both.x[:, rot] >= np.minimum(lo, xu)[:, rot] - 1e-9) and np.all(both.x[:, rot] <= np.maximum(hi, xu)[:, rot] + 1e-9)
        assert both.bounded <= T * int(rot.sum())
    # a value penalised and then pinned is one value held (a review's case, where the count had read 114 of 108)
    rep, means, var = tiny_problem(np.random.default_rng(5), T=12)
    xu = mlpg(means, var)
    target = point_at(rep, "C:end", xu[[6]]) + [3.0, -4.0, 2.0]
    span = xu.max(0) - xu.min(0)
    r = solve_constrained(means, var, rep, [pin("C:end", 6, target, moves=("A", "B", "C"))], xu.min(0) + 0.3 * span,
                          xu.max(0) - 0.3 * span)
    assert 0 < r.bounded <= 12 * 9


def test_rough_rounds_meet_what_exact_rounds_meet(rng, monkeypatch):
    """The bounds' rounds with the constraints to ROUND_TOLERANCE (the default) against every round to ``tolerance``: the
    same values held and the constraints met as closely (to ``tolerance``) on random bounded chains; and where a
    constraint is out of reach (``_reach``'s bisection, whose solves never take the rough rounds) the same motion."""
    import mrhmm.generation.constrained as C

    def both(*args):
        rough = solve_constrained(*args)
        with monkeypatch.context() as m:
            m.setattr(C, "ROUND_TOLERANCE", 1e-6)  # = the tolerance: every round exact, as before the rough rounds
            exact = solve_constrained(*args)
        return rough, exact

    checked = 0
    for _ in range(12):
        rep, means, var, _, lo, hi, cons = bounded_chain(rng)
        rough, exact = both(means, var, rep, cons, lo, hi)
        if exact.remaining.max() <= 1e-6:
            assert rough.remaining.max() <= 1e-6
            checked += 1
        assert rough.bounded == exact.bounded and rough.iterations <= exact.iterations + 12
    assert checked >= 6
    rep, means, var, lo, hi, far, at_b = out_of_reach_chain()
    cons = [pin("C:end", 6, far), pin("B", 6, at_b, priority=100.0)]  # B held: out of reach
    rough, exact = both(means, var, rep, cons, lo, hi)
    assert rough.remaining[0] > 1.0 and rough.warnings
    np.testing.assert_allclose(rough.x, exact.x, atol=1e-9)


def out_of_reach_chain():
    """The tiny chain of seed 3 (12 frames), bounds 20 % of MLPG's range inside it, and at frame 6 a point 200 units
    beyond its End Site's (``far``) and B's own position (``at_b``, for a pin that holds B there): with B held, the
    End Site cannot reach ``far``. Returns (rep, means, var, lo, hi, far, at_b)."""
    rep, means, var = tiny_problem(np.random.default_rng(3), T=12)
    xu = mlpg(means, var)
    span = xu.max(0) - xu.min(0)
    far = point_at(rep, "C:end", xu[[6]]) + [200.0, 0.0, 0.0]
    at_b = point_at(rep, "B", xu[[6]])
    return rep, means, var, xu.min(0) + 0.2 * span, xu.max(0) - 0.2 * span, far, at_b


def test_a_rough_stage_that_never_came_near_is_not_run_again(monkeypatch):
    """Where no round of the rough stage came within ROUND_TOLERANCE of meeting the constraints (a point out of reach),
    its run again to ``tolerance`` would repeat its every step, so ``_solve_group`` takes that run's result from the rough
    stage. The oracle is the solve with every ``_newton`` reporting ``closest`` = 0, which runs the stage again: the
    same motion and warnings, bit for bit, in fewer iterations; on random bounded chains (met, no repeat) the same
    too. And ``_newton`` itself takes the same steps to any tolerance below its ``closest``."""
    import mrhmm.generation.constrained as C

    newton = C._newton
    rep, means, var, lo, hi, far, at_b = out_of_reach_chain()
    held = pin("B", 6, at_b, priority=100.0)
    cases = [(means, var, rep, [pin("C:end", 6, far), held], lo, hi)]
    rng = np.random.default_rng(0)
    for _ in range(4):
        rep_b, means_b, var_b, _, lo_b, hi_b, cons = bounded_chain(rng)
        cases.append((means_b, var_b, rep_b, cons, lo_b, hi_b))
    for i, args in enumerate(cases):
        ours = solve_constrained(*args)
        with monkeypatch.context() as m:
            m.setattr(C, "_newton", lambda *a, **k: newton(*a, **k)[:3] + (0.0,))
            again = solve_constrained(*args)
        assert np.array_equal(ours.x, again.x) and ours.warnings == again.warnings and ours.bounded == again.bounded
        if i == 0:  # out of reach: the repeat skipped
            assert ours.remaining[0] > 1.0 and ours.iterations < again.iterations
        else:
            assert ours.remaining.max() <= 1e-6 and ours.iterations == again.iterations
    F = mlpg_factored(means, var)
    prob = _Problem(rep, [pin("C:end", 6, far), held])
    run = lambda tol: newton(F, prob, F.x.copy(), F.x, {}, 12, tol, 30.0, "auto")
    x, _, steps, closest = run(1e-3)
    assert 1.0 < closest < np.inf and steps >= 4  # stalled far from the point, after several steps
    for tol in (0.999 * closest, 1e-12):
        x2, _, steps2, closest2 = run(tol)
        assert np.array_equal(x, x2) and steps2 == steps and closest2 == closest



def test_the_first_solve_runs_the_active_set_alone_only_where_its_motion_is_kept(monkeypatch):
    """solve_constrained's first solve, where the constraints' priorities differ, leaves the bounds' "active set alone"
    stage out of a group whose penalty stage leaves its constraints more than ``warn_distance`` off (``alone_within``):
    ``_reach`` then runs, and where it finds the nearest motion, the first solve's motion is not returned, only its
    remaining distances read. The oracle is the solve with ``_solve_group`` made to run that stage always (as
    before). Out of reach beside a held point, where ``_reach`` takes over: the same motion, remaining distances and
    warnings bit for bit, in fewer iterations. Two held points that contradict each other (``_reach`` finds nothing):
    the first solve run again with the stage, and so the oracle's motion. One priority (a lone point out of the
    rotations' reach, random bounded chains): the stage as before, in the same iterations."""
    import mrhmm.generation.constrained as C

    group = C._solve_group
    rep, means, var, lo, hi, far, at_b = out_of_reach_chain()
    held = pin("B", 6, at_b, priority=100.0)
    cases = [(means, var, rep, [pin("C:end", 6, far), held], lo, hi),  # _reach takes over
             (means, var, rep, [held, pin("B", 6, at_b + [0.0, 30.0, 0.0], priority=100.0), pin("C:end", 6, far)], lo, hi),
             (means, var, rep, [pin("C:end", 6, far, moves=("A", "B", "C"))], lo, hi)]  # one priority
    rng = np.random.default_rng(1)
    for _ in range(4):
        rep_b, means_b, var_b, _, lo_b, hi_b, cons = bounded_chain(rng)
        cases.append((means_b, var_b, rep_b, cons, lo_b, hi_b))
    for i, args in enumerate(cases):
        first = []  # the first solve's ``alone_within``, try by try (its rough rounds mark it)
        with monkeypatch.context() as m:
            m.setattr(C, "_solve_group", lambda *a, first=first: (first.append(a[14]) if a[12] else None, group(*a))[1])
            ours = solve_constrained(*args)
        differ = len({c.priority for c in args[3]}) > 1
        assert first == ([1e-3, np.inf] if i == 1 else [1e-3] if differ else [np.inf]), first
        with monkeypatch.context() as m:
            m.setattr(C, "_solve_group", lambda *a: group(*a[:14], np.inf))  # the stage always: the solve as before
            before = solve_constrained(*args)
        assert np.array_equal(ours.x, before.x) and np.array_equal(ours.remaining, before.remaining)
        assert ours.warnings == before.warnings and ours.bounded == before.bounded
        if i == 0:  # _reach takes over: the stage not run
            assert ours.remaining[0] > 1.0 and ours.iterations < before.iterations
        elif i == 1:  # nothing found: the first solve again, with the stage
            assert ours.remaining.max() > 1.0 and ours.iterations > before.iterations
        else:
            assert ours.iterations == before.iterations
            assert i == 2 or ours.remaining.max() <= 1e-6

@pytest.fixture(scope="module")
def lower_without_floor(paper_model):
    """The lower ball on the paper's model without the floor's rounds (``FLOOR_ROUNDS`` = 0), not aimed: made once
    for the two tests that read it (it is caught, so the aim would not run)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr("mrhmm.catch.generate.FLOOR_ROUNDS", 0)
        mp.setattr("mrhmm.catch.generate.AIM_FROM_CM", np.inf)
        return generate_catch(paper_model, LOWER_BALL, allow_extrapolation=True)


def test_a_reachable_catch_below_the_training_range_is_met(paper_model, lower_without_floor, monkeypatch):
    """A ball 30 cm lower than any in training (the evaluation's "lower" ball) can be caught within the training
    range of every joint (the motion found is the witness: every constraint met, every value in range); the bounds'
    penalty stage finds it, where their active set alone leaves the feet sliding by centimetres (on the paper's model;
    the default radial model's crouch is nearer the training range, and the active set alone meets it too). Without
    the floor: the witness tips the toes 6.4 cm into it (``test_the_feet_stay_above_the_floor``)."""
    monkeypatch.setattr("mrhmm.catch.generate.FLOOR_ROUNDS", 0)
    rep = paper_model.representation
    lo, hi = paper_model.static_bounds()
    rot = np.arange(rep.dim) < rep.dim - 3
    gen = lower_without_floor
    assert gen.remaining.max() < 1e-3, [c.label for c, r in zip(gen.constraints, gen.remaining) if r >= 1e-3][:3]
    free = rep.encode(gen.unconstrained)
    x = rep.encode(gen.motion)
    assert np.all(x[:, rot] >= np.minimum(lo, free)[:, rot] - 1e-6) and np.all(x[:, rot] <= np.maximum(hi, free)[:, rot] + 1e-6)
    monkeypatch.setattr("mrhmm.generation.constrained.SOFT_ROUNDS", 0)  # the active set alone
    monkeypatch.setattr("mrhmm.catch.generate.AIM_FROM_CM", np.inf)  # its miss as it is (not aimed again: test_reach)
    hard = generate_catch(paper_model, LOWER_BALL, allow_extrapolation=True)
    assert hard.remaining.max() > 0.5 and any("cannot be met" in w for w in hard.warnings)


def test_the_feet_stay_above_the_floor(paper_model, paper_lower, lower_without_floor):
    """The constraints never push a foot point (ankle or toe) more than FLOOR_CM below the lowest height the model's
    own motion gives it: the lower ball on the paper's model was caught with the toes 6.4 cm in the floor; with the
    floor's pins (an active set, ``floor_constraints``) the feet stay on it and the contact, which cannot then be met,
    is warned of. Inside the range (the mean ball) the floor adds nothing."""
    sk = paper_model.representation.skeleton

    def lowest(motion):  # (4,) the ankles' and the toes' lowest heights
        joints, ends, _ = forward_kinematics(sk, motion.values)
        return np.r_[joints[:, [sk.index("LeftFoot"), sk.index("RightFoot")], 1].min(axis=0),
                     ends[:, [sk.end_site("LeftFoot"), sk.end_site("RightFoot")], 1].min(axis=0)]

    import mrhmm.catch.generate as catch_generate

    gen, n_solves = paper_lower  # the floor's rounds alone, not aimed (the aimed solve's floor: test_reach)
    assert 2 <= n_solves <= 1 + FLOOR_ROUNDS
    solves = []
    real = catch_generate.generate_detailed
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(catch_generate, "generate_detailed", lambda *a, **k: solves.append(1) or real(*a, **k))
        assert np.all(lowest(gen.motion) >= lowest(gen.unconstrained) - FLOOR_CM - 1e-6)
        floor = [c for c in gen.constraints if "above the floor" in c.name]
        assert floor and {c.points[0] for c in floor} <= {"LeftFoot", "RightFoot", "LeftFoot:end", "RightFoot:end"}
        assert all(c.axes == (1,) and c.priority == FEET_PRIORITY for c in floor)
        assert any("contact" in w and "cannot be met" in w for w in gen.warnings)
        assert sum("has no" in w for w in gen.warnings) == 0 and len(gen.warnings) == len(set(gen.warnings))  # each said once
        mean = generate_catch(paper_model, frames=100)
        assert len(solves) == 1  # nothing below the floor: no solve more
    left = lower_without_floor  # the rounds run out (none): said
    assert any(w.startswith("the floor: ") and "below it at" in w for w in left.warnings), left.warnings
    assert not any("above the floor" in c.name for c in mean.constraints) and mean.remaining.max() < 1e-5
    # the rule itself, on a motion whose left foot is lowered 3 cm at frames 10-14 (the root lowered there instead)
    values = mean.motion.values.copy()
    values[10:15, 1] -= 3.0  # the root's Y: the whole body, both feet
    cons = floor_constraints(replace(mean.motion, values=values), mean.motion)
    assert sorted({c.frame for c in cons}) == list(range(10, 15)) and len(cons) == 4 * 5
    assert floor_constraints(replace(mean.motion, values=values), mean.motion, pinned={(c.points[0], c.frame) for c in cons}) == []

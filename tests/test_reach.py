"""The static reach oracle (generation.reach.nearest_pose) against brute-force enumeration, and the catch's use of
it (catch.reach.nearest_reach): never further than a constrained solve that holds the ball between the hands, its pose
within the solve's rules."""

import numpy as np
import pytest
from _helpers import LOWER_BALL
from test_constrained import tiny_skeleton

from mrhmm.catch.constraints import FLOOR_CM, feet_constraints, floor_heights
from mrhmm.catch.generate import generate_catch
from mrhmm.catch.reach import nearest_reach
from mrhmm.errors import MrhmmError
from mrhmm.generation.constrained import Kinematics, pin
from mrhmm.generation.reach import FEASIBLE, distance, nearest_pose
from mrhmm.motion.features import Representation
from mrhmm.motion.skeleton import forward_kinematics


def _points(rep, x, names):
    """Positions (n, P, 3) of joints or "J:end" End Sites for poses x (n, D), by the plain forward kinematics (not
    ``Kinematics``, which the oracle uses)."""
    joints, ends, _ = forward_kinematics(rep.skeleton, rep.decode(x, 1.0).values)
    sk = rep.skeleton
    return np.stack([ends[:, sk.end_site(p[:-4])] if p.endswith(":end") else joints[:, sk.index(p)] for p in names], axis=1)


@pytest.mark.parametrize("case", range(4))
def test_nearest_pose_is_the_brute_force_minimum(case):
    """Two rotation values free within their bounds (the others held by lower = upper, the root by an equality pin),
    the chain's End Site pinned out of reach, joint B's height kept above a floor that binds (set above B's height at
    the minimum without it): the oracle's distance is the minimum over a 241 × 241 grid of the two values (to the
    grid's resolution), never above it, and its pose keeps the floor and the bounds."""
    rng = np.random.default_rng(100 + case)
    rep = Representation("euler", tiny_skeleton())
    D = rep.dim
    base = rng.normal(0, 20, D)
    free = np.array([rng.integers(0, 6), 0])  # the first a rotation of the root or of A, which move B
    free[1] = rng.choice([d for d in range(D - 3) if d != free[0]])
    lo, hi = base.copy(), base.copy()
    lo[free], hi[free] = base[free] - rng.uniform(30, 90, 2), base[free] + rng.uniform(30, 90, 2)
    target = _points(rep, base[None], ["C:end"])[0, 0] + rng.normal(0, 1, 3) * 25  # mostly out of reach

    a, b = np.meshgrid(np.linspace(lo[free[0]], hi[free[0]], 241), np.linspace(lo[free[1]], hi[free[1]], 241))
    grid = np.repeat(base[None], a.size, axis=0)
    grid[:, free[0]], grid[:, free[1]] = a.ravel(), b.ravel()
    P = _points(rep, grid, ["C:end", "B"])
    miss, y = np.linalg.norm(P[:, 0] - target, axis=1), P[:, 1, 1]
    floor = y[miss.argmin()] + rng.uniform(0.2, 0.8) * (y.max() - y[miss.argmin()])  # above B at the floorless minimum
    ok = y >= floor
    brute = miss[ok].min()
    assert brute > miss.min() + 1e-3  # the floor binds

    corners = [np.where(np.isin(np.arange(D), free), v, base) for v in
               (np.where(np.arange(D) == free[0], lo, hi), lo, hi, np.where(np.arange(D) == free[0], hi, lo))]
    root = [pin("Root", 0, _points(rep, base[None], ["Root"])[0, 0])]
    found = nearest_pose(rep, [pin("C:end", 0, target)], [base, *corners], equal=root, above=[("B", floor)], lower=lo, upper=hi)
    step = max(hi[free] - lo[free]) / 240 * np.pi / 180 * 30  # the grid's spacing, in length units, at the chain's length
    assert found.x is not None and found.feasible >= 1
    assert found.distance <= brute + 1e-9 and found.distance >= brute - step
    assert np.all(found.x[:D - 3] >= lo[:D - 3] - 1e-12) and np.all(found.x[:D - 3] <= hi[:D - 3] + 1e-12)
    assert _points(rep, found.x[None], ["B"])[0, 0, 1] >= floor - FEASIBLE
    assert distance(rep, [pin("C:end", 0, target)], found.x) == pytest.approx(found.distance, abs=1e-12)


def test_nearest_pose_keeps_its_equalities_and_meets_what_it_can(rng):
    """Every value free: a reachable target is met exactly with B held where it is; one 80 units from B is reached
    as far as the chain below B stretches (C's offset plus its End Site's, straight out), B still held."""
    rep = Representation("euler", tiny_skeleton())
    x0 = rng.normal(0, 20, rep.dim)
    b = Kinematics(rep, ("B",)).positions(x0[None])[0, 0]
    held = [pin("B", 0, b)]
    for target, reachable in ((_points(rep, x0[None], ["C:end"])[0, 0] + [1.0, -2.0, 0.5], True), (b + [80.0, 0, 0], False)):
        found = nearest_pose(rep, [pin("C:end", 0, target)], [x0], equal=held)
        assert np.abs(_points(rep, found.x[None], ["B"])[0, 0] - b).max() <= FEASIBLE
        if reachable:
            assert found.distance < 1e-5
        else:
            sk = rep.skeleton
            stretch = np.linalg.norm(sk.offsets[sk.index("C")]) + np.linalg.norm(sk.end_offsets[0])
            assert found.distance == pytest.approx(80.0 - stretch, abs=1e-4)


def test_nearest_pose_refuses_what_it_cannot_solve():
    rep = Representation("euler", tiny_skeleton())
    with pytest.raises(MrhmmError, match="objective"):
        nearest_pose(rep, [], [np.zeros(rep.dim)])
    with pytest.raises(MrhmmError, match="starts"):
        nearest_pose(rep, [pin("C:end", 0, [0, 0, 0])], [np.zeros(3)])
    with pytest.raises(MrhmmError, match="lower"):
        nearest_pose(rep, [pin("C:end", 0, [0, 0, 0])], [np.zeros(rep.dim)], lower=np.ones(rep.dim), upper=np.zeros(rep.dim))
    with pytest.raises(MrhmmError, match=r"`upper` must be \d+ values"):
        nearest_pose(rep, [pin("C:end", 0, [0, 0, 0])], [np.zeros(rep.dim)], upper=np.zeros(rep.dim - 3))
    with pytest.raises(MrhmmError, match="`lower` must be .* not an array of numbers"):
        nearest_pose(rep, [pin("C:end", 0, [0, 0, 0])], [np.zeros(rep.dim)], lower=[[0.0], [0.0, 1.0]])


def test_the_lower_ball_is_out_of_reach_and_the_mean_ball_within_it(paper_model, paper_lower):
    """The evaluation's lower ball (30 cm below any in training) on the paper's model: no pose standing where the
    feet stand, above the floor and within the joints' training range brings the hands within 2 cm; the oracle is
    never further than the constrained solve (its pose is a start) and its pose keeps the solve's rules, the hands a
    ball's diameter apart (an equality: minimised with the contact, they were left 0.67 cm off here). The
    training mean's ball is reached exactly. (The solve alone, not aimed at the oracle's reach: the next test's.)"""
    gen, _ = paper_lower  # the solve alone, not aimed
    reach = nearest_reach(paper_model, gen)
    from mrhmm.catch.hands import contact_distances

    solved = contact_distances(paper_model, gen)[0]
    assert reach.frame == gen.contact_frame and reach.feasible >= 1
    assert 2.0 < reach.midpoint_cm <= solved + 1e-6  # the generated pose keeps the oracle's rules here: a start
    rep, c, unit = paper_model.representation, reach.frame, paper_model.unit_cm
    lo, hi = paper_model.static_bounds()
    xu = rep.encode(gen.unconstrained)[c]
    rot = slice(0, rep.dim - 3)
    assert np.all(reach.pose[rot] >= np.minimum(lo, xu)[rot] - 1e-9) and np.all(reach.pose[rot] <= np.maximum(hi, xu)[rot] + 1e-9)
    feet = [k for k in feet_constraints(gen.unconstrained, unit) if k.frame == c]
    assert feet and distance(rep, feet, reach.pose) <= 10 * FEASIBLE
    from mrhmm.catch.constraints import contact_constraints
    from mrhmm.catch.factors import catch_in_motion_units

    catch, _ = catch_in_motion_units(paper_model.factor_names, np.array(list(gen.factors.values())), paper_model.factor_units, unit)
    spacing = contact_constraints(gen.unconstrained, gen.segments, catch, unit, holding=False)[1:]
    assert len(spacing) == 1 and distance(rep, spacing, reach.pose) <= FEASIBLE  # the hands a ball's diameter apart: it holds the ball
    for point, h in floor_heights(gen.unconstrained).items():
        assert _points(rep, reach.pose[None], [point])[0, 0, 1] >= h - FLOOR_CM / unit - FEASIBLE
    mean = generate_catch(paper_model, frames=100)
    assert nearest_reach(paper_model, mean, starts=2).contact_cm < 1e-3
    assert nearest_reach(paper_model, generate_catch(paper_model, frames=100, constraints=False)) is None
    with pytest.raises(MrhmmError, match="starts"):
        nearest_reach(paper_model, mean, starts=0)


def test_nearest_pose_keeps_the_best_of_its_starts():
    """One free rotation (A's Z) bounded to ±150° and a target at −170° around it: the distance has a local minimum
    at each bound, the nearer one at −150°. Started near +150° alone, SLSQP stays at +150°; with a start near −150°
    too (before or after it) the −150° pose is kept — the brute-force minimum over 3,001 angles."""
    rep = Representation("euler", tiny_skeleton())
    D, a = rep.dim, 3  # A's first channel, Zrotation
    base = np.zeros(D)
    lo, hi = base.copy(), base.copy()
    lo[a], hi[a] = -150.0, 150.0
    turned = base.copy()
    turned[a] = -170.0
    target = _points(rep, turned[None], ["C:end"])[0, 0]
    root = [pin("Root", 0, np.zeros(3))]
    grid = np.repeat(base[None], 3001, axis=0)
    grid[:, a] = np.linspace(-150.0, 150.0, 3001)
    brute = np.linalg.norm(_points(rep, grid, ["C:end"])[:, 0] - target, axis=1).min()
    near, far = base.copy(), base.copy()
    near[a], far[a] = -140.0, 140.0
    one = nearest_pose(rep, [pin("C:end", 0, target)], [far], equal=root, lower=lo, upper=hi)
    assert one.x[a] == pytest.approx(150.0, abs=1e-3) and one.distance > brute + 1.0
    for starts in ([far, near], [near, far]):
        both = nearest_pose(rep, [pin("C:end", 0, target)], starts, equal=root, lower=lo, upper=hi)
        assert both.feasible == 2 and both.x[a] == pytest.approx(-150.0, abs=1e-3)
        assert both.distance == pytest.approx(brute, abs=1e-6)


def test_a_catch_out_of_reach_is_aimed_at_the_nearest_pose(paper_model, paper_lower, monkeypatch):
    """A catch the solve leaves short (the lower ball on the paper's model: 25.5 cm) is solved again with the contact
    aimed at where the oracle's pose brings the hands: it ends nearer the ball (15.4 cm; the oracle's pose 12.5), still
    above the floor, its constraints and warning tell the distance from the ball (not from the aim), and the search is
    told as "reach" from the oracle on. Where the aimed motion is no nearer, the first is kept as it was; a ball
    caught, or a catch with pins of the user's (which the oracle's pose does not know), asks nothing of the oracle;
    a cancel reaches the oracle."""
    import threading

    import mrhmm.catch.generate as catch_generate
    from mrhmm.catch.factors import catch_in_motion_units
    from mrhmm.catch.hands import contact_distances, hand_points
    from mrhmm.catch.reach import Reach
    from mrhmm.errors import Cancelled

    asked, phases, real_reach = [], [], catch_generate.nearest_reach

    def recorded(model, g, **kw):
        asked.append((len(phases), real_reach(model, g, **kw)))
        return asked[-1][1]

    monkeypatch.setattr(catch_generate, "nearest_reach", recorded)
    gen = generate_catch(paper_model, LOWER_BALL, allow_extrapolation=True, progress=phases.append)
    first, _ = paper_lower  # the solve alone, as before the aim
    near, before = contact_distances(paper_model, gen)[0], contact_distances(paper_model, first)[0]
    assert near < before - catch_generate.AIM_GAIN_CM and np.all(np.isfinite(gen.motion.values))
    (at, reach), = asked
    assert set(phases[at:]) == {"reach"} and "solve" in phases[:at]  # the oracle and the aimed solve: the search
    said = [w for w in gen.warnings if "out of the arms' reach" in w]
    assert len(said) == 1 and said[0].startswith(f"constraint {first.constraints[0].label} cannot be met: {near:.4g} cm remain")
    assert f"nearer than {reach.midpoint_cm:.3g} cm" in said[0] and f"({before:.3g} cm aimed at the catch point itself)" in said[0]
    assert not [w for w in gen.warnings if "as near the catch point as the body reaches" in w]
    assert len(gen.warnings) == len(set(gen.warnings)) and not [w for w in gen.warnings if "has no" in w]  # each said once
    unit = paper_model.unit_cm
    catch, _ = catch_in_motion_units(paper_model.factor_names, np.array(list(gen.factors.values())), paper_model.factor_units, unit)
    assert gen.constraints[0].name == first.constraints[0].name and np.allclose(gen.constraints[0].target, catch)  # as asked
    assert gen.remaining[0] * unit == pytest.approx(near, rel=1e-9) and gen.info()["constraints"]["max_remaining"] >= near / unit
    assert not [w for w in first.warnings if "arms' reach" in w]
    for point, h in floor_heights(gen.unconstrained).items():  # the floor kept by the aimed motion too
        assert _points(paper_model.representation, paper_model.representation.encode(gen.motion), [point])[:, 0, 1].min() \
            >= h - FLOOR_CM / unit - 1e-6

    solves, real = [], catch_generate.generate_detailed
    called = []

    def astray(model, g, **kw):  # an aim where the first motion's hands already are, said to be 0.1 cm from the ball:
        c = g.segments[[s.name for s in g.segments].index("keep")].start  # the aimed motion ends no nearer
        called.append(len(solves))
        return Reach(0.1, 0.1, np.zeros(model.representation.dim), hand_points(g.motion)[c].mean(axis=0), c, 1)

    monkeypatch.setattr(catch_generate, "nearest_reach", astray)
    monkeypatch.setattr(catch_generate, "generate_detailed", lambda *a, **k: solves.append(1) or real(*a, **k))
    kept = generate_catch(paper_model, LOWER_BALL, allow_extrapolation=True)
    assert np.array_equal(kept.motion.values, first.motion.values) and kept.warnings == first.warnings
    assert called and len(solves) > called[0]  # the aimed motion was solved, then dropped

    def never(*a, **k):
        raise AssertionError("the oracle asked where it must not be: for a ball the solve caught, or with pins of the user's")

    monkeypatch.setattr(catch_generate, "nearest_reach", never)
    mean = generate_catch(paper_model, frames=100)
    assert contact_distances(paper_model, mean)[0] < 1e-3
    # below, every catch counts as short of the ball (AIM_FROM_CM < 0): the mean ball's, caught in 20 ms, stands for the
    # lower ball's (5 s a solve) where only the branch is the question
    monkeypatch.setattr(catch_generate, "AIM_FROM_CM", -1.0)
    foot = _points(paper_model.representation, paper_model.representation.encode(mean.motion)[:1], ["LeftFoot"])[0, 0]
    generate_catch(paper_model, frames=100, pins=[pin("LeftFoot", 0, foot)])  # yours: the oracle not asked (``never``)

    stop = threading.Event()

    def stopped(model, g, **kw):  # the caller gone just as the oracle starts: generate_catch passes its cancel on
        stop.set()
        return real_reach(model, g, **kw)

    monkeypatch.setattr(catch_generate, "nearest_reach", stopped)
    with pytest.raises(Cancelled, match="reach search"):
        generate_catch(paper_model, frames=100, cancel=stop)

"""mrhmm as a library inside someone else's loop (a robot's, a simulator's): the cases an adversarial pass found on
2026-12-24 — pandas rows, buffers written again after a pin was built, a file written at every tick, units, the ball
after the throw, and arguments checked before the work rather than deep inside it."""

import os
import warnings

import numpy as np
import pytest

import mrhmm
from mrhmm.catch.generate import generate_catch


class Row:
    """What a pandas Series or a DataFrame row is to mrhmm: ``items()``, and no truth value (pandas raises)."""

    def __init__(self, d):
        self.d = d

    def items(self):
        return self.d.items()

    def __bool__(self):
        raise ValueError("The truth value of a Series is ambiguous")


FACTORS = {"catch_x": 10.0, "catch_y": 120.0, "catch_z": 45.0}


def test_a_row_with_items_is_factors_and_only_numbers_are_values(builtin_model):
    """``given or {}`` asked a pandas Series for its truth value (pandas' ValueError); "10" and True were taken as 10 and 1."""
    want = mrhmm.generate(builtin_model, FACTORS, constraints=False)
    got = mrhmm.generate(builtin_model, Row(FACTORS), constraints=False)
    np.testing.assert_array_equal(got.values, want.values)
    for bad, kind in (("10", "str"), (True, "bool"), (np.True_, "bool"), (np.array(True), "ndarray")):
        with pytest.raises(mrhmm.FactorError, match=rf"factor catch_x = .* is not a number \(give a number, not a {kind}"):
            mrhmm.generate(builtin_model, {"catch_x": bad}, constraints=False)
    with pytest.raises(mrhmm.FactorError) as exc:  # a column of several values (a DataFrame's): its repr in one line
        mrhmm.generate(builtin_model, {"catch_x": np.ones((2, 2))}, constraints=False)
    assert "\n" not in str(exc.value) and "is not a number" in str(exc.value)


def test_a_constraint_keeps_its_target_when_the_callers_buffer_changes():
    """A robot's loop writes its target array in place: the pin built from it changed too, past its checks (a NaN
    then reached the solve and the JSON)."""
    t = np.array([20.0, 130.0, 45.0])
    c = mrhmm.pin("LeftHand", 40, t)
    T = np.zeros((3, 3))
    cs = mrhmm.pins("LeftHand", [1, 2, 3], T)
    t[0], T[:] = np.nan, 7.0
    assert c.target.tolist() == [20.0, 130.0, 45.0] and all(p.target.tolist() == [0.0, 0.0, 0.0] for p in cs)
    with pytest.raises(ValueError):  # read-only: nor can it be changed through the constraint
        c.target[0] = 1.0


def test_a_file_written_at_every_tick_keeps_one_backup(tmp_path, builtin_model, builtin_corpus_dir):
    """A BVH without mrhmm's JSON beside counts as yours: ``write_bvh`` to one path in a loop kept a backup at every
    call. Now the first call keeps one of what was there, the next replace this process's own output; a file
    changed since by someone else is yours again."""
    motion = mrhmm.generate(builtin_model, FACTORS, constraints=False)
    target = tmp_path / "latest.bvh"
    mine = (builtin_corpus_dir / "take01.bvh").read_bytes()  # someone's capture, there first
    target.write_bytes(mine)
    for _ in range(5):
        mrhmm.write_bvh(motion, target)
    assert sorted(os.listdir(tmp_path)) == ["latest.bvh", "latest.bvh.bak"] and (tmp_path / "latest.bvh.bak").read_bytes() == mine
    target.write_text(target.read_text() + "\n")  # edited since (its size and time): no longer what this process left
    mrhmm.write_bvh(motion, target)
    assert sorted(os.listdir(tmp_path)) == ["latest.bvh", "latest.bvh.bak", "latest.bvh.bak.1"]


def test_a_model_saved_under_a_bvh_name_is_known_by_its_bytes(tmp_path, builtin_model, builtin_corpus_dir):
    """``Model.save('walk.bvh')`` over a capture replaced it with a backup (its name said BVH over BVH); the rule
    says a model over a BVH is refused."""
    walk = tmp_path / "walk.bvh"
    capture = (builtin_corpus_dir / "take01.bvh").read_bytes()
    walk.write_bytes(capture)
    with pytest.raises(mrhmm.MrhmmError, match="walk.bvh: holds a BVH file, not a model; not replaced"):
        builtin_model.save(walk)
    assert walk.read_bytes() == capture
    with mrhmm.writing(force=True):
        builtin_model.save(walk)
    assert (tmp_path / "walk.bvh.bak").read_bytes() == capture and mrhmm.Model.load(walk).factor_names


def test_the_length_unit_is_said(builtin_model):
    """Remaining distances said "length units"; the JSON said nothing of the positions' unit (a CMU model's is
    5.6444 cm)."""
    gen = generate_catch(builtin_model, FACTORS, pins=[mrhmm.pin("Head", 10, [0.0, 400.0, 0.0])])
    assert gen.info()["length_unit_cm"] == 1.0
    assert any("cannot be met" in w and " cm remain" in w for w in gen.warnings), gen.warnings


def test_the_thrown_ball_stops_at_the_floor_and_a_second_keep_is_said(builtin_model):
    """After the release the ball's arc went on 4 m under the floor; a second ``keep`` held no ball, silently."""
    gen = generate_catch(builtin_model, FACTORS)
    ball = gen.ball
    seen = ~np.isnan(ball[:, 1])
    assert np.all(ball[seen, 1] >= 0) and seen[gen.contact_frame]
    after = np.flatnonzero(~seen)
    assert after.max() == len(ball) - 1  # hidden to the end once it lands
    twice = "stay prep catch keep throw follow stay prep catch keep throw follow stay"
    for constraints in (True, False):
        gen = generate_catch(builtin_model, FACTORS, sequence=twice, constraints=constraints)
        assert any("2 'keep' primitives: only the first is the catch" in w for w in gen.warnings)


def test_a_generator_sequence_and_whole_float_lengths_still_work(builtin_model):
    """The new checks read a generator before it was used (an empty sequence) and refused 10.0 frames."""
    seq = builtin_model.default_sequence
    a = mrhmm.generate_detailed(builtin_model, FACTORS, sequence=(p for p in seq))
    b = mrhmm.generate_detailed(builtin_model, FACTORS, sequence=seq, primitive_frames=[s.length * 1.0 for s in a.segments])
    np.testing.assert_array_equal(a.motion.values, b.motion.values)
    with pytest.raises(mrhmm.MrhmmError, match="write_generation needs a Generation .* got Motion"):
        mrhmm.write_generation(a.motion, "never.bvh")


def test_the_written_here_record_does_not_outlive_a_change(tmp_path, builtin_model):
    """An edit in place with the mtime put back (rsync --inplace -t, touch -r) still changes the ctime: a backup."""
    motion = mrhmm.generate(builtin_model, FACTORS, constraints=False)
    target = tmp_path / "c.bvh"
    mrhmm.write_bvh(motion, target)
    st = target.stat()
    text = target.read_text()
    target.write_text(text.replace("0.", "1.", 1))  # the same size
    os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert target.stat().st_size == st.st_size and target.stat().st_mtime_ns == st.st_mtime_ns
    mrhmm.write_bvh(motion, target)
    assert (tmp_path / "c.bvh.bak").read_text() == text.replace("0.", "1.", 1)


@pytest.mark.parametrize("kwargs, expect", [
    ({"progress": "yes"}, "`progress` must be a function"),
    ({"sequence": 123}, "`sequence` must be primitive names"),
    ({"max_frames": "10"}, "`max_frames` must be a whole number"),
    ({"primitive_frames": [-1, 20, 20, 20, 20, 20, 20]}, "`primitive_frames` must be whole numbers of at least 1, got -1"),
    ({"primitive_frames": [10.5] * 7}, "`primitive_frames` must be whole numbers of at least 1, got 10.5"),
    ({"frames": 10}, "`frames` = 10 cannot hold the 21 states"),
])
def test_arguments_are_checked_before_the_work(builtin_model, kwargs, expect):
    """A bare TypeError from inside the solve (after 0.2 s of work), a truncated 10.5, or another parameter named."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(mrhmm.MrhmmError, match=expect):
            generate_catch(builtin_model, {}, **kwargs)


def test_a_models_length_unit_reaches_every_output(builtin_model):
    """A CMU model's unit is 5.6444 cm: the viewer's `contact_cm` was in the model's units under a cm name, `info`
    never said the unit a --pin is in, and the ranges it showed rounded outwards (97.915 as 97.92, then warned of)."""
    from dataclasses import replace

    from mrhmm.model.model import _inside
    from mrhmm.viz.server.app import motion_json

    gen = generate_catch(builtin_model, FACTORS, constraints=False)
    assert motion_json(replace(gen, length_unit_cm=5.6444))["contact_cm"] == pytest.approx(5.6444 * motion_json(gen)["contact_cm"])
    assert (_inside(97.915, -1), _inside(-121.61, 1), _inside(-0.345731, -1), _inside(1.788, -1)) == ("97.91", "-121.6", "-0.3458", "1.788")
    cm = replace(builtin_model, settings={**builtin_model.settings, "unit_cm": 5.6444})
    lines = cm.describe().splitlines()
    assert "length unit  5.6444 cm (the motion's positions, the ball's, --pin targets" in "\n".join(lines)
    for k, name in enumerate(cm.factor_names):  # each range as shown lies inside the true one
        lo, hi = (float(x) for x in next(line for line in lines if f" {name} " in line).split("trained on ")[1].split()[0:3:2])
        assert cm.factor_min[k] <= lo <= hi <= cm.factor_max[k]


def test_the_distance_says_when_the_takes_span_too_few_directions(builtin_model):
    """Three CMU takes span 2 of 6 factor directions: a vel_y far out read "Mahalanobis distance 0.01", reassuring."""
    from dataclasses import replace

    from mrhmm.generation.generate import check_range, resolve_factors

    few = replace(builtin_model, train_factors=builtin_model.train_factors[:3])
    v = resolve_factors(few, {"vel_y": float(few.factor_max[4]) + 0.1})
    text = " ".join(check_range(few, v, allow_extrapolation=True)[0])
    assert "the 3 training takes span 2 of the 6 factor directions" in text


def test_a_compare_ghost_in_another_unit_is_drawn_in_the_motions(builtin_model, builtin_corpus_dir, tmp_path):
    """`render --compare` of a cm corpus take beside a CMU model's motion drew the ghost 5.6× too tall, unsaid."""
    import json

    from mrhmm.viz.scene import length_unit_of, scaled

    gen = mrhmm.generate_detailed(builtin_model, FACTORS)
    mrhmm.write_generation(gen, tmp_path / "g.bvh")
    info = json.loads((tmp_path / "g.json").read_text())
    info["length_unit_cm"] = 5.6444  # as a CMU model's generation says
    (tmp_path / "g.json").write_text(json.dumps(info))
    assert length_unit_of(tmp_path / "g.bvh") == 5.6444 and length_unit_of(builtin_corpus_dir / "take01.bvh") == 1.0
    assert length_unit_of(tmp_path / "nowhere.bvh") is None
    take = mrhmm.read_bvh(builtin_corpus_dir / "take01.bvh")
    np.testing.assert_allclose(scaled(take, 0.5).positions(), 0.5 * take.positions(), atol=1e-9)

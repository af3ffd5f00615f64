"""Generation: durations (HTS rule), factor handling and range checks, outputs, and the train/generate commands."""

import json

import numpy as np
import pytest

from mrhmm import Corpus, FactorError, MrhmmError, read_bvh, read_lab
from mrhmm.catch.generate import generate_catch
from mrhmm.cli import main
from mrhmm.generation.durations import round_to_total, state_durations
from mrhmm.generation.generate import generate, write_generation


@pytest.fixture
def corpus_dir(builtin_corpus_dir):
    return builtin_corpus_dir


@pytest.fixture
def model(builtin_model):
    return builtin_model


def test_hts_duration_rule():
    m, v = np.array([5.0, 10.0, 20.0]), np.array([1.0, 4.0, 16.0])
    np.testing.assert_array_equal(state_durations(m, v), [5, 10, 20])
    d = state_durations(m, v, frames=56)  # ρ = (56 - 35) / 21 = 1: d = m + σ²
    np.testing.assert_array_equal(d, [6, 14, 36])
    for total in (3, 7, 100, 1000):
        d = state_durations(m, v, frames=total)
        assert d.sum() == total and d.min() >= 1
    assert round_to_total(np.array([0.2, 0.2, 9.6]), 10).tolist() == [1, 1, 8]
    with pytest.raises(MrhmmError, match="cannot hold 3 states"):
        state_durations(m, v, frames=2)


def test_generate_frames_and_sequence(model):
    m = generate(model, frames=100)
    assert m.n_frames == 100 and m.skeleton.n_joints == 19
    gen = generate_catch(model, frames=80, sequence="stay prep catch keep stay")
    assert [s.name for s in gen.segments] == ["stay", "prep", "catch", "keep", "stay"]
    assert gen.segments[-1].end == 80 and gen.durations.sum() == 80
    with pytest.raises(MrhmmError, match="unknown primitive 'jump'"):
        generate_catch(model, sequence="stay jump")


def test_factors_default_to_training_mean_and_regression_matters(model):
    mean = dict(zip(model.factor_names, model.train_factors.mean(axis=0)))
    np.testing.assert_allclose(generate(model).values, generate(model, mean).values)
    low = generate(model, {"catch_y": model.factor_min[1]}, frames=100)
    high = generate(model, {"catch_y": model.factor_max[1]}, frames=100)
    assert np.abs(low.values - high.values).max() > 5.0


def test_range_warnings_and_refusal(model):
    lo, hi = model.factor_min, model.factor_max
    gen = generate_catch(model, {"catch_x": hi[0] + 0.1 * (hi[0] - lo[0])})
    assert any("catch_x" in w and "outside the training range" in w for w in gen.warnings)
    assert any("Mahalanobis" in w for w in gen.warnings)
    with pytest.raises(FactorError, match="far outside.*catch_x.*`allow_extrapolation`"):
        generate_catch(model, {"catch_x": hi[0] + 2 * (hi[0] - lo[0])})
    with pytest.MonkeyPatch.context() as mp:  # constrained, far out of reach: finite, said (not aimed again: 14 -> 6 s; test_reach)
        mp.setattr("mrhmm.catch.generate.AIM_FROM_CM", np.inf)
        far = generate_catch(model, {"catch_x": hi[0] + 2 * (hi[0] - lo[0])}, allow_extrapolation=True)
    assert np.all(np.isfinite(far.motion.values)) and any("cannot be met" in w for w in far.warnings)
    with pytest.raises(FactorError, match="unknown factor 'speed'"):
        generate_catch(model, {"speed": 3})
    with pytest.raises(FactorError, match="not a number"):
        generate_catch(model, {"catch_x": "left"})


def test_outputs_and_ball(model, tmp_path):
    gen = generate_catch(model, frames=100)
    paths = write_generation(gen, tmp_path / "out.bvh")
    assert [p.name for p in paths] == ["out.bvh", "out.lab", "out.json"]
    m = read_bvh(paths[0])
    assert m.n_frames == 100
    segs = read_lab(paths[1], m.frame_time, m.n_frames)
    assert [s.name for s in segs] == list(model.default_sequence)
    info = json.loads(paths[2].read_text())
    contact = info["ball"]["contact_frame"]
    assert contact == next(s.start for s in segs if s.name == "keep")
    np.testing.assert_allclose(info["ball"]["positions"][contact], [info["factors"][k] for k in ("catch_x", "catch_y", "catch_z")], atol=1e-3)
    assert info["frames"] == 100 and len(info["state_durations"]) == model.states_in(model.default_sequence)


def test_train_and_generate_commands(corpus_dir, tmp_path, capsys):
    model_path = tmp_path / "m.npz"
    assert main(["train", str(corpus_dir), "-o", str(model_path), "--iterations", "5"]) == 0
    captured = capsys.readouterr()
    assert "wrote" in captured.out and "EM" not in captured.err  # progress is drawn on a terminal only
    out = tmp_path / "g.bvh"
    assert main(["generate", str(model_path), "-o", str(out), "--position", "10", "120", "45",
                 "--velocity", "0", "-4", "-9", "--frames", "90"]) == 0
    assert "generated 90 frames" in capsys.readouterr().out
    plain = tmp_path / "plain.bvh"
    assert main(["generate", str(model_path), "-o", str(plain), "--position", "10", "120", "45", "--no-constraints",
                 "--pin", "LeftFoot@3=12,7,1"]) == 0
    out_text = capsys.readouterr().out
    info = json.loads(plain.with_suffix(".json").read_text())
    assert info["ball"]["contact_frame"] is not None and info["constraints"]["count"] == 1 and "constraints 1, largest remaining" in out_text
    assert info["fps"] == 30.0 and info["frame_time"] == 0.0333333  # the BVH's Frame Time; fps was 30.00003000003
    np.testing.assert_allclose(read_bvh(plain).positions()[3, read_bvh(plain).skeleton.index("LeftFoot")], [12, 7, 1], atol=1e-4)
    assert main(["generate", str(model_path), "-o", str(plain), "--pin", "LeftFoot@3=12,7"]) == 2
    assert "--pin 'LeftFoot@3=12,7': expected JOINT@FRAME=X,Y,Z" in capsys.readouterr().err
    assert main(["generate", str(model_path), "-o", str(plain), "--pin", "Tail@3=1,2,3"]) == 2
    assert "--pin 'Tail@3=1,2,3': no joint named 'Tail'" in capsys.readouterr().err
    assert main(["generate", str(model_path), "-o", str(plain), "--position", "10", "120", "45", "--contact-ik"]) == 0
    captured = capsys.readouterr()
    assert "--contact-ik is deprecated" in captured.err and "hands 0.00 cm from the ball" in captured.out
    assert read_bvh(out).n_frames == 90
    assert main(["generate", str(model_path), "-o", str(out), "--position", "900", "120", "45"]) == 2
    assert "--allow-extrapolation" in capsys.readouterr().err
    assert main(["generate", str(model_path), "-o", str(out), "--factor", "catch_x"]) == 2
    assert "NAME=VALUE" in capsys.readouterr().err
    assert main(["train", str(corpus_dir), "-o", str(tmp_path / "p.npz"), "--no-regression", "--quiet", "--mode", "embedded"]) == 0
    assert main(["train", str(corpus_dir), "-o", str(tmp_path / "k.npz"), "--kmeans", "5", "--quiet"]) == 0
    from mrhmm import Model

    assert Model.load(tmp_path / "k.npz").settings["kmeans"] == 5


def test_opening_and_closing_stay_have_their_own_durations(model, paper_model, corpus_dir):
    """'stay' opens and closes every take; pooled, the opening one would take half the closing one's length. At the
    mean factors a linear duration regression gives the takes' mean durations; the default radial one need not, but
    still tells the opening 'stay' from the closing one."""
    corpus = Corpus.load(corpus_dir)
    first = np.mean([t.segments[0].length for t in corpus.takes])
    last = np.mean([t.segments[-1].length for t in corpus.takes])
    for m in (model, paper_model):
        assert m.dur_contexts == ("stay#0", "stay#1")
        gen = generate_catch(m)
        a, b = gen.segments[0].length, gen.segments[-1].length
        assert abs(a - first) < abs(a - last) and abs(b - last) < abs(b - first)
    assert abs(a - first) <= 1.5 and abs(b - last) <= 1.5  # the paper's model
    assert abs(gen.contact_frame - np.mean([t.segments[3].start for t in corpus.takes])) <= 2


def test_a_catch_model_without_hands_or_feet_says_which_constraints_it_cannot_apply(builtin_corpus_dir):
    """A model trained on some joints only (`--joints Hips`): generated with the catch's constraints dropped, now
    with a warning for each (they were dropped without a word)."""
    import warnings

    import mrhmm
    from mrhmm import Corpus, TrainConfig, train

    model = train(Corpus.load(builtin_corpus_dir), TrainConfig(iterations=2).paper(), joints=("Hips",))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mrhmm.generate(model)
    said = [str(w.message) for w in caught]
    assert any("no LeftHand or RightHand: the catch's contact and holding constraints are not applied" in s for s in said), said
    assert any("no LeftFoot or RightFoot: the planted-feet constraints are not applied" in s for s in said), said
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        mrhmm.generate(model, constraints=False)  # none asked for: nothing to say
    assert not [w for w in caught if "not applied" in str(w.message)]


def test_a_catch_point_far_from_the_models_own_hands_is_warned_of(builtin_model, monkeypatch):
    """The CMU example's three-take model put its hands 264 cm from the catch point on average, and the constraints
    pulled the body there in silence (5× the unconstrained jerk, the feet skating). The warning compares the
    unconstrained hands' distance with the body's height, and travels with the generation."""
    import mrhmm.catch.generate as catch_generate
    from mrhmm.catch.factors import catch_in_motion_units, contact_segment
    from mrhmm.catch.hands import hand_points
    from mrhmm.generation.generate import generate_detailed

    mean = dict(zip(builtin_model.factor_names, builtin_model.train_factors.mean(axis=0)))
    gen = generate_detailed(builtin_model, mean, frames=100)
    catch, _ = catch_in_motion_units(builtin_model.factor_names, np.array(list(gen.factors.values())), builtin_model.factor_units, 1.0)
    c = contact_segment(gen.segments).start
    own = hand_points(gen.motion)[c].mean(axis=0)
    assert catch_generate._far_pull(gen.motion, gen.segments, catch, 1.0) is None  # 9–13 cm off: nothing said
    y = gen.motion.positions()[[c, 0, gen.motion.n_frames - 1], :, 1]  # standing at the first and last frame
    height = np.max(y.max(axis=1) - y.min(axis=1))
    for d, said in ((0.32 * height, False), (0.34 * height, True)):  # a third of the height, either side
        far = catch_generate._far_pull(gen.motion, gen.segments, own + np.array([d, 0.0, 0.0]), 1.0)
        assert (far is not None) == said and (not said or f"{d:.0f} cm from the catch point" in far), far
    monkeypatch.setattr(catch_generate, "FAR_PULL", 0.01)  # so that an in-range ball is "far": the warning's path
    out = generate_catch(builtin_model, mean, frames=100)
    assert any("the model's own hands are" in w for w in out.warnings)
    assert not any("own hands" in w for w in generate_catch(builtin_model, mean, frames=100, constraints=False).warnings)


def test_generate_refuses_arguments_it_cannot_mean(builtin_model, tmp_path):
    """The third adversarial pass of 2026-12-24: a list or an array of factor values, a model's path, and
    allow_extrapolation='no' (a true string: it extrapolated) were AttributeErrors or taken as meant."""
    import mrhmm

    values = builtin_model.train_factors.mean(axis=0)
    for factors in (list(values), values):
        with pytest.raises(FactorError, match="factors must be a dict of names to values"):
            mrhmm.generate(builtin_model, factors)
    with pytest.raises(FactorError, match=r"generation needs a Model \(mrhmm.Model.load\(path\)\), got str 'm.npz'"):
        mrhmm.generate("m.npz")
    with pytest.raises(FactorError, match="`allow_extrapolation` must be True or False, got 'no'"):
        mrhmm.generate(builtin_model, allow_extrapolation="no")
    with pytest.raises(MrhmmError, match=r"train needs a Corpus \(mrhmm.Corpus.load\(folder\)\), got str 'c'"):
        mrhmm.train("c")
    with pytest.raises(MrhmmError, match="`config` must be a TrainConfig"):
        mrhmm.train(object.__new__(Corpus), {"basis": "linear"})
    for call, said in ((lambda: Corpus.load(5), "Corpus.load needs a folder's path, got int"),  # pathlib's TypeErrors
                       (lambda: mrhmm.Model.load(5), "Model.load needs a file's path, got int"),
                       (lambda: builtin_model.save(5), "Model.save needs a file's path, got int")):
        with pytest.raises(MrhmmError, match=said):
            call()


def test_a_sequence_without_the_contact_is_said(builtin_model):
    """`sequence="stay prep catch"` under the default constraints applied no contact and said nothing."""
    import mrhmm

    with pytest.warns(UserWarning, match="the sequence stay prep catch has no 'keep': the catch's contact and holding"):
        mrhmm.generate(builtin_model, sequence="stay prep catch")

"""Real motion capture in: CMU files to a corpus, factors from the hands, training and generation, alignment."""

from pathlib import Path

import numpy as np
import pytest
from _helpers import CMU, cmu, needs_shared

from mrhmm import Corpus, Model, read_bvh
from mrhmm.cli import main
from mrhmm.model.align import align_corpus
from mrhmm.model.train import TrainConfig, train
from mrhmm.sim import write_corpus

LABELS = Path(__file__).resolve().parents[1] / "data" / "cmu"


@pytest.fixture(scope="module")
def cmu_corpus(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmu") / "corpus"
    src = cmu("143_20")
    other = cmu("141_28")
    assert main(["corpus", "import", f"{src}:0-69", f"{src}:70-162", str(other), "--labels",
                 str(LABELS / "143_20_a.lab"), str(LABELS / "143_20_b.lab"), str(LABELS / "141_28.lab"),
                 "--joints", "moving", "--unit-cm", "5.6444", "-o", str(out)]) == 0
    assert main(["corpus", "factors", str(out), "--from-hands"]) == 0
    return out


def test_import_reduces_to_the_moving_joints(cmu_corpus):
    c = Corpus.load(cmu_corpus)
    assert [t.motion.n_frames for t in c.takes] == [70, 93, 89]
    assert c.skeleton.n_joints == 19 and c.skeleton.n_channels == 60
    assert {c.skeleton.rotation_order(j) for j in range(19)} == {"ZYX"}  # the file's own channel order, kept
    assert c.factor_names == ("catch_x", "catch_y", "catch_z", "vel_x", "vel_y", "vel_z")
    assert (cmu_corpus / "takes.csv.bak").exists() and c.meta["unit_cm"] == 5.6444
    # the imported piece is the original's frames, joints folded without moving anything
    orig = read_bvh(cmu("143_20"))
    idx = [orig.skeleton.index(n) for n in c.skeleton.names]
    np.testing.assert_allclose(c.takes[1].motion.positions(), orig.positions()[70:163, idx], atol=1e-4)


def test_factors_from_hands_are_the_hands_at_contact(cmu_corpus):
    c = Corpus.load(cmu_corpus)
    from mrhmm.catch.hands import hand_points

    t = c.takes[0]
    contact = next(s.start for s in t.segments if s.name == "keep")
    # declared in cm and m/s (#16), from the motion's CMU units of 5.6444 cm
    assert c.factor_units == ("cm", "cm", "cm", "m/s", "m/s", "m/s")
    mid = hand_points(t.motion).mean(axis=1)
    np.testing.assert_allclose(t.factors[:3], mid[contact] * 5.6444, atol=1e-3)
    vel = (mid[contact] - mid[contact - 3]) / (3 * t.motion.frame_time)
    np.testing.assert_allclose(t.factors[3:], vel * 5.6444 / 100, atol=1e-4)


@pytest.mark.parametrize("representation", ["euler", "rotvec"])
def test_cmu_corpus_trains_and_generates(cmu_corpus, tmp_path, representation, capsys):
    model_path = tmp_path / "m.npz"
    assert main(["train", str(cmu_corpus), "-o", str(model_path), "--representation", representation, "--quiet"]) == 0
    err = capsys.readouterr().err
    # the CMU root's Euler angles flip near gimbal lock: the Euler run says so and points to rotvec
    assert ("Hips" in err and "--representation rotvec" in err) == (representation == "euler")
    model = Model.load(model_path)
    assert model.representation.kind == representation and model.settings["unit_cm"] == 5.6444
    out = tmp_path / "g.bvh"
    assert main(["generate", str(model_path), "-o", str(out), "--frames", "80"]) == 0
    m = read_bvh(out)
    assert m.n_frames == 80 and {m.skeleton.rotation_order(j) for j in range(19)} == {"ZYX"}


def test_rotvec_keeps_the_cmu_body_upright(cmu_corpus):
    """Near the root's gimbal lock the Euler model can tip the body over; rotation vectors keep it standing."""
    c = Corpus.load(cmu_corpus)
    from mrhmm.generation.generate import generate

    m = generate(train(c, TrainConfig(representation="rotvec")), frames=80)
    p = m.positions()
    head, hips = p[:, m.skeleton.index("Head")], p[:, 0]
    assert np.all(head[:, 1] - hips[:, 1] > 0.6 * np.linalg.norm(head - hips, axis=1))


@needs_shared
def test_drop_first(tmp_path):
    src = CMU[0]
    assert main(["corpus", "import", str(src), "--drop-first", "-o", str(tmp_path / "c")]) == 0
    c = Corpus.load(tmp_path / "c")
    assert c.takes[0].motion.n_frames == read_bvh(src).n_frames - 1 and c.factor_names == ()


def test_align_relabels_the_simulated_corpus(tmp_path, capsys):
    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=8, seed=4))
    two = corpus.subset([0, 1])
    model = train(two, TrainConfig(regression=False))  # two hand-labelled takes are too few for the regression
    results = align_corpus(corpus, model, None, tmp_path / "aligned")
    errs = [r.boundary_error for r in results[2:]]
    assert np.mean(errs) < 4.5  # frames, on the six takes the model never saw (measured 3.5)
    assert len(list((tmp_path / "aligned").glob("*.lab"))) == 8
    assert main(["align", str(tmp_path / "c"), "--sequence", "stay prep catch keep throw follow stay",
                 "-o", str(tmp_path / "flat")]) == 0
    out = capsys.readouterr().out
    assert "mean boundary error" in out and "wrote 8 label files" in out


@needs_shared
def test_align_apply_labels_unlabelled_takes(tmp_path, capsys):
    src = CMU[0]
    assert main(["corpus", "import", str(src), f"{src}:0-59", "-o", str(tmp_path / "c")]) == 0
    assert main(["align", str(tmp_path / "c"), "--sequence", "stay prep catch keep throw follow stay", "--apply"]) == 0
    assert "labelled 2 unlabelled takes" in capsys.readouterr().out
    c = Corpus.load(tmp_path / "c")
    assert all(t.sequence == ("stay", "prep", "catch", "keep", "throw", "follow", "stay") for t in c.takes)
    assert (tmp_path / "c" / "takes.csv.bak").exists()
    original = (tmp_path / "c" / "takes.csv.bak").read_text()
    assert main(["align", str(tmp_path / "c"), "--sequence", "stay prep catch keep throw follow stay", "--apply"]) == 0
    assert "every take in" in capsys.readouterr().out  # nothing left to label: takes.csv kept, no new backup (it made one)
    assert not (tmp_path / "c" / "takes.csv.bak.1").exists()
    csv = tmp_path / "c" / "takes.csv"
    lines = csv.read_text().splitlines()
    lines[1] = ",".join(lines[1].split(",")[:2] + [""] + lines[1].split(",")[3:])  # one take unlabelled again
    csv.write_text("\n".join(lines) + "\n")
    assert main(["align", str(tmp_path / "c"), "--sequence", "stay prep catch keep throw follow stay", "--apply"]) == 0
    assert (tmp_path / "c" / "takes.csv.bak").read_text() == original  # an earlier backup is never overwritten
    assert (tmp_path / "c" / "takes.csv.bak.1").exists()


@needs_shared
def test_import_with_a_bad_label_file_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.lab"
    bad.write_text("0 999999999 stay\n")
    out = tmp_path / "c"
    assert main(["corpus", "import", str(CMU[0]), str(CMU[1]), "--labels", str(LABELS / "141_28.lab"), str(bad),
                 "-o", str(out)]) == 2
    assert "bad.lab" in capsys.readouterr().err
    assert not out.exists() or not any(out.iterdir())

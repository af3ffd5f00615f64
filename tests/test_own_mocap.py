"""A user's own capture through import and alignment: the cases an adversarial pass found with exporter-style files
(2026-12-24): position channels on every joint, a short first take, pieces under --drop-first, files that differ,
argparse's refusals, a path given as one string, and an alignment that went wrong near gimbal lock."""

from dataclasses import replace

import numpy as np
import pytest

from mrhmm import BvhError, Corpus, CorpusError, import_corpus, read_bvh
from mrhmm.cli import main
from mrhmm.io.bvh import format_bvh, read_bvh_header
from mrhmm.io.labels import Segment
from mrhmm.model.align import align_corpus, unusual_lengths
from mrhmm.model.train import TrainConfig, train
from mrhmm.sim import write_corpus


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    return write_corpus(tmp_path_factory.mktemp("own") / "c", n_takes=8, seed=4)


def chain_bvh(values: np.ndarray, child_channels: str = "Zrotation Xrotation Yrotation") -> str:
    """A root and one child (with the given channels) and an End Site; ``values`` (F, 6 + channels) frames."""
    n = len(child_channels.split())
    return "\n".join([
        "HIERARCHY", "ROOT R", "{", "OFFSET 0 0 0", "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation",
        "JOINT C", "{", "OFFSET 0 10 0", f"CHANNELS {n} {child_channels}", "End Site", "{", "OFFSET 0 10 0", "}", "}", "}",
        "MOTION", f"Frames: {len(values)}", "Frame Time: 0.0333333",
        *(" ".join(f"{v:.6f}" for v in row) for row in values), ""])


def forearm_in_xyz(m):
    """``m`` with LeftForeArm's channels declared X Y Z (the same numbers): another skeleton layout."""
    sk = m.skeleton
    j = sk.names.index("LeftForeArm")
    return replace(m, skeleton=replace(sk, channels=tuple(("Xrotation", "Yrotation", "Zrotation") if k == j else c
                                                          for k, c in enumerate(sk.channels))))


@pytest.mark.filterwarnings("ignore:.*position channels below the root")
def test_exporter_round_off_in_a_joints_position_channels_is_constant(tmp_path, capsys):
    """MotionBuilder writes every joint's translation: its last digit's round-off is not a motion (it was refused at
    1e-9); a real change is refused naming the frame, the joint, its channel and the amount."""
    rng = np.random.default_rng(0)
    F = 20
    vals = np.zeros((F, 12))
    vals[:, 3:6] = rng.uniform(-20, 20, (F, 3))
    vals[:, 6:9] = [0.0, 10.0, 0.0]  # the child's translation, its OFFSET's
    vals[:, 9:] = rng.uniform(-30, 30, (F, 3))
    jitter = vals.copy()
    jitter[:, 6:9] += rng.choice([-1e-6, 0.0, 1e-6], (F, 3))
    p = tmp_path / "mb.bvh"
    p.write_text(chain_bvh(jitter, "Xposition Yposition Zposition Zrotation Xrotation Yrotation"))
    m = read_bvh(p).normalized()
    np.testing.assert_allclose(m.skeleton.offsets[1], jitter[0, 6:9])
    plain = tmp_path / "plain.bvh"
    plain.write_text(chain_bvh(vals[:, [0, 1, 2, 3, 4, 5, 9, 10, 11]]))
    np.testing.assert_allclose(m.positions(), read_bvh(plain).positions(), atol=1e-5)
    moving = vals.copy()
    moving[13, 7] += 0.5
    p.write_text(chain_bvh(moving, "Xposition Yposition Zposition Zrotation Xrotation Yrotation"))
    with pytest.raises(BvhError, match=r"frame 13: joint 'C': its Yposition is 10.5, 0.5 from frame 0's 10"):
        read_bvh(p).normalized()
    for spec, drop in ((str(p), True), (f"{p}:10-19", False)):  # the file's own frame, under --drop-first and in a piece
        with pytest.raises(BvhError, match=r"frame 13: joint 'C': its Yposition is 10.5, 0.5 from frame 0's 10"):
            import_corpus([spec], tmp_path / "out", drop_first=drop)
    header_only = read_bvh_header(p).normalized()  # no values: the OFFSETs kept (it raised IndexError)
    assert not header_only.has_values and header_only.skeleton.channels[1] == ("Zrotation", "Xrotation", "Yrotation")
    inf = moving.copy()
    inf[5, 6] = np.inf
    with pytest.raises(BvhError, match="frame 5: joint 'C': its Xposition is inf, not a finite number"):
        replace(read_bvh(p), values=inf).normalized()
    assert main(["info", str(p)]) == 2  # described as far as it goes, then why mrhmm cannot take it, in one line
    out = capsys.readouterr()
    assert "BVH file" in out.out and "moving       (unknown" in out.out
    assert out.err.count("\n") == 1 and "frame 13: joint 'C'" in out.err


def test_drop_first_and_pieces_count_the_files_own_frames(synth, tmp_path):
    """``FILE:START-END`` names the file's frames with ``--drop-first`` too (it counted from after the drop, and said
    the file had one frame fewer than it has); frame 0 is dropped where a piece holds it."""
    src = synth / "take01.bvh"
    whole = read_bvh(src)
    n = whole.n_frames
    out = import_corpus([f"{src}:10-20", f"{src}:0-5", src], tmp_path / "a", drop_first=True)
    takes = Corpus.load(out).takes
    assert [t.name for t in takes] == ["take01_10", "take01_0", "take01"]
    assert [t.motion.n_frames for t in takes] == [11, 5, n - 1]
    for t, first in zip(takes, (10, 1, 1)):
        np.testing.assert_allclose(t.motion.positions(), whole.positions()[first : first + t.motion.n_frames], atol=1e-4)
    with pytest.raises(CorpusError, match=rf"frames 0-{n} asked for, but the file has {n} frames \(0-{n - 1}\)"):
        import_corpus([f"{src}:0-{n}"], tmp_path / "b", drop_first=True)
    with pytest.raises(CorpusError, match="drops frame 0, which is all of the piece 0-0"):
        import_corpus([f"{src}:0-0"], tmp_path / "c", drop_first=True)


def test_moving_joints_are_those_that_move_in_any_file(synth, tmp_path):
    """A one-frame take given first (a T-pose) moved nothing, so ``--joints moving`` kept only the root, hands and
    feet, and the next file failed to fold ('cannot remove a rotating joint above LeftHand')."""
    still = read_bvh(synth / "take02.bvh").slice(0, 1)
    (tmp_path / "tpose.bvh").write_text(format_bvh(still))
    both = Corpus.load(import_corpus([tmp_path / "tpose.bvh", synth / "take01.bvh"], tmp_path / "a", joints="moving"))
    alone = Corpus.load(import_corpus([synth / "take01.bvh"], tmp_path / "b", joints="moving"))
    assert both.skeleton.names == alone.skeleton.names and both.skeleton.n_joints > 5
    every = Corpus.load(import_corpus([tmp_path / "tpose.bvh", synth / "take01.bvh"], tmp_path / "c"))
    assert every.moving_joints() == list(alone.skeleton.names)  # train's and evaluate's --joints moving, likewise
    (tmp_path / "xyz.bvh").write_text(format_bvh(forearm_in_xyz(still)))
    with pytest.raises(CorpusError, match="take01.bvh: its skeleton .* before --joints moving.* differs from .*xyz.bvh's: "
                                          "joint 'LeftForeArm' has channels Zrotation Xrotation Yrotation"):
        import_corpus([tmp_path / "xyz.bvh", synth / "take01.bvh"], tmp_path / "d", joints="moving")


def test_one_path_is_one_file_and_layouts_say_what_differs(synth, tmp_path):
    """A str was iterated character by character (it opened './m'); files that differ name the first difference, and a
    second frame rate the flag that resamples."""
    assert len(Corpus.load(import_corpus(str(synth / "take01.bvh"), tmp_path / "a")).takes) == 1
    (tmp_path / "xyz.bvh").write_text(format_bvh(forearm_in_xyz(read_bvh(synth / "take02.bvh"))))
    with pytest.raises(CorpusError, match="differs from .*take01.bvh's: joint 'LeftForeArm' has channels Xrotation "
                                          "Yrotation Zrotation, not Zrotation Xrotation Yrotation"):
        import_corpus([synth / "take01.bvh", tmp_path / "xyz.bvh"], tmp_path / "b")
    text = (synth / "take02.bvh").read_text()
    assert "Frame Time: 0.0333333\n" in text
    (tmp_path / "fast.bvh").write_text(text.replace("Frame Time: 0.0333333\n", "Frame Time: 0.0166667\n"))
    with pytest.raises(CorpusError, match=r"a corpus has one frame rate \(`mrhmm corpus import --fps N`"):
        import_corpus([synth / "take01.bvh", tmp_path / "fast.bvh"], tmp_path / "c")


def test_argparse_refusals_are_one_line_and_choices_take_any_case(synth, tmp_path, capsys):
    """argparse printed 6–12 lines of usage before its one line; ``--up Z`` (the README writes "Z up") was refused."""
    with pytest.raises(SystemExit) as exc:
        main(["generate", "m.npz", "-o", "x.bvh", "--position", "1", "2"])
    err = capsys.readouterr().err
    assert exc.value.code == 2 and err.count("\n") == 1, err
    assert err.startswith("mrhmm generate: error: argument --position: expected 3 arguments (usage: mrhmm generate --help)")
    from mrhmm.motion.orient import UP_ROTATIONS, to_y_up

    m = read_bvh(synth / "take01.bvh")
    for up, inverse in (("Z", "-z"), ("-Z", "z")):  # the body exported with that axis up, then imported with it
        lying = to_y_up(m, inverse)  # turning Y up to -Z / Z: what a Z / -Z up exporter writes
        assert np.allclose(UP_ROTATIONS[inverse] @ UP_ROTATIONS[up.lower()], np.eye(3))
        (tmp_path / f"{up}.bvh").write_text(format_bvh(lying))
        assert main(["corpus", "import", str(tmp_path / f"{up}.bvh"), "-o", str(tmp_path / up), "--up", up]) == 0
        back = Corpus.load(tmp_path / up)
        assert back.meta["up"] == up.lower()
        np.testing.assert_allclose(back.takes[0].motion.positions(), m.positions(), atol=1e-3)
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["train", str(tmp_path / "Z"), "-o", str(tmp_path / "m.npz"), "--basis", "Bogus"])
    assert "invalid choice: 'Bogus'" in capsys.readouterr().err  # quoted as typed


def test_unusual_lengths_rule():
    segs = (Segment(0, 10, "a"), Segment(10, 13, "b"), Segment(13, 15, "c"), Segment(15, 60, "d"))
    expected = np.array([10.0, 12.0, 5.0, 14.0])
    # b: 3 < 12/3 and 9 frames off; c: 2 < 5/3? no (5/3 = 1.67); d: 45 > 3 × 14
    assert unusual_lengths(segs, expected) == (("b", 3, 12.0), ("d", 45, 14.0))
    assert unusual_lengths((Segment(0, 1, "a"),), np.array([3.5])) == ()  # under a third, but 2.5 frames off only


def test_align_names_the_takes_it_aligned_implausibly(synth, tmp_path, capsys):
    """The takes whose primitives come out a fraction of the length the model expects are named (a wrong boundary
    becomes a wrong catch factor): on this corpus exactly the three aligned 5–9 frames off their true labels, none of
    the others (at most 2.2 frames off); the command marks them in its listing."""
    corpus = Corpus.load(synth)
    model = train(corpus.subset([0, 1]), TrainConfig(regression=False))
    model.save(tmp_path / "first.npz")
    capsys.readouterr()
    assert main(["align", str(synth), "--model", str(tmp_path / "first.npz"), "-o", str(tmp_path / "al")]) == 0
    out = capsys.readouterr()
    listed = {line.split()[0] for line in out.out.splitlines() if "  check: " in line}
    assert "check: prep 3 frames, about 13 expected" in out.out
    assert out.err.count("\n") == 1 and "representation='rotvec' (--representation rotvec)" in out.err
    with pytest.warns(UserWarning, match=r"take take03: prep aligned to 3 frames, where the model expects about 13 \(and 2 "
                                         r"more takes likewise: take06, take07\)"):
        results = align_corpus(corpus, model, None, None)
    flagged = {r.take for r in results if r.unusual}
    assert flagged == listed == {r.take for r in results if r.boundary_error > 4} == {"take03", "take06", "take07"}


def test_info_says_what_import_would_warn_of_the_unit(tmp_path, capsys):
    """`info` promised import's warnings with their flags but left out the length unit's (a CMU file stands 23 cm tall)."""
    p = tmp_path / "small.bvh"
    p.write_text(chain_bvh(np.zeros((3, 9))))  # a body 20 units tall: 20 cm at import's default --unit-cm 1
    assert main(["info", str(p)]) == 0
    warned = [line for line in capsys.readouterr().out.splitlines() if line.startswith("warning")]
    assert any("stands 20 cm tall" in w and "--unit-cm ≈ 8.5" in w for w in warned), warned


def test_an_empty_name_cell_in_a_batch_is_the_rows_number(tmp_path):
    from mrhmm.generation.batch import read_factor_table

    t = tmp_path / "t.csv"
    t.write_text("name,catch_x\nfirst,1\n,2\n")
    assert [r.name for r in read_factor_table(t, ("catch_x",))] == ["first", "row0002"]

"""Bad input: a one-line error naming the file and the line or frame, exit status 2, and nothing overwritten."""

import string

import numpy as np
import pytest
from _helpers import make_corpus, random_bvh_text
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mrhmm import Corpus, MrhmmError, parse_bvh
from mrhmm.cli import main
from mrhmm.io.labels import parse_lab, to_segments
from mrhmm.sim import write_corpus

GOOD = random_bvh_text(np.random.default_rng(0), n_joints=3, n_frames=3)


def run(args, capsys):
    code = main(args)
    err = capsys.readouterr().err
    return code, err


def assert_one_line(code, err, *names):
    assert code == 2, err
    assert err.startswith("mrhmm: error: ") and err.count("\n") == 1, err
    for n in names:
        assert n in err, err


@pytest.mark.parametrize(
    "text, expect",
    [
        (GOOD.replace("OFFSET", "OFFSTE", 1), "line 4: expected 'OFFSET'"),  # malformed hierarchy
        (GOOD.rsplit("\n", 2)[0] + "\n", "truncated"),  # a frame missing
        (GOOD.replace("CHANNELS 3", "CHANNELS 4", 1), "not a channel name"),  # channel count vs hierarchy
        (GOOD.replace("Frames: 3", "Frames: 2"), "header says 2 frames"),  # more data than frames
        (GOOD.rstrip("\n") + " 7.0\n", "expected 12"),  # a line with one value too many
        (GOOD.split("MOTION")[0], "no MOTION section"),
        ("\x89PNG\r\n\x1a\nbinary\n", "PNG' at line 1, where a BVH begins HIERARCHY"),  # it said "no MOTION section (… truncated?)"
        ("take,bvh\ntake01,take01.bvh\n", "not a BVH file: it begins 'take,bvh' at line 1"),
        (GOOD.replace("Frame Time: 0.0333333", "Frame Time: 30"), "Frame Time is seconds per frame, at most 1; found '30' (a frame rate?"),
    ],
)
def test_malformed_bvh(tmp_path, capsys, text, expect):
    p = tmp_path / "bad.bvh"
    p.write_text(text)
    assert_one_line(*run(["info", str(p)], capsys), "bad.bvh", expect)


def test_a_joint_name_that_is_not_utf8_is_refused_not_changed(tmp_path, capsys):
    """A Latin-1 'Kopfé' was read as 'Kopf\ufffd' and written so into the corpus, without a word."""
    p = tmp_path / "latin.bvh"
    p.write_bytes(GOOD.replace("JOINT ", "JOINT Kopf\u00e9", 1).encode("latin-1"))
    assert_one_line(*run(["info", str(p)], capsys), "latin.bvh: line", "is not UTF-8 text (a Latin-1 file?)")


def test_nan_and_infinite_values(tmp_path, capsys):
    lines = GOOD.splitlines()
    vals = lines[-2].split()
    vals[4] = "nan"
    lines[-2] = " ".join(vals)
    p = tmp_path / "nan.bvh"
    p.write_text("\n".join(lines) + "\n")
    assert_one_line(*run(["info", str(p)], capsys), "nan.bvh", "frame 1, channel 4", "not finite")
    p.write_text(GOOD.replace(GOOD.splitlines()[-1].split()[0], "inf", 1))
    code, err = run(["info", str(p)], capsys)
    assert code == 2 and "not finite" in err


U = round(1e7 / 30)


@pytest.mark.parametrize(
    "lab, expect",
    [
        (f"0 {4 * U} a\n{4 * U} {99 * U} b\n", "past the motion's 12 frames"),  # out of range / not matching the BVH
        (f"0 {5 * U} a\n{4 * U} {12 * U} b\n", "overlaps"),
        (f"{4 * U} {12 * U} b\n0 {4 * U} a\n", "overlaps"),  # unsorted
        (f"0 {4 * U}\n", "expected 'start end name'"),
    ],
)
def test_bad_labels(tmp_path, rng, capsys, lab, expect):
    d = make_corpus(tmp_path / "c", rng)
    (d / "t1.lab").write_text(lab)
    assert_one_line(*run(["info", str(d)], capsys), "t1.lab", expect)


def test_a_wrong_frame_count_is_blamed_on_the_bvh_by_every_command(tmp_path, rng, capsys):
    """A BVH whose 'Frames:' is short of its data: `train` read only the header and blamed the labels ("ends at
    frame 12, past the motion's 10 frames"), `info` the BVH; both now name the BVH and what its header says."""
    d = make_corpus(tmp_path / "c", rng)
    bvh = d / "t1.bvh"
    bvh.write_text(bvh.read_text().replace("Frames: 12", "Frames: 10"))
    for args in (["info", str(d)], ["train", str(d), "-o", str(tmp_path / "m.npz"), "--quiet"]):
        assert_one_line(*run(args, capsys), "t1.bvh", "the header says 10 frames")
    assert not (tmp_path / "m.npz").exists()


def test_unknown_label_names(tmp_path, rng, capsys):
    d = make_corpus(tmp_path / "c", rng)
    (d / "corpus.toml").write_text('primitives = ["a", "b"]\n')
    assert_one_line(*run(["info", str(d)], capsys), "t0.lab", "unknown primitive 'c'")


@pytest.mark.parametrize(
    "old, new, expect",
    [
        ("take1,t1.bvh,t1.lab,1.5,-1", "take1,t1.bvh,t1.lab,,-1", "factor fx = '' is not a number"),  # missing
        ("take1,t1.bvh,t1.lab,1.5,-1", "take1,t1.bvh,t1.lab,fast,-1", "factor fx = 'fast' is not a number"),
        ("t2.bvh", "gone.bvh", "BVH file 'gone.bvh' not found"),
        ("take,bvh,labels,fx,fy", "take,bvh,labels,fx,fy,", "line 1: column 6 has no name (a comma at the end of the header?)"),
    ],
)
def test_bad_takes_csv(tmp_path, rng, capsys, old, new, expect):
    d = make_corpus(tmp_path / "c", rng)
    (d / "takes.csv").write_text((d / "takes.csv").read_text().replace(old, new))
    assert_one_line(*run(["info", str(d)], capsys), "takes.csv: line", expect)


@pytest.fixture(scope="module")
def small_corpus(tmp_path_factory):
    return write_corpus(tmp_path_factory.mktemp("c") / "corpus", n_takes=3, seed=7)


def test_too_few_takes_for_the_regression(small_corpus, tmp_path, capsys):
    model = tmp_path / "m.npz"
    assert main(["train", str(small_corpus), "-o", str(model), "--quiet", "--ridge", "0.1", "--iterations", "1"]) == 0
    old = model.read_bytes()  # the user's old model
    capsys.readouterr()
    code, err = run(["train", str(small_corpus), "-o", str(model), "--ridge", "0", "--quiet"], capsys)
    assert_one_line(code, err, "singular", "--ridge", "--no-regression")
    assert model.read_bytes() == old  # nothing overwritten


def test_a_state_that_receives_no_frames(small_corpus, tmp_path, capsys):
    toml = small_corpus / "corpus.toml"
    old = toml.read_text()
    try:
        toml.write_text('primitives = ["stay", "prep", "catch", "keep", "throw", "follow", "dance"]\n' + old)
        code, err = run(["train", str(small_corpus), "-o", str(tmp_path / "m.npz"), "--quiet"], capsys)
        assert_one_line(code, err, "state 1 of 'dance' receives no frames")
        assert not (tmp_path / "m.npz").exists()
    finally:
        toml.write_text(old)


def test_bad_model_files_and_far_factors(small_corpus, tmp_path, capsys):
    good = tmp_path / "m.npz"
    assert main(["train", str(small_corpus), "-o", str(good), "--quiet", "--ridge", "0.1"]) == 0
    capsys.readouterr()
    data = good.read_bytes()
    (tmp_path / "trunc.npz").write_bytes(data[:100])
    (tmp_path / "junk.npz").write_bytes(bytes(range(256)) * 10)
    for bad in ("trunc.npz", "junk.npz"):
        assert_one_line(*run(["generate", str(tmp_path / bad), "-o", str(tmp_path / "g.bvh")], capsys), bad, "truncated or corrupted")
    out = tmp_path / "g.bvh"
    out.write_text("HIERARCHY keep me")
    assert_one_line(*run(["generate", str(good), "-o", str(out), "--position", "1000", "100", "40"], capsys),
                    "catch_x = 1000", "--allow-extrapolation")
    assert out.read_text() == "HIERARCHY keep me"


# ---------------------------------------------------------------- property-based fuzzing of the readers

printable = st.text(alphabet=string.printable, max_size=400)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.one_of(printable, st.builds(lambda cut, junk: GOOD[:cut] + junk, st.integers(0, len(GOOD)), printable)))
def test_fuzz_bvh_reader(text):
    try:
        m = parse_bvh(text, "fuzz.bvh")
    except MrhmmError as exc:
        assert "fuzz.bvh" in str(exc)
    else:
        assert np.all(np.isfinite(m.values))


@settings(max_examples=150, deadline=None)
@given(printable)
def test_fuzz_label_reader(text):
    try:
        to_segments(parse_lab(text, "fuzz.lab"), 1 / 30, 50, "fuzz.lab")
    except MrhmmError as exc:
        assert "fuzz.lab" in str(exc)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(text=printable)
def test_fuzz_takes_csv(tmp_path_factory, text):
    d = make_corpus(tmp_path_factory.mktemp("fz") / "c", np.random.default_rng(0), n_takes=2)
    (d / "takes.csv").write_text("take,bvh,labels,fx\n" + text)
    try:
        Corpus.load(d)
    except MrhmmError:
        pass

"""Adversarial cases behind issue #13, one group per defect class of shared/reviews/adversarial-2026-12-15.md.

Every CLI case asserts the exit status, a one-line message (no traceback) and that every file that
existed before is byte-identical afterwards. The kill -9 cases kill ``corpus import``, ``align --apply``
and ``generate`` at every commit step (MRHMM_TEST_KILL_AT, see mrhmm._atomic) and check that what mrhmm
then sees is the old state or the new one.
"""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from _helpers import cmu, random_bvh_text
from starlette.testclient import TestClient

from mrhmm import Corpus, Model, MrhmmError, parse_bvh
from mrhmm.cli import main
from mrhmm.sim import write_corpus
from mrhmm.viz.server import create_app

MRHMM = [sys.executable, "-m", "mrhmm.cli"]


# --------------------------------------------------------------------------------------------- helpers


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (relative path -> bytes)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file() and not p.is_symlink()}


def _main_in(root: Path, args: list[str], capsys):
    """The CLI run in folder ``root``: its exit status and captured output."""
    cwd = os.getcwd()
    os.chdir(root)
    try:
        rc = main([str(a) for a in args])
    finally:
        os.chdir(cwd)
    return rc, capsys.readouterr()


def refused(root: Path, args: list[str], capsys, *expect: str, code: int = 2) -> str:
    """Run the CLI in ``root``; assert exit ``code``, one line naming ``expect``, and nothing there changed."""
    before = snapshot(root)
    rc, out = _main_in(root, args, capsys)
    err = out.err
    assert rc == code, err
    assert err.startswith("mrhmm: error: ") and err.count("\n") == 1, err
    assert "Traceback" not in err
    for e in expect:
        assert e in err, err
    after = snapshot(root)
    assert {k: v for k, v in after.items() if k in before} == before, "a pre-existing file changed"
    return err


def ok(root: Path, args: list[str], capsys) -> str:
    rc, out = _main_in(root, args, capsys)
    assert rc == 0, out.err
    return out.out


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """A synthetic corpus and a model trained on it (read-only: copied by ``work``)."""
    root = tmp_path_factory.mktemp("adv")
    write_corpus(root / "c", n_takes=8, seed=3)
    # the paper's model (6 primitives × 3 states, ξ = [1, v]): the shapes below are written for it
    assert main(["train", str(root / "c"), "-o", str(root / "m.npz"), "--quiet", "--iterations", "3",
                 "--basis", "linear", "--states", "3"]) == 0
    assert main(["generate", str(root / "m.npz"), "-o", str(root / "g.bvh")]) == 0
    return root


@pytest.fixture
def work(base, tmp_path, capsys):
    for name in ("c",):
        shutil.copytree(base / name, tmp_path / name)
    for name in ("m.npz", "g.bvh", "g.lab", "g.json"):
        shutil.copy2(base / name, tmp_path / name)
    capsys.readouterr()
    return tmp_path


def edit_model(src: Path, dst: Path, meta: dict | None = None, arrays: dict | None = None, extra: dict | None = None) -> Path:
    """A copy of a model file with metadata keys and arrays replaced (or extra members added)."""
    with np.load(src) as z:
        data = {k: z[k] for k in z.files}
    m = json.loads(str(data["meta"]))
    m.update(meta or {})
    data["meta"] = np.array(json.dumps(m))
    data.update(arrays or {})
    data.update(extra or {})
    np.savez_compressed(dst, **data)
    return dst


# --------------------------------------------------------------------------------------------- D1, D2: outputs never replace inputs


def test_import_into_the_source_folder_keeps_the_source(work, capsys):
    src = work / "cap"
    src.mkdir()
    shutil.copy(cmu("141_28"), src / cmu("141_28").name)
    refused(work, ["corpus", "import", src / cmu("141_28").name, "--joints", "moving", "-o", src], capsys, cmu("141_28").name, "input", "--force")
    assert not (src / "takes.csv").exists()


def test_import_into_the_source_folder_with_force_keeps_a_backup(work, capsys):
    src = work / "cap"
    src.mkdir()
    shutil.copy(cmu("141_28"), src / cmu("141_28").name)
    original = (src / cmu("141_28").name).read_bytes()
    ok(work, ["corpus", "import", src / cmu("141_28").name, "--joints", "moving", "-o", src, "--force"], capsys)
    assert (src / (cmu("141_28").name + ".bak")).read_bytes() == original
    assert Corpus.load(src).takes[0].motion.skeleton.n_joints < 30


@pytest.mark.parametrize("args, expect", [
    (["generate", "m.npz", "-o", "c/take01.bvh"], "belongs to the corpus"),
    (["train", "c", "-o", "c/takes.csv", "--quiet"], "input"),
    (["train", "c", "-o", "c/corpus.toml", "--quiet"], "input"),
    (["align", "c", "--model", "m.npz", "-o", "c"], "take01.lab"),
    (["generate", "m.npz", "-o", "m.npz"], "ending in .bvh"),
    (["train", "c", "-o", "g.bvh", "--quiet"], "holds a BVH file, not a model"),
    (["generate", "m.npz", "-o", "c/aligned/../take02.bvh"], "belongs to the corpus"),
    (["render", "g.bvh", "-o", "g.bvh"], "g.bvh: is an input"),
    (["train", "c", "-o", "c", "--quiet"], "is a folder"),
    (["evaluate", "c", "-o", "g.json", "--balls", "1"], "is a file, not a folder"),
])
def test_outputs_never_replace_inputs_or_corpus_files(work, capsys, args, expect):
    refused(work, args, capsys, expect)


def test_generate_over_its_own_model_named_bvh(work, capsys):
    shutil.copy(work / "m.npz", work / "model.bvh")
    refused(work, ["generate", "model.bvh", "-o", "model.bvh"], capsys, "model.bvh", "input")


def test_a_bvh_is_not_replaced_by_a_text_file_nor_a_model_by_a_bvh(work, capsys):
    shutil.copy(work / "m.npz", work / "x.bvh")
    refused(work, ["generate", "m.npz", "-o", "x.bvh"], capsys, "holds a model file, not a BVH")
    (work / "notes.png").write_text("my notes")
    refused(work, ["render", "g.bvh", "-o", "notes.png"], capsys, "holds a text file")


def test_a_json_of_yours_beside_a_generated_bvh_is_kept(work, capsys):
    (work / "package.json").write_text('{"name": "my-package"}')
    refused(work, ["generate", "m.npz", "-o", "package.bvh"], capsys, "package.json", "JSON that mrhmm did not write")
    assert not (work / "package.bvh").exists()


def test_a_corpus_toml_of_yours_is_kept(work, capsys):
    """corpus import into a folder holding your corpus.toml (and no takes.csv) replaced it without a backup."""
    (work / "mine").mkdir()
    (work / "mine/corpus.toml").write_text('my = "notes"\n')
    refused(work, ["corpus", "import", "c/take01.bvh", "-o", "mine"], capsys, "corpus.toml", "TOML that mrhmm did not write")
    ok(work, ["corpus", "import", "c/take01.bvh", "-o", "mine", "--force"], capsys)
    assert (work / "mine/corpus.toml.bak").read_text() == 'my = "notes"\n'


def test_synth_over_an_imported_corpus_keeps_its_settings(work, capsys):
    imp = work / "imp"
    ok(work, ["corpus", "import", cmu("141_28"), "--joints", "moving", "--unit-cm", "5.6444", "-o", imp], capsys)
    refused(work, ["synth", imp, "--takes", "2"], capsys, "belongs to the corpus")
    assert Corpus.load(imp).meta["unit_cm"] == pytest.approx(5.6444)


def test_earlier_outputs_of_the_same_kind_are_replaced_as_before(work, capsys):
    ok(work, ["generate", "m.npz", "-o", "g.bvh", "--frames", "80"], capsys)
    assert "Frames: 80" in (work / "g.bvh").read_text() and not (work / "g.bvh.bak").exists()
    ok(work, ["train", "c", "-o", "m.npz", "--quiet", "--iterations", "1", "--no-baseline"], capsys)
    ok(work, ["synth", "c", "--takes", "2", "--seed", "1"], capsys)  # a corpus synth wrote: replaced
    assert len(Corpus.load(work / "c").takes) == 2


def test_a_capture_of_yours_replaced_by_a_generation_keeps_a_backup(work, capsys):
    capture = (work / "c/take02.bvh").read_bytes()
    (work / "walk.bvh").write_bytes(capture)  # a BVH mrhmm did not generate: no generation walk.json beside it
    (work / "walk.lab").write_text("hand labels\n")
    ok(work, ["generate", "m.npz", "-o", "walk.bvh"], capsys)
    assert (work / "walk.bvh.bak").read_bytes() == capture and (work / "walk.lab.bak").read_text() == "hand labels\n"
    ok(work, ["generate", "m.npz", "-o", "walk.bvh", "--frames", "90"], capsys)  # now an earlier output: no new backup
    assert not (work / "walk.bvh.bak.1").exists() and (work / "walk.bvh.bak").read_bytes() == capture


def test_force_replaces_a_corpus_take_and_keeps_backups(work, capsys):
    old = snapshot(work / "c")
    ok(work, ["generate", "m.npz", "-o", "c/take01.bvh", "--force"], capsys)
    assert (work / "c/take01.bvh.bak").read_bytes() == old["take01.bvh"]
    assert (work / "c/take01.lab.bak").read_bytes() == old["take01.lab"]


def test_outputs_that_are_not_regular_files_or_link_into_a_corpus(work, capsys):
    os.mkfifo(work / "pipe.npz")
    refused(work, ["train", "c", "-o", "pipe.npz", "--quiet"], capsys, "pipe.npz", "not a regular file")
    (work / "link.bvh").symlink_to(work / "c/take03.bvh")
    refused(work, ["generate", "m.npz", "-o", "link.bvh"], capsys, "link.bvh", "belongs to the corpus")
    (work / "cl").symlink_to(work / "c")
    refused(work, ["generate", "m.npz", "-o", "cl/take04.bvh"], capsys, "belongs to the corpus")


def test_backups_are_never_overwritten(work, capsys):
    first = (work / "c/takes.csv").read_bytes()
    ok(work, ["corpus", "factors", "c", "--from-hands"], capsys)
    second = (work / "c/takes.csv").read_bytes()
    ok(work, ["corpus", "factors", "c", "--from-hands", "--window", "2"], capsys)
    assert (work / "c/takes.csv.bak").read_bytes() == first and (work / "c/takes.csv.bak.1").read_bytes() == second


def test_a_planted_journal_moves_nothing_out_of_its_folder(work, capsys):
    """A corpus from elsewhere carrying a journal that names files outside it: the next look ignores them."""
    victim = work / "victim.txt"
    victim.write_text("mine")
    evil = work / "c" / ".evil.mrhmm-1-deadbeef.tmp"
    evil.write_text("theirs")
    (work / "c" / ".mrhmm-commit-999999-deadbeef.json").write_text(json.dumps([[str(evil), str(victim)]]))
    ok(work, ["info", "c"], capsys)
    assert victim.read_text() == "mine"


# --------------------------------------------------------------------------------------------- D3: corpus paths confined


def _rewrite(corpus: Path, take: str, column: int, value: str) -> None:
    lines = (corpus / "takes.csv").read_text().splitlines()
    for k, line in enumerate(lines):
        cells = line.split(",")
        if cells[0] == take:
            cells[column] = value
            lines[k] = ",".join(cells)
    (corpus / "takes.csv").write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("column, value, expect", [
    (0, "../../VICTIM", "not a plain name"),
    (0, "/abs/VICTIM", "not a plain name"),
    (0, ".hidden", "not a plain name"),
    (1, "../../../../../../etc/passwd", "outside the corpus"),
    (2, "../../../../../../etc/passwd", "outside the corpus"),
    (2, "/etc/passwd", "outside the corpus"),
])
def test_take_names_and_file_columns_stay_inside_the_corpus(work, capsys, column, value, expect):
    _rewrite(work / "c", "take01", column, value)
    (work / "VICTIM.lab").write_text("victim labels\n")
    for args in (["info", "c"], ["align", "c", "--model", "m.npz", "--apply"], ["train", "c", "-o", "t.npz", "--quiet"]):
        err = refused(work, args, capsys, "takes.csv: line", expect)
        assert "root:" not in err
    assert (work / "VICTIM.lab").read_text() == "victim labels\n"


def test_a_symlink_out_of_the_corpus_is_refused_unless_allowed(work, capsys):
    outside = work / "elsewhere"
    outside.mkdir()
    shutil.move(work / "c/take02.bvh", outside / "take02.bvh")
    (work / "c/take02.bvh").symlink_to(outside / "take02.bvh")
    refused(work, ["info", "c"], capsys, "outside the corpus", "allow_outside = true at the top of corpus.toml, before any [table]")
    with open(work / "c/corpus.toml", "a") as fh:
        fh.write("\nallow_outside = true\n")
    # corpus.toml's tables come last; a key after them belongs to the last table (it was then read as a unit, or not at
    # all, with the same advice given again), so it must go first
    code, out = _main_in(work, ["info", "c"], capsys)  # still refused, for the link, with the reason said first
    assert code == 2 and "allow_outside is inside the [mean_style] table" in out.err and "outside the corpus" in out.err, out.err
    text = (work / "c/corpus.toml").read_text().replace("\nallow_outside = true\n", "")
    (work / "c/corpus.toml").write_text("allow_outside = true\n" + text)
    assert "takes        8," in ok(work, ["info", "c"], capsys)


@pytest.mark.parametrize("name", ["take02.lab", "take03.bvh"])
def test_a_symlink_loop_in_a_corpus_is_one_line(work, capsys, name):
    """A take's file that is a link to itself: the line of takes.csv and the file (it was an internal error, Python's
    RuntimeError from resolving the loop)."""
    (work / "c" / name).unlink()
    (work / "c" / name).symlink_to(name)
    line = {"take02.lab": 3, "take03.bvh": 4}[name]
    refused(work, ["info", "c"], capsys, f"takes.csv: line {line}: ", f"'{name}' cannot be followed: a symlink loop")


# --------------------------------------------------------------------------------------------- D5, D6: nothing exits 0 with output mrhmm refuses


@pytest.mark.parametrize("window", ["0", "-1", "100000"])
def test_factor_window_is_bounded(work, capsys, window):
    refused(work, ["corpus", "factors", "c", "--from-hands", f"--window={window}"], capsys, "--window")


def test_corpus_factors_keeps_the_file_mode_and_a_backup(work, capsys):
    os.chmod(work / "c/takes.csv", 0o664)
    old = (work / "c/takes.csv").read_bytes()
    ok(work, ["corpus", "factors", "c", "--from-hands"], capsys)
    assert (work / "c/takes.csv").stat().st_mode & 0o777 == 0o664
    assert (work / "c/takes.csv.bak").read_bytes() == old


def test_new_outputs_follow_the_umask(work, capsys):
    old = os.umask(0o002)
    try:
        ok(work, ["generate", "m.npz", "-o", "new.bvh"], capsys)
    finally:
        os.umask(old)
    for suffix in (".bvh", ".lab", ".json"):
        assert (work / f"new{suffix}").stat().st_mode & 0o777 == 0o664


@pytest.mark.parametrize("args, expect", [
    (["--factor", "catch_x=1e308", "--allow-extrapolation"], "frames implied"),
    (["--position", "1e30", "0", "0", "--allow-extrapolation"], "frames implied"),
    (["--velocity", "1e30", "0", "0", "--allow-extrapolation"], "frames implied"),
    (["--frames", "1000000000"], "frames asked for"),
    (["--frames", "0"], "--frames must be positive"),
    (["--factor", "catch_x=1e308", "--allow-extrapolation", "--frames", "100"], "finite"),
    (["--factor", "catch_x=nan"], "not finite"),
    (["--position", "nan", "120", "45"], "--position nan 120 45: nan is not a finite number"),
    (["--position", "10", "120", "45", "--factor", "catch_x=20"], "--position and --factor catch_x=… both give catch_x"),
    (["--sequence", " ".join(["stay"] * 60000)], "primitives"),
])
def test_generation_is_bounded_and_finite(work, capsys, args, expect):
    refused(work, ["generate", "m.npz", "-o", "out.bvh", *args], capsys, expect)
    assert not (work / "out.bvh").exists()


@pytest.mark.parametrize("meta, arrays, expect", [
    ({"representation": "quaternion"}, None, "representation"),
    ({"sequences": {}}, None, "no training sequences"),
    ({"frame_time": 0}, None, "frame time"),
    ({"format_version": "1"}, None, "not a whole number"),
    ({"format_version": 0}, None, "never written"),
    ({"format_version": -7}, None, "never written"),
    ({"format_version": 99}, None, "newer"),
    ({"factor_names": ["a"]}, None, "factor"),
    ({"settings": {"unit_cm": 0}}, None, "unit_cm"),
    ({"primitives": ["stay"]}, None, "shape"),
    (None, {"train_factors": np.zeros((0, 6))}, "train_factors"),
    (None, {"dur_H": np.ones((5, 7))}, "dur_H"),
    (None, {"dur_H": np.full((18, 7), 1e12)}, "durations"),
    (None, {"dur_H": np.full((18, 7), np.nan)}, "non-finite"),
    (None, {"stay": np.full(18, np.nan)}, "non-finite"),
    (None, {"var": np.zeros((18, 180))}, "positive"),
])
def test_models_are_validated_whole_at_load(work, capsys, meta, arrays, expect):
    bad = edit_model(work / "m.npz", work / "bad.npz", meta, arrays)
    for args in (["info", bad], ["generate", bad, "-o", "x.bvh"], ["view", bad, "--port", "18777"]):
        refused(work, args, capsys, "bad.npz", expect)


def test_a_huge_unknown_member_is_never_read(work, capsys):
    """A member that is not a valid array at all: a model load that read it would fail."""
    bomb = work / "bomb.npz"
    shutil.copy(work / "m.npz", bomb)
    with zipfile.ZipFile(bomb, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("junk.npy", b"\x93NUMPY garbage" + bytes(1 << 20))
    assert "multiple-regression" in ok(work, ["info", bomb], capsys)
    big = work / "big.npz"  # a known member whose header claims 8 TB: refused before it is read
    shutil.copy(work / "m.npz", big)
    header = io.BytesIO()
    np.lib.format.write_array_header_1_0(header, {"descr": "<f8", "fortran_order": False, "shape": (10**6, 10**6)})
    with zipfile.ZipFile(work / "m.npz") as src, zipfile.ZipFile(big, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, header.getvalue() if item.filename == "var.npy" else src.read(item.filename))
    refused(work, ["info", big], capsys, "big.npz", "var")


@pytest.mark.parametrize("toml, expect", [
    ('unit_cm = "abc"\n', "unit_cm"),
    ("unit_cm = 0\n", "unit_cm"),
    ("unit_cm = nan\n", "unit_cm"),
    ("unit_cm = -5\n", "unit_cm"),
    ('allow_outside = "yes"\n', "allow_outside"),
])
def test_corpus_settings_are_checked(work, capsys, toml, expect):
    (work / "c/corpus.toml").write_text(toml)
    refused(work, ["train", "c", "-o", "t.npz", "--quiet"], capsys, "corpus.toml", expect)


@pytest.mark.parametrize("unit", ["0", "nan", "-5", "inf"])
def test_import_unit_is_bounded(work, capsys, unit):
    refused(work, ["corpus", "import", "c/take01.bvh", "-o", "imp", f"--unit-cm={unit}"], capsys, "--unit-cm")
    assert not (work / "imp").exists()


@pytest.mark.parametrize("tail", ["5-", "-5", "1-2-3"])
def test_a_piece_that_is_not_start_end_is_one_line(work, capsys, tail):
    """`take.bvh:5-` was an internal error (int('')); a file whose name looks like one is still a file."""
    refused(work, ["corpus", "import", f"c/take01.bvh:{tail}", "-o", "imp"], capsys, f"c/take01.bvh:{tail}: a piece is FILE:START-END")
    assert not (work / "imp").exists()
    shutil.copy(work / "c/take01.bvh", work / f"odd:{tail}")
    ok(work, ["corpus", "import", f"odd:{tail}", "-o", "imp"], capsys)


def test_a_byte_order_mark_is_no_text(work, capsys):
    """A BVH or label file saved with a UTF-8 BOM (Notepad) was refused: "expected 'HIERARCHY', found '\\ufeffHIERARCHY'"."""
    bom = "\ufeff"
    (work / "b.bvh").write_text(bom + (work / "c/take01.bvh").read_text(), encoding="utf-8")
    (work / "b.lab").write_text(bom + (work / "c/take01.lab").read_text(), encoding="utf-8")
    ok(work, ["info", "b.bvh"], capsys)
    ok(work, ["corpus", "import", "b.bvh", "--labels", "b.lab", "-o", "imp"], capsys)
    assert Corpus.load(work / "imp").takes[0].segments == Corpus.load(work / "c").takes[0].segments


def test_a_huge_factor_in_takes_csv(work, capsys):
    _rewrite(work / "c", "take01", 3, "1e308")
    refused(work, ["train", "c", "-o", "t.npz", "--quiet"], capsys, "takes.csv: line 2", "1e308")


# --------------------------------------------------------------------------------------------- D8, D9: sizes bounded, no tracebacks


@pytest.mark.parametrize("args, expect", [
    (["synth", "s", "--takes", "2", "--fps", "0"], "--fps"),
    (["synth", "s", "--takes", "2", "--fps", "1"], "--fps"),
    (["synth", "s", "--takes", "2", "--fps", "nan"], "--fps"),
    (["synth", "s", "--takes", "2", "--fps=-30"], "--fps"),
    (["synth", "s", "--takes", "2", "--fps", "100000"], "--fps"),
    (["synth", "s", "--takes", "1", "--seed=-1"], "--seed"),
    (["render", "g.bvh", "-o", "r.png", "--sheet", "100000", "--size", "16x16"], "--sheet"),
    (["render", "g.bvh", "-o", "r.png", "--sheet", "1000", "--size", "640x480"], "--sheet"),
    (["render", "g.bvh", "-o", "r.png", "--sheet", "0"], "--sheet"),
    (["render", "g.bvh", "-o", "r.png", "--sheet=-3"], "--sheet"),
    (["render", "g.bvh", "-o", "r.mp4", "--sheet", "4"], "--sheet"),
    (["render", "g.bvh", "-o", "r.png", "--camera", "nan,nan,nan,nan"], "--camera"),
    (["render", "g.bvh", "-o", "r.png", "--camera", "inf,0,auto,40"], "--camera"),
    (["render", "g.bvh", "-o", "r.png", "--camera", "0,0,auto,0"], "field of view"),
    (["render", "g.bvh", "-o", "r.png", "--camera", "0,0,auto,180"], "field of view"),
    (["render", "g.bvh", "-o", "r.png", "--camera", "0,0,0,40"], "distance"),
    (["render", "g.bvh", "-o", "r.png", "--camera", "0,0,-500,40"], "distance"),
    (["render", "g.bvh", "-o", "r.png", "--camera", "0,100,auto,40"], "elevation"),
    (["render", "g.bvh", "-o", "r.png", "--camera", "0,0,auto"], "--camera"),
    (["view", "m.npz", "--port", "70000"], "--port"),
    (["view", "m.npz", "--port=-1"], "--port"),
    (["train", "c", "-o", "t.npz", "--quiet", "--ridge", "nan"], "--ridge"),
    (["train", "c", "-o", "t.npz", "--quiet", "--ridge", "inf"], "--ridge"),
    (["train", "c", "-o", "t.npz", "--quiet", "--tol", "nan"], "--tol"),
    (["train", "c", "-o", "t.npz", "--quiet", "--states", "0"], "--states"),
])
def test_values_are_bounded_before_work(work, capsys, args, expect):
    refused(work, args, capsys, expect)


_DUMMY_ROOT = """HIERARCHY
ROOT __0
{
OFFSET 0 0 0
CHANNELS 0
JOINT Hips
{
OFFSET 0 1 0
CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
End Site
{
OFFSET 0 1 0
}
}
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 1 0 0 0 0
0 1.2 0 0 0 0
"""


def _deep_bvh(depth: int) -> str:
    lines = ["HIERARCHY", "ROOT J0", "{", "OFFSET 0 0 0", "CHANNELS 3 Xposition Yposition Zposition"]
    for k in range(1, depth):
        lines += [f"JOINT J{k}", "{", "OFFSET 0 1 0", "CHANNELS 0"]
    lines += ["}"] * depth
    return "\n".join(lines + ["MOTION", "Frames: 1", "Frame Time: 0.0333333", "0 0 0", ""])


@pytest.mark.parametrize("text, expect", [
    (_deep_bvh(3000), "nested more than"),
    (_deep_bvh(5).replace("Frames: 1", "Frames: ²"), "whole number of frames"),
    (_deep_bvh(5).replace("CHANNELS 0", "CHANNELS ³", 1), "channel count"),
    (_deep_bvh(3).replace("JOINT J2", "JOINT J1"), "joint name 'J1' is used already"),
    # Blender writes a bone "Left Hand" as it is named: "expected '{', found 'Hand'" did not say why
    (_deep_bvh(3).replace("JOINT J2", "JOINT Left Hand"), "line 10: joint name 'Left Hand' has a space"),
    (_deep_bvh(3).replace("JOINT J2", "JOINT Left  Hand  {"),
     "'Left Hand' has a space; a BVH name is one word (rename the bone, e.g. to 'Left_Hand'"),
    # a line broken otherwise is not taken for a name with a space
    (_deep_bvh(3).replace("JOINT J2\n{\nOFFSET 0 1 0", "JOINT J2 OFFSET 0 1 0"), "line 10: expected '{', found 'OFFSET'"),
    (_deep_bvh(3).replace("JOINT J2", "JOINT J2 }"), "line 10: expected '{', found '}'"),
    (_deep_bvh(3).replace("JOINT J2", "JOINT J2 # the chest"), "line 10: expected '{', found '#'"),
    # Blender's export of an armature with two root bones: a ROOT "__0" without channels above them
    (_DUMMY_ROOT, ("frame 1: joint 'Hips': its Yposition is 1.2, 0.2 from frame 0's 1: mrhmm's layout keeps translations on "
                   "the root only (a joint's position channels must stay constant, to 1.2e-05); the root '__0' has no "
                   "channels (Blender adds such a root above an armature's root bones): make one bone the armature's only "
                   "root and export again")),
])
def test_bvh_files_that_once_raised(work, capsys, text, expect):
    (work / "bad.bvh").write_text(text)
    refused(work, ["info", "bad.bvh"], capsys, "bad.bvh", expect)


def test_a_huge_bvh_value_is_named_when_training(work, capsys):
    lines = (work / "c/take02.bvh").read_text().split("\n")
    k = next(i for i, line in enumerate(lines) if line.startswith("Frame Time")) + 5
    lines[k] = " ".join(["1e308"] + lines[k].split()[1:])
    (work / "c/take02.bvh").write_text("\n".join(lines))
    refused(work, ["train", "c", "-o", "t.npz", "--quiet"], capsys, "take02.bvh: frame 4", "too large to train on")


def test_a_primitive_labelled_once_is_warned_of(work, capsys):
    lab = work / "c/take03.lab"
    lab.write_text(lab.read_text().replace(" catch\n", " cathc\n"))
    rc, out = _main_in(work, ["train", "c", "-o", "t.npz", "--quiet", "--iterations", "1"], capsys)
    assert rc == 0 and out.err.count("'cathc' is labelled in take 'take03' only") == 1, out.err


def test_label_times_are_bounded(work, capsys):
    (work / "c/take01.lab").write_text("9" * 400 + " " + "9" * 401 + " stay\n")
    refused(work, ["train", "c", "-o", "t.npz", "--quiet"], capsys, "take01.lab: line 1", "17 digits")


@pytest.mark.parametrize("ball, expect", [
    ({"ball": {"positions": "oops"}}, "list"),
    ({"ball": {"positions": [[1, 2]]}}, "[x, y, z]"),
    ({"ball": {"positions": [[1, 2, "x"]]}}, "[x, y, z]"),
    (f'{{"positions": [[1{"0" * 400}, 0, 0]]}}', "ball position 0 must be [x, y, z]"),  # float() overflowed: internal error
    ([1, 2, 3], "no ball in it"),  # a file asked for that holds no ball was ignored without a word
    ({}, "no ball in it"),
    ({"ball": None}, "no ball in it"),
])
def test_render_ball_files_are_checked(work, capsys, ball, expect):
    (work / "ball.json").write_text(ball if isinstance(ball, str) else json.dumps(ball))
    refused(work, ["render", "g.bvh", "-o", "r.png", "--ball", "ball.json"], capsys, "ball.json", expect)


def test_a_ball_radius_of_400_digits_is_one_line(work, capsys):
    n = parse_bvh((work / "g.bvh").read_text()).n_frames
    (work / "ball.json").write_text(f'{{"positions": {json.dumps([[0, 0, 0]] * n)}, "radius": 1{"0" * 400}}}')
    refused(work, ["render", "g.bvh", "-o", "r.png", "--ball", "ball.json"], capsys, "ball.json", "radius must be a positive number")


def test_render_refuses_what_it_cannot_draw_truly(work, capsys):
    """A ghost at another frame rate was drawn frame by frame at double speed, and one of another length vanished,
    without a word; a sheet's width left out the gaps between its tiles (16,636 px passed as 16,384); a skeleton whose
    points all coincide made the camera sit on its target ('cannot convert float NaN to integer')."""
    text = (work / "g.bvh").read_text()
    (work / "g60.bvh").write_text(text.replace("Frame Time: 0.0333333", "Frame Time: 0.0166667"))
    refused(work, ["render", "g.bvh", "--compare", "g60.bvh", "-o", "r.png"], capsys, "--compare g60.bvh: 60 fps, g.bvh 30")
    code, out = _main_in(work, ["render", "g.bvh", "--compare", "c/take01.bvh", "-o", "r.png"], capsys)
    assert code == 0 and "frames against g.bvh's" in out.err and "drawn frame by frame" in out.err
    refused(work, ["render", "g.bvh", "-o", "s.png", "--sheet", "64", "--size", "256x16"], capsys, "16636-pixel-wide")
    (work / "point.bvh").write_text("HIERARCHY\nROOT Root\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
                                    " End Site\n {\n  OFFSET 0 0 0\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333333\n0 0 0\n0 0 0\n")
    ok(work, ["render", "point.bvh", "-o", "p.png"], capsys)


def _info_runs(monkeypatch, func) -> None:
    """`mrhmm info` made to run ``func`` (a command that fails the way a bug or a signal would)."""
    from mrhmm import cli

    parser = cli.build_parser

    def patched():
        p = parser()
        p._subparsers._group_actions[0].choices["info"].set_defaults(func=func)
        return p

    monkeypatch.setattr(cli, "build_parser", patched)


def test_an_internal_error_is_still_one_line(work, capsys, monkeypatch):
    def boom(args):
        return 1 / 0

    _info_runs(monkeypatch, boom)
    refused(work, ["info", "c"], capsys, "internal error (ZeroDivisionError)", "MRHMM_TRACEBACK", code=1)


def test_ctrl_c_inside_a_compiled_kernel_is_an_interrupt(work, capsys, monkeypatch):
    """Ctrl-C while a numba kernel runs surfaces as a SystemError caused by the KeyboardInterrupt: still
    "interrupted", exit 130, not an internal error."""
    def kernel(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise SystemError("CPUDispatcher(<function e_step>) returned a result with an exception set") from exc

    _info_runs(monkeypatch, kernel)
    before = snapshot(work)
    rc, out = _main_in(work, ["info", "c"], capsys)
    assert rc == 130 and out.err == "mrhmm: interrupted\n", out.err
    assert snapshot(work) == before


# --------------------------------------------------------------------------------------------- D7: all or nothing; messages name the file


@pytest.mark.parametrize("fail_at", [2, 3])
def test_a_failed_rename_leaves_the_old_set_or_the_new_and_names_the_file(work, capsys, monkeypatch, fail_at):
    """os.replace fails (disk full) at the first target's rename (the first call renames the journal) or the
    second's: the message names the target; the set is then the old one, or the next mrhmm finishes it."""
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == fail_at:
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(os, "replace", replace)
    before = snapshot(work)
    rc = main(["generate", str(work / "m.npz"), "-o", str(work / "g.bvh"), "--frames", "70"])
    err = capsys.readouterr().err
    monkeypatch.setattr(os, "replace", real)
    assert rc == 2 and err.count("\n") == 1 and "No space left on device" in err and str(work / "g.") in err, err
    import mrhmm._atomic

    monkeypatch.setattr(mrhmm._atomic, "_alive", lambda pid: False)  # as the next mrhmm sees this one: gone
    mrhmm._atomic.recover(work)
    after = snapshot(work)
    names = ("g.bvh", "g.lab", "g.json")
    assert not [n for n in after if ".mrhmm-" in n]
    if fail_at == 2:
        assert all(after[n] == before[n] for n in names)
    else:
        assert json.loads(after["g.json"])["frames"] == 70 and "Frames: 70" in after["g.bvh"].decode()


def test_a_failed_temporary_write_names_the_target(work, capsys):
    (work / "file").write_text("not a folder")
    refused(work, ["generate", "m.npz", "-o", "file/x.bvh"], capsys, "file/x.bvh", "file is a file, not a folder")


@pytest.mark.parametrize("args", [["train", "c", "-o", "ro/m.npz", "--iterations", "2"], ["evaluate", "c", "-o", "ro/ev"],
                                  ["generate", "m.npz", "-o", "ro/new/g.bvh"], ["synth", "ro/s", "--takes", "3"]])
def test_an_output_folder_that_cannot_be_written_is_refused_before_the_work(work, capsys, monkeypatch, args):
    """-o in a folder the user may not write (or on a read-only disk): refused at once, in one line, where `evaluate`
    failed after its 18 s of work and `train` after its training (a helper's pass, run as another user; here the
    folder's permission is what os.access says, as root passes every permission check)."""
    import mrhmm._outputs
    import mrhmm.eval.experiment
    import mrhmm.model.train

    (work / "ro").mkdir()
    real = os.access
    monkeypatch.setattr(mrhmm._outputs.os, "access", lambda p, mode, **kw: real(p, mode, **kw) and Path(p).resolve() != (work / "ro").resolve())

    def no_work(*a, **k):
        raise AssertionError("the work ran before the output was checked")

    monkeypatch.setattr(mrhmm.model.train, "fit", no_work)
    monkeypatch.setattr(mrhmm.eval.experiment, "evaluate", no_work)
    refused(work, args, capsys, f"{Path(args[3] if args[0] != 'synth' else args[1])}", "is not writable")


def test_a_failed_write_in_a_set_names_the_file_that_failed(tmp_path):
    """A disk that fills at the third file of a set: the error names that file, not the set's first (a write's
    OSError carries no file name; `synth` and `corpus import` said take01.bvh wherever the disk filled)."""
    from mrhmm._atomic import write_files

    def full(tmp: Path) -> None:
        raise OSError(28, "No space left on device")  # as a write() raises it: no filename

    files = {tmp_path / "take01.bvh": "a", tmp_path / "take02.bvh": b"b", tmp_path / "take03.bvh": full, tmp_path / "take04.bvh": "d"}
    with pytest.raises(MrhmmError) as err:
        write_files(files)
    assert str(err.value) == f"{tmp_path / 'take03.bvh'}: cannot write: No space left on device"
    assert list(tmp_path.iterdir()) == []
    # into folders it had to make: they go again (an empty -o folder was left behind), one made before stays
    (tmp_path / "kept").mkdir()
    with pytest.raises(MrhmmError):
        write_files({tmp_path / "kept" / "a.txt": "a", tmp_path / "new" / "deep" / "b.txt": full})
    assert [p.name for p in tmp_path.iterdir()] == ["kept"] and not list((tmp_path / "kept").iterdir())


def test_an_output_name_as_long_as_the_file_system_takes_is_written(work, capsys):
    """A name of up to 255 bytes is a file name Linux takes; `generate -o` with a 240-byte one was refused ("File name
    too long": its temporaries, named after it, are ~30 bytes longer), and over a BVH of yours with a 251-byte name
    (its NAME.ball.json, looked for, would be 256). The temporaries' names are now cut to fit, by characters (a
    two-byte é is not split), and marked with a hash of the whole name; a journal naming such a temporary is still
    finished by the next look, and only onto its own target. A name whose JSON beside it would be too long is refused
    saying which name and by how much ("File name too long" alone did not)."""
    import mrhmm._atomic as atomic
    from mrhmm._atomic import recover, write_files

    stem = "a" * 236
    rc, out = _main_in(work, ["generate", "m.npz", "-o", f"{stem}.bvh", "--frames", "60"], capsys)
    assert rc == 0, out.err
    assert sorted(p.name for p in work.glob(stem + ".*")) == [f"{stem}.{ext}" for ext in ("bvh", "json", "lab")]
    yours = work / ("y" * 247 + ".bvh")
    yours.write_bytes((work / f"{stem}.bvh").read_bytes())  # a BVH with no generation's JSON beside it: yours
    rc, out = _main_in(work, ["generate", "m.npz", "-o", yours.name, "--frames", "61"], capsys)
    assert rc == 0, out.err
    assert (work / (yours.name + ".bak")).read_bytes() == (work / f"{stem}.bvh").read_bytes()  # replaced, kept
    rc, out = _main_in(work, ["render", yours.name, "-o", "sheet.png"], capsys)
    assert rc == 0, out.err
    b = "b" * 251  # its .json beside it would be 256 bytes: refused, saying which name and by how much
    refused(work, ["generate", "m.npz", "-o", f"{b}.bvh", "--frames", "60"], capsys,
            f"{b}.json: File name too long (that name is 256 bytes; at most 255)")
    from mrhmm.errors import os_reason

    too_long = errno.ENAMETOOLONG, "File name too long"
    assert os_reason(OSError(*too_long, "/a" * 2100)) == "File name too long (that path is 4200 bytes; at most 4095)"
    assert os_reason(OSError(*too_long, 3)) == "File name too long"  # a descriptor's: no name to measure
    assert not [p.name for p in work.iterdir() if ".mrhmm-" in p.name]
    long = {work / ("é" * 125 + ".bvh"): "one", work / ("b" * 251 + ".lab"): "two"}  # 254 and 255 bytes
    write_files(long)
    assert {p: p.read_text() for p in long} == long

    tail = ".mrhmm-999999999-0123abcd.tmp.lab"  # a dead run's, killed between its journal and its renames
    mine, other = work / ("c" * 240 + "1.lab"), work / ("c" * 240 + "2.lab")
    tmp = work / atomic._temporary_name(mine.name, tail, atomic._name_max(work))
    assert len(os.fsencode(tmp.name)) == 255 and tmp.name.startswith(".ccc") and tmp.name.endswith(tail)
    for end in (tail, tail + "x"):  # one budget odd, one even: the é that would not fit whole is left out, not split
        name = os.fsencode(atomic._temporary_name("é" * 125, end, 255))
        assert len(name) >= 254 and name.decode("utf-8").endswith(end)
    assert atomic._temporary_name("g.lab", tail, 255) == f".g.lab{tail}"  # a name that fits: as before
    journal = work / ".mrhmm-commit-999999999-0123abcd.json"
    for target in (other, work / "e.lab"):  # named after another file (the same first 240 bytes): not moved there
        tmp.write_text("three")
        journal.write_text(json.dumps([[str(tmp), str(target)]]))
        recover(work)
        assert not target.exists() and not tmp.exists() and not journal.exists()  # an orphan of a dead run: removed
    tmp.write_text("three")
    journal.write_text(json.dumps([[str(tmp), str(mine)]]))
    recover(work)
    assert mine.read_text() == "three" and not tmp.exists()
    junk = work / (".no" + tail + "X" * 200)  # a planted name with more after the writer's tail: for no target
    assert not any(atomic._ours(junk, work / n, "999999999") for n in ("notes.txt", "now.lab", "no"))
    assert atomic._ours(work / f".now.lab{tail}", work / "now.lab", "999999999")


def _state(folder: Path) -> dict[str, bytes]:
    """What mrhmm sees in ``folder`` after a run was killed: recover first, as every mrhmm command does."""
    from mrhmm._atomic import recover

    recover(folder)
    return snapshot(folder) if folder.exists() else {}


# A process that has imported mrhmm once and runs each command in a fork of itself (``os.fork``, then ``cli.main``
# in the child): a kill test's 6-12 runs each paid the interpreter's start and mrhmm's imports (~1.4 s of their
# ~1.7 s). No Python thread runs in it when it forks; its other OS threads are OpenBLAS's pool, which is fork-safe
# (multiprocessing's fork start method relies on that).
_FORKS = r"""
import json, os, sys
from mrhmm.cli import main
for line in sys.stdin:
    ask = json.loads(line)
    pid = os.fork()
    if pid == 0:
        os.chdir(ask["cwd"])
        os.environ.clear()
        os.environ.update(ask["env"])
        os.dup2(os.open(os.devnull, os.O_RDONLY), 0)  # not the requests
        log = os.open(ask["log"], os.O_WRONLY | os.O_CREAT | os.O_TRUNC)
        os.dup2(log, 1)
        os.dup2(log, 2)
        try:
            code = main(ask["args"])
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 0 if exc.code is None else 1  # as the interpreter's exit
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    print(os.waitstatus_to_exitcode(os.waitpid(pid, 0)[1]), flush=True)
"""


def _killed_runs(args: list[str], cwd: Path, folder: Path, steps: list[int] | None = None, max_steps: int = 80):
    """Run ``args`` with MRHMM_TEST_KILL_AT=1, 2, … (or the given ``steps``) until it finishes; yield the state after
    every kill. Each run is the command in a fresh process (a fork of one that has imported mrhmm: ``_FORKS``)."""
    clean = {k: v for k, v in os.environ.items() if k != "MRHMM_TEST_KILL_AT"}
    fd, name = tempfile.mkstemp(suffix=".log")  # its output: outside the folders the test looks at
    os.close(fd)
    log = Path(name)
    forks = subprocess.Popen([sys.executable, "-c", _FORKS], env=clean, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)

    def run(env: dict[str, str]) -> int:
        forks.stdin.write(json.dumps({"args": args, "cwd": str(cwd), "env": env, "log": str(log)}) + "\n")
        forks.stdin.flush()
        return int(forks.stdout.readline())

    try:
        for step in steps or range(1, max_steps):
            code = run({**clean, "MRHMM_TEST_KILL_AT": str(step)})
            if code == 0:
                return
            assert code == -signal.SIGKILL, log.read_text()
            yield step, _state(folder)
        if steps is None:
            raise AssertionError("the run never finished")
        assert run(clean) == 0, log.read_text()
    finally:
        forks.stdin.close()
        forks.wait(timeout=60)
        log.unlink(missing_ok=True)


def test_kill_9_generate_leaves_the_old_set_or_the_new(work):
    old = _state(work)
    new_frames = 95
    kills = 0
    for step, state in _killed_runs(["generate", "m.npz", "-o", "g.bvh", "--frames", str(new_frames)], work, work):
        kills += 1
        got = {k: state[k] for k in ("g.bvh", "g.lab", "g.json")}
        if got != {k: old[k] for k in got}:
            assert json.loads(got["g.json"])["frames"] == new_frames, f"mixed set after a kill at step {step}"
            assert f"Frames: {new_frames}" in got["g.bvh"].decode()
        assert not [n for n in state if ".mrhmm-" in n], f"temporaries left after step {step}"
        for k in got:  # back to the old set for the next kill
            (work / k).write_bytes(old[k])
    assert kills >= 4


def test_two_runs_writing_the_same_outputs_do_not_mix_their_sets(work):
    """Two generate runs into one OUT at once: the set on disk is one run's whole (renames are serialised per folder)."""
    for _ in range(2):
        runs = [subprocess.Popen(MRHMM + ["generate", "m.npz", "-o", "same.bvh", "--frames", str(n)], cwd=work,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for n in (60, 90)]
        assert [r.wait() for r in runs] == [0, 0]
        frames = json.loads((work / "same.json").read_text())["frames"]
        assert f"Frames: {frames}\n" in (work / "same.bvh").read_text()
        end = int((work / "same.lab").read_text().splitlines()[-1].split()[1])
        assert round(end / 333333) == frames  # the frame time of the synthetic corpus, 0.0333333 s


def test_kill_9_corpus_import_leaves_no_corpus_or_the_whole_one(tmp_path):
    out = tmp_path / "imp"
    args = ["corpus", "import", f"{cmu('141_28')}:0-39", f"{cmu('141_28')}:40-80", "--joints", "moving", "--unit-cm", "5.6444", "-o", str(out)]
    kills = 0
    for step, state in _killed_runs(args, tmp_path, out):
        kills += 1
        if "takes.csv" in state:
            assert Corpus.load(out).meta["unit_cm"] == pytest.approx(5.6444), f"corpus without its settings at step {step}"
        else:
            assert not state, f"a half corpus after a kill at step {step}: {sorted(state)}"
        shutil.rmtree(out, ignore_errors=True)
    assert kills >= 6
    assert Corpus.load(out).meta["unit_cm"] == pytest.approx(5.6444)


@pytest.mark.parametrize("first", ["a", "b"])
def test_a_set_killed_across_two_folders_is_finished_from_either(tmp_path, first):
    """A set written into two folders (``align --apply``: the corpus and its aligned/ folder), killed at every step
    of its commit (2 temporaries, the journal, 2 renames), then looked at in folder ``first`` before the other: the old
    set or the new, never a mix. With the journal in one folder only, a look at the other removed its temporaries as
    a dead run's orphans, and the journal then renamed the rest (a helper's kill -9 of `align --apply`)."""
    from mrhmm._atomic import recover

    a, b = tmp_path / "a", tmp_path / "b"
    a.mkdir(), b.mkdir()
    script = ("import sys; from mrhmm._atomic import write_files; "
              f"write_files({{{str(a / 'x.txt')!r}: 'new x', {str(b / 'y.txt')!r}: 'new y'}})")
    clean = {k: v for k, v in os.environ.items() if k != "MRHMM_TEST_KILL_AT"}
    for step in range(1, 6):
        (a / "x.txt").write_text("old x"), (b / "y.txt").write_text("old y")
        r = subprocess.run([sys.executable, "-c", script], env={**clean, "MRHMM_TEST_KILL_AT": str(step)}, check=False,
                           capture_output=True, text=True)
        assert r.returncode == -signal.SIGKILL, r.stderr
        for folder in ((a, b) if first == "a" else (b, a)):
            recover(folder)
        got = ((a / "x.txt").read_text(), (b / "y.txt").read_text())
        assert got in (("old x", "old y"), ("new x", "new y")), f"a mixed set after a kill at step {step}: {got}"
        assert sorted(p.name for p in (*a.iterdir(), *b.iterdir())) == ["x.txt", "y.txt"], f"left behind at step {step}"
        assert got == ("new x", "new y") if step >= 3 else got == ("old x", "old y")  # the journal written: finished


def _killed_write(files: dict, step: int) -> None:
    """``write_files(files)`` in a process killed at commit step ``step`` (MRHMM_TEST_KILL_AT)."""
    script = f"from mrhmm._atomic import write_files; write_files({ {str(k): v for k, v in files.items()}!r})"
    clean = {k: v for k, v in os.environ.items() if k != "MRHMM_TEST_KILL_AT"}
    r = subprocess.run([sys.executable, "-c", script], env={**clean, "MRHMM_TEST_KILL_AT": str(step)}, check=False,
                       capture_output=True, text=True)
    assert r.returncode == -signal.SIGKILL, r.stderr


def test_a_set_across_folders_killed_between_its_journals_or_with_a_folder_gone(tmp_path, monkeypatch):
    """The journal's copies are written one folder after another: a kill between them (made here by removing a
    copy after a kill just before the first rename) leaves the old set, whichever folder is looked at first. A set
    whose renames had begun is finished from a folder that holds its copy even when the other folder is gone (it
    read a missing copy as "killed before renaming" and dropped the rest: a mixed set), and a replay that fails
    part way keeps the temporaries it still needs for the next look (the orphans' pass removed them)."""
    import mrhmm._atomic as atomic

    a, b = tmp_path / "a", tmp_path / "b"
    for first in ("a", "b"):
        shutil.rmtree(a, ignore_errors=True), shutil.rmtree(b, ignore_errors=True)
        a.mkdir(), b.mkdir()
        (a / "x").write_text("old"), (b / "y").write_text("old")
        _killed_write({a / "x": "new", b / "y": "new"}, 3)  # 2 temporaries, the journal's copies: killed there
        next(b.glob(".mrhmm-commit-*.json")).unlink()  # as if killed before b's copy
        for folder in ((a, b) if first == "a" else (b, a)):
            atomic.recover(folder)
        assert ((a / "x").read_text(), (b / "y").read_text()) == ("old", "old")
        assert sorted(p.name for p in (*a.iterdir(), *b.iterdir())) == ["x", "y"]
    shutil.rmtree(a), shutil.rmtree(b)
    a.mkdir(), b.mkdir()
    for f in (a / "x1", a / "x2", b / "y"):
        f.write_text("old")
    _killed_write({a / "x1": "new", a / "x2": "new", b / "y": "new"}, 5)  # 3 temporaries, the journal, x1 renamed
    assert (a / "x1").read_text() == "new" and (a / "x2").read_text() == "old"
    shutil.rmtree(b)  # the other folder gone (deleted, unmounted)
    atomic.recover(a)
    assert ((a / "x1").read_text(), (a / "x2").read_text()) == ("new", "new") and sorted(p.name for p in a.iterdir()) == ["x1", "x2"]
    # a replay that fails part way (b cannot take its file now): a's temporaries stay until a look finishes it
    b.mkdir()
    for f in (a / "x1", a / "x2", b / "y"):
        f.write_text("old")
    _killed_write({b / "y": "new", a / "x1": "new", a / "x2": "new"}, 4)  # 3 temporaries and the journal: no rename
    real = os.replace
    monkeypatch.setattr(atomic.os, "replace", lambda src, dst: (_ for _ in ()).throw(OSError(13, "denied"))
                        if Path(dst).parent == b else real(src, dst))
    atomic.recover(a)
    monkeypatch.setattr(atomic.os, "replace", real)
    atomic.recover(a), atomic.recover(b)
    assert [(f.read_text()) for f in (a / "x1", a / "x2", b / "y")] == ["new", "new", "new"]
    assert sorted(p.name for p in (*a.iterdir(), *b.iterdir())) == ["x1", "x2", "y"]


def test_a_killed_run_not_yet_reaped_counts_as_dead():
    """A zombie (killed, its parent not yet waiting on it) is not alive: its temporaries and journal are the next
    run's to recover (os.kill(pid, 0) succeeds on a zombie, so recovery left them)."""
    from mrhmm._atomic import _alive

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        assert _alive(child.pid)
        child.send_signal(signal.SIGKILL)
        for _ in range(200):  # until the kernel has made it a zombie (its state in /proc)
            if not _alive(child.pid):
                break
            time.sleep(0.01)
        assert not _alive(child.pid) and os.path.exists(f"/proc/{child.pid}")  # dead, and not reaped: a zombie
    finally:
        child.kill()
        child.wait()
    assert _alive(os.getpid())


def test_kill_9_align_apply_leaves_the_old_corpus_or_the_new(work):
    c = work / "c"
    for take in ("take02", "take05"):  # two unlabelled takes
        _rewrite(c, take, 2, "")
        (c / f"{take}.lab").unlink()
    old = _state(c)
    kills = 0
    # 11 files (8 aligned labels, 2 new corpus labels, takes.csv): 11 temporaries, the journal (12), 11 renames
    steps = [1, 6, 11, 12, 13, 16, 19, 22, 23]
    for step, state in _killed_runs(["align", "c", "--model", "m.npz", "--apply"], work, c, steps):
        kills += 1
        corpus = Corpus.load(c)
        labelled = [t.name for t in corpus.takes if t.segments]
        if state["takes.csv"] == old["takes.csv"]:
            assert {k for k in state if not k.startswith("aligned/")} == set(old), f"stray files after step {step}"
        else:
            assert len(labelled) == 8 and "takes.csv.bak" in state, f"half-applied alignment at step {step}"
        shutil.rmtree(c)
        c.mkdir()
        for k, v in old.items():
            (c / k).parent.mkdir(parents=True, exist_ok=True)
            (c / k).write_bytes(v)
    assert kills == len(steps)
    assert len([t for t in Corpus.load(c).takes if t.segments]) == 8
    assert not (c / "take02.aligned.lab").exists()


# --------------------------------------------------------------------------------------------- D12: numba cache on a read-only install


def _as_nobody(*args: str) -> list[str]:
    return ["setpriv", "--reuid=65534", "--regid=65534", "--clear-groups", *args]


def _nobody_can_run_python() -> bool:
    if os.geteuid() != 0 or not shutil.which("setpriv"):
        return False
    return subprocess.run(_as_nobody(sys.executable, "-c", "import numba"), capture_output=True, cwd="/", check=False).returncode == 0


@pytest.mark.skipif(not _nobody_can_run_python(), reason="needs root, setpriv and a Python that another user may run")
def test_read_only_install_with_unwritable_home_starts():
    """numba raised as a kernel's module was imported, which `--version` did while the package imported the whole API;
    it imports none now, so a command that runs a kernel is run too (`info` of a BVH: the skeleton's forward
    kinematics), and a program's first use of the API (`mrhmm.generate` and `mrhmm.train` import all four kernels'
    modules)."""
    env = {"HOME": "/root", "PATH": os.environ["PATH"]}
    folder = Path(tempfile.mkdtemp())  # not tmp_path: pytest's folders are root's alone (0700), the other user cannot read them
    try:
        folder.chmod(0o755)
        (folder / "t.bvh").write_text(random_bvh_text(np.random.default_rng(1)))
        for args, said in (([*MRHMM, "--version"], "mrhmm "), ([*MRHMM, "info", str(folder / "t.bvh")], "BVH file"),
                           ([sys.executable, "-c", "import mrhmm; mrhmm.generate, mrhmm.train; print('imported')"], "imported")):
            r = subprocess.run(_as_nobody(*args), env=env, capture_output=True, text=True, cwd="/", check=False)
            assert r.returncode == 0 and r.stdout.startswith(said) and not r.stderr, (args, r.stdout, r.stderr)
    finally:
        shutil.rmtree(folder)


def test_numba_cache_falls_back_to_a_private_temporary_folder(monkeypatch, tmp_path):
    from mrhmm import _numba_cache

    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(_numba_cache.tempfile, "gettempdir", lambda: str(tmp_path))
    real = _numba_cache._writable
    monkeypatch.setattr(_numba_cache, "_writable", lambda f: str(f).startswith(str(tmp_path)) and real(f))
    assert not _numba_cache.cache_usable()
    _numba_cache.configure()
    folder = Path(os.environ["NUMBA_CACHE_DIR"])
    assert folder.parent == tmp_path and folder.stat().st_mode & 0o777 == 0o700


def test_numba_cache_given_a_place_it_cannot_use_falls_back_too(monkeypatch, tmp_path):
    """NUMBA_CACHE_DIR naming a file (or /proc/…, or a folder of another user's): numba raised at the first kernel,
    a 30-line traceback (a helper's pass, run as another user); the cache goes to a folder of this run's own."""
    from mrhmm import _numba_cache

    monkeypatch.setattr(_numba_cache.tempfile, "tempdir", str(tmp_path))  # mkdtemp's and gettempdir's
    (tmp_path / "a-file").write_text("")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "a-file"))
    _numba_cache.configure()
    folder = Path(os.environ["NUMBA_CACHE_DIR"])
    assert folder.parent == tmp_path and folder.is_dir() and folder.stat().st_mode & 0o777 == 0o700
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "new" / "cache"))  # a place it can make: kept
    _numba_cache.configure()
    assert os.environ["NUMBA_CACHE_DIR"] == str(tmp_path / "new" / "cache")


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to make a folder another user owns")
def test_numba_cache_folder_planted_by_another_user_is_not_used(monkeypatch, tmp_path):
    """Anyone may make /tmp/mrhmm-numba-cache-UID first on a shared machine: mrhmm then used numba's error (a
    traceback); it now caches in a fresh folder of its own."""
    from mrhmm import _numba_cache

    monkeypatch.setattr(_numba_cache.tempfile, "tempdir", str(tmp_path))
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setattr(_numba_cache, "cache_usable", lambda: False)
    planted = tmp_path / f"mrhmm-numba-cache-{os.getuid()}"
    planted.mkdir(mode=0o777)
    os.chown(planted, 65534, 65534)
    _numba_cache.configure()
    folder = Path(os.environ["NUMBA_CACHE_DIR"])
    assert folder != planted and folder.parent == tmp_path and folder.stat().st_uid == os.getuid()


# --------------------------------------------------------------------------------------------- D4, D10: the viewer


@pytest.fixture(scope="module")
def viewer(base):
    return TestClient(create_app(Model.load(base / "m.npz")))


@pytest.mark.parametrize("headers, body, status", [
    ({"Content-Type": "text/plain"}, '{"frames": 100}', 415),
    ({"Content-Type": "application/x-www-form-urlencoded"}, "frames=100", 415),
    ({"Content-Type": "multipart/form-data; boundary=x"}, "--x--", 415),
    ({}, '{"frames": 100}', 415),
    ({"Content-Type": "application/json"}, " " * (100 * 1024), 413),
    ({"Content-Type": "application/json"}, "[" * 60000 + "]" * 60000, 413),
    ({"Content-Type": "application/json"}, "[" * 30000 + "]" * 30000, 422),
    ({"Content-Type": "application/json"}, '{"factors": {"catch_x": 1' + "0" * 400 + "}}", 422),
    ({"Content-Type": "application/json"}, '{"factors": {"catch_x": 1e308}, "allow_extrapolation": true}', 422),
    ({"Content-Type": "application/json"}, '{"factors": {"catch_x": 1e6}, "allow_extrapolation": true}', 422),
    ({"Content-Type": "application/json"}, json.dumps({"sequence": ["stay"] * 20000}), 413),
    ({"Content-Type": "application/json"}, json.dumps({"sequence": ["stay"] * 100}), 422),
    ({"Content-Type": "application/json"}, json.dumps({"factors": {"catch_x": 1e5}, "allow_extrapolation": True}), 422),
])
def test_viewer_refuses_before_work(viewer, headers, body, status):
    for route in ("/api/generate", "/api/bvh"):
        r = viewer.post(route, content=body.encode(), headers=headers)
        assert r.status_code == status, r.text
        assert "error" in r.json() and "access-control-allow-origin" not in r.headers


def test_viewer_refuses_a_chunked_body_past_the_limit(viewer):
    def chunks():
        for _ in range(100):
            yield b" " * 1024

    r = viewer.post("/api/generate", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413


def test_viewer_checks_the_host_header(base):
    app = create_app(Model.load(base / "m.npz"), allowed_hosts={"127.0.0.1"})
    good = TestClient(app, base_url="http://127.0.0.1:8000")
    assert good.get("/api/model").status_code == 200
    assert TestClient(app, base_url="http://localhost:8000").get("/api/model").status_code == 200
    assert TestClient(app, base_url="http://[::1]:8000").get("/api/model").status_code == 200
    evil = TestClient(app, base_url="http://evil.example:8000")
    for r in (evil.get("/api/model"), evil.get("/"), evil.post("/api/generate", json={})):
        assert r.status_code == 403
    assert good.get("/api/model", headers={"Host": "attacker.example"}).status_code == 403
    for host in ("[::1]evil.com", "127.0.0.1:8000:80", "[::1]:", "localhost:x"):  # after the address: a port only
        assert good.get("/api/model", headers={"Host": host}).status_code == 403, host
    assert good.get("/api/model", headers={"Host": "LOCALHOST:8000"}).status_code == 200
    assert good.options("/api/generate", headers={"Origin": "http://evil.example",
                                                  "Access-Control-Request-Method": "POST"}).status_code in (403, 405)


def test_viewer_messages_name_request_fields_not_flags(viewer):
    r = viewer.post("/api/generate", json={"factors": {"catch_x": 900}})
    assert r.status_code == 422 and "'allow_extrapolation'" in r.json()["error"] and "--" not in r.json()["error"]


def test_viewer_generation_does_not_stall_other_requests(base):
    """A long generation runs in a worker thread: a GET sent while it runs is answered before it ends."""
    import socket

    import httpx
    import uvicorn

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(create_app(Model.load(base / "m.npz"), allowed_hosts={"127.0.0.1"}),
                                           host="127.0.0.1", port=port, log_level="error"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(100):
            if server.started:
                break
            time.sleep(0.05)
        times: dict[str, float] = {}

        def slow() -> None:
            t0 = time.monotonic()
            assert httpx.post(url + "/api/generate", json={"frames": 3000, "baseline": True}, timeout=60).status_code == 200
            times["post"] = time.monotonic() - t0

        t = threading.Thread(target=slow)
        t.start()
        time.sleep(0.1)
        t0 = time.monotonic()
        assert httpx.get(url + "/api/model", timeout=60).status_code == 200
        times["get"] = time.monotonic() - t0
        t.join()
        # on the event loop, the GET would wait for the rest of the generation (most of the POST's time)
        assert times["get"] < 0.3 * times["post"], times
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def _columns(corpus: Path, keep) -> None:
    """Rewrite takes.csv with the columns ``keep(cells)`` gives, the header too."""
    lines = (corpus / "takes.csv").read_text().splitlines()
    (corpus / "takes.csv").write_text("\n".join(",".join(keep(line.split(","))) for line in lines) + "\n")


def test_align_takes_the_models_factors_by_name_and_refuses_another_kind_of_corpus(work, capsys):
    """A corpus without factors was an internal error ("operands could not be broadcast (0,) (6,)"); factors in another
    order, or other factors, another frame rate or length unit were aligned without a word (and wrongly)."""
    first = ok(work, ["align", "c", "--model", "m.npz"], capsys)
    shutil.copytree(work / "c", work / "swapped")
    _columns(work / "swapped", lambda c: c[:3] + c[3:][::-1])  # vel_z … catch_x
    assert ok(work, ["align", "swapped", "--model", "m.npz"], capsys).replace("swapped", "c") == first
    shutil.copytree(work / "c", work / "metres")  # the catch point in m: converted (it was read as cm, 6.17 frames off)
    _columns(work / "metres", lambda c: c[:3] + [f"{float(v) / 100:.9g}" for v in c[3:6]] + c[6:] if c[0] != "take" else c)
    toml = work / "metres/corpus.toml"
    toml.write_text(toml.read_text().replace('catch_x = "cm"\ncatch_y = "cm"\ncatch_z = "cm"', 'catch_x = "m"\ncatch_y = "m"\ncatch_z = "m"'))
    assert Corpus.load(work / "metres").factor_units[0] == "m"
    assert ok(work, ["align", "metres", "--model", "m.npz"], capsys).replace("metres", "c") == first
    toml.write_text(toml.read_text().replace('catch_x = "m"', 'catch_x = "m/s"'))
    refused(work, ["align", "metres", "--model", "m.npz"], capsys, "factor catch_x is in m/s", "the model's in cm; they do not convert")
    shutil.copytree(work / "c", work / "bare")
    _columns(work / "bare", lambda c: c[:3])
    (work / "bare/corpus.toml").write_text("")
    code, out = _main_in(work, ["align", "bare", "--model", "m.npz"], capsys)
    assert code == 0 and "the corpus has no factors, the model regresses on catch_x" in out.err, out
    _columns(work / "bare", lambda c: c + (["foo"] if c[0] == "take" else ["1"]))
    refused(work, ["align", "bare", "--model", "m.npz"], capsys, "takes.csv has no factor catch_x of the model's", "its factors are foo")
    (work / "c/corpus.toml").write_text((work / "c/corpus.toml").read_text().replace('units = "cm"', 'units = "cm"\nunit_cm = 2.54'))
    refused(work, ["align", "c", "--model", "m.npz"], capsys, "its length unit is 2.54 cm", "the model's 1 cm")
    write_corpus(work / "c60", n_takes=2, seed=1, fps=60)
    refused(work, ["align", "c60", "--model", "m.npz"], capsys, "its takes run at 60 fps, the model's at 30")


def test_import_checks_the_whole_corpus_before_writing_it(work, capsys):
    """A second file at another frame rate (or skeleton) was found only by loading the corpus just written: the folder
    stayed, the error blamed the copies and a rerun was refused ("already holds a corpus"); a file name with a leading
    space made a corpus whose takes.csv named a file that was then not found; two pieces making one take name said
    "two BVH files share a name" without naming them."""
    text = (work / "c/take01.bvh").read_text()
    (work / "fast.bvh").write_text(text.replace("Frame Time: 0.0333333", "Frame Time: 0.00833333"))
    refused(work, ["corpus", "import", "c/take01.bvh", "fast.bvh", "-o", "imp"], capsys,
            "fast.bvh: frame time 0.00833333 s differs from c/take01.bvh's 0.0333333 s")
    assert not (work / "imp").exists()
    (work / " lead.bvh").write_text(text)
    ok(work, ["corpus", "import", " lead.bvh", "-o", "imp"], capsys)
    assert [t.name for t in Corpus.load(work / "imp").takes] == ["lead"]
    refused(work, ["corpus", "import", "c/take01.bvh:0-9", "c/take01.bvh:0-20", "-o", "imp2"], capsys,
            "c/take01.bvh:0-9 and c/take01.bvh:0-20 both make take 'take01_0'")
    (work / "Take01.bvh").write_text(text)  # one file on a case-insensitive file system: the second replaced the first
    refused(work, ["corpus", "import", "c/take01.bvh", "Take01.bvh", "-o", "imp3"], capsys,
            "c/take01.bvh and Take01.bvh both make takes 'take01' and 'Take01', one file name on some file systems")


def test_corpus_updates_keep_your_factor_values_and_columns(work, capsys):
    """align --apply rewrote every factor to six digits (1234567.891 became 1.23457e+06), and corpus factors
    --from-hands dropped a factor column of yours (and its unit) with the rest of takes.csv."""
    c = work / "c"
    _rewrite(c, "take01", 3, "1234567.891")
    _rewrite(c, "take02", 3, "84.756531234")
    _rewrite(c, "take03", 2, "")  # one unlabelled take for --apply to label
    ok(work, ["align", "c", "--model", "m.npz", "--apply", "-o", "al"], capsys)
    cells = {line.split(",")[0]: line.split(",") for line in (c / "takes.csv").read_text().splitlines()}
    assert cells["take01"][3] == "1234567.891" and cells["take02"][3] == "84.756531234" and cells["take03"][2] == "take03.aligned.lab"
    _columns(c, lambda cl: cl + (["subject"] if cl[0] == "take" else ["0.1234567891"]))
    (c / "corpus.toml").write_text((c / "corpus.toml").read_text().replace("[factor_units]", '[factor_units]\nsubject = "m"'))
    ok(work, ["corpus", "factors", "c", "--from-hands"], capsys)
    corpus = Corpus.load(c)
    assert corpus.factor_names[-1] == "subject" and corpus.factor_units[-1] == "m"
    assert (c / "takes.csv").read_text().splitlines()[1].endswith(",0.1234567891")


def test_import_reads_a_file_cut_into_pieces_once(work, capsys, monkeypatch):
    """Each piece read and hashed the whole file again: 20 pieces of a 108 MB capture took 30 s (2.4 s now); and the
    hash was of a second read, not of the bytes parsed. Now each file is read once, parsed once and hashed from it."""
    import hashlib
    import tomllib

    from mrhmm.io import importer

    parses = []
    real = importer.parse_bvh
    monkeypatch.setattr(importer, "parse_bvh", lambda text, where: parses.append(where) or real(text, where))
    ok(work, ["corpus", "import", "c/take01.bvh:0-9", "c/take01.bvh:10-19", "c/take01.bvh:20-29", "c/take02.bvh", "-o", "imp"], capsys)
    assert len(parses) == 2 and len(Corpus.load(work / "imp").takes) == 4
    assert Corpus.load(work / "imp").takes[1].motion.n_frames == 10
    sources = tomllib.loads((work / "imp/corpus.toml").read_text())["sources"]
    assert [s["sha256"] for s in sources] == [hashlib.sha256((work / f"c/{n}").read_bytes()).hexdigest()
                                             for n in ("take01.bvh",) * 3 + ("take02.bvh",)]


def test_import_can_leave_one_take_unlabelled(work, capsys):
    """`--labels a.lab ""` was ".: cannot read: Is a directory"; now '' leaves that take for `align` to label."""
    ok(work, ["corpus", "import", "c/take01.bvh", "c/take02.bvh", "--labels", "c/take01.lab", "", "-o", "imp"], capsys)
    corpus = Corpus.load(work / "imp")
    assert corpus.takes[0].segments and not corpus.takes[1].segments and not (work / "imp/take02.lab").exists()


def test_labels_may_leave_a_head_and_a_tail_of_a_take_unlabelled(work, capsys):
    """Training uses the frames the labels cover; the leave-one-take-out search compared a fold's motion, as long as
    the labels, with the whole recording and crashed ("operands could not be broadcast (79,19,3) (93,19,3)"), where
    `--basis linear` trained. Evaluation's held-out cases are the labelled frames too."""
    from mrhmm.eval.experiment import take_case

    lab = work / "c/take02.lab"
    lines = lab.read_text().splitlines()
    lab.write_text("\n".join(lines[1:-1]) + "\n")  # the first stay and the last one unlabelled
    ok(work, ["train", "c", "-o", "t.npz", "--quiet"], capsys)  # the default: the search
    take = Corpus.load(work / "c").takes[1]
    case = take_case(take)
    assert case.reference.n_frames == sum(case.lengths) == take.labelled.stop - take.labelled.start < take.motion.n_frames
    keep = next(sg for sg in take.segments if sg.name == "keep")
    assert case.contact == keep.start - take.labelled.start > 0


def test_the_blends_use_the_takes_that_have_the_primitives(work, capsys):
    """A training take whose labels leave a primitive out (both stays unlabelled) stopped evaluation when it was among
    the nearest: "take 'take02' has no 'stay' primitive to warp" (nearest take, k-NN blend); they now blend the takes
    in the case's sequence, as the regressors do."""
    import dataclasses

    from mrhmm.eval.baselines import knn_blend

    corpus, model = Corpus.load(work / "c"), Model.load(work / "m.npz")
    full = corpus.takes[0]
    stayless = dataclasses.replace(corpus.takes[1], segments=tuple(sg for sg in corpus.takes[1].segments if sg.name != "stay"))
    lengths = [s.length for s in full.segments]
    blend = knn_blend(model, [stayless, *corpus.takes[2:]], stayless.factors, full.sequence, lengths, 3)  # the nearest: stayless
    assert blend.n_frames == sum(lengths)
    with pytest.raises(MrhmmError, match="no training take has every primitive"):
        knn_blend(model, [stayless], stayless.factors, full.sequence, lengths, 1)


def test_render_says_when_its_frames_cannot_fit_in_memory(work, capsys, monkeypatch):
    """A GIF's frames are all held before encoding: 108,000 frames at 640x480 need 100 GB, and the run went on until
    the kernel killed it. Refused up front, naming what it needs (a machine of 1 GiB here); an MP4 is encoded frame by
    frame, so it has no such limit (below)."""
    from mrhmm.viz import video

    pages = {"SC_PHYS_PAGES": 2**18, "SC_PAGE_SIZE": 4096}
    monkeypatch.setattr(video.os, "sysconf", lambda name: pages[name])
    refused(work, ["render", "g.bvh", "-o", "r.gif", "--size", "2048x2048"], capsys,
            "frames at 2048x2048 holds", "GiB of images, more than this machine's 1.0 GiB allow", "render an MP4")
    ok(work, ["render", "g.bvh", "-o", "r.gif", "--size", "64x48"], capsys)


def test_an_mp4_is_encoded_as_its_frames_are_drawn(work, capsys, monkeypatch):
    """`render` to MP4 hands each frame to the encoder as it is drawn, so a video of any length needs one frame's
    memory (it drew and held every frame first: a long motion could not be rendered on this machine at all)."""
    import imageio.v2

    from mrhmm.viz import video

    drawn, behind = [0], []
    real_frames, real_writer = video.iter_frames, imageio.v2.get_writer

    def counted(*a, **k):
        for img in real_frames(*a, **k):
            drawn[0] += 1
            yield img

    def writer(*a, **k):
        w = real_writer(*a, **k)
        append = w.append_data

        def append_data(img, *more):
            behind.append(drawn[0] - len(behind) - 1)  # frames drawn but not yet encoded
            return append(img, *more)

        w.append_data = append_data
        return w

    monkeypatch.setattr(video, "iter_frames", counted)
    monkeypatch.setattr(imageio.v2, "get_writer", writer)
    ok(work, ["render", "g.bvh", "-o", "g.mp4", "--size", "64x48"], capsys)
    assert len(behind) == drawn[0] == parse_bvh((work / "g.bvh").read_text()).n_frames and max(behind) == 0


def test_render_draws_a_motion_whose_annotations_beside_it_cannot_be_read(work, capsys):
    """Only the BVH (and a --ball asked for) must be read: a broken takes.csv in its folder, another take's bad labels,
    its own bad .lab or a broken JSON beside it stopped the render; now each is one warning naming the file, and the
    motion is drawn without that annotation. A --ball file asked for is still an error (test above)."""
    (work / "c/take01.ball.json").unlink()  # the ball from the take's factors, so from the corpus
    (work / "c/take05.lab").write_text("not labels\n")  # another take's labels: the corpus no longer loads
    code, out = _main_in(work, ["render", "c/take01.bvh", "-o", "a.png"], capsys)
    assert code == 0 and "take05.lab" in out.err and "drawn without the ball" in out.err and out.err.count("\n") == 1
    (work / "c/take01.lab").write_text("0 1 stay\n5 2 keep\n")
    code, out = _main_in(work, ["render", "c/take01.bvh", "-o", "b.png"], capsys)
    assert code == 0 and "take01.lab" in out.err and "drawn without its phase labels" in out.err
    (work / "g.json").write_text("{not json")
    code, out = _main_in(work, ["render", "g.bvh", "-o", "g.png"], capsys)
    assert code == 0 and "g.json: not valid JSON" in out.err and "drawn without the ball" in out.err
    assert (work / "a.png").stat().st_size and (work / "b.png").stat().st_size and (work / "g.png").stat().st_size
    for held in ({"ball": None}, {"ball": {"positions": None}}, {"positions": None}):  # a ball that is none: was silent
        (work / "g.json").write_text(json.dumps(held))
        code, out = _main_in(work, ["render", "g.bvh", "-o", "g.png"], capsys)
        assert code == 0 and "g.json: no ball in it" in out.err and "drawn without the ball" in out.err, (held, out.err)
    (work / "g.json").write_text(json.dumps({"factors": {}}))  # a JSON of another kind beside: passed over in silence
    code, out = _main_in(work, ["render", "g.bvh", "-o", "g.png"], capsys)
    assert code == 0 and "g.json" not in out.err, out.err


def test_numbers_are_ascii_decimals_wherever_they_are_read(work, capsys):
    """Python's float() took '1_0' as 10 and '١' (Arabic-Indic) as 1, in takes.csv, a BVH's header, a BVH whose frames
    are wrapped across lines, a --batch table and the command line; numpy's parser of the BVH frames refused them,
    so one file's number was read where the next line's was not. Each is now refused, naming where."""
    csv_path = work / "c/takes.csv"
    rows = csv_path.read_text().split("\n")
    cells = rows[2].split(",")
    cells[3] = "1_0"
    rows[2] = ",".join(cells)
    csv_path.write_text("\n".join(rows))
    refused(work, ["train", "c", "-o", "t.npz", "--quiet"], capsys, "takes.csv: line 3", "'1_0' is not a number")
    text = (work / "g.bvh").read_text()
    k = text.index("OFFSET ", text.index("JOINT"))
    (work / "o.bvh").write_text(text[:k] + "OFFSET ١ " + text[k + len("OFFSET "):])
    refused(work, ["info", "o.bvh"], capsys, "o.bvh: line", "expected a number, found '١'")
    head, frames = text.split("Frame Time:")
    lines = frames.split("\n")
    words = lines[1].split()
    words[2] = "1_0"
    half = len(words) // 2  # the first frame wrapped over two lines: the careful parse, not numpy's fast one
    lines[1] = " ".join(words[:half]) + "\n" + " ".join(words[half:])
    (work / "w.bvh").write_text(head + "Frame Time:" + "\n".join(lines))
    refused(work, ["info", "w.bvh"], capsys, "w.bvh: line", "frame 0, channel 2: '1_0' is not a number")
    (work / "t.csv").write_text("vel_x\n1_0\n")
    refused(work, ["generate", "m.npz", "--batch", "t.csv", "-o", "out"], capsys, "t.csv: line 2", "vel_x", "'1_0'")
    refused(work, ["generate", "m.npz", "-o", "x.bvh", "--pin", "LeftHand@3=1_0,0,0"], capsys, "--pin")
    refused(work, ["generate", "m.npz", "-o", "x.bvh", "--factor", "vel_x=1_0"], capsys, "--factor", "is not a number")
    with pytest.raises(SystemExit) as exc:  # argparse's own refusal, in one line too
        _main_in(work, ["generate", "m.npz", "-o", "x.bvh", "--velocity", "1_0", "0", "0"], capsys)
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "argument --velocity: invalid number value: '1_0'" in err and err.count("\n") == 1
    with pytest.raises(SystemExit) as exc:  # int() likewise: '1_0' frames were 10
        _main_in(work, ["generate", "m.npz", "-o", "x.bvh", "--frames", "1_0"], capsys)
    assert exc.value.code == 2 and "argument --frames: invalid whole number value: '1_0'" in capsys.readouterr().err
    refused(work, ["generate", "m.npz", "-o", "x.bvh", "--pin", "LeftHand@٣=0,0,0"], capsys, "--pin", "FRAME a frame number")
    refused(work, ["render", "g.bvh", "-o", "x.png", "--size", "6_4x48"], capsys, "--size '6_4x48'")


def test_train_keeps_a_zip_file_that_is_not_a_model(work, capsys):
    """Every .npz, .docx and .zip begins as a model does (PK\\3\\4), so `train -o` replaced any of them without a
    word (the third adversarial pass of 2026-12-24); now only a model mrhmm saved is one to replace."""
    import zipfile

    np.savez(work / "results.npz", weights=np.arange(5.0))
    with zipfile.ZipFile(work / "thesis.docx", "w") as z:
        z.writestr("word/document.xml", "<doc/>")
    for name in ("results.npz", "thesis.docx"):
        refused(work, ["train", "c", "-o", name, "--quiet", "--basis", "linear", "--iterations", "1"], capsys,
                f"{name}: holds a ZIP file, not a model; not replaced")
    before = (work / "results.npz").read_bytes()
    ok(work, ["train", "c", "-o", "results.npz", "--quiet", "--basis", "linear", "--iterations", "1", "--force"], capsys)
    assert (work / "results.npz.bak").read_bytes() == before and Model.load(work / "results.npz")
    ok(work, ["train", "c", "-o", "m.npz", "--quiet", "--basis", "linear", "--iterations", "1"], capsys)  # its own: no backup
    assert not list(work.glob("m.npz.bak*"))
    with pytest.raises(MrhmmError, match="holds a ZIP file, not a model"):
        Model.load(work / "m.npz").save(work / "thesis.docx")


def test_a_factor_the_same_in_every_take_is_said(work, capsys):
    """A takes.csv column left at one value trained without a word; generate then refused 45.0001 as "outside the
    training range 45 .. 45", and values 1 apart at 1e8 printed alike ("1e+08 is outside 1e+08 .. 1e+08")."""
    from mrhmm.generation.generate import shown

    path = work / "c/takes.csv"
    rows = [r.split(",") for r in path.read_text().strip().split("\n")]
    k = rows[0].index("catch_z")
    for r in rows[1:]:
        r[k] = "45.0"
    path.write_text("\n".join(",".join(r) for r in rows) + "\n")
    rc, out = _main_in(work, ["train", "c", "-o", "z.npz", "--quiet", "--basis", "linear", "--iterations", "1"], capsys)
    assert rc == 0 and "catch_z (= 45): the same in every take; the regression cannot learn from it" in out.err, out.err
    refused(work, ["generate", "z.npz", "-o", "z.bvh", "--factor", "catch_z=45.0001"], capsys,
            "catch_z = 45.0001 cm, but it is 45 cm in every training take")
    assert shown(1e8 + 1, 1e8, 1e8 + 0.5) == ["100000001", "100000000", "100000000.5"]
    assert shown(12.34567, 1.0, 2.0) == ["12.35", "1", "2"]  # 4 digits where they tell the values apart


def test_a_hand_edited_model_is_refused_where_it_is_wrong(work, capsys):
    """The third adversarial pass of 2026-12-24: one factor unit for six factors loaded (`info` dropped five, generate
    failed with IndexError), and so did a NaN skeleton offset (generate blamed its own output) and a joint with
    channels 'Zrotation Zrotation Zrotation' (the BVH reader refuses a repeated channel)."""
    with np.load(work / "m.npz") as z:
        meta = json.loads(str(z["meta"]))
    skel = meta["skeleton"]
    nan_offsets = [list(o) for o in skel["offsets"]]
    nan_offsets[1][0] = float("nan")
    triple = [list(c) for c in skel["channels"]]
    triple[1] = ["Zrotation"] * 3
    for edit, said in (({"settings": {**meta["settings"], "factor_units": ["cm"]}}, "factor units ['cm'] are not one string per factor (6)"),
                       ({"skeleton": {**skel, "offsets": nan_offsets}}, "the skeleton's offsets are not finite numbers"),
                       ({"skeleton": {**skel, "channels": triple}}, "has channels Zrotation Zrotation Zrotation")):
        edit_model(work / "m.npz", work / "bad.npz", edit)
        refused(work, ["generate", "bad.npz", "-o", "x.bvh"], capsys, "bad.npz", said)


def test_info_knows_a_model_by_its_bytes_and_shows_binary_as_escapes(work, capsys):
    """`train -o model` (no .npz) wrote a model that `info` read as a BVH, printing its binary start as '��>���'."""
    shutil.copy(work / "m.npz", work / "model")
    assert "multiple-regression HMM" in ok(work, ["info", "model"], capsys)
    (work / "pic.bvh").write_bytes(b"\x89PNG\r\n\x1a\n\x00\x00")
    err = refused(work, ["info", "pic.bvh"], capsys, "pic.bvh: not a BVH file: it begins '\\ufffdPNG'")
    assert "\ufffd" not in err


def test_settings_that_do_nothing_are_said(work, capsys):
    """`--basis linear --rbf-width 2 --ridge-nonlinear 5` and `--no-regression --basis rbf --ridge 3` trained without a
    word about the settings they never read; the model's own plain-HMM baseline must not warn of them again."""
    args = ["train", "c", "-o", "u.npz", "--quiet", "--iterations", "1"]
    rc, out = _main_in(work, [*args, "--basis", "linear", "--rbf-width", "2", "--ridge-nonlinear", "5"], capsys)
    assert rc == 0 and out.err.count("warning") == 1 and "--ridge-nonlinear, --rbf-width do nothing with the linear basis" in out.err, out.err
    rc, out = _main_in(work, [*args, "--no-regression", "--basis", "rbf", "--ridge", "3"], capsys)
    assert rc == 0 and "--ridge, --basis do nothing without regression" in out.err, out.err
    rc, out = _main_in(work, [*args, "--basis", "rbf", "--rbf-width", "2"], capsys)
    assert rc == 0 and "warning" not in out.err, out.err


def test_the_reviews_edge_cases_of_this_session(work, capsys):
    """A model whose meta.npy is damaged inside (zlib's error) stopped `train -o` with an internal error, where it was
    replaced before; a 0-frame BVH printed numpy's "input contained no data"; 'straße' and 'strasse', two files on
    every file system, were one batch name; a pandas-like row of factors (items(), not a Mapping) was refused; and
    mrhmm.pins of no frames was an error, where it gave []."""
    import zipfile

    from mrhmm import generate, pins

    data = bytearray((work / "m.npz").read_bytes())
    with zipfile.ZipFile(work / "m.npz") as z:
        info = z.getinfo("meta.npy")
    local = info.header_offset  # the local header: 30 bytes, then its own name and extra field
    at = local + 30 + int.from_bytes(data[local + 26 : local + 28], "little") + int.from_bytes(data[local + 28 : local + 30], "little")
    data[at : at + 8] = b"\xff" * 8  # the start of meta.npy's compressed stream
    (work / "bad.npz").write_bytes(bytes(data))
    refused(work, ["info", "bad.npz"], capsys, "bad.npz: not a readable mrhmm model")
    ok(work, ["train", "c", "-o", "bad.npz", "--quiet", "--basis", "linear", "--iterations", "1"], capsys)
    assert Model.load(work / "bad.npz")
    text = (work / "g.bvh").read_text()
    head = text[: text.index("Frames:")]
    (work / "zero.bvh").write_text(head + "Frames: 0\nFrame Time: 0.0333333\n")
    rc, out = _main_in(work, ["info", "zero.bvh"], capsys)
    assert rc == 0 and "loadtxt" not in out.out + out.err, out.out + out.err
    (work / "t.csv").write_text("name,vel_x\nstrasse,0.1\nstraße,0.2\n")
    ok(work, ["generate", "m.npz", "--batch", "t.csv", "-o", "rows"], capsys)
    assert {p.name for p in (work / "rows").glob("*.bvh")} == {"strasse.bvh", "straße.bvh"}

    class Row:  # a pandas Series' protocol, for this purpose
        def __init__(self, d):
            self.d = d

        def items(self):
            return self.d.items()

    model = Model.load(work / "m.npz")
    assert generate(model, Row({"vel_x": 0.1}), frames=60, constraints=False).n_frames == 60
    assert pins("LeftFoot", [], []) == []

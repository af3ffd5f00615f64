"""Captures made another way: another up axis turned to Y, other joint names renamed, and `corpus import` doing both."""

import warnings
from pathlib import Path

import numpy as np
import pytest
from _helpers import random_bvh_text

from mrhmm import BvhError, Corpus
from mrhmm.cli import main
from mrhmm.io.bvh import format_bvh, parse_bvh
from mrhmm.motion.joints import rename_joints
from mrhmm.motion.orient import UP_ROTATIONS, orientation_warnings, to_y_up

AXES = {"x": [1, 0, 0], "-x": [-1, 0, 0], "y": [0, 1, 0], "-y": [0, -1, 0], "z": [0, 0, 1], "-z": [0, 0, -1]}
ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


@pytest.mark.parametrize("up", list(UP_ROTATIONS))
def test_each_turn_is_a_rotation_taking_its_axis_up(up):
    q = UP_ROTATIONS[up]
    assert np.allclose(q @ q.T, np.eye(3)) and np.isclose(np.linalg.det(q), 1.0)
    assert np.allclose(q @ AXES[up], [0, 1, 0])


def test_the_clis_up_axes_are_the_turns():
    """`corpus import --up` takes the axes the command keeps itself (its start does not import the body's kernels)."""
    from mrhmm import cli

    assert cli.UP_AXES == tuple(UP_ROTATIONS)


@pytest.mark.parametrize("up", ["z", "-z", "x", "-x", "-y"])
@pytest.mark.parametrize("root_order", ORDERS)
def test_a_turned_motion_puts_every_joint_and_end_site_at_q_times_where_it_was(rng, up, root_order):
    """The oracle is the original's forward kinematics rotated by Q: only the root's channels are rewritten (as Euler
    angles in the root's own order), yet every joint and End Site lands where the rotation says, for every order."""
    orders = [root_order] + [o for o in ORDERS if o != root_order]
    m = parse_bvh(random_bvh_text(rng, n_joints=7, n_frames=40, orders=orders), "t.bvh")
    turned = to_y_up(m, up)
    q = UP_ROTATIONS[up]
    assert np.allclose(turned.positions(), m.positions() @ q.T, atol=1e-9)
    assert np.allclose(turned.end_site_positions(), m.end_site_positions() @ q.T, atol=1e-9)
    q_axes = {a: "XYZ"[int(np.abs(q[:, k]).argmax())] for k, a in enumerate("XYZ")}
    assert turned.skeleton.rotation_order(0) == "".join(q_axes[a] for a in root_order)  # relabelled, as Q turns the axes
    back = parse_bvh(format_bvh(turned), "t.bvh")  # and it survives being written as a BVH
    assert np.allclose(back.positions(), turned.positions(), atol=1e-4)


def test_a_turned_motion_keeps_the_files_angles_relabelled(rng):
    """Q is a signed permutation: each channel keeps its values (times ±1) on its new axis, no Euler angles re-derived,
    so a root at gimbal lock in the file's own frame, or a yaw that turns twice round, comes out as smooth as it was."""
    m = parse_bvh(random_bvh_text(rng, n_joints=3, n_frames=2, orders=["ZXY"]), "t.bvh").normalized()
    v = np.repeat(m.values[:1], 200, axis=0)
    v[:, 3] = np.linspace(-170, 530, 200)  # the yaw about Z turns twice round, smoothly
    v[:, 4] = 90.0  # at gimbal lock
    turned = to_y_up(type(m)(m.skeleton, v, m.frame_time), "z")
    assert turned.skeleton.channels[0] == ("Xposition", "Yposition", "Zposition", "Yrotation", "Xrotation", "Zrotation")
    assert np.array_equal(turned.values[:, 3:5], v[:, 3:5]) and np.array_equal(turned.values[:, 5], -v[:, 5])
    assert np.array_equal(turned.values[:, :3], v[:, :3] @ UP_ROTATIONS["z"].T)


def test_y_up_is_the_motion_as_it_was_and_an_unknown_axis_is_refused(rng):
    m = parse_bvh(random_bvh_text(rng), "t.bvh")
    assert np.array_equal(to_y_up(m, "y").values, m.normalized().values)
    with pytest.raises(Exception, match="`up` must be one of y, z"):
        to_y_up(m, "up")


def test_renaming_joints_and_stripping_namespaces(rng):
    m = parse_bvh(random_bvh_text(rng, n_joints=4), "t.bvh")
    ns = rename_joints(m, {f"J{j}": f"mixamorig:J{j}" for j in range(4)})
    assert ns.skeleton.names == ("mixamorig:J0", "mixamorig:J1", "mixamorig:J2", "mixamorig:J3")
    assert rename_joints(ns, strip_namespace=True).skeleton.names == m.skeleton.names
    both = rename_joints(ns, {"mixamorig:J1": "a:Hand"}, strip_namespace=True)  # the rename first, then the strip
    assert both.skeleton.names == ("J0", "Hand", "J2", "J3") and np.array_equal(both.values, m.values)
    with pytest.raises(BvhError, match=r"t\.bvh: no joint named 'J9' to rename"):
        rename_joints(m, {"J9": "x"})
    with pytest.raises(BvhError, match=r"t\.bvh: joints 'J0' and 'J1' would both be named 'J0'"):
        rename_joints(m, {"J1": "J0"})
    with pytest.raises(BvhError, match="a BVH joint name is one word"):
        rename_joints(m, {"J1": "left hand"})


def test_a_body_that_does_not_stand_along_y_is_named_with_the_turn_that_fixes_it(builtin_corpus_dir):
    """Standing: nothing. Exported Z up (rest pose and motion lying along Y): the axis, with the sign that puts the head
    above the feet (read from the joints' names). Turned the wrong way: its head below its feet, and the other sign."""
    take = Corpus.load(builtin_corpus_dir).takes[0].motion
    assert orientation_warnings(take) == []
    for made_with, fix in (("-z", "z"), ("z", "-z"), ("x", "-x")):  # exported with the file's up along `fix`
        export = to_y_up(take, made_with)
        (text,) = orientation_warnings(export)
        assert f"a capture with {fix[-1].upper()} up?" in text and f"give `up` {fix} to turn it" in text
        assert orientation_warnings(to_y_up(export, fix)) == []
    (text,) = orientation_warnings(to_y_up(to_y_up(take, "-z"), "-z"), "-z")  # turned with the wrong sign
    assert "turned with `up` -z: its head is below its feet" in text and "give `up` z" in text
    (text,) = orientation_warnings(to_y_up(take, "-y"))
    assert "its head is below its feet" in text and "give `up` -y" in text


def test_a_wide_pose_on_a_standing_rest_pose_is_not_taken_for_z_up(builtin_corpus_dir):
    """The motion alone can span less along Y than along X (a wide crouch, legs spread in a dance: the adversarial
    pass's false alarms at ratios 0.45–0.52); where the rest pose stands, that is not said to lie. Leaned over by its
    root (Y/X 0.47 at 70°) it is not said to lie; on its side (0.28 at 90°, under half the ratio) it is."""
    take = Corpus.load(builtin_corpus_dir).takes[0].motion
    assert take.skeleton.channels[0][3] == "Zrotation"  # R_z first: adding θ turns the whole body about Z
    for lean, said in ((70.0, False), (90.0, True)):
        v = take.values.copy()
        v[:, 3] += lean
        assert bool(orientation_warnings(type(take)(take.skeleton, v, take.frame_time))) is said


def test_a_two_joint_body_exported_z_up_is_named(rng):
    text = ("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation\n"
            " JOINT Head\n {\n  OFFSET 0 0 60\n  CHANNELS 3 Zrotation Xrotation Yrotation\n  End Site\n  {\n   OFFSET 0 0 20\n"
            "  }\n }\n}\nMOTION\nFrames: 2\nFrame Time: 0.0333333\n0 0 90 0 0 0 0 0 0\n0 0 90 0 0 0 0 0 0\n")
    (said,) = orientation_warnings(parse_bvh(text, "two.bvh"))
    assert "two.bvh: the body spans 0 along Y but 80 along Z" in said


def _mixamo_z_up(src, out):
    """The built-in takes as a Mixamo rig exported Z up: every joint 'mixamorig:NAME', the body turned up Z."""
    out.mkdir()
    for bvh in sorted(src.glob("take*.bvh")):
        m = parse_bvh(bvh.read_text(), str(bvh))
        m = to_y_up(rename_joints(m, {n: "mixamorig:" + n for n in m.skeleton.names}), "-z")
        (out / bvh.name).write_text(format_bvh(m))
    return sorted(str(p) for p in out.glob("take*.bvh"))


def test_import_of_a_mixamo_rig_exported_z_up_gives_the_corpus_back(builtin_corpus_dir, tmp_path, capsys):
    """A user's Z-up Mixamo export: imported as it is, both problems are said (with the flags that fix them); with
    `--up z --strip-namespace`, the corpus is the built-in one again — the same joints, positions to the BVH's digits,
    and the same catch factors from the hands."""
    files = _mixamo_z_up(builtin_corpus_dir, tmp_path / "export")
    labels = sorted(str(p) for p in builtin_corpus_dir.glob("take*.lab") if ".aligned" not in p.name)
    assert main(["corpus", "import", *files, "-o", str(tmp_path / "as_is")]) == 0
    err = capsys.readouterr().err
    assert "a capture with Z up? mrhmm's floor and gravity are along Y; give --up z" in err
    assert "no joint named LeftHand, RightHand, LeftFoot, RightFoot" in err and "import with --strip-namespace" in err

    out = tmp_path / "mine"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # nothing left to warn about
        assert main(["corpus", "import", *files, "--labels", *labels, "-o", str(out), "--up", "z", "--strip-namespace"]) == 0
    assert "warning" not in capsys.readouterr().err
    mine, orig = Corpus.load(out), Corpus.load(builtin_corpus_dir)
    assert mine.meta["up"] == "z" and mine.meta["strip_namespace"] is True
    for a, b in zip(mine.takes, orig.takes):
        assert a.motion.skeleton.names == b.motion.skeleton.names
        assert np.abs(a.motion.positions() - b.motion.positions()).max() < 1e-3  # BVH text keeps 6 decimals
    from mrhmm.catch.hands import factors_from_hands

    assert np.allclose(factors_from_hands(mine), factors_from_hands(orig), atol=1e-2)


def test_import_renames_by_the_map_given(builtin_corpus_dir, tmp_path, capsys):
    src = sorted(str(p) for p in builtin_corpus_dir.glob("take0[12].bvh"))
    assert main(["corpus", "import", *src, "-o", str(tmp_path / "r"), "--rename", "LeftHand=l_hand, RightHand=r_hand"]) == 0
    assert "no joint named LeftHand, RightHand: " in capsys.readouterr().err  # the catch's names gone: said
    names = Corpus.load(tmp_path / "r").takes[0].motion.skeleton.names
    assert "l_hand" in names and "r_hand" in names and "LeftHand" not in names
    assert main(["corpus", "import", *src, "-o", str(tmp_path / "bad"), "--rename", "LeftHand"]) == 2
    assert "--rename: 'LeftHand' is not OLD=NEW" in capsys.readouterr().err
    assert main(["corpus", "import", *src, "-o", str(tmp_path / "bad"), "--rename", "Nope=x"]) == 2
    assert "take01.bvh: no joint named 'Nope' to rename" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()


def test_import_says_when_a_files_length_unit_looks_wrong(builtin_corpus_dir, tmp_path, capsys):
    """A mm file read as cm is a body ten times a person's height, and mm and cm files given together are bodies of
    ten times each other's height: both are said on import (the files carry no unit), a corpus of people is not."""
    from dataclasses import replace

    take = parse_bvh((builtin_corpus_dir / "take02.bvh").read_text(), "take02.bvh")
    v = take.values.copy()
    v[:, :3] *= 10  # the same capture in mm
    sk = replace(take.skeleton, offsets=take.skeleton.offsets * 10, end_offsets=take.skeleton.end_offsets * 10)
    (tmp_path / "mm.bvh").write_text(format_bvh(type(take)(sk, v, take.frame_time)))
    cm = [str(builtin_corpus_dir / "take01.bvh"), str(builtin_corpus_dir / "take03.bvh")]
    assert main(["corpus", "import", *cm, "-o", str(tmp_path / "ok")]) == 0
    assert "warning" not in capsys.readouterr().err
    assert main(["corpus", "import", *cm, str(tmp_path / "mm.bvh"), "-o", str(tmp_path / "mixed")]) == 0
    err = capsys.readouterr().err
    assert "mm.bvh: the body stands 1732 cm" in err and "not a person's 50–300 cm" in err and "(--unit-cm ≈ 0.098" in err
    assert "mm.bvh: the body stands 10.2× as tall as in" in err and "files in different length units?" in err
    assert main(["corpus", "import", str(tmp_path / "mm.bvh"), "-o", str(tmp_path / "mm"), "--unit-cm", "0.1"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_import_names_and_flags_that_would_not_read_back_are_refused_or_kept(builtin_corpus_dir, tmp_path, capsys):
    """The adversarial pass: a new name beyond U+FFFF wrote a corpus.toml TOML refuses (JSON's surrogate escapes),
    a name with a brace a BVH that did not read back, both after the files were written; `--up -z` was taken for an
    option; a second --rename silently replaced the first; --joints that left the hands out was blamed on the names."""
    take = str(builtin_corpus_dir / "take01.bvh")
    assert main(["corpus", "import", take, "-o", str(tmp_path / "emoji"), "--rename", "Neck=N🙂ck", "--rename", "Head=Kopf"]) == 0
    c = Corpus.load(tmp_path / "emoji")
    assert c.meta["rename"] == {"Neck": "N🙂ck", "Head": "Kopf"} and {"N🙂ck", "Kopf"} <= set(c.takes[0].motion.skeleton.names)
    capsys.readouterr()
    for bad in ("Head=Head}", "Head={", "Head=a\x01b", "Head=a\u200bb"):
        assert main(["corpus", "import", take, "-o", str(tmp_path / "bad"), "--rename", bad]) == 2
        assert "a BVH joint name is one word of printable characters without '{' or '}'" in capsys.readouterr().err
        assert not (tmp_path / "bad").exists()
    export = tmp_path / "zdown.bvh"
    export.write_text(format_bvh(to_y_up(parse_bvh(Path(take).read_text(), take), "z")))  # up along -Z in the file
    assert main(["corpus", "import", str(export), "-o", str(tmp_path / "turned"), "--up", "-z"]) == 0
    assert "warning" not in capsys.readouterr().err and Corpus.load(tmp_path / "turned").meta["up"] == "-z"
    assert main(["corpus", "import", str(export), "-o", str(tmp_path / "wrong"), "--up", "z"]) == 0
    assert "turned with --up z: its head is below its feet" in capsys.readouterr().err
    assert main(["corpus", "import", take, "-o", str(tmp_path / "few"), "--joints", "Hips,LowerBack"]) == 0
    assert "--joints leaves out LeftHand, RightHand, LeftFoot, RightFoot" in capsys.readouterr().err
    ns = tmp_path / "ns.bvh"
    m = parse_bvh(Path(take).read_text(), take)
    ns.write_text(format_bvh(rename_joints(m, {n: "mixamorig:" + n for n in m.skeleton.names})))
    assert main(["corpus", "import", str(ns), "-o", str(tmp_path / "x"), "--strip-namespace", "--joints", "mixamorig:Head"]) == 2
    assert "--joints names the joints as --rename and --strip-namespace leave them" in capsys.readouterr().err


def test_info_of_a_bvh_says_its_extent_and_what_import_will_need(builtin_corpus_dir, tmp_path, capsys):
    """`mrhmm info FILE.bvh` before any import: the body's extent along each axis, and the same notes as import (the
    up axis, the catch's joint names), with the flags that fix them."""
    (export,) = _mixamo_z_up(builtin_corpus_dir, tmp_path / "export")[:1]
    assert main(["info", export]) == 0
    out = capsys.readouterr().out
    assert "extent       X 48.14, Y 38.17, Z 169.4" in out
    assert "a capture with Z up? mrhmm's floor and gravity are along Y; give --up z to turn it" in out
    assert "its joints carry a namespace ('mixamorig:LeftHand'): import with --strip-namespace" in out
    assert main(["info", str(builtin_corpus_dir / "take01.bvh")]) == 0
    out = capsys.readouterr().out
    assert "extent       X 48.14, Y 169.4, Z 38.17" in out and "warning" not in out

"""BVH reading, writing, joint selection: against pybvh, scipy and round trips."""

import warnings

import numpy as np
import pybvh
import pytest
from _helpers import CMU_CASES, ORDERS, cmu, random_bvh_text

from mrhmm import BvhError, format_bvh, parse_bvh, read_bvh, write_bvh


def pybvh_joint_positions(path):
    b = pybvh.read_bvh_file(path)
    names = [n.name for n in b.nodes]
    joints = [k for k, n in enumerate(b.nodes) if not n.name.startswith("EndSite")]
    return b.node_positions()[:, joints], [names[k] for k in joints]


@pytest.mark.parametrize("path", CMU_CASES, ids=lambda p: p.name)
def test_cmu_fk_matches_pybvh(path):
    m = read_bvh(path)
    ref, names = pybvh_joint_positions(path)
    assert list(m.skeleton.names) == names
    np.testing.assert_allclose(m.positions(), ref, atol=1e-9)


def test_cmu_file_description():
    m = read_bvh(cmu("143_20"))
    assert m.n_frames == 163 and m.skeleton.n_joints == 31
    assert m.frame_time_text == ".0333333"
    assert {m.skeleton.rotation_order(j) for j in range(31)} == {"ZYX"}


@pytest.mark.parametrize("rot_first", [False, True])
def test_generated_files_match_pybvh(tmp_path, rng, rot_first):
    path = tmp_path / "g.bvh"
    path.write_text(random_bvh_text(rng, n_joints=14, n_frames=7, rotation_first_root=rot_first))
    m = read_bvh(path)
    ref, _ = pybvh_joint_positions(path)
    np.testing.assert_allclose(m.positions(), ref, atol=1e-8)


def test_round_trip_reproduces_channels_and_frame_time(tmp_path, rng):
    src = tmp_path / "a.bvh"
    src.write_text(random_bvh_text(rng, n_joints=10, n_frames=9, rotation_first_root=True))
    m = read_bvh(src)
    out = tmp_path / "b.bvh"
    write_bvh(m, out, precision=6)
    m2 = read_bvh(out)
    assert m2.frame_time_text == "0.0333333"
    for j, name in enumerate(m.skeleton.names):
        j2 = m2.skeleton.index(name)
        for c in m.skeleton.channels[j]:
            np.testing.assert_allclose(m2.channel(name, c), m.channel(name, c), atol=5e-7)
        assert m2.skeleton.rotation_order(j2) == m.skeleton.rotation_order(j)
    np.testing.assert_allclose(m2.positions(), m.positions(), atol=1e-4)
    # written layout: root positions first, three rotations everywhere else
    assert m2.skeleton.channels[0][:3] == ("Xposition", "Yposition", "Zposition")
    assert all(len(c) == 3 for c in m2.skeleton.channels[1:])
    # and a second write is byte-identical
    assert format_bvh(m2) == out.read_text()


@pytest.mark.parametrize("path", CMU_CASES, ids=lambda p: p.name)
def test_cmu_round_trip_exact(path):
    m = read_bvh(path)
    m2 = parse_bvh(format_bvh(m, precision=4))
    np.testing.assert_allclose(m2.values, m.values, atol=5e-5)


def test_whitespace_and_number_formats():
    text = ("HIERARCHY\r\nROOT  Hips\t{\n OFFSET 0 0 0\nCHANNELS 6 Xposition Yposition Zposition zrotation XROTATION Yrotation\n"
            "JOINT Leg{OFFSET 1e0 -2.5E+1 .5 CHANNELS 3 Zrotation Xrotation Yrotation End Site { OFFSET 0 -10 0 } }\n}\n"
            "MOTION\nFrames:   2\nFrame Time:\t0.008333\n\n1 2 3 4 5 6 7 8 9\n  -1.0e1\t+2 3. 0 0 0 0 0 0  \n")
    m = parse_bvh(text)
    assert m.skeleton.names == ("Hips", "Leg") and m.skeleton.channels[0][3:] == ("Zrotation", "Xrotation", "Yrotation")
    np.testing.assert_allclose(m.skeleton.offsets[1], [1, -25, 0.5])
    np.testing.assert_allclose(m.values[1, :3], [-10, 2, 3])
    assert m.frame_time_text == "0.008333"


def test_mixed_orders_within_one_file(rng):
    m = parse_bvh(random_bvh_text(rng, n_joints=6, orders=ORDERS))
    assert sorted(m.skeleton.rotation_order(j) for j in range(6)) == sorted(ORDERS)


@pytest.mark.parametrize("path", CMU_CASES, ids=lambda p: p.name)
def test_select_moving_joints_keeps_positions(path):
    m = read_bvh(path)
    moving = m.moving_joints()
    assert len(moving) == 19
    s = m.select_joints(moving)
    assert s.skeleton.n_joints == 19 and s.skeleton.n_channels == 60
    idx = [m.skeleton.index(n) for n in s.skeleton.names]
    np.testing.assert_allclose(s.positions(), m.positions()[:, idx], atol=1e-9)
    # hands and head keep an End Site where their removed child was, so every bone can be drawn
    ends = {s.skeleton.names[p] for p in s.skeleton.end_parents}
    assert {"LeftHand", "RightHand", "Head", "LeftFoot", "RightFoot"} <= ends


def test_select_folds_constant_rotation_of_removed_joint():
    text = """HIERARCHY
ROOT R
{
 OFFSET 0 0 0
 CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
 JOINT Fixed
 {
  OFFSET 0 5 0
  CHANNELS 3 Zrotation Xrotation Yrotation
  JOINT C
  {
   OFFSET 0 5 0
   CHANNELS 3 Xrotation Yrotation Zrotation
   End Site
   {
    OFFSET 3 0 0
   }
  }
 }
}
MOTION
Frames: 3
Frame Time: 0.04
0 0 0 10 20 30 90 0 0 5 10 15
1 2 3 -10 5 0 90 0 0 50 -20 35
0 0 1 0 0 0 90 0 0 0 0 0
"""
    m = parse_bvh(text)
    s = m.select_joints(["C"])
    assert s.skeleton.names == ("R", "C")
    np.testing.assert_allclose(s.positions(), m.positions()[:, [0, 2]], atol=1e-9)
    np.testing.assert_allclose(s.end_site_positions(), m.end_site_positions(), atol=1e-9)
    rotating = text.replace("1 2 3 -10 5 0 90 0 0", "1 2 3 -10 5 0 80 0 0")
    with pytest.raises(BvhError, match="cannot fold away .* rotates over the motion"):
        parse_bvh(rotating).select_joints(["C"])


def test_warns_on_nonzero_root_offset_and_child_positions(tmp_path):
    text = """HIERARCHY
ROOT R
{
 OFFSET 1 0 0
 CHANNELS 3 Zrotation Xrotation Yrotation
 JOINT C
 {
  OFFSET 0 5 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  End Site
  {
   OFFSET 0 1 0
  }
 }
}
MOTION
Frames: 1
Frame Time: 0.04
0 0 0 0 7 0 0 0 0
"""
    p = tmp_path / "w.bvh"
    p.write_text(text)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = read_bvh(p)
    msgs = " ".join(str(w.message) for w in caught)
    assert "ROOT OFFSET" in msgs and "below the root" in msgs
    # the child's position channel replaces its OFFSET; the root without position channels sits at its OFFSET
    np.testing.assert_allclose(m.positions()[0], [[1, 0, 0], [1, 7, 0]])
    n = m.normalized()
    np.testing.assert_allclose(n.positions(), m.positions())
    assert n.skeleton.channels[1] == ("Zrotation", "Xrotation", "Yrotation")


def test_files_with_one_header_do_not_share_a_skeleton(tmp_path):
    """The parser reuses a parsed HIERARCHY for files with the same header text, but each motion gets arrays of its
    own: changing one file's offsets in place changes no other file's, nor a later read of the same file."""
    from mrhmm.io.bvh import read_bvh_header

    text = random_bvh_text(np.random.default_rng(7), n_joints=4, n_frames=3)
    for name in ("a.bvh", "b.bvh"):
        (tmp_path / name).write_text(text)
    a, b = read_bvh(tmp_path / "a.bvh"), read_bvh(tmp_path / "b.bvh")
    want = b.skeleton.offsets.copy()
    a.skeleton.offsets[1] *= 2.0
    np.testing.assert_array_equal(b.skeleton.offsets, want)
    np.testing.assert_array_equal(read_bvh(tmp_path / "a.bvh").skeleton.offsets, want)
    np.testing.assert_array_equal(read_bvh_header(tmp_path / "b.bvh").skeleton.offsets, want)


def test_normalized_is_c_ordered_and_a_header_stays_a_header(tmp_path):
    from mrhmm.io.bvh import read_bvh_header

    text = random_bvh_text(np.random.default_rng(8), n_joints=4, n_frames=5)
    (tmp_path / "m.bvh").write_text(text)
    n = read_bvh(tmp_path / "m.bvh").normalized()
    assert n.values.flags.c_contiguous and n.has_values
    header = read_bvh_header(tmp_path / "m.bvh").normalized()
    assert not header.has_values and header.n_frames == 5 and header.skeleton.n_channels == n.skeleton.n_channels


def test_motion_line_detection_equals_the_word_rule(rng):
    """``_is_motion`` looks only at a line's start; it must agree with the rule it shortcuts — the first word, with
    braces split off, is MOTION in any case — on lines built from braces, whitespace and MOTION-like words."""
    from mrhmm.io.bvh import _is_motion, _words

    parts = ["MOTION", "motion", "MoTiOn", "MOTIONS", "MOTIO", "M", "m", "{", "}", " ", "\t", "\x1c", "\u00a0", "x", "ｍotion", "Frames:"]
    for _ in range(3000):
        line = "".join(rng.choice(parts, size=int(rng.integers(0, 5))))
        words = _words(line)
        assert _is_motion(line) == (bool(words) and words[0].upper() == "MOTION"), repr(line)


@pytest.mark.parametrize("frame_time, fps", [(0.0333333, 30.0), (0.0166667, 60.0), (0.0041667, 240.0), (0.008333, 120.0),
                                             (0.0333667, 29.97), (0.04, 25.0), (1 / 7.5, 7.5)])
def test_the_frame_rate_shown_is_the_one_meant(frame_time, fps):
    """OUT.json and the viewer said 30.000030000029998 for a Frame Time of 0.0333333, and six digits alone 59.9999
    for the 0.0166667 mrhmm writes for 60 fps."""
    from mrhmm.motion.motion import frame_rate

    assert frame_rate(frame_time) == fps

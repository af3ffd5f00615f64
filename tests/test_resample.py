"""Resampling a motion to another frame rate (slerp per joint), and `corpus import --fps` making one corpus of files
recorded at different rates."""

import numpy as np
import pytest
from _helpers import random_bvh_text
from scipy.spatial.transform import Rotation

from mrhmm import Corpus, MrhmmError
from mrhmm.cli import main
from mrhmm.io.bvh import format_bvh, parse_bvh
from mrhmm.motion.motion import Motion
from mrhmm.motion.resample import resample

ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def test_every_fourth_frame_of_120_fps_is_the_files_own_at_30(rng):
    m = parse_bvh(random_bvh_text(rng, n_joints=6, n_frames=44), "t.bvh").normalized()
    m = Motion(m.skeleton, m.values, 1 / 120, None, "t.bvh")
    r = resample(m, 30)
    assert r.n_frames == 11 and np.isclose(r.frame_time, 1 / 30)
    assert np.array_equal(r.values, m.values[::4])  # exactly: no angle re-derived where a frame falls on one


@pytest.mark.parametrize("order", ORDERS)
def test_a_turn_at_constant_speed_stays_one_between_the_files_frames(rng, order):
    """The oracle: a joint turning about one fixed axis at a constant rate, and a root moving in a line, resampled at
    a rate that puts new frames between the old ones (30 → 45 fps). Slerp of a rotation about one axis is the angle
    interpolated linearly, so every new frame is the closed form at its time; and each joint's world position is the
    original's FK at that time (computed on the finely sampled motion)."""
    m = parse_bvh(random_bvh_text(rng, n_joints=4, n_frames=2, orders=[order]), "t.bvh").normalized()
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)

    def at(t: np.ndarray) -> np.ndarray:  # the motion's channels at times t (s): every joint turning about `axis`
        v = np.zeros((len(t), m.values.shape[1]))
        v[:, :3] = np.outer(t, [10.0, -3.0, 25.0])
        for j in range(m.skeleton.n_joints):
            o = m.skeleton.rotation_order(j)
            turn = Rotation.from_rotvec(np.outer(40.0 * (j + 1) * t, axis), degrees=True).as_euler(o, degrees=True)
            v[:, 3 + 3 * j : 6 + 3 * j] = np.unwrap(turn, period=360.0, axis=0)  # as a capture writes it: no jumps
        return v

    t30 = np.arange(31) / 30
    r = resample(Motion(m.skeleton, at(t30), 1 / 30, None, "t.bvh"), 45)
    t45 = np.arange(r.n_frames) / 45
    assert r.n_frames == 46  # 31 frames of 1/30 s last 1.033 s: 46.5 frames at 45 fps, a tie rounded down
    truth = Motion(m.skeleton, at(t45), 1 / 45)
    np.testing.assert_allclose(r.positions(), truth.positions(), atol=1e-9)
    np.testing.assert_allclose(r.end_site_positions(), truth.end_site_positions(), atol=1e-9)
    assert np.abs(np.diff(r.values[:, 3:], axis=0)).max() < 180  # unwrapped: no whole turns between frames


def test_a_channel_past_a_whole_turn_keeps_its_turn_count(rng):
    m = parse_bvh(random_bvh_text(rng, n_joints=2, n_frames=2, orders=["ZXY"]), "t.bvh").normalized()
    v = np.repeat(m.values[:1], 61, axis=0)
    v[:, 3:] = 0.0
    v[:, 3] = np.linspace(400.0, 700.0, 61)  # a yaw written past 360, as an unwrapped file has it
    r = resample(Motion(m.skeleton, v, 1 / 60, None, "t.bvh"), 40)
    np.testing.assert_allclose(r.values[:, 3], np.linspace(400.0, 700.0, r.n_frames), atol=1e-9)


@pytest.mark.parametrize("fps", [0, 0.5, 1e-300, -30, float("nan"), float("inf"), 5000, True, "30", 10**400])
def test_a_frame_rate_out_of_bounds_is_refused_by_name(rng, fps):
    m = parse_bvh(random_bvh_text(rng), "t.bvh")
    with pytest.raises(MrhmmError, match="`fps` must be a number of frames per second"):
        resample(m, fps)


def test_import_makes_one_corpus_of_files_at_different_rates(builtin_corpus_dir, tmp_path, capsys):
    """A 60 fps take beside 30 fps ones is refused (a corpus has one rate) unless --fps resamples them all; the
    labels (in seconds) fit the resampled take, and the 60 fps copy of a take comes back as that take."""
    take = parse_bvh((builtin_corpus_dir / "take02.bvh").read_text(), "take02.bvh").normalized()
    fine = resample(take, 60)
    (tmp_path / "take02_60.bvh").write_text(format_bvh(fine))
    files = [str(builtin_corpus_dir / "take01.bvh"), str(tmp_path / "take02_60.bvh")]
    labels = [str(builtin_corpus_dir / "take01.lab"), str(builtin_corpus_dir / "take02.lab")]
    assert main(["corpus", "import", *files, "--labels", *labels, "-o", str(tmp_path / "no")]) == 2
    assert "a corpus has one frame rate" in capsys.readouterr().err
    assert main(["corpus", "import", *files, "--labels", *labels, "-o", str(tmp_path / "c"), "--fps", "30"]) == 0
    c = Corpus.load(tmp_path / "c")
    assert c.meta["fps"] == 30.0 and all(np.isclose(t.motion.frame_time, 1 / 30) for t in c.takes)
    back = c.takes[1].motion
    assert back.n_frames == take.n_frames and sum(s.length for s in c.takes[1].segments) == take.n_frames
    assert np.abs(back.positions() - take.positions()).max() < 1e-3  # every other 60 fps frame: the take's own
    assert main(["corpus", "import", *files, "-o", str(tmp_path / "bad"), "--fps", "0"]) == 2
    assert "--fps must be a number of frames per second from 1 to 1000, got 0.0" in capsys.readouterr().err


@pytest.mark.parametrize("order", ORDERS)
def test_the_channels_follow_the_files_branch_of_euler_angles(rng, order):
    """A rotation has two sets of Tait–Bryan angles; scipy gives the one whose middle angle is within ±90°. A file
    whose middle angle runs beyond 90° (valid BVH, common in captures) came back alternating between the two, a jump
    of ~180° a frame where the file moved 0.5° (the adversarial pass). Now the file's own branch is followed: the
    channels change as smoothly as the file's, and the joints sit where the rotations put them."""
    m = parse_bvh(random_bvh_text(rng, n_joints=3, n_frames=2, orders=[order]), "t.bvh").normalized()
    t = np.arange(60)
    v = np.repeat(m.values[:1], 60, axis=0)
    v[:, 3:] = 0.0
    for j in range(m.skeleton.n_joints):
        v[:, 3 + 3 * j : 6 + 3 * j] = np.column_stack([10 + 0.3 * t, 100 + 0.2 * t, -20 + 0.5 * t])  # middle past 90°
    src = Motion(m.skeleton, v, 1 / 60, None, "t.bvh")
    for fps in (30, 25, 45):
        r = resample(src, fps)
        assert np.abs(np.diff(r.values[:, 3:], axis=0)).max() < 2.0 * 60 / fps  # the file's own speed (≤ 0.5° a frame)
        times = np.arange(r.n_frames) / fps * 60
        truth = Motion(m.skeleton, np.column_stack([np.interp(times, t, c) for c in v.T]), 1 / fps)  # linear per channel:
        np.testing.assert_allclose(r.positions(), truth.positions(), atol=0.05)  # the slerp differs by a hair only


def test_a_frame_time_of_a_few_digits_keeps_the_files_frames_exactly(rng):
    """0.0083333 s is 120 fps as files write it (frame_rate); at 30 fps every 4th frame is the file's own, exactly
    (with the written frame time itself, 1 frame in 120 was: the ratio 4.000016 drifts off whole frames)."""
    m = parse_bvh(random_bvh_text(rng, n_joints=4, n_frames=240), "t.bvh").normalized()
    r = resample(Motion(m.skeleton, m.values, 0.0083333, "0.0083333", "t.bvh"), 30)
    assert r.n_frames == 60 and np.array_equal(r.values, m.values[::4])


def test_a_single_frame_is_held_for_the_takes_duration(rng):
    m = parse_bvh(random_bvh_text(rng, n_joints=3, n_frames=1), "t.bvh").normalized()
    r = resample(Motion(m.skeleton, m.values, 1 / 30, None, "t.bvh"), 120)
    assert r.n_frames == 4 and np.array_equal(r.values, np.repeat(m.values, 4, axis=0))


def test_a_channel_the_file_wraps_at_180_wraps_where_it_does_and_nowhere_else(rng):
    """A yaw written wrapped to ±180° (as CMU's files are): the resampled channel jumps by a turn only where the file's
    does (the review: with a guide unwrapped over the take, a jump every frame or two after the file's first wrap)."""
    m = parse_bvh(random_bvh_text(rng, n_joints=2, n_frames=2, orders=["ZXY"]), "t.bvh").normalized()
    v = np.repeat(m.values[:1], 90, axis=0)
    v[:, 3:] = 0.0
    v[:, 3] = (150.0 + 5.0 * np.arange(90) + 180.0) % 360.0 - 180.0  # 150, 155, …, 175, -180, -175, … wrapped 2×
    src = Motion(m.skeleton, v, 1 / 30, None, "t.bvh")
    wraps = int((np.abs(np.diff(v[:, 3])) > 180).sum())
    for fps in (45, 60, 24):
        r = resample(src, fps)
        assert int((np.abs(np.diff(r.values[:, 3:], axis=0)) > 180).sum()) == wraps == 2


def test_a_joint_held_at_gimbal_lock_keeps_its_channels_smooth(rng):
    """At gimbal lock (the middle angle exactly 90°) only a ± c is fixed, and scipy folds both into a, setting c to
    0: the channels jumped ~30° a frame though the rotation was right. c is now kept at the file's, a solved for."""
    m = parse_bvh(random_bvh_text(rng, n_joints=2, n_frames=2, orders=["ZXY"]), "t.bvh").normalized()
    t = np.arange(40)
    v = np.repeat(m.values[:1], 40, axis=0)
    v[:, 3:] = 0.0
    v[:, 6:9] = np.column_stack([30 + 0.5 * t, np.full(40, 90.0), 20 + 0.3 * t])  # the child joint, locked
    src = Motion(m.skeleton, v, 1 / 30, None, "t.bvh")
    r = resample(src, 45)
    assert np.abs(np.diff(r.values[:, 6:9], axis=0)).max() < 1.0
    times = np.arange(r.n_frames) / 45 * 30
    truth = Motion(m.skeleton, np.column_stack([np.interp(times, t, c) for c in v.T]), 1 / 45)
    np.testing.assert_allclose(r.end_site_positions(), truth.end_site_positions(), atol=1e-6)  # a − c linear: slerp's too


def test_numpy_frame_rates_and_header_only_motions(rng):
    m = parse_bvh(random_bvh_text(rng, n_joints=2, n_frames=30), "t.bvh").normalized()
    assert resample(m, np.int64(60)).n_frames == resample(m, 60.0).n_frames == 60
    header = Motion(m.skeleton, np.zeros((30, 0)), m.frame_time)  # as Corpus.load(motions=False) has them
    assert resample(header, 60).n_frames == 60 and not resample(header, 60).has_values


@pytest.mark.parametrize("order", ORDERS)
@pytest.mark.parametrize("lock, da, dc", [(90, 1, 1), (90, 1, -1), (-90, 1, 1), (-90, -1, 1)])
def test_passing_near_gimbal_lock_between_frames_keeps_the_outer_angles_smooth(rng, order, lock, da, dc):
    """The middle angle crossing ±90° between two of the file's frames: slerp passes 0.01° from lock, where a and c
    of the decomposition swing by ~90° (the third review's spike of 90.5° in one frame, in every order). Within 2° of
    lock the file's own angles are kept where their rotation is within 0.05° of slerp's."""
    m = parse_bvh(random_bvh_text(rng, n_joints=2, n_frames=2, orders=[order]), "t.bvh").normalized()
    t = np.arange(30)
    v = np.repeat(m.values[:1], 30, axis=0)
    v[:, 3:] = 0.0
    v[:, 6:9] = np.column_stack([10 + da * t, lock - 29 + 2 * t, 30 + dc * t])  # b crosses lock between frames
    r = resample(Motion(m.skeleton, v, 1 / 30, None, "t.bvh"), 60)
    assert np.abs(np.diff(r.values[:, 6:9], axis=0)).max() < 2.0
    times = np.arange(r.n_frames) / 2
    guide = Motion(m.skeleton, np.column_stack([np.interp(times, t, c) for c in v.T]), 1 / 60)
    np.testing.assert_allclose(r.end_site_positions(), guide.end_site_positions(), atol=0.05)


def test_frames_past_the_files_last_hold_its_values(rng):
    """A new frame past the file's last time holds that pose with the file's own values (it was the guide's, a turn
    off where the file's last step wraps: -179.5 came out 180.5; a yaw of 600 came out 240)."""
    m = parse_bvh(random_bvh_text(rng, n_joints=2, n_frames=2, orders=["ZXY"]), "t.bvh").normalized()
    v = np.repeat(m.values[:1], 4, axis=0)
    v[:, 3:] = 0.0
    v[:, 3] = [0.0, 200.0, 400.0, 600.0]
    r = resample(Motion(m.skeleton, v, 1 / 30, None, "t.bvh"), 60)
    assert r.n_frames == 8 and np.array_equal(r.values[-1], v[-1]) and np.array_equal(r.values[-2], v[-1])

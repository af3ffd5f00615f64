"""The simulated performer: contact, holding, anatomy, planted feet, smoothness, determinism, ground truth."""

import contextlib
import filecmp
import sys
import tomllib

import numpy as np
import pytest
from _helpers import sigint_for_children

from mrhmm import Corpus
from mrhmm.cli import main
from mrhmm.sim import BALL_RADIUS, GRAVITY, ground_truth, perform, simulate_takes
from mrhmm.sim.body import J
from mrhmm.sim.performer import Style


@pytest.fixture(scope="module")
def takes():
    return simulate_takes(14, seed=0)


def test_paper_scale(takes):
    assert 1300 <= sum(p.motion.n_frames for p in takes) <= 1600
    for p in takes:
        assert [s.name for s in p.segments] == ["stay", "prep", "catch", "keep", "throw", "follow", "stay"]
        assert p.segments[3].start == p.contact_frame


def test_palms_meet_the_ball_at_contact(takes):
    for p in takes:
        assert p.contact_error < 1.0
        np.testing.assert_allclose(p.ball[p.contact_frame], p.catch_position, atol=1e-9)


def test_hands_hold_the_ball_through_keep(takes):
    for p in takes:
        keep = slice(p.segments[3].start, p.segments[3].end)
        mid = p.hand_points[keep].mean(axis=1)
        assert np.linalg.norm(mid - p.ball[keep], axis=1).max() < 1.0
        gap = np.linalg.norm(p.hand_points[keep, 0] - p.hand_points[keep, 1], axis=1)
        assert np.abs(gap - 2 * BALL_RADIUS).max() < 1.5


def angles(p):
    return p.motion.values[:, 3:].reshape(p.motion.n_frames, -1, 3)  # (F, J, [Z, X, Y])


def test_elbows_and_knees_are_hinges_that_never_bend_backwards(takes):
    for p in takes:
        a = angles(p)
        for name, axis, sign in (("LeftForeArm", 2, -1), ("RightForeArm", 2, 1), ("LeftLeg", 1, 1), ("RightLeg", 1, 1)):
            other = [k for k in range(3) if k != axis]
            assert np.abs(a[:, J[name], other]).max() < 1.0, name  # a pure hinge (noise only)
            flex = sign * a[:, J[name], axis]
            assert flex.min() > -1.0 and flex.max() < 150.0, name


def test_feet_stay_planted_unless_stepping(takes):
    for p in takes:
        sk = p.motion.skeleton
        toes = p.motion.end_site_positions()[:, [sk.end_site("LeftFoot"), sk.end_site("RightFoot")]]
        moved = np.linalg.norm(toes - toes[:1], axis=2).max(axis=0)
        if abs(p.catch_position[0]) <= 25.0:  # no side step for a ball in front
            assert moved.max() < 1.5
        else:  # only the foot on the ball's side steps; the other stays put
            far = 1 if p.catch_position[0] > 0 else 0
            assert moved[far] < 1.5
            assert moved[1 - far] > 2.0


def test_no_jumps_in_position_or_velocity(takes):
    for p in takes:
        pos = np.concatenate([p.motion.positions(), p.motion.end_site_positions()], axis=1)
        assert np.linalg.norm(np.diff(pos, axis=0), axis=2).max() < 30.0  # cm per frame (9 m/s: the throwing hand)
        assert np.linalg.norm(np.diff(pos, 2, axis=0), axis=2).max() < 25.0  # cm per frame²
        assert np.abs(np.diff(angles(p), axis=0)).max() < 90.0


def test_ball_is_ballistic_in_flight(takes):
    p = takes[0]
    ft = p.motion.frame_time
    flying = p.ball[p.contact_frame - 4 : p.contact_frame + 1]
    np.testing.assert_allclose(np.diff(flying, 2, axis=0), np.tile(GRAVITY * ft**2, (3, 1)), atol=1e-9)
    after = p.ball[p.release_frame + 1 : p.release_frame + 5]
    np.testing.assert_allclose(np.diff(after, 2, axis=0), np.tile(GRAVITY * ft**2, (2, 1)), atol=1e-9)


def test_ground_truth_any_frame_count():
    f = np.array([10.0, 120.0, 45.0, 0.0, -350.0, -800.0])
    for n in (60, 100, 150):
        gt = ground_truth(f, frames=n)
        assert gt.motion.n_frames == n and gt.segments[-1].end == n
        assert gt.contact_error < 1e-6
    assert Style().noise_deg == 0
    faster = perform(f[:3], f[3:] * 1.5)
    slower = perform(f[:3], f[3:] * 0.5)
    assert faster.segments[2].length < slower.segments[2].length  # a faster ball gives a shorter catch


def test_synth_command_is_deterministic_and_loads(tmp_path, capsys):
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["synth", str(a), "--takes", "3", "--seed", "5"]) == 0
    assert main(["synth", str(b), "--takes", "3", "--seed", "5"]) == 0
    assert "takes        3" in capsys.readouterr().out
    for name in ("takes.csv", "take01.bvh", "take02.lab", "corpus.toml"):
        assert filecmp.cmp(a / name, b / name, shallow=False)
    c = Corpus.load(a)
    assert c.factor_names == ("catch_x", "catch_y", "catch_z", "vel_x", "vel_y", "vel_z")
    assert c.meta["units"] == "cm" and c.meta["seed"] == 5 and c.skeleton.n_joints == 19
    region = tomllib.loads((a / "corpus.toml").read_text())["region"]
    assert region["speed"] == [3, 12] and region["catch_y"] == [70, 180]  # the factors' units (it said 300-1200, cm/s)
    # the corpus' factors are the performance's: the palms' midpoint at the contact frame is the catch position
    take = c.takes[0]
    sk = take.motion.skeleton
    ends = take.motion.end_site_positions()[take.segments[3].start]
    hands = ends[[sk.end_site("LeftHand"), sk.end_site("RightHand")]].mean(axis=0)
    assert np.linalg.norm(hands - take.factors[:3]) < 1.0


def test_a_smaller_synth_over_an_earlier_one_names_the_takes_it_leaves(tmp_path, capsys):
    """5 takes over a synth corpus of 7: take06 and take07 were left beside the new corpus without a word; they are
    still left (removing them could not be made all-or-nothing, and they may be yours by now), and said."""
    out = tmp_path / "c"
    assert main(["synth", str(out), "--takes", "7", "--seed", "1"]) == 0
    assert main(["synth", str(out), "--takes", "5", "--seed", "2"]) == 0
    err = capsys.readouterr().err
    assert "the earlier corpus's 2 takes (take06 … take07) are left in the folder" in err and err.count("\n") == 1, err
    assert len(Corpus.load(out).takes) == 5 and (out / "take07.bvh").is_file()
    assert main(["synth", str(out), "--takes", "5", "--seed", "2"]) == 0  # the same size again: nothing to say
    assert capsys.readouterr().err == ""
    assert main(["synth", str(out), "--takes", "7", "--seed", "3"]) == 0  # the takes left are synth's own: no backups
    assert not list(out.glob("*.bak*")) and len(Corpus.load(out).takes) == 7


def test_no_joint_turns_more_than_20_degrees_between_frames():
    """#16: the built-in corpus must not trip training's gimbal-lock warning; no joint turns > 20° per frame (a few hundred takes)."""
    from mrhmm.motion.features import unwrap_degrees
    from mrhmm.motion.skeleton import euler_to_matrix

    for p in simulate_takes(200, seed=1):
        raw = p.motion.values[:, 3:]
        jumps = np.abs(np.diff(unwrap_degrees(raw), axis=0))  # what warn_euler_jumps sees (its limit: 60°)
        assert jumps.max() < 30.0, p.motion.source
        r = euler_to_matrix(raw.reshape(-1, 3), "ZXY").reshape(len(raw), -1, 3, 3)
        cos = (np.einsum("fjab,fjab->fj", r[:-1], r[1:]) - 1) / 2  # trace(R_f^T R_f+1) = Σ elementwise products
        turn = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        assert turn.max() <= 20.0, (p.motion.source, J and max(J, key=lambda n: turn[:, J[n]].max()), turn.max())


def _euler_continuous_numpy(mats, order):
    """The frame loop as it was written on numpy arrays (the oracle for the float version)."""
    from scipy.spatial.transform import Rotation

    e = Rotation.from_matrix(mats).as_euler(order, degrees=True)
    alt = np.stack([e[:, 0] + 180.0, 180.0 - e[:, 1], e[:, 2] + 180.0], axis=1)
    out = np.empty_like(e)
    prev = np.zeros(3)
    for f in range(len(e)):
        best = None
        for cand in (e[f], alt[f]):
            c = cand - 360.0 * np.round((cand - prev) / 360.0)
            if best is None or np.abs(c - prev).sum() < np.abs(best - prev).sum():
                best = c
        out[f] = prev = best
    return out


@pytest.mark.filterwarnings("ignore:Gimbal lock detected")  # scipy's, on the 90° turns: part of the test
@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YZX"])
def test_euler_continuous_matches_the_numpy_loop_bit_for_bit(order):
    """Random rotation walks (some through gimbal lock), identity frames and 180° turns: the same bits, signed zeros
    included (np.round(−0.2) is −0.0)."""
    from scipy.spatial.transform import Rotation

    from mrhmm.sim.performer import euler_continuous

    rng = np.random.default_rng(11)
    walks = [Rotation.from_rotvec(np.cumsum(rng.normal(0, s, (120, 3)), axis=0)).as_matrix() for s in (0.02, 0.3, 1.5)]
    walks.append(np.repeat(np.eye(3)[None], 5, axis=0))
    walks.append(Rotation.from_euler("y", np.array([0, 90, 179.9, 180, -180, -90, -0.0])[:, None], degrees=True).as_matrix())
    for mats in walks:
        got, want = euler_continuous(mats, order), _euler_continuous_numpy(mats, order)
        assert got.tobytes() == want.tobytes()


def test_ground_truth_takes_the_factors_by_name():
    """The factors as a mapping by name give the same performance as in order; a missing one is named."""
    from mrhmm import MrhmmError
    from mrhmm.sim import FACTOR_NAMES, ground_truth

    f = [5.0, 130.0, 45.0, 0.2, -4.0, -8.0]
    a, b = ground_truth(f, frames=90), ground_truth(dict(zip(FACTOR_NAMES, f)), frames=90)
    np.testing.assert_array_equal(a.motion.values, b.motion.values)
    with pytest.raises(MrhmmError, match="missing vel_z"):
        ground_truth(dict(zip(FACTOR_NAMES[:5], f)))


def test_an_interrupted_synth_into_a_new_folder_leaves_no_folder(tmp_path):
    """Ctrl-C (or any error) part way: the takes written so far were temporary files, and a folder the run made is
    gone too (an empty one was left); a folder that was there before stays."""
    from mrhmm.sim import write_corpus

    def stop(done, total):
        if done == 2:
            raise KeyboardInterrupt

    for existed in (False, True):
        out = tmp_path / f"c{existed}"
        if existed:
            out.mkdir()
        with pytest.raises(KeyboardInterrupt):
            write_corpus(out, n_takes=4, seed=0, progress=stop)
        assert out.exists() is existed and (not existed or not any(out.iterdir()))


def test_a_killed_synth_leaves_no_workers_and_its_folder_takes_the_next_run(tmp_path):
    """kill -9 of ``synth --workers 2`` part way: its worker processes exit (they ran on for good, 200 MB each), and
    the folder of temporaries it left is cleared by the next synth there (which refused it: "not a corpus folder")."""
    import os
    import signal
    import subprocess
    import time

    import psutil

    out = tmp_path / "big"
    proc = subprocess.Popen([sys.executable, "-m", "mrhmm.cli", "synth", str(out), "--takes", "3000", "--workers", "2"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    parent = psutil.Process(proc.pid)

    def spawned(p):
        try:
            return "spawn_main" in " ".join(p.cmdline())
        except psutil.Error:  # a child gone meanwhile
            return False

    deadline, workers = time.monotonic() + 120, []
    while time.monotonic() < deadline and proc.poll() is None and not (len(workers) == 2 and any(out.glob(".take05.bvh.*"))):
        time.sleep(0.2)  # until both workers exist (and the temporaries: staged makes them all first)
        workers = [p for p in parent.children(recursive=True) if spawned(p)]
    assert len(workers) == 2, "the workers never started"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    _, alive = psutil.wait_procs(workers, timeout=10)
    for p in alive:
        p.kill()
    assert not alive, f"{len(alive)} workers outlived their killed parent"
    assert any(p.name.startswith(".") for p in out.iterdir())  # the killed run's temporaries
    assert main(["synth", str(out), "--takes", "2"]) == 0
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []
    assert Corpus.load(out).takes[1].name == "take02"


def test_ctrl_c_while_synths_workers_start_prints_one_line(tmp_path):
    """Ctrl-C at a terminal (SIGINT to the whole process group) while the workers are still importing: "mrhmm:
    interrupted" alone, exit 130 (each worker printed its KeyboardInterrupt traceback, 97 lines in all)."""
    import os
    import signal
    import subprocess
    import time

    import psutil

    with sigint_for_children():
        proc = subprocess.Popen([sys.executable, "-m", "mrhmm.cli", "synth", str(tmp_path / "c"), "--takes", "3000", "--workers", "2"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    parent = psutil.Process(proc.pid)
    try:
        deadline, started = time.monotonic() + 60, False
        while time.monotonic() < deadline and proc.poll() is None and not started:
            try:
                started = sum("spawn_main" in " ".join(p.cmdline()) for p in parent.children()) == 2
            except psutil.Error:
                pass
            time.sleep(0.02)
        assert started, "the workers never started"
        time.sleep(0.3)  # past the milliseconds of the spawns (a Ctrl-C there is ignored): they are importing numpy, scipy
        t = time.monotonic()
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=60)
        # the workers are killed, not waited for (their chunks of ~200 takes each took 22–29 s)
        assert proc.returncode == 130 and err.strip() == "mrhmm: interrupted", err[-2000:]
        assert time.monotonic() - t < 10.0
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)


@pytest.mark.parametrize("gap", [0.001, 0.05], ids=["during the clean-up", "during the exit"])
def test_two_ctrl_cs_leave_no_temporaries_and_exit_130(tmp_path, gap):
    """A second Ctrl-C (a terminal's repeat, `timeout`'s forward) while synth cleans up its temporaries left hundreds
    of them (600 of 200 takes'), and one during the exit made it die by the signal (status −2)."""
    import os
    import signal
    import subprocess
    import time

    out = tmp_path / "c"
    with sigint_for_children():
        proc = subprocess.Popen([sys.executable, "-m", "mrhmm.cli", "synth", str(out), "--takes", "200"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None and not any(out.glob(".take40.bvh.*")):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    time.sleep(gap)
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and err.strip() == "mrhmm: interrupted", err[-2000:]
    assert not out.exists() or not any(out.iterdir())


def test_a_take_that_align_relabelled_counts_among_the_takes_left(tmp_path, capsys):
    """A take whose takes.csv row names the `takeNN.aligned.lab` that `align --apply` writes (beside a .lab of its
    own) was not counted as the earlier corpus's, so a smaller synth left it without a word (the third review)."""
    out = tmp_path / "c"
    assert main(["synth", str(out), "--takes", "7", "--seed", "1"]) == 0
    index = out / "takes.csv"
    (out / "take07.aligned.lab").write_text((out / "take07.lab").read_text())
    index.write_text(index.read_text().replace("take07.bvh,take07.lab", "take07.bvh,take07.aligned.lab"))
    assert main(["synth", str(out), "--takes", "6", "--seed", "2"]) == 0
    assert "the earlier corpus's take take07 is left in the folder" in capsys.readouterr().err

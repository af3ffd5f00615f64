"""Evaluation: metrics on cases with known answers, baselines, and a full run on a tiny corpus."""

import copy
import json
import re
from dataclasses import replace

import numpy as np
import pytest

from mrhmm import Corpus
from mrhmm.cli import main
from mrhmm.eval.baselines import REGRESSORS, fit_regressor, knn_blend, resample
from mrhmm.eval.experiment import REFERENCE, evaluate, method_names, summarise
from mrhmm.eval.metrics import angle_rmse, contact_distance, foot_skating, mean_abs_jerk, pose_rmse, position_rmse
from mrhmm.eval.report import write_report
from mrhmm.model.train import TrainConfig, train
from mrhmm.sim import perform, write_corpus


@pytest.fixture(scope="module")
def perf():
    return perform(np.array([10.0, 120.0, 45.0]), np.array([0.0, -350.0, -800.0]))


def shifted(motion, dx):
    values = motion.values.copy()
    values[:, 0] += dx
    return replace(motion, values=values)


def test_metrics_on_known_cases(perf):
    m = perf.motion
    assert position_rmse(m, m) == 0 and angle_rmse(m, m) == 0
    assert np.isclose(position_rmse(m, shifted(m, 1.0)), 1.0)  # every joint 1 cm away
    assert np.isclose(position_rmse(m, shifted(m, 1.0), unit_cm=5.6444), 5.6444)
    assert pose_rmse(m, shifted(m, 1.0)) < 1e-9 and pose_rmse(m, m) == 0  # where it stands is not the pose
    assert contact_distance(m, perf.contact_frame, perf.catch_position) < 1e-6
    assert np.isclose(contact_distance(shifted(m, 1.0), perf.contact_frame, perf.catch_position), 1.0)
    assert mean_abs_jerk(shifted(m, 5.0)) == pytest.approx(mean_abs_jerk(m))  # a constant offset has no jerk
    values = m.values.copy()
    values[:, 3:] += 360.0  # a whole turn on every angle is the same pose
    assert angle_rmse(m, replace(m, values=values)) < 1e-9


def test_resample_keeps_ends_and_lines():
    x = np.linspace(0, 10, 11)[:, None] * [1.0, -2.0]
    np.testing.assert_allclose(resample(x, 21), np.linspace(0, 10, 21)[:, None] * [1.0, -2.0])
    assert resample(x[:1], 4).shape == (4, 2)


def test_resample_is_np_interp_to_the_bit():
    """All columns at once, with np.interp's arithmetic: the model files do not change with the vectorised form."""
    rng = np.random.default_rng(3)
    for L, n in [(2, 2), (2, 9), (3, 40), (17, 5), (40, 37), (97, 333), (200, 11)]:
        x = rng.normal(size=(L, 4, 3)) * 10.0 ** rng.integers(-3, 5)
        src, dst = np.linspace(0, 1, L), np.linspace(0, 1, n)
        ref = np.stack([np.interp(dst, src, col) for col in x.reshape(L, -1).T], axis=1).reshape((n,) + x.shape[1:])
        assert np.array_equal(resample(x, n), ref), (L, n)


def test_nearest_take_baseline_reproduces_a_training_take(tmp_path):
    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=4, seed=1))
    model = train(corpus, TrainConfig(iterations=1).paper())
    take = corpus.takes[2]
    lengths = [s.length for s in take.segments]
    got = knn_blend(model, list(corpus.takes), take.factors, take.sequence, lengths, k=1)
    assert position_rmse(got, take.motion.normalized()) < 1e-6


def test_evaluate_tiny_corpus(tmp_path, capsys):
    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=5, seed=4))  # every catch within reach (seed 2: a fold out of reach, 8 s more)
    cfg = TrainConfig(iterations=3)
    full = train(corpus, cfg)
    report = evaluate(corpus, cfg, n_balls=2, seed=1, model=full)
    # the same model trained inside (``model`` serves the unseen balls alone: the folds retrain either way)
    assert report["unseen"] == evaluate(corpus, cfg, n_balls=2, seed=1, loto=False)["unseen"]
    assert len(report["loto"]["cases"]) == 5 and len(report["unseen"]["inside"]["cases"]) == 2
    assert len(report["unseen"]["outside"]["cases"]) == 3
    for case in report["unseen"]["outside"]["cases"]:  # caught here: the generated pose, one of the oracle's starts, reaches
        assert case["MRHMM"].contact_cm < 1e-3 and case["reach_feasible"] >= 1 and 0.0 <= case["reach_cm"] < 1e-3
    assert all("reach_cm" not in case for case in report["unseen"]["inside"]["cases"])
    for m in method_names():  # every baseline in both tables
        for table in (report["loto"]["mean"], report["unseen"]["inside"]["mean"], report["unseen"]["outside"]["mean"]):
            assert np.isfinite(table[m]["contact_cm"]) and np.isfinite(table[m]["foot_skating"])
    # the paired counts are the per-case metrics compared
    for part in (report["loto"], report["unseen"]["inside"]):
        for metric in ("position_rmse", "contact_cm"):
            for m, pair in part["mean"]["paired"][metric].items():
                ours = [getattr(c[REFERENCE], metric) for c in part["cases"]]
                theirs = [getattr(c[m], metric) for c in part["cases"]]
                assert pair["better"] == sum(a < b for a, b in zip(ours, theirs))
                assert pair["worse"] == sum(a > b for a, b in zip(ours, theirs)) and pair["cases"] == len(ours)
    path = write_report(report, corpus, tmp_path / "r", full)
    text = path.read_text()
    assert "Leave one take out" in text and "Caveat" in text and "Unseen balls" in text
    rows = [line for line in text.splitlines() if line.startswith("| ball0")]
    assert len(rows) == 3 and all(line.split(" | ")[2] in ("yes", "no") for line in rows)  # within the arms' reach, per ball
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["takes"] == 5
    from mrhmm._outputs import marked

    for png in ("error_by_factor.png", "per_joint_error.png", "hand_paths.png", "sheet_generated_vs_truth.png"):
        assert (tmp_path / "r" / png).stat().st_size > 1000 and marked(tmp_path / "r" / png)  # mrhmm's own: no backup
    three = write_corpus(tmp_path / "c3", n_takes=3, seed=2)  # the command, folds and all, on fewer takes (8 s, not 16)
    assert main(["evaluate", str(three), "-o", str(tmp_path / "r2"), "--balls", "1"]) == 0
    out = capsys.readouterr().out
    assert "leave one take out:" in out and "| MRHMM |" in out and "| RBF interpolation |" in out and "| contextual ProMP |" in out
    assert "| GP regression |" in out
    assert "chosen by leave-one-take-out on the training takes only" in text


def test_foot_skating_counts_planted_sliding_only(perf):
    m = perf.motion.normalized()
    assert foot_skating(m) < 0.05  # the performer plants its feet
    slide = m.values.copy()
    slide[:, 0] += 0.5 * np.arange(m.n_frames)  # the whole body glides 0.5 cm per frame along X
    assert foot_skating(replace(m, values=slide)) == pytest.approx(0.5, abs=0.05)
    lifted = m.values.copy()
    lifted[:, 1] += 10.0 * (np.arange(m.n_frames) % 2)  # every other frame 10 cm up: never two planted frames in a row
    lifted[:, 0] += 3.0 * np.arange(m.n_frames)
    assert foot_skating(replace(m, values=lifted)) == 0.0


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    corpus = Corpus.load(write_corpus(tmp_path_factory.mktemp("b") / "c", n_takes=9, seed=4))
    return corpus, train(corpus, TrainConfig(iterations=1).paper())


@pytest.mark.parametrize("name", list(REGRESSORS))
def test_practitioners_baselines(small, name):
    """Finite, right-shaped motions for any factors (inside, outside, at a take); RBF interpolation passes through
    every training take (its normalised trajectory exactly, and the take itself at the normalised lengths)."""
    corpus, model = small
    takes = list(corpus.takes)
    fitted = fit_regressor(name, model, takes, takes[0].sequence, 1.0)
    assert set(fitted.loto_cm) == {str(s) for s in REGRESSORS[name].settings}
    assert fitted.setting in REGRESSORS[name].settings
    assert str(fitted.setting) == min(fitted.loto_cm, key=fitted.loto_cm.get)
    lengths = [s.length for s in takes[1].segments]
    far = takes[1].factors + 3 * (corpus.factors.max(axis=0) - corpus.factors.min(axis=0))
    for f in (takes[1].factors, corpus.factors.mean(axis=0), far):
        m = fitted.motion(f, lengths)
        assert m.n_frames == sum(lengths) and m.skeleton.same_layout(takes[1].motion.normalized().skeleton)
        assert np.all(np.isfinite(m.values))
    if name == "RBF interpolation":
        for n in (0, 4, 8):
            np.testing.assert_allclose(fitted.trajectory(takes[n].factors), fitted.norm.Y[n], atol=1e-8)
            got = fitted.motion(takes[n].factors, fitted.norm.samples)
            want = model.representation.decode(fitted.norm.Y[n], model.frame_time)
            assert position_rmse(got, want) < 1e-6


@pytest.mark.parametrize("name", list(REGRESSORS))
def test_practitioners_baselines_from_two_takes(small, name):
    """Two training takes (a fold of leave one take out on three, as the CMU corpus's): one principal component,
    no setting to choose; still a finite motion of the right length."""
    corpus, model = small
    takes = list(corpus.takes)[:2]
    fitted = fit_regressor(name, model, takes, takes[0].sequence, 1.0)
    assert fitted.loto_cm == {} and fitted.setting == REGRESSORS[name].settings[0]
    lengths = [s.length for s in corpus.takes[3].segments]
    m = fitted.motion(corpus.takes[3].factors, lengths)
    assert m.n_frames == sum(lengths) and np.all(np.isfinite(m.values))


def test_evaluate_keeps_your_files_checks_first_and_writes_all_or_nothing(tmp_path, capsys, monkeypatch):
    """Your own report.md is not replaced unasked (it was, without a backup), and with --force it keeps one; its own
    outputs are replaced by a re-run, --unseen-only too (its metrics.json was taken for someone else's); a foreign
    file among the plots is refused before any work (it was after it, with the other plots already replaced); a
    negative --seed is refused before the training (it was an internal error after it)."""
    import mrhmm.model.train as training

    trained, real_train = [], training.train  # a refusal before the work: nothing trained (the command imports it when run)
    monkeypatch.setattr(training, "train", lambda *a, **k: trained.append(1) or real_train(*a, **k))
    c = write_corpus(tmp_path / "c", n_takes=4, seed=7)  # its balls within reach: 2-3 s a run (seed 3: 10 s)
    out = tmp_path / "ev"
    out.mkdir()
    (out / "report.md").write_text("# my notes\n")
    assert main(["evaluate", str(c), "-o", str(out), "--unseen-only", "--balls", "1"]) == 2
    assert "report.md: holds markdown that mrhmm did not write; not replaced" in capsys.readouterr().err
    assert (out / "report.md").read_text() == "# my notes\n" and not trained
    assert main(["evaluate", str(c), "-o", str(out), "--unseen-only", "--balls", "1", "--force"]) == 0
    assert (out / "report.md.bak").read_text() == "# my notes\n" and trained  # the spy sees the command's training
    assert (out / "report.md").read_text().startswith("# mrhmm evaluation: ")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["evaluate", str(c), "-o", str(out), "--unseen-only", "--balls", "1", "--seed", "4"]) == 0  # its own: no --force
    assert sorted(p.name for p in out.iterdir()) == sorted(before)  # no new backups
    assert (out / "metrics.json").read_bytes() != before["metrics.json"]
    (out / "hand_paths.png").write_text("not a plot\n")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    trained.clear()
    assert main(["evaluate", str(c), "-o", str(out), "--unseen-only", "--balls", "1", "--seed", "5"]) == 2
    assert "hand_paths.png: holds a text file, not a PNG" in capsys.readouterr().err and not trained
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    (out / "hand_paths.png").unlink()
    (out / "metrics.json").write_text('{"factors": {}, "frames": 1, "state_durations": []}')  # a generation's JSON
    assert main(["evaluate", str(c), "-o", str(out), "--unseen-only", "--balls", "1", "--seed", "5"]) == 2
    assert "metrics.json: holds a generation's JSON, not an evaluation's metrics" in capsys.readouterr().err
    assert not trained  # before the work, not after it
    assert main(["evaluate", str(c), "-o", str(tmp_path / "e2"), "--seed", "-1"]) == 2
    assert capsys.readouterr().err.strip() == "mrhmm: error: --seed must be a whole number ≥ 0, got -1"
    assert main(["evaluate", str(c), "-o", str(tmp_path / "e2"), "--balls", "100000000"]) == 2
    assert "--balls must be a whole number from 1 to 10,000, got 100000000" in capsys.readouterr().err
    assert not (tmp_path / "e2").exists()


def test_a_failed_plot_replaces_none_of_the_evaluations_files(tmp_path, monkeypatch):
    """The plots, metrics.json and report.md are one all-or-nothing write: a plot that fails (or a Ctrl-C while the
    plots are drawn) leaves the folder's earlier files as they were, its plots matching its tables."""
    from mrhmm.eval import plots

    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=4, seed=7))  # its balls within reach (seed 3: a search, 7 s)
    cfg = TrainConfig(iterations=2)
    full = train(corpus, cfg)
    seen = []
    report = evaluate(corpus, cfg, n_balls=1, seed=1, model=full, loto=False, ball_progress=lambda d, t: seen.append((d, t)))
    assert seen == [(1, 4), (2, 4), (3, 4), (4, 4)]  # the unseen balls' progress: 1 inside, 3 outside
    write_report(report, corpus, tmp_path / "r", full)
    before = {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()}
    assert sorted(before) == sorted(["error_by_factor.png", "hand_paths.png", "sheet_generated_vs_truth.png", "metrics.json", "report.md"])
    other = copy.deepcopy(report)  # another evaluation's numbers and cases (its tables and plots differ), without its work
    for part in ("inside", "outside"):
        for case in other["unseen"][part]["cases"]:
            case["case"] += " (another)"  # the hand paths' legend
            m = case["MRHMM"]  # the error-by-factor plot's contact distance, the tables' joint RMSE
            case["MRHMM"] = replace(m, position_rmse=2 * m.position_rmse + 1.0, contact_cm=2 * m.contact_cm + 1.0)
        other["unseen"][part]["mean"] = summarise(other["unseen"][part]["cases"])

    def fail(*args, **kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as mp:
        mp.setattr("mrhmm.viz.video.render", fail)  # the last plot
        with pytest.raises(KeyboardInterrupt):
            write_report(other, corpus, tmp_path / "r", full)
    assert {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()} == before  # no temporaries either
    assert plots.plot_names(loto=False, unseen=True) == ["error_by_factor.png", "hand_paths.png", "sheet_generated_vs_truth.png"]
    # a full run's per-joint plot stayed beside a later --unseen-only report that does not show it (the third
    # adversarial pass of 2026-12-24): mrhmm's own (marked) is removed once the new report is written; yours stays
    stale = tmp_path / "r" / "per_joint_error.png"
    stale.write_bytes((tmp_path / "r" / "error_by_factor.png").read_bytes())
    write_report(other, corpus, tmp_path / "r", full)
    assert not stale.exists()
    after = {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()}  # the check above can fail: every file but the
    assert sorted(after) == sorted(before) and all(after[n] != before[n] for n in before if n != "sheet_generated_vs_truth.png")  # sheet differs
    stale.write_bytes(b"\x89PNG\r\n\x1a\n yours")
    write_report(other, corpus, tmp_path / "r", full)
    assert stale.read_bytes() == b"\x89PNG\r\n\x1a\n yours"


def test_rbf_interpolation_over_factors_that_do_not_all_vary():
    """A factor constant over the takes, or two that move together, made the RBF baseline's polynomial singular and
    stopped `evaluate` (LinAlgError). It now interpolates in the factors' span: there the same as RBFInterpolator on
    the factors that vary (the oracle: the distances, so the kernel, are the same), and the interpolation itself
    where every factor varies (bit for bit)."""
    from scipy.interpolate import RBFInterpolator

    from mrhmm.eval.baselines import _rbf_fit

    rng = np.random.default_rng(0)
    z, F = rng.normal(size=(9, 3)), rng.normal(size=(9, 4))
    q = rng.normal(size=3)
    assert np.array_equal(_rbf_fit(z, F, "thin_plate_spline")(q), RBFInterpolator(z, F, kernel="thin_plate_spline", degree=1)(q[None])[0])
    flat = np.column_stack([z[:, :2], np.full(9, 0.7)])  # the third factor the same in every take
    oracle = RBFInterpolator(z[:, :2], F, kernel="thin_plate_spline", degree=1)(q[None, :2])[0]
    assert np.allclose(_rbf_fit(flat, F, "thin_plate_spline")(q), oracle, rtol=1e-9, atol=1e-12)
    together = np.column_stack([z[:, :2], 2 * z[:, 0]])  # the third a multiple of the first: a line through the span
    got = _rbf_fit(together, F, "linear")(np.r_[q[:2], 2 * q[0]])
    scaled = np.column_stack([z[:, 0] * np.sqrt(5), z[:, 1]])  # the same points, in coordinates along the span
    assert np.allclose(got, RBFInterpolator(scaled, F, kernel="linear", degree=1)(np.array([[q[0] * np.sqrt(5), q[1]]]))[0],
                       rtol=1e-9, atol=1e-12)
    same = np.ones((9, 3))  # every take at the same factors: their mean
    assert np.allclose(_rbf_fit(same, F, "linear")(q), F.mean(axis=0))


def test_evaluate_refuses_up_front_what_it_could_not_measure(tmp_path, monkeypatch):
    """The third adversarial pass of 2026-12-24: `--joints` without the hands was an internal error after the training
    ("operands could not be broadcast (116,3) (116,57)"), a subset with them one too (the ground truth kept all
    joints), and a factor the same in every take hung: no ball drawn ever fell inside a range of one value."""
    from mrhmm.errors import MrhmmError
    from mrhmm.eval import experiment
    from mrhmm.eval.experiment import check_evaluation, unseen_cases
    from mrhmm.sim import write_corpus

    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=4, seed=5))
    hips = corpus.map_motions(lambda m: m.select_joints(["Hips"]))
    with pytest.raises(MrhmmError, match="evaluation measures the catch by the hands; its skeleton of 1 joint has no LeftHand or RightHand"):
        check_evaluation(hips, 2)
    upper = ["Hips", "LowerBack", "Spine", "Spine1", "Neck", "Neck1", "Head", "LeftArm", "LeftForeArm", "LeftHand",
             "RightArm", "RightForeArm", "RightHand"]
    cases = unseen_cases(corpus.map_motions(lambda m: m.select_joints(upper)), 2, 0)
    assert all(list(c.reference.skeleton.names) == upper for c in cases)
    flat = replace(corpus, takes=tuple(replace(t, factors=np.where(np.arange(len(t.factors)) == 2, 45.0, t.factors))
                                       for t in corpus.takes))
    with pytest.raises(MrhmmError, match="catch_z is the same in every take"):
        check_evaluation(flat, 2)
    monkeypatch.setattr(experiment, "MAX_DRAWS", 3)  # a range almost no ball falls in: said, not a hang
    with pytest.raises(MrhmmError, match=r"of 3 balls the simulated performer threw fell inside"):
        unseen_cases(corpus, 20, 0)


def test_unseen_references_are_the_performers_at_the_takes_rate(tmp_path):
    """The unseen balls' references are ``sim.ground_truth`` at the rate the takes were made at (30 fps), the same
    balls ``sim.draw_ball`` draws at it: they were made at 1 / 0.0333333 = 30.00003 fps, the Frame Time's digits read
    as a rate, and every follow-through came out 17 frames where the takes' (and ground_truth's at 30 fps) are 16
    (0.55 s × 30.00003 rounds up; the researcher's pass of 2026-12-24)."""
    from mrhmm.eval.experiment import unseen_cases
    from mrhmm.sim import Style, corpus_factors, draw_ball, ground_truth, write_corpus

    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=6, seed=3))
    assert corpus.frame_time == pytest.approx(0.0333333, abs=1e-9)  # the BVH text's digits, not 1/30
    cases = unseen_cases(corpus, 3, 0)
    rng = np.random.default_rng(0)
    lo, hi = corpus.factors.min(axis=0), corpus.factors.max(axis=0)
    drawn = []
    while len(drawn) < 3:  # the draw as unseen_cases makes it, at 30 fps
        f = corpus_factors(*draw_ball(rng, Style(), 30.0))
        if np.all((f >= lo) & (f <= hi)):
            drawn.append(f)
    for case, f in zip(cases[:3], drawn):
        np.testing.assert_array_equal(case.factors, f)
        gt = ground_truth(f)  # its default rate, 30 fps
        assert case.lengths == [s.length for s in gt.segments]
        np.testing.assert_array_equal(case.reference.positions(), gt.motion.positions())


def test_the_constrained_catch_is_generated_once_a_case(tmp_path, monkeypatch):
    """The constrained MRHMM's generation of a case is read by its scores, the per-joint errors (leave one take out)
    and the reach oracle (outside balls): it is made once a case (an outside ball's can take seconds; it was made
    twice), and a thread's case is not evicted by another thread's (a Dask worker runs cases in several threads)."""
    import collections
    import threading

    from mrhmm.eval import experiment

    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=4, seed=2))
    made = collections.Counter()
    real = experiment._generated

    def counted(model, case, constraints=False):
        made[case.name, constraints] += constraints
        return real(model, case, constraints)

    monkeypatch.setattr(experiment, "_generated", counted)
    report = evaluate(corpus, TrainConfig(iterations=2), n_balls=1, seed=1)
    names = [c["case"] for c in report["loto"]["cases"]] + [c["case"] for c in report["unseen"]["inside"]["cases"]
                                                           + report["unseen"]["outside"]["cases"]]
    assert len(names) == 4 + 1 + 3 and {made[n, True] for n in names} == {1} and sum(made.values()) == len(names)

    mine, other = experiment.unseen_cases(corpus, 2, 0)[:2]
    monkeypatch.setattr(experiment, "_generated", lambda model, case, constraints=False: made.update([case.name]) or case.name)
    tr = experiment.Trained(None, None, [], 1)
    made.clear()
    first, second = threading.Event(), threading.Event()
    got = []

    def in_a_thread():
        got.append(tr.constrained(mine))
        first.set()
        second.wait(10)
        got.append(tr.constrained(mine))

    thread = threading.Thread(target=in_a_thread)
    thread.start()
    first.wait(10)
    assert tr.constrained(other) == other.name  # this thread's case, between the other thread's two asks
    second.set()
    thread.join(10)
    assert got == [mine.name, mine.name] and made == {mine.name: 1, other.name: 1}
    from dataclasses import replace as dc_replace

    assert dc_replace(tr, k=2).constrained(mine) == mine.name and made[mine.name] == 2  # a copy does not share the memo


def test_the_reach_table_gives_a_verdict_only_where_the_oracle_found_a_pose():
    """Per outside ball: the oracle's distance and "yes"/"no" against WITHIN_REACH_CM where a start ended feasible;
    "—" in both columns where none did (its distance is then the generated pose's own, no bound) or it had no contact."""
    from types import SimpleNamespace

    from mrhmm.eval.report import WITHIN_REACH_CM, reach_table

    def row(name, near, feasible):
        return {"case": name, "reach_cm": near, "reach_feasible": feasible,
                "MRHMM": SimpleNamespace(contact_cm=3.0), "MRHMM unconstrained": SimpleNamespace(contact_cm=9.0)}

    lines = reach_table([row("near", WITHIN_REACH_CM, 16), row("far", 4.16, 3), row("lost", 1.5, 0), row("none", None, None)]).splitlines()
    assert lines[2:] == [f"| near | {WITHIN_REACH_CM:.2f} | yes | 3.00 | 9.00 |", "| far | 4.16 | no | 3.00 | 9.00 |",
                         "| lost | — | — | 3.00 | 9.00 |", "| none | — | — | 3.00 | 9.00 |"]


def test_a_methods_answer_is_checked_before_it_is_scored(tmp_path):
    """A method of one's own (``experiment.Method``) that answers with another frame count, another frame time or no
    Motion is refused naming the method, the case and what differs: it was numpy's broadcast error, an IndexError,
    or — for a motion at 60 fps against a 30 fps reference — a jerk eight times too large, taken silently. And foot
    skating of a motion that is not finite is NaN, as every other metric of it (it read 0)."""
    from dataclasses import replace as dc_replace

    from mrhmm.errors import MrhmmError
    from mrhmm.eval import experiment
    from mrhmm.eval.metrics import foot_skating
    from mrhmm.sim import write_corpus

    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=4, seed=5))
    case = experiment.unseen_cases(corpus, 1, 0)[0]
    ref = case.reference
    method = experiment.Method("mine", lambda tr, c: None)
    assert experiment.checked_motion(method, case, ref) is ref
    bad = [(ref.slice(0, 1), "method 'mine' on ball01: 1 frames, where the reference has"),
           (dc_replace(ref, frame_time=1 / 60), "frame time 0.0166667 s, where the reference's is 0.0333333 s"),
           (ref.select_joints(list(ref.skeleton.names)[:5]), "its joints differ from the reference's at joint 5 (5 joints against 19"),
           (ref.positions(), "returned ndarray, not a Motion")]
    for answer, expect in bad:
        with pytest.raises(MrhmmError, match=re.escape(expect)):
            experiment.checked_motion(method, case, answer)
    assert np.isnan(foot_skating(dc_replace(ref, values=np.full_like(ref.values, np.nan))))
    assert foot_skating(ref) >= 0.0


def test_a_method_of_your_own_through_evaluate_and_the_report(tmp_path, monkeypatch):
    """The README's snippet: a method appended to the registry is evaluated, written as a row of report.md and
    metrics.json, named in the report's introduction as the caller's, and drawn in the error-by-factor plot."""
    import mrhmm
    from mrhmm.eval import experiment
    from mrhmm.eval.baselines import knn_blend
    from mrhmm.eval.report import write_report
    from mrhmm.sim import write_corpus

    drawn = []
    import matplotlib.axes

    real = matplotlib.axes.Axes.scatter
    monkeypatch.setattr(matplotlib.axes.Axes, "scatter", lambda self, *a, **k: drawn.append(k.get("label")) or real(self, *a, **k))
    mine = experiment.Method("2-NN blend", lambda tr, c: knn_blend(tr.mr, tr.takes, c.factors, c.sequence, c.lengths, 2))
    monkeypatch.setattr(experiment, "METHODS", [*experiment.METHODS, mine])
    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=5, seed=4))
    model = mrhmm.train(corpus, mrhmm.TrainConfig(iterations=3))
    results = experiment.evaluate(corpus, mrhmm.TrainConfig(iterations=3), n_balls=2, loto=False, model=model)
    write_report(results, corpus, tmp_path / "out", model)
    text = (tmp_path / "out/report.md").read_text()
    assert "Added to the registry by the caller: 2-NN blend." in text and "\n| 2-NN blend | " in text
    metrics = json.loads((tmp_path / "out/metrics.json").read_text())
    assert "2-NN blend" in metrics["unseen"]["inside"]["mean"] and metrics["methods"][-1] == "2-NN blend"
    assert (metrics["seed"], metrics["balls"]) == (0, 2)
    assert "2-NN blend" in drawn


def test_a_method_of_your_own_learns_once_per_training_set(tmp_path, monkeypatch):
    """``Method(..., fit=)``: the hook runs once per leave-one-take-out fold (on that fold's training takes, never the
    held-out one) and once for the unseen balls, before their cases; ``motion`` reads its result as
    ``trained.fitted[name]``. The method here is the nearest take, its list of takes made by ``fit``: its rows must
    equal the built-in "nearest take"'s exactly."""
    import mrhmm
    from mrhmm.eval import experiment
    from mrhmm.eval.baselines import knn_blend
    from mrhmm.sim import write_corpus

    fits, seen = [], []

    def fit(trained):
        fits.append(tuple(t.name for t in trained.takes))
        return list(trained.takes)

    def motion(trained, case):
        seen.append((case.name, tuple(t.name for t in trained.fitted["mine"])))
        return knn_blend(trained.mr, trained.fitted["mine"], case.factors, case.sequence, case.lengths, 1)

    monkeypatch.setattr(experiment, "METHODS", [*experiment.METHODS, experiment.Method("mine", motion, fit=fit)])
    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=4, seed=2))
    names = tuple(t.name for t in corpus.takes)
    results = experiment.evaluate(corpus, mrhmm.TrainConfig(iterations=2).paper(), n_balls=1, k=2)
    assert sorted(fits) == sorted([tuple(n for n in names if n != held) for held in names] + [names])
    unseen = results["unseen"]["inside"]["cases"] + results["unseen"]["outside"]["cases"]
    assert len(seen) == 4 + len(unseen) and all(case not in took for case, took in seen)  # a fold's case is not in its takes
    for part in (results["loto"], results["unseen"]["inside"], results["unseen"]["outside"]):
        for row in part["cases"]:
            assert row["mine"] == row["nearest take"]

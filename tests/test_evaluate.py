"""Evaluation: metrics on cases with known answers, baselines, and a full run on a tiny corpus."""

import json
from dataclasses import replace

import numpy as np
import pytest

from mrhmm import Corpus
from mrhmm.cli import main
from mrhmm.eval.baselines import knn_blend, resample
from mrhmm.eval.experiment import evaluate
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


def test_nearest_take_baseline_reproduces_a_training_take(tmp_path):
    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=4, seed=1))
    model = train(corpus, TrainConfig(iterations=1))
    take = corpus.takes[2]
    lengths = [s.length for s in take.segments]
    got = knn_blend(model, list(corpus.takes), take.factors, take.sequence, lengths, k=1)
    assert position_rmse(got, take.motion.normalized()) < 1e-6


def test_evaluate_tiny_corpus(tmp_path, capsys):
    corpus = Corpus.load(write_corpus(tmp_path / "c", n_takes=5, seed=2))
    cfg = TrainConfig(iterations=3)
    full = train(corpus, cfg)
    report = evaluate(corpus, cfg, n_balls=2, seed=1, model=full)
    assert report == evaluate(corpus, cfg, n_balls=2, seed=1)  # the same model trained inside
    assert len(report["loto"]["cases"]) == 5 and len(report["unseen"]["inside"]["cases"]) == 2
    assert len(report["unseen"]["outside"]["cases"]) == 3
    for m in ("MRHMM", "plain HMM", "nearest take", "k-NN blend"):
        assert np.isfinite(report["loto"]["mean"][m]["contact_cm"])
    path = write_report(report, corpus, tmp_path / "r", full)
    text = path.read_text()
    assert "Leave one take out" in text and "Caveat" in text and "Unseen balls" in text
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    assert metrics["takes"] == 5
    for png in ("error_by_factor.png", "per_joint_error.png", "hand_paths.png", "sheet_generated_vs_truth.png"):
        assert (tmp_path / "r" / png).stat().st_size > 1000
    assert main(["evaluate", str(tmp_path / "c"), "-o", str(tmp_path / "r2"), "--balls", "1"]) == 0
    assert "| MRHMM |" in capsys.readouterr().out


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

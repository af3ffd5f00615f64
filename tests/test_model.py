"""The model file: round trip, atomic writes, and clear errors for truncated, corrupted or newer files."""

import json

import numpy as np
import pytest

from mrhmm import Corpus, ModelError
from mrhmm.cli import main
from mrhmm.model.model import Model
from mrhmm.model.train import TrainConfig, train
from mrhmm.sim import write_corpus


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    return Corpus.load(write_corpus(tmp_path_factory.mktemp("c") / "corpus", n_takes=6, seed=3))


@pytest.fixture(scope="module")
def model(corpus):
    return train(corpus, TrainConfig(iterations=3, basis="auto", n_states=None))  # the search, so its table is stored


def test_round_trip(tmp_path, model):
    path = tmp_path / "m.npz"
    model.save(path)
    back = Model.load(path)
    for name in ("H", "var", "stay", "dur_H", "dur_var", "factor_mean", "factor_scale", "train_factors", "log_likelihood"):
        np.testing.assert_array_equal(getattr(back, name), getattr(model, name))
    assert back.primitives == model.primitives and back.factor_names == model.factor_names
    assert back.representation.skeleton.same_layout(model.representation.skeleton)
    assert back.default_sequence == model.default_sequence and back.settings == model.settings
    assert [p.name for p in tmp_path.iterdir()] == ["m.npz"]  # no temp file left behind
    with np.load(path, allow_pickle=False) as z:  # readable without pickle, metadata is JSON
        meta = json.loads(str(z["meta"]))
    assert meta["format_version"] == 1 and meta["channel_orders"][0] == "ZXY"
    assert set(meta["training_range"]) == set(model.factor_names)
    assert meta["factor_normalisation"]["catch_y"]["mean"] == pytest.approx(model.factor_mean[1])


def test_truncated_and_corrupted(tmp_path, model):
    path = tmp_path / "m.npz"
    model.save(path)
    data = path.read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    (tmp_path / "g.npz").write_bytes(b"not a model at all")
    for bad in ("t.npz", "g.npz"):
        with pytest.raises(ModelError, match=f"{bad}: not a readable mrhmm model"):
            Model.load(tmp_path / bad)
    with pytest.raises(ModelError, match="no such model file"):
        Model.load(tmp_path / "none.npz")


def rewrite_meta(src, dst, change):
    with np.load(src, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta"]))
    change(meta)
    arrays["meta"] = np.array(json.dumps(meta))
    np.savez(dst, **arrays)


def test_newer_format_version(tmp_path, model):
    model.save(tmp_path / "m.npz")
    rewrite_meta(tmp_path / "m.npz", tmp_path / "new.npz", lambda m: m.update(format_version=99))
    with pytest.raises(ModelError, match="format version 99 is newer"):
        Model.load(tmp_path / "new.npz")
    rewrite_meta(tmp_path / "m.npz", tmp_path / "other.npz", lambda m: m.update(format="something"))
    with pytest.raises(ModelError, match="not an mrhmm model"):
        Model.load(tmp_path / "other.npz")


def test_failed_save_keeps_the_old_file(tmp_path, model, monkeypatch):
    path = tmp_path / "m.npz"
    path.write_bytes(b"old")
    monkeypatch.setattr(np, "savez_compressed", lambda *a, **k: (_ for _ in ()).throw(RuntimeError("disk full")))
    with pytest.raises(RuntimeError):
        model.save(path)
    assert path.read_bytes() == b"old" and len(list(tmp_path.iterdir())) == 1


def test_info_on_a_model(tmp_path, model, capsys):
    model.save(tmp_path / "m.npz")
    assert main(["info", str(tmp_path / "m.npz")]) == 0
    out = capsys.readouterr().out
    assert "catch_x" in out and "180 (euler)" in out
    back = Model.load(tmp_path / "m.npz")
    # the chosen basis, ridges and states, and the cross-validation table that chose them
    assert f"basis        {model.basis.kind}" in out and "ridge        linear terms" in out
    assert "LOTO RMSE (cm)" in out and out.count("*") >= 1 and len(model.selection["table"]) > 3
    assert back.basis.kind == model.basis.kind and back.counts == model.counts and back.selection == model.selection
    np.testing.assert_array_equal(back.xi(model.train_factors), model.xi(model.train_factors))
    (tmp_path / "bad.npz").write_bytes(b"xx")
    assert main(["info", str(tmp_path / "bad.npz")]) == 2
    assert "bad.npz" in capsys.readouterr().err


def test_baseline_is_stored_alongside(tmp_path, model, corpus):
    from dataclasses import replace

    both = replace(model, baseline=train(corpus, TrainConfig(iterations=2, regression=False)))
    both.save(tmp_path / "b.npz")
    back = Model.load(tmp_path / "b.npz")
    assert back.baseline is not None and not back.baseline.regression and back.regression
    np.testing.assert_array_equal(back.baseline.H, both.baseline.H)
    assert "plain HMM stored alongside" in back.describe()

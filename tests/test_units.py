"""Units (#16): every factor has a declared unit, from corpus.toml through the model to what a user sees."""

from __future__ import annotations

import json
import shutil
import tomllib

import numpy as np
import pytest
from starlette.testclient import TestClient

from mrhmm import Corpus
from mrhmm.catch import generate_catch
from mrhmm.catch.factors import FACTOR_NAMES, FACTOR_UNITS
from mrhmm.cli import main
from mrhmm.io.importer import write_factors
from mrhmm.model.model import Model
from mrhmm.model.train import TrainConfig, train
from mrhmm.sim import simulate_takes, write_corpus
from mrhmm.viz.server import create_app

CFG = TrainConfig(iterations=4)


@pytest.fixture(scope="module")
def corpus_dir(tmp_path_factory):
    return write_corpus(tmp_path_factory.mktemp("u") / "corpus", n_takes=6, seed=2)


def test_synth_declares_cm_and_m_per_s(corpus_dir):
    meta = tomllib.loads((corpus_dir / "corpus.toml").read_text())
    assert meta["factor_units"] == dict(zip(FACTOR_NAMES, FACTOR_UNITS))
    c = Corpus.load(corpus_dir)
    assert c.factor_units == ("cm", "cm", "cm", "m/s", "m/s", "m/s")
    perf = simulate_takes(6, seed=2)
    np.testing.assert_allclose(c.factors[:, :3], [p.catch_position for p in perf], rtol=1e-5)  # takes.csv: 6 digits
    np.testing.assert_allclose(c.factors[:, 3:], [p.catch_velocity / 100 for p in perf], rtol=1e-5)  # the performer: cm/s
    assert 3 <= np.linalg.norm(c.factors[:, 3:], axis=1).min() and np.linalg.norm(c.factors[:, 3:], axis=1).max() <= 12


def test_the_same_physical_ball_gives_the_same_catch_in_either_unit(corpus_dir, tmp_path):
    """Standardisation makes the model invariant to a factor's scale: m/s and cm/s models generate the same catch."""
    cms = tmp_path / "cms"
    shutil.copytree(corpus_dir, cms)
    c = Corpus.load(cms)
    write_factors(c, c.factors * [1, 1, 1, 100, 100, 100], FACTOR_NAMES, ("cm", "cm", "cm", "cm/s", "cm/s", "cm/s"))
    m_s, cm_s = train(Corpus.load(corpus_dir), CFG), train(Corpus.load(cms), CFG)
    assert cm_s.factor_units[3:] == ("cm/s",) * 3
    ball = {"catch_x": 5.0, "catch_y": 130.0, "catch_z": 45.0, "vel_x": 0.5, "vel_y": -4.0, "vel_z": -8.0}
    a = generate_catch(m_s, ball)
    b = generate_catch(cm_s, {**ball, **{k: 100 * ball[k] for k in ("vel_x", "vel_y", "vel_z")}})
    np.testing.assert_allclose(a.motion.values, b.motion.values, atol=1e-6)
    np.testing.assert_allclose(a.ball, b.ball, atol=1e-6, equal_nan=True)


def test_a_model_without_units_loads_in_the_old_convention_with_a_warning(corpus_dir, tmp_path):
    new = train(Corpus.load(corpus_dir), CFG)
    old = Model(**{**new.__dict__, "settings": {k: v for k, v in new.settings.items() if k != "factor_units"}})
    old.save(tmp_path / "old.npz")
    with pytest.warns(UserWarning, match="old convention: catch_x cm, .* vel_x cm/s"):
        loaded = Model.load(tmp_path / "old.npz")
    assert loaded.factor_units == ("cm", "cm", "cm", "cm/s", "cm/s", "cm/s")


def test_units_shown_by_info_json_viewer_and_warnings(corpus_dir, tmp_path, capsys):
    model = tmp_path / "m.npz"
    assert main(["train", str(corpus_dir), "-o", str(model), "--iterations", "3", "--quiet"]) == 0
    assert main(["info", str(model)]) == 0
    out = capsys.readouterr().out
    assert "catch_x" in out and " cm" in out and "vel_z" in out and "m/s" in out
    assert main(["info", str(corpus_dir)]) == 0
    assert "m/s" in capsys.readouterr().out
    assert main(["generate", str(model), "-o", str(tmp_path / "g.bvh"), "--velocity", "0", "-4", "-20",
                 "--allow-extrapolation"]) == 0
    err = capsys.readouterr().err
    assert "vel_z = -20 m/s is outside the training range" in err
    info = json.loads((tmp_path / "g.json").read_text())
    assert info["factor_units"] == dict(zip(FACTOR_NAMES, FACTOR_UNITS))
    api = TestClient(create_app(Model.load(model))).get("/api/model").json()
    assert [(f["name"], f["unit"], f["to_motion"]) for f in api["factors"]][2:4] == [("catch_z", "cm", 1.0), ("vel_x", "m/s", 100.0)]


def test_generate_help_names_the_units(capsys):
    with pytest.raises(SystemExit):
        main(["generate", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "in the model's units" in out and "m/s" in out

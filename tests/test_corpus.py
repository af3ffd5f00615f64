"""Corpus folders: loading, validation errors that name the file and line."""

import hashlib
import tomllib
from pathlib import Path

import numpy as np
import pytest
from _helpers import make_corpus

from mrhmm import Corpus, CorpusError, LabelError


def test_load(tmp_path, rng):
    c = Corpus.load(make_corpus(tmp_path / "c", rng))
    assert len(c.takes) == 3 and c.factor_names == ("fx", "fy")
    np.testing.assert_allclose(c.factors, [[0, 0], [1.5, -1], [3, -2]])
    assert c.primitives == ("a", "b", "c") and c.primitive_counts()["b"] == 3
    assert c.most_common_sequence() == ("a", "b", "c")
    assert c.meta["units"] == "cm" and c.n_frames == 36


def edit(path, old, new):
    path.write_text(path.read_text().replace(old, new, 1))


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: edit(d / "takes.csv", "take1,t1.bvh,t1.lab,1.5", "take1,t1.bvh,t1.lab,abc"), r"takes.csv: line 3: factor fx = 'abc' is not a number"),
        (lambda d: edit(d / "takes.csv", "take1,t1.bvh,t1.lab,1.5,-1", "take1,t1.bvh,t1.lab,1.5"), r"line 3: 4 columns, expected 5"),
        (lambda d: edit(d / "takes.csv", "t2.bvh", "missing.bvh"), r"line 4: BVH file 'missing.bvh' not found"),
        (lambda d: edit(d / "takes.csv", "t2.lab", "missing.lab"), r"line 4: label file 'missing.lab' not found"),
        (lambda d: edit(d / "takes.csv", "take2", "take1"), r"line 4: take 'take1' appears twice"),
        (lambda d: edit(d / "takes.csv", "take,bvh,labels", "name,file,labels"), r"line 1: the header must start with take,bvh,labels"),
        (lambda d: edit(d / "takes.csv", "1.5,-1", "nan,-1"), r"factor fx = 'nan' is not finite"),
        (lambda d: (d / "takes.csv").unlink(), r"takes.csv: missing"),
        (lambda d: edit(d / "corpus.toml", "units", "units = = "), r"corpus.toml: not valid TOML"),
    ],
)
def test_bad_corpus(tmp_path, rng, mutate, match):
    d = make_corpus(tmp_path / "c", rng)
    mutate(d)
    with pytest.raises(CorpusError, match=match):
        Corpus.load(d)


def test_labels_not_matching_bvh(tmp_path, rng):
    d = make_corpus(tmp_path / "c", rng)
    u = round(1e7 / 30)
    (d / "t1.lab").write_text(f"0 {4 * u} a\n{4 * u} {40 * u} b\n")
    with pytest.raises(LabelError, match=r"t1.lab: label 2 .*past the motion's 12 frames"):
        Corpus.load(d)


def test_skeleton_mismatch(tmp_path, rng):
    d = make_corpus(tmp_path / "c", rng)
    edit(d / "t2.bvh", "JOINT J1", "JOINT Other")
    with pytest.raises(CorpusError, match="t2.bvh: its skeleton"):
        Corpus.load(d)


def test_corpus_moved_to_another_folder_trains_the_same_model(tmp_path):
    """#16: corpus.toml records no absolute source paths, and a moved corpus trains the same model."""
    import shutil

    from mrhmm.io.importer import import_corpus
    from mrhmm.model.train import TrainConfig, train
    from mrhmm.sim import write_corpus

    sim = write_corpus(tmp_path / "capture" / "sim", n_takes=4, seed=3)
    bvhs = sorted(sim.glob("take*.bvh"))
    imported = import_corpus([*bvhs[:1], f"{bvhs[1]}:5-60"], tmp_path / "here" / "mine", labels=None)
    meta = tomllib.loads((imported / "corpus.toml").read_text())
    assert str(tmp_path) not in (imported / "corpus.toml").read_text()
    for src, piece in zip(meta["sources"], bvhs[:2]):
        assert (imported / src["path"]).resolve() == piece.resolve() and src["name"] == piece.name
        assert src["sha256"] == hashlib.sha256(piece.read_bytes()).hexdigest()
    assert meta["sources"][1]["frames"] == "5-60"

    cfg = TrainConfig(iterations=3)
    before = tmp_path / "before.npz"
    train(Corpus.load(sim), cfg).save(before)
    (tmp_path / "elsewhere" / "deeper").mkdir(parents=True)
    moved = Path(shutil.move(sim, tmp_path / "elsewhere" / "deeper" / "sim"))
    after = tmp_path / "after.npz"
    train(Corpus.load(moved), cfg).save(after)
    with np.load(before) as a, np.load(after) as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def test_factor_units_are_rewritten_whatever_their_header_looks_like():
    """A `[factor_units]  # mine` header was not recognised: corpus factors appended a second table, and the corpus
    no longer loaded ("Cannot declare ('factor_units',) twice")."""
    import tomllib

    from mrhmm.io.importer import with_factor_units

    old = 'unit_cm = 2.0\n\n[factor_units]  # declared by hand\nx = "m"\n\n[ other ]\ny = 1\n'
    new = tomllib.loads(with_factor_units(old, ("a", "b"), ("cm", "m/s")))
    assert new["factor_units"] == {"a": "cm", "b": "m/s"} and new["other"] == {"y": 1} and new["unit_cm"] == 2.0


def test_a_recording_counted_twice_is_warned_of(tmp_path):
    """Two rows naming the same BVH file and labels under different factors loaded in silence (a row copied and not
    edited); the same BVH under other labels (a long capture's several catches) is not warned of."""
    import warnings

    from mrhmm.sim import write_corpus

    root = write_corpus(tmp_path / "c", n_takes=3, seed=1)
    rows = (root / "takes.csv").read_text().split("\n")
    rows[2] = rows[2].replace("take02.bvh,take02.lab", "take01.bvh,take01.lab")
    (root / "takes.csv").write_text("\n".join(rows))
    with pytest.warns(UserWarning, match="takes 'take01' and 'take02' name the same BVH file and labels"):
        Corpus.load(root)
    rows[2] = rows[2].replace("take01.bvh,take01.lab", "take01.bvh,take02.lab")
    (root / "takes.csv").write_text("\n".join(rows))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        Corpus.load(root)

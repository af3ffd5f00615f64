"""Shared fixtures: a random generator, and the built-in corpus with its trained model, made once per session."""

from __future__ import annotations

import os
from dataclasses import replace

import numpy as np
import pytest


@pytest.fixture(autouse=True)
def _environment_as_found():
    """Every test leaves os.environ as it found it (the higher-scoped fixtures' changes, such as a module's cluster's,
    already in it). `_numba_cache.configure()`, which a test calls, sets NUMBA_CACHE_DIR itself (monkeypatch restores
    only what it set): the leaked folder, empty, sent every later subprocess and Dask worker to compile the kernels
    again — the rest of the suite ran ~1.3× slower."""
    before = dict(os.environ)
    yield
    for key in set(os.environ) - set(before) - {"PYTEST_CURRENT_TEST"}:  # pytest's own, which it removes itself
        del os.environ[key]
    for key, value in before.items():  # by difference: the cluster's threads may read the environment meanwhile
        if key != "PYTEST_CURRENT_TEST" and os.environ.get(key) != value:
            os.environ[key] = value


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(1234)


@pytest.fixture(scope="session")
def builtin_corpus_dir(tmp_path_factory):
    """The built-in corpus (``mrhmm synth``'s defaults: 14 takes, seed 0), written once; tests must not modify it."""
    from mrhmm.sim import write_corpus

    return write_corpus(tmp_path_factory.mktemp("builtin") / "corpus", n_takes=14, seed=0)


@pytest.fixture(scope="session")
def builtin_model(builtin_corpus_dir):
    """The default model of the built-in corpus, with the plain HMM stored as its baseline (as `mrhmm train` does)."""
    from mrhmm import Corpus, TrainConfig, train

    corpus = Corpus.load(builtin_corpus_dir)
    model = train(corpus)
    return replace(model, baseline=train(corpus, TrainConfig(regression=False, n_states=model.counts)))


@pytest.fixture(scope="session")
def paper_model(builtin_corpus_dir):
    """The paper's model of the built-in corpus (linear basis, 3 states per primitive), the default before issue #14's
    radial basis: cases found on it stay tests of it."""
    from mrhmm import Corpus, TrainConfig, train

    return train(Corpus.load(builtin_corpus_dir), TrainConfig().paper())


@pytest.fixture(scope="session")
def paper_lower(paper_model):
    """The lower ball (``_helpers.LOWER_BALL``) on the paper's model, solved without the aim at the oracle's reach,
    and how many solves that took (the first and the floor's rounds): ~5 s, made once for the tests that read it."""
    from _helpers import LOWER_BALL

    import mrhmm.catch.generate as catch_generate

    solves, real = [], catch_generate.generate_detailed
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(catch_generate, "AIM_FROM_CM", np.inf)
        mp.setattr(catch_generate, "generate_detailed", lambda *a, **k: solves.append(1) or real(*a, **k))
        return catch_generate.generate_catch(paper_model, LOWER_BALL, allow_extrapolation=True), len(solves)

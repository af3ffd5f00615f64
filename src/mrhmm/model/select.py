"""The settings training may choose (issue #14): states per primitive, regression basis, its ridges and width.

``candidates`` lists every setting a TrainConfig leaves open; ``generation.crossval`` scores them by
leave-one-take-out (it generates the held-out takes, a later stage than this one) and ``model.train`` fits the best.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.corpus import Corpus
from .basis import KINDS

#: the grid 'auto' searches: per basis, (width factors, linear ridges, nonlinear ridges)
GRID = {
    "linear": ((None,), (1e-3, 1e-2, 0.1, 1.0), (None,)),
    "quadratic": ((None,), (1e-2, 0.1), (0.1, 1.0)),
    # widths: multiples of the marginal-likelihood length scales; nonlinear ridge None: the marginal likelihood's; the
    # linear ridges reach 10: leave-one-take-out picked the grid's top (0.1, then 1) until it did not (10 on three corpora)
    "rbf": ((1.0, 2.0), (1e-2, 0.1, 1.0, 10.0), (None,)),
}
#: the radial basis' nonlinear ridges tried under 'auto': these multiples of its marginal likelihood's σ²/(s² N). A
#: third of it scored lower in leave-one-take-out on one of our three corpora (seed 1: 3.377 against 3.386 cm; 2.12
#: against 2.21 cm on its unseen balls) and higher on the other two; 0.1 and 3 × lost on all three
ML_SCALES = (1.0, 1 / 3)  # the likelihood's first: an exact tie (no likelihood fit: both the default) keeps it
#: explicit basis without a ridge: the paper's 1e-3 on the linear terms, 0.1 on the quadratic ones (the radial ones:
#: the marginal likelihood's, or 0.1 where it has nothing to fit)
DEFAULT_RIDGE, DEFAULT_RIDGE_NONLINEAR = 1e-3, 0.1
#: frames per state tried for per-primitive counts (besides the paper's 3 states on every primitive); one per 2 frames
#: lost to one per 3 on every corpus we tried (more states than 14 takes can fit) and cost a third of the search
FRAMES_PER_STATE = (3.0,)


@dataclass(frozen=True)
class Candidate:
    """One setting: states per primitive, basis kind, rbf width factor, ridges; ``states`` says how counts were set;
    ``ml_scale``: with ridge_nonlinear None, the multiple of the radial basis' marginal-likelihood ridge used."""

    counts: tuple[int, ...]
    states: str
    basis: str
    width_factor: float | None
    ridge: float
    ridge_nonlinear: float | None
    ml_scale: float = 1.0


def nonlinear_ridge(basis, given: float | None, ml_scale: float = 1.0) -> float | None:
    """The nonlinear ridge a fit uses: ``given``, else for an rbf basis ``ml_scale`` × its marginal likelihood's
    (``Basis.ridge_ml``) or DEFAULT_RIDGE_NONLINEAR."""
    if given is not None or basis.kind != "rbf":
        return given
    return ml_scale * basis.ridge_ml if basis.ridge_ml is not None else DEFAULT_RIDGE_NONLINEAR


def state_layouts(corpus: Corpus, n_states) -> list[tuple[tuple[int, ...], str]]:
    """The state counts to try: the given ones, or 3 on every primitive (the paper; fewer where a primitive is shorter)
    and one state per FRAMES_PER_STATE frames of a primitive's median length (at least 3, but at most its shortest instance: fewer where a take labels it shorter)."""
    P = corpus.primitives
    if isinstance(n_states, int):
        return [((n_states,) * len(P), f"{n_states} each")]
    if n_states is not None:
        return [(tuple(int(c) for c in n_states), "given")]
    lengths = {p: [s.length for t in corpus.takes for s in t.segments if s.name == p] for p in P}
    shortest = {p: min(v) if v else 1 for p, v in lengths.items()}
    out = [(tuple(min(3, shortest[p]) for p in P), "3 each")]
    for r in FRAMES_PER_STATE:
        counts = tuple(int(min(shortest[p], max(3, round(np.median(lengths[p]) / r)))) if lengths[p] else 1 for p in P)
        if counts not in [c for c, _ in out]:
            out.append((counts, f"1 per {r:g} frames"))
    return out


def candidates(corpus: Corpus, cfg, regression: bool) -> list[Candidate]:
    """Every setting the config leaves open (see TrainConfig); one candidate when everything is given."""
    layouts = state_layouts(corpus, cfg.n_states)
    if not regression:
        return [Candidate(c, label, "none", None, cfg.ridge if cfg.ridge is not None else DEFAULT_RIDGE, None)
                for c, label in layouts]
    out = []
    kinds = KINDS if cfg.basis == "auto" else (cfg.basis,)
    for kind in kinds:
        widths, ridges, nonlinear = GRID[kind]
        if cfg.basis != "auto":  # an explicit basis takes the given ridges, else the defaults
            ridges = (DEFAULT_RIDGE,)
            nonlinear = (None,) if kind in ("linear", "rbf") else (DEFAULT_RIDGE_NONLINEAR,)
            widths = (None,) if kind != "rbf" else (1.0,)
        if cfg.ridge is not None:
            ridges = (cfg.ridge,)
        if cfg.ridge_nonlinear is not None and kind != "linear":
            nonlinear = (cfg.ridge_nonlinear,)
        if cfg.rbf_width is not None and kind == "rbf":
            widths = (cfg.rbf_width,)
        for counts, label in layouts:
            for w in widths:
                for lam in ridges:
                    for nl in nonlinear:
                        scales = ML_SCALES if kind == "rbf" and nl is None and cfg.basis == "auto" else (1.0,)
                        out.extend(Candidate(counts, label, kind, w, lam, nl, sc) for sc in scales)
    return out

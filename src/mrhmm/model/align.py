"""Labelling help: forced alignment (Viterbi through the concatenated primitive models, with state durations) writes .lab files.

With a model, every take is aligned to its primitive sequence (its own labels' sequence, or the one
given, or the model's default). Without one (flat start), a model is first trained in embedded mode
from takes split evenly into the sequence, as HTK does, and then used to align.
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .._atomic import write_files
from ..errors import ModelError
from ..io.corpus import Corpus, Take
from ..io.labels import Segment, format_lab
from ..motion.features import deltas
from ..motion.motion import frame_rate
from ..units import cm_per
from .hmm import chain_log_emissions, gaussian_constants, hsmm_viterbi
from .model import Model, state_means
from .train import TrainConfig, train


@dataclass(frozen=True)
class Alignment:
    """A take's aligned primitives, its log score, and the mean |boundary error| (frames) against its hand labels."""

    take: str
    segments: tuple[Segment, ...]
    score: float
    boundary_error: float | None
    #: primitives aligned to an implausible length: (name, frames, the model's expected frames), ``unusual_lengths``
    unusual: tuple[tuple[str, int, float], ...] = ()


#: an aligned primitive shorter than 1/UNUSUAL or longer than UNUSUAL × the model's expected length (and at least
#: UNUSUAL_FRAMES frames off) is said. On the built-in corpus, two hand-labelled takes aligning the other twelve, every
#: primitive fell within 0.46–1.54 × (the short catch a few frames off) and none is said; on seeds 1, 2 and 4 the
#: takes said are each aligned several frames wrong (README); a Z-up capture aligned with Euler angles near gimbal lock
#: gave a 3-frame prep against 12.5 expected (0.24 ×), and a catch factor 53 cm wrong after it
UNUSUAL = 3.0
UNUSUAL_FRAMES = 3


def unusual_lengths(segments: tuple[Segment, ...], expected: np.ndarray) -> tuple[tuple[str, int, float], ...]:
    """The segments whose length n is implausible against the model's expected length e (Σ of its states' mean
    durations): n < e / UNUSUAL or n > UNUSUAL · e, and |n − e| ≥ UNUSUAL_FRAMES."""
    out = []
    for seg, e in zip(segments, expected):
        n = seg.end - seg.start
        if (n < e / UNUSUAL or n > UNUSUAL * e) and abs(n - e) >= UNUSUAL_FRAMES:
            out.append((seg.name, int(n), float(e)))
    return tuple(out)


def align_take(model: Model, take: Take, sequence: tuple[str, ...], min_spread: float = 0.3) -> Alignment:
    """Segment the whole take into the states of ``sequence`` (first state at frame 0, last at the end).

    Semi-Markov Viterbi with the model's state-duration Gaussians (their standard deviation at least
    ``min_spread`` × the mean, so a model from one or two takes is not over-sure of its timing):
    without durations, a broad state (a wind-up) can swallow its neighbours.
    """
    obs = deltas(model.representation.encode(take.motion))
    xi = model.xi(take.factors)
    states, d_mean, d_var = model.durations_for(sequence, xi)
    if len(obs) < len(states):
        raise ModelError(f"take {take.name!r}: {len(obs)} frames cannot pass through the {len(states)} states of {' '.join(sequence)}")
    logb = chain_log_emissions(obs, state_means(model.H, xi), 1.0 / model.var, gaussian_constants(model.var), states)
    d_mean = np.maximum(d_mean, 1.0)
    d_var = np.maximum(d_var, (min_spread * d_mean) ** 2)
    pos, score = hsmm_viterbi(logb, d_mean, d_var)
    prim = np.repeat(np.arange(len(sequence)), [model.count(p) for p in sequence])[pos]  # every frame's primitive
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(prim)) + 1, [len(obs)]])
    segs = tuple(Segment(int(a), int(b), sequence[int(prim[a])]) for a, b in itertools.pairwise(bounds))
    err = None
    if take.segments and tuple(s.name for s in take.segments) == sequence:
        err = float(np.mean([abs(a.start - b.start) for a, b in zip(segs[1:], take.segments[1:])])) if len(segs) > 1 else 0.0
    expected = np.add.reduceat(d_mean, np.cumsum([0] + [model.count(p) for p in sequence[:-1]]))  # per primitive
    return Alignment(take.name, segs, float(score), err, unusual_lengths(segs, expected))


def flat_start_model(corpus: Corpus, sequence: tuple[str, ...], config: TrainConfig | None = None) -> Model:
    """Train from takes split evenly into ``sequence`` (embedded mode: the boundaries move during EM); ``config``
    default ``TrainConfig()``."""
    config = TrainConfig() if config is None else config
    takes = []
    for t in corpus.takes:
        edges = np.linspace(0, t.motion.n_frames, len(sequence) + 1).round().astype(int)
        segs = tuple(Segment(int(a), int(b), p) for a, b, p in zip(edges[:-1], edges[1:], sequence))
        takes.append(Take(t.name, t.motion, segs, t.factors, t.bvh_path, t.lab_path))
    flat = Corpus(corpus.root, tuple(takes), corpus.factor_names, corpus.meta)
    # equal splits are no labels to cross-validate on: what the config leaves open takes the paper's setting
    config = replace(config, basis="linear" if config.basis == "auto" else config.basis,
                     n_states=3 if config.n_states is None else config.n_states)
    return train(flat, replace(config, mode="embedded", kmeans=max(config.kmeans, 10)))


def apply_alignment(corpus: Corpus, results: list[Alignment], extra: dict[Path, str] | None = None) -> tuple[list[str], Path]:
    """Give the unlabelled takes their aligned labels: write <take>.lab (or <take>.aligned.lab where a file of that
    name exists) in the corpus and point takes.csv at it, keeping a backup; the labels, takes.csv and ``extra``
    files are written all or nothing. Returns the takes labelled and the backup."""
    from ..io.importer import _rel, write_takes_rows

    labelled, rows = [], []
    files = dict(extra or {})
    by_name = {r.take: r for r in results}
    for t in corpus.takes:
        lab = _rel(corpus, t.lab_path) if t.lab_path else ""
        if not t.segments and t.name in by_name:
            path = corpus.root / f"{t.name}.lab"
            if path.exists():
                path = corpus.root / f"{t.name}.aligned.lab"
            files[path] = format_lab(list(by_name[t.name].segments), t.motion.frame_time)
            lab = path.name
            labelled.append(t.name)
        rows.append((t.name, _rel(corpus, t.bvh_path), lab, t.factors.tolist()))
    return labelled, write_takes_rows(corpus, rows, extra=files)


def alignment_files(corpus: Corpus, results: list[Alignment], out_dir: str | Path) -> dict[Path, str]:
    """The ``<take>.lab`` files of the alignments, in ``out_dir``."""
    out = Path(out_dir)
    by_name = {t.name: t for t in corpus.takes}
    return {out / f"{r.take}.lab": format_lab(list(r.segments), by_name[r.take].motion.frame_time) for r in results}


def takes_factors(model: Model, corpus: Corpus) -> np.ndarray:
    """The takes' factors (N, m) in the model's order and units, once the corpus is known to be the model's kind: the same
    frame rate, the same length unit, the model's factors by name, each in its unit or converted to it (a length in m
    to cm; ModelError naming what differs). A corpus without factors
    (just imported: ``corpus factors --from-hands`` needs labels) is aligned at the model's training mean, with a warning."""
    fps, model_fps = frame_rate(corpus.frame_time), frame_rate(model.frame_time)
    if not np.isclose(corpus.frame_time, model.frame_time, rtol=1e-4):
        raise ModelError(f"{corpus.root}: its takes run at {fps:.6g} fps, the model's at {model_fps:.6g}; align with a model "
                         "trained at the corpus's frame rate")
    unit, model_unit = float(corpus.meta.get("unit_cm", 1.0)), model.unit_cm
    if not np.isclose(unit, model_unit, rtol=1e-6):
        raise ModelError(f"{corpus.root}: its length unit is {unit:g} cm (corpus.toml's unit_cm), the model's {model_unit:g} cm; "
                         "align with a model trained in the corpus's unit")
    n, names = len(corpus.takes), model.factor_names
    if not model.regression:
        return np.zeros((n, len(names)))  # unused: ξ = [1]
    if not corpus.factor_names:
        warnings.warn(f"{corpus.root}: the corpus has no factors, the model regresses on {', '.join(names)}: aligned at "
                      "the model's training mean", stacklevel=3)
        return np.repeat(model.train_factors.mean(axis=0)[None], n, axis=0)
    missing = [f for f in names if f not in corpus.factor_names]
    if missing:
        raise ModelError(f"{corpus.root}: takes.csv has no factor {missing[0]} of the model's ({', '.join(names)}); its "
                         f"factors are {', '.join(corpus.factor_names)}")
    cols = [corpus.factor_names.index(f) for f in names]
    scale = np.ones(len(names))
    for k, (name, c) in enumerate(zip(names, cols)):  # a factor in another unit: converted where both are lengths or speeds
        theirs, ours = corpus.factor_units[c], model.factor_units[k]
        if theirs != ours:
            a, b = cm_per(theirs), cm_per(ours)
            if a is None or b is None or ("/" in theirs) != ("/" in ours):
                raise ModelError(f"{corpus.root}: factor {name} is in {theirs or 'no unit'} (corpus.toml's [factor_units]), "
                                 f"the model's in {ours or 'no unit'}; they do not convert")
            scale[k] = a / b
    return corpus.factors[:, cols] * scale


def align_corpus(corpus: Corpus, model: Model | None, sequence: tuple[str, ...] | None, out_dir: str | Path | None) -> list[Alignment]:
    """Align every take and write ``<take>.lab`` files into ``out_dir`` (all or nothing; None: write nothing)."""
    flat = model is None
    if model is None:
        if sequence is None:
            labelled = [t for t in corpus.takes if t.segments]
            if not labelled:
                raise ModelError("a flat start needs the primitive sequence (`sequence`) or at least one labelled take")
            sequence = labelled[0].sequence
        model = flat_start_model(corpus, sequence)
    factors = takes_factors(model, corpus)
    results = []
    for t, f in zip(corpus.takes, factors):
        seq = sequence or (t.sequence if t.segments else model.default_sequence)
        results.append(align_take(model, replace(t, factors=f), tuple(seq)))
    odd = [r for r in results if r.unusual]
    if odd:  # a wrong boundary becomes a wrong factor (corpus factors --from-hands reads the hands at keep's start)
        name, n, e = odd[0].unusual[0]
        hint = ("; labelling a take or two by hand and aligning with a model trained on them does better" if flat else
                "; a model trained with representation='rotvec' (--representation rotvec) aligns captures whose Euler "
                "angles jump (close to gimbal lock)"
                if model.representation.kind == "euler" else "")
        warnings.warn(f"take {odd[0].take}: {name} aligned to {n} frames, where the model expects about {e:.0f}"
                      + (f" (and {len(odd) - 1} more take{'s' if len(odd) > 2 else ''} likewise: {', '.join(r.take for r in odd[1:4])}"
                         f"{', …' if len(odd) > 4 else ''})" if len(odd) > 1 else "")
                      + ": check those labels before they are used" + hint, stacklevel=2)
    if out_dir is not None:
        write_files(alignment_files(corpus, results, out_dir))
    return results

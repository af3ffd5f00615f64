"""Choosing the regression basis, its ridges and the states per primitive by leave-one-take-out error (issue #14).

For each candidate state layout and basis, EM runs once on all takes; its last E-step gives per take n and state i
the sufficient statistics G_n(i) = Σ_t γ_t(i) and S_n(i) = Σ_t γ_t(i) o_t. Leaving take h out, the M-step's weighted
least squares is re-solved in closed form from the other takes' statistics, for every ridge pair at once:
    H_i^(−h) = [Σ_{n≠h} S_n ξ_nᵀ] [Σ_{n≠h} G_n ξ_n ξ_nᵀ + (Σ_{n≠h} G_n) P]⁻¹,
with the radial centres (and width) of the basis refitted without take h. Take h is then regenerated from its own
factors with its labelled primitive lengths (state durations regressed without take h, MLPG with the all-takes
variances) and scored by joint-position RMSE (cm, forward kinematics) against its recording; the
candidate's score is the mean over takes. The state alignment γ of take h comes from the all-takes fit: the
regression is cross-validated, the segmentation is not (a full refit per fold costs 14× more and moved the
choice in none of our corpora).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from ..errors import ModelError
from ..generation.generate import state_plan
from ..generation.mlpg import mlpg
from ..io.corpus import Corpus
from .basis import KINDS, Basis
from .model import state_means

#: the grid 'auto' searches: per basis, (width factors, linear ridges, nonlinear ridges)
GRID = {
    "linear": ((None,), (1e-3, 1e-2, 0.1, 1.0), (None,)),
    "quadratic": ((None,), (1e-2, 0.1), (0.1, 1.0)),
    "rbf": ((1.0, 2.0), (1e-2, 0.1), (1e-3, 1e-2)),
}
#: explicit basis without a ridge: the paper's 1e-3 on the linear terms, 0.1 on the rest
DEFAULT_RIDGE, DEFAULT_RIDGE_NONLINEAR = 1e-3, 0.1
#: frames per state tried for per-primitive counts (besides the paper's 3 states on every primitive); one per 2 frames
#: lost to one per 3 on every corpus we tried (more states than 14 takes can fit) and cost a third of the search
FRAMES_PER_STATE = (3.0,)


@dataclass(frozen=True)
class Candidate:
    """One setting: states per primitive, basis kind, rbf width factor, ridges; ``states`` says how counts were set."""

    counts: tuple[int, ...]
    states: str
    basis: str
    width_factor: float | None
    ridge: float
    ridge_nonlinear: float | None


def state_layouts(corpus: Corpus, n_states) -> list[tuple[tuple[int, ...], str]]:
    """The state counts to try: the given ones, or 3 on every primitive (the paper; fewer where a primitive is shorter)
    and one state per FRAMES_PER_STATE frames of a primitive's median length (at least 3, at most its shortest instance)."""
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
            nonlinear = (None,) if kind == "linear" else (DEFAULT_RIDGE_NONLINEAR,)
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
                        out.append(Candidate(counts, label, kind, w, lam, nl))
    return out


def _loto_scores(prep, cfg, model, result, width_factor, pairs, mid, refs) -> list[float]:
    """Mean over labelled takes of the held-out joint-position RMSE (cm) for every (ridge, nonlinear ridge) pair."""
    from .train import fit_durations, penalty_of

    corpus = prep.corpus
    G, S1, occ = result.stats[0], result.stats[1], result.stats[3]
    z = prep.z
    m = z.shape[1]
    N, S = G.shape
    rep, unit = model.representation, float(corpus.meta.get("unit_cm", 1.0))
    names = [f"state {i}" for i in range(S)]
    errs = np.zeros((len(pairs), len(refs)))
    for j, (h, ref) in enumerate(refs.items()):
        take = corpus.takes[h]
        keep = np.arange(N) != h
        basis = Basis.fit(model.basis.kind, z[keep], width_factor or 1.0)
        xi = basis.features(z)
        Xk = xi[keep]
        A = np.einsum("ns,nk,nl->skl", G[keep], Xk, Xk)
        B = np.einsum("nsd,nk->sdk", S1[keep], Xk)
        w = G[keep].sum(axis=0)
        # durations refitted without take h (on the fold's basis, at the EM's ridges): a basis centred on take h
        # would otherwise recall its own state durations
        d = fit_durations(result.seg, occ, xi, S, cfg, corpus.primitives, model.counts,
                          penalty_of(basis, m, mid.ridge, mid.ridge_nonlinear), keep)
        fold = replace(model, dur_H=d.H, dur_var=d.var, dur_contexts=d.contexts, dur_ctx_H=d.ctx_H, dur_ctx_var=d.ctx_var)
        ids, dur = state_plan(fold, xi[h], take.sequence, None, [s.length for s in take.segments])
        frames = np.repeat(np.arange(len(ids)), dur)
        var = model.var[ids][frames]
        for q, (lam, nl) in enumerate(pairs):
            try:
                H = _solve(A, B, w, penalty_of(basis, m, lam, nl), names)
            except ModelError:
                errs[q, j] = np.inf
                continue
            means = state_means(H[ids], xi[h])
            pos = rep.decode(mlpg(means[frames], var), corpus.frame_time).positions()
            errs[q, j] = float(np.sqrt(np.mean(np.sum((pos - ref) ** 2, axis=-1)))) * unit
    return errs.mean(axis=1).tolist()


def _solve(A, B, w, penalty, names):
    from .train import ridge_solve

    return ridge_solve(A, B, w, penalty, names)


def choose(prep, cfg, cands: list[Candidate], fit_model: Callable) -> tuple[Candidate, dict]:
    """The candidate with the lowest leave-one-take-out RMSE, and the table of all (JSON-ready, for the model file)."""
    t0 = time.perf_counter()
    corpus = prep.corpus
    labelled = [n for n, t in enumerate(corpus.takes) if t.segments]
    if len(labelled) < 3:
        raise ModelError(f"{corpus.root}: choosing the basis, ridge or states by leave-one-take-out needs at least 3 "
                         f"labelled takes, found {len(labelled)}; give basis, ridge and n_states")
    refs = {n: corpus.takes[n].motion.normalized().positions() for n in labelled}
    groups: dict = {}
    for c in cands:
        groups.setdefault((c.counts, c.basis, c.width_factor), []).append(c)
    scored: list[tuple[Candidate, float]] = []
    for (counts, kind, wf), group in groups.items():
        # EM at the group's middle ridges; the fold solves re-use its statistics for every ridge pair
        mid = group[len(group) // 2]
        basis = Basis.fit(kind, prep.z, wf or 1.0) if prep.regression else Basis("none")
        try:
            with warnings.catch_warnings():  # a penalised M-step may lower the plain log-likelihood a little
                warnings.simplefilter("ignore")
                model, result = fit_model(prep, cfg, counts, basis, mid.ridge, mid.ridge_nonlinear)
        except ModelError:
            scored.extend((c, float("inf")) for c in group)
            continue
        if not prep.regression:
            scores = _loto_scores(prep, cfg, model, result, wf, [(mid.ridge, None)], mid, refs) * len(group)
        else:
            scores = _loto_scores(prep, cfg, model, result, wf, [(c.ridge, c.ridge_nonlinear) for c in group], mid, refs)
        scored.extend(zip(group, scores))
    best = min(scored, key=lambda cs: cs[1])[0]
    table = [{"states": " ".join(map(str, c.counts)), "states_rule": c.states, "basis": c.basis, "ridge": c.ridge,
              "ridge_nonlinear": c.ridge_nonlinear, "width_factor": c.width_factor, "loto_rmse_cm": e, "chosen": c is best}
             for c, e in scored]
    return best, {"takes": len(labelled), "seconds": time.perf_counter() - t0, "table": table,
                  "method": "leave-one-take-out joint position RMSE (cm), closed-form refit of the regression per fold"}

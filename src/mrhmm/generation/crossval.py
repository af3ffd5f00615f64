"""Choosing the regression basis, its ridges and the states per primitive by leave-one-take-out error (issue #14).

The candidates come from model.select; importing this module registers :func:`choose` with model.train (which
runs it whenever a TrainConfig leaves a setting open, and imports this module then); it lives here because it
generates the held-out takes.

For each candidate state layout and basis, EM runs once on all takes; its last E-step gives per take n and state i
the sufficient statistics G_n(i) = Σ_t γ_t(i) and S_n(i) = Σ_t γ_t(i) o_t. Leaving take h out, the M-step's weighted
least squares is re-solved in closed form from the other takes' statistics, for every ridge pair at once:
    H_i^(−h) = [Σ_{n≠h} S_n ξ_nᵀ] [Σ_{n≠h} G_n ξ_n ξ_nᵀ + (Σ_{n≠h} G_n) P]⁻¹,
with the radial centres, widths and marginal-likelihood ridge of the basis refitted without take h. Take h is then regenerated from its own
factors with its labelled primitive lengths (state durations regressed without take h, MLPG with the all-takes
variances) and scored by joint-position RMSE (cm, forward kinematics) against its recording; the
candidate's score is the mean over takes. The state alignment γ of take h comes from the all-takes fit: the
regression is cross-validated, the segmentation is not (a full refit per fold costs 14× more and moved the
choice in none of our corpora).
"""

from __future__ import annotations

import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from ..errors import ModelError
from ..model import train as _train
from ..model.basis import Basis
from ..model.select import Candidate, nonlinear_ridge
from .generate import state_plan
from .mlpg import mlpg


def _loto_scores(prep, cfg, model, result, width_factor, pairs, mid, refs, fold_scales) -> list[tuple[float, float]]:
    """Mean over labelled takes of the held-out joint-position RMSE (cm), and its standard error, for every (ridge,
    nonlinear ridge, ml_scale) triple; ``fold_scales(h)``: the radial basis' length scales without take h."""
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
        basis = Basis.fit(model.basis.kind, z[keep], width_factor or 1.0,
                          fold_scales(h) if model.basis.kind == "rbf" else None)
        xi = basis.features(z)
        A, B = _train.regression_sums(G[keep], S1[keep], xi[keep])
        w = G[keep].sum(axis=0)
        # durations refitted without take h (on the fold's basis, at the EM's ridges): a basis centred on take h
        # would otherwise recall its own state durations
        d = _train.fit_durations(result.seg, occ, xi, S, cfg, corpus.primitives, model.counts,
                                 _train.penalty_of(basis, m, mid.ridge, nonlinear_ridge(basis, mid.ridge_nonlinear, mid.ml_scale)), keep)
        fold = replace(model, dur_H=d.H, dur_var=d.var, dur_contexts=d.contexts, dur_ctx_H=d.ctx_H, dur_ctx_var=d.ctx_var)
        ids, dur = state_plan(fold, xi[h], take.sequence, None, [s.length for s in take.segments])
        frames = np.repeat(np.arange(len(ids)), dur)
        var = model.var[ids][frames]
        for q, (lam, nl, sc) in enumerate(pairs):
            try:  # H ξ_h = B (A_reg⁻¹ ξ_h): the means of take h's states, without H (S, 3D, k) itself
                y = _train.ridge_inverse(A, w, _train.penalty_of(basis, m, lam, nonlinear_ridge(basis, nl, sc)), names, xi[h])
            except ModelError:
                errs[q, j] = np.inf
                continue
            means = (B @ y[:, :, None])[ids, :, 0]
            pos = rep.decode(mlpg(means[frames], var), corpus.frame_time).positions()
            errs[q, j] = float(np.sqrt(np.mean(np.sum((pos - ref) ** 2, axis=-1)))) * unit
    with np.errstate(invalid="ignore"):  # an infinite error (a singular fold) gives an infinite mean and nan spread
        se = errs.std(axis=1, ddof=1) / np.sqrt(errs.shape[1]) if errs.shape[1] > 1 else np.zeros(len(pairs))
    return [(float(m), float(e) if np.isfinite(e) else float("inf")) for m, e in zip(errs.mean(axis=1), se)]


def choose(prep, cfg, cands: list[Candidate], fit_model: Callable) -> tuple[Candidate, dict]:
    """The candidate with the lowest leave-one-take-out RMSE, and the table of all (JSON-ready, for the model file)."""
    corpus = prep.corpus
    # a take can be left out only if every primitive it has is in another take too (a typo'd label is not)
    seen = Counter(p for t in corpus.takes if t.segments for p in set(t.sequence))
    labelled = [n for n, t in enumerate(corpus.takes) if t.segments and all(seen[p] > 1 for p in t.sequence)]
    if len(labelled) < 3:  # nothing to leave out: the first candidate (3 states each, the linear basis: the paper's)
        return cands[0], {"takes": len(labelled), "table": [],
                          "method": f"not cross-validated: {len(labelled)} takes can be left out (labelled, each of their primitives in "
                                    "another take too), too few; the paper's setting"}
    # the recording over its labelled frames, which is what a fold generates (a take's labels may leave a head or a tail
    # unlabelled: it crashed here, "(79,19,3) (93,19,3)")
    refs = {n: corpus.takes[n].motion.normalized().positions()[corpus.takes[n].labelled] for n in labelled}
    def fold_scales(h: int | None):  # one marginal-likelihood fit per fold, whatever the layout and width (the fold
        # starts from the all-takes optimum and may stay at a bound a fresh start would leave, within 0.1 nats: harmless)
        scales = prep.scales(h)
        # too few takes left to fit: score the all-takes widths the final model will have, not the one-width fallback
        return prep.scales() if scales is None and h is not None else scales

    groups: dict = {}
    for c in cands:
        groups.setdefault((c.counts, c.basis, c.width_factor), []).append(c)
    scored: list[tuple[Candidate, tuple[float, float]]] = []
    for (counts, kind, wf), group in groups.items():
        # EM at the group's middle ridges (the marginal likelihood's nonlinear one); the fold solves re-use its
        # statistics for every ridge pair
        at_ml = [c for c in group if c.ml_scale == 1.0] or group
        mid = at_ml[len(at_ml) // 2]
        basis = Basis.fit(kind, prep.z, wf or 1.0, fold_scales(None) if kind == "rbf" else None) if prep.regression else Basis("none")
        try:
            with warnings.catch_warnings():  # a penalised M-step may lower the plain log-likelihood a little
                warnings.simplefilter("ignore")
                model, result = fit_model(prep, cfg, counts, basis, mid.ridge, nonlinear_ridge(basis, mid.ridge_nonlinear, mid.ml_scale))
        except ModelError:
            scored.extend((c, (float("inf"), float("inf"))) for c in group)
            continue
        if not prep.regression:
            scores = _loto_scores(prep, cfg, model, result, wf, [(mid.ridge, None, 1.0)], mid, refs, fold_scales) * len(group)
        else:
            scores = _loto_scores(prep, cfg, model, result, wf, [(c.ridge, c.ridge_nonlinear, c.ml_scale) for c in group], mid, refs,
                                  fold_scales)
        scored.extend(zip(group, scores))
    best = _one_standard_error(scored)
    table = [{"states": " ".join(map(str, c.counts)), "states_rule": c.states, "basis": c.basis, "ridge": c.ridge,
              "ridge_nonlinear": c.ridge_nonlinear, "ml_scale": c.ml_scale, "width_factor": c.width_factor, "loto_rmse_cm": e, "loto_se_cm": se,
              "chosen": c is best} for c, (e, se) in scored]
    return best, {"takes": len(labelled), "table": table,  # no timing: the same corpus gives the same model file
                  "method": "leave-one-take-out joint position RMSE (cm), closed-form refit of the regression per fold; "
                            "the simplest setting within one standard error of the lowest"}


#: simpler first: the basis (the paper's linear one, then quadratic, then radial), then fewer states
_SIMPLER = {"none": 0, "linear": 0, "quadratic": 1, "rbf": 2}


def _one_standard_error(scored: list[tuple[Candidate, tuple[float, float]]]) -> Candidate:
    """The one-standard-error rule (Hastie, Tibshirani & Friedman, §7.10): of the candidates whose mean error is within
    one standard error (over the held-out takes) of the lowest, the simplest, and of those the lowest. On data from
    a linear model a radial basis — which contains the linear terms — can score a percent lower by chance; the paper's
    model is kept unless another is better by more than the takes' own spread."""
    _, (e0, se0) = min(scored, key=lambda cs: cs[1][0])
    band = [(c, e) for c, (e, _) in scored if e <= e0 + (se0 if np.isfinite(se0) else 0.0)]
    return min(band, key=lambda ce: (_SIMPLER.get(ce[0].basis, 3), sum(ce[0].counts), ce[1]))[0]


_train.register_chooser(choose)

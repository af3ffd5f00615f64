"""Evaluation: does the generated person catch the ball? Held-out takes, unseen balls, baselines, a report.

Methods compared on the same cases, with the same metrics:
* MRHMM: the model under test (regression on the factors);
* MRHMM + contact IK: the same, with the arms corrected so the hands meet the ball (mrhmm.contact);
* plain HMM: the same training without regression (ξ = [1]);
* nearest take: the training take with the closest standardised factors, time-warped primitive by
  primitive to the target's lengths;
* k-NN blend: the k nearest takes, time-normalised primitive by primitive and blended with
  inverse-distance weights.
Metrics: joint-position RMSE (cm, forward kinematics), joint-angle RMSE (degrees, wrapped),
hand-point-to-ball distance at the contact frame (the first frame of ``keep``), mean absolute jerk,
and contact-time error when the durations come from the model.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from ..catch.contact import correct_contact
from ..catch.factors import CONTACT_PRIMITIVE, FACTOR_NAMES, catch_in_motion_units, contact_frame, has_ball
from ..catch.generate import generate_catch
from ..errors import MrhmmError
from ..io.corpus import Corpus, Take
from ..model.model import Model
from ..model.train import TrainConfig, train
from ..motion.motion import Motion
from .baselines import knn_blend
from .metrics import per_joint_rmse, score

METHODS = ("MRHMM", "MRHMM + contact IK", "plain HMM", "nearest take", "k-NN blend")


@dataclass(frozen=True, eq=False)
class Case:
    """One evaluation case: its reference motion, factors, sequence, primitive lengths and contact frame."""

    name: str
    reference: Motion
    factors: np.ndarray
    sequence: tuple[str, ...]
    lengths: list[int]
    contact: int
    inside: bool = True


def run_methods(case: Case, mr: Model, plain: Model, train_takes: list[Take], unit_cm: float, k: int) -> tuple[dict, Motion]:
    """Every method's Scores on one case, plus the contact-time error (frames) with model durations; and the MRHMM's motion."""
    factors = dict(zip(mr.factor_names, case.factors))
    catch, _ = catch_in_motion_units(mr.factor_names, case.factors, mr.factor_units, float(mr.settings.get("unit_cm", 1.0)))
    out: dict = {}
    gens = {}
    for name, model in (("MRHMM", mr), ("plain HMM", plain)):
        gens[name] = gen = generate_catch(model, factors, sequence=case.sequence, primitive_frames=case.lengths, allow_extrapolation=True)
        out[name] = score(gen.motion, case.reference, case.contact, catch, unit_cm)
        free = generate_catch(model, factors, sequence=case.sequence, allow_extrapolation=True)
        out[f"{name} contact-time error (frames)"] = float(free.contact_frame - case.contact) if free.contact_frame is not None else None
    fixed = correct_contact(gens["MRHMM"].motion, gens["MRHMM"].segments, catch)
    out["MRHMM + contact IK"] = score(fixed, case.reference, case.contact, catch, unit_cm)
    for name, kk in (("nearest take", 1), ("k-NN blend", k)):
        out[name] = score(knn_blend(mr, train_takes, case.factors, case.sequence, case.lengths, min(kk, len(train_takes))),
                          case.reference, case.contact, catch, unit_cm)
    return out, gens["MRHMM"].motion


def take_case(take: Take) -> Case:
    c = contact_frame(take.segments)
    if c is None:
        raise MrhmmError(f"take {take.name!r} has no '{CONTACT_PRIMITIVE}' primitive: the contact frame is its first frame")
    return Case(take.name, take.motion.normalized(), take.factors, take.sequence, [s.length for s in take.segments], c)


def unseen_cases(corpus: Corpus, n_balls: int, seed: int) -> list[Case]:
    """Balls in no take (the simulated performer's ground truth): n_balls inside the training range, 3 outside."""
    from ..sim import Style, corpus_factors, draw_ball, ground_truth

    rng = np.random.default_rng(seed)
    lo, hi = corpus.factors.min(axis=0), corpus.factors.max(axis=0)
    fps = 1 / corpus.frame_time
    inside: list[np.ndarray] = []
    while len(inside) < n_balls:
        p, v = draw_ball(rng, Style(), fps)
        f = corpus_factors(p, v)  # in the simulated corpus's units (cm, m/s)
        if np.all((f >= lo) & (f <= hi)):
            inside.append(f)
    centre = (lo + hi) / 2
    outside = []
    for k, push in ((0, 0.3), (1, -0.3), (5, 0.3)):  # wider, lower, slower than anything in training
        f = centre.copy()
        f[k] = (hi[k] if push > 0 else lo[k]) + push * (hi[k] - lo[k])
        outside.append(f)
    cases = []
    for k, f in enumerate(inside + outside):
        gt = ground_truth(f, fps=fps)
        cases.append(Case(f"ball{k + 1:02d}", gt.motion, f, tuple(s.name for s in gt.segments), [s.length for s in gt.segments],
                          gt.contact_frame, k < len(inside)))
    return cases


def summarise(results: list[dict]) -> dict:
    """Mean of every metric per method over the cases."""
    out = {}
    for m in METHODS:
        rows = [r[m] for r in results]
        out[m] = {key: float(np.mean([getattr(s, key) for s in rows])) for key in asdict(rows[0])}
    for m in ("MRHMM", "plain HMM"):
        errs = [r[f"{m} contact-time error (frames)"] for r in results if r[f"{m} contact-time error (frames)"] is not None]
        out[m]["contact_time_mae_frames"] = float(np.mean(np.abs(errs))) if errs else None
    return out


def evaluate(corpus: Corpus, config: TrainConfig | None = None, n_balls: int = 20, seed: int = 0, k: int = 3,
             unit_cm: float | None = None, model: Model | None = None) -> dict:
    """Leave-one-take-out on the corpus, and (for a simulated corpus) unseen balls; all methods, all metrics.

    ``model``: the model trained on all takes with ``config``, if the caller has it already (else trained here).
    """
    config = TrainConfig() if config is None else config
    if not has_ball(corpus.factor_names):
        raise MrhmmError(f"{corpus.root}: evaluation needs the catch factors {', '.join(FACTOR_NAMES)}")
    if n_balls < 1 or k < 1:
        raise MrhmmError(f"`n_balls` and `k` must be at least 1, got {n_balls} and {k}")
    if len(corpus.takes) < 3:
        raise MrhmmError(f"{corpus.root}: leave-one-take-out needs at least 3 takes, found {len(corpus.takes)}")
    unit = unit_cm if unit_cm is not None else float(corpus.meta.get("unit_cm", 1.0))
    plain_cfg = replace(config, regression=False)
    loto, loto_joint = [], []
    for n, take in enumerate(corpus.takes):
        rest = corpus.subset([i for i in range(len(corpus.takes)) if i != n])
        mr, plain = train(rest, config), train(rest, plain_cfg)
        case = take_case(take)
        res, motion = run_methods(case, mr, plain, list(rest.takes), unit, k)
        res["case"], res["factors"] = case.name, case.factors.tolist()
        loto.append(res)
        loto_joint.append(per_joint_rmse(motion, case.reference, unit))
    report = {"corpus": str(corpus.root), "takes": len(corpus.takes), "frames": corpus.n_frames, "unit_cm": unit,
              "config": asdict(config), "k": k, "loto": {"cases": loto, "mean": summarise(loto)},
              "joints": list(corpus.takes[0].motion.normalized().skeleton.names),
              "per_joint_rmse_cm": np.mean(loto_joint, axis=0).tolist()}
    if corpus.meta.get("generator") == "mrhmm.synth":
        mr = model if model is not None else train(corpus, config)
        plain = train(corpus, plain_cfg)
        unseen = []
        for case in unseen_cases(corpus, n_balls, seed):
            res, _ = run_methods(case, mr, plain, list(corpus.takes), unit, k)
            res["case"], res["factors"], res["inside"] = case.name, case.factors.tolist(), case.inside
            unseen.append(res)
        report["unseen"] = {
            "inside": {"cases": [r for r in unseen if r["inside"]], "mean": summarise([r for r in unseen if r["inside"]])},
            "outside": {"cases": [r for r in unseen if not r["inside"]], "mean": summarise([r for r in unseen if not r["inside"]])},
        }
    return report

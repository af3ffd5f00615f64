"""Evaluation: does the generated person catch the ball? Held-out takes, unseen balls, baselines, a report.

Methods compared on the same cases, with the same metrics (the registry METHODS; one entry a method):
* MRHMM: the model under test (regression on the factors; basis, ridges and states as trained), generated as by
  default: under the catch's constraints (contact, holding, planted feet, the floor; generation.constrained);
* MRHMM unconstrained: the same model with the paper's plain MLPG (``--no-constraints``): the model's own accuracy,
  which REFERENCE pairs with every other method;
* plain HMM: the same training without regression (ξ = [1]), with the MRHMM's state counts;
* nearest take: the training take with the closest standardised factors, time-warped primitive by
  primitive to the target's lengths;
* k-NN blend: the k nearest takes, time-normalised primitive by primitive and blended with
  inverse-distance weights;
* RBF interpolation, contextual ProMP, GP regression: the practitioners' methods over time-normalised takes
  (eval.baselines), each with its one setting chosen by leave-one-take-out on the training takes only.
Every method is given the reference's primitive lengths. Metrics: joint-position RMSE (cm, forward kinematics),
joint-angle RMSE (degrees, wrapped), hand-point-to-ball distance at the contact frame (the first frame of ``keep``), the palms' gap from the held
ball through ``keep``, mean absolute jerk, foot skating (metrics.foot_skating), and contact-time error when the durations come from the
model. Per case REFERENCE (the unconstrained MRHMM) is paired with every other method: on how many cases its error is
lower, and the Wilcoxon signed-rank p of the differences. For each unseen ball outside the training range, the nearest
any pose reaches it (catch.reach): whether a miss there is the body's (out of the arms' reach) or the solve's.

A method of your own: append ``Method(name, motion)`` to METHODS before ``evaluate``; ``motion(trained, case)`` gets the
methods trained on the training takes (``Trained``: ``.mr``, ``.plain``, ``.takes``, ``.k``) and a ``Case`` (its
``factors``, ``sequence``, primitive ``lengths`` and ``contact`` frame; ``reference`` is the ground truth it is scored
against: not for a method to read), and returns a Motion of the reference's frames, joints and frame time
(``checked_motion``). It is called once per case. A method that learns from the training takes gives
``Method(name, motion, fit=fit)``: ``fit(trained)`` runs once per training set (each leave-one-take-out fold, and
once for the unseen balls), before any of its cases, and ``motion`` reads what it returned as
``trained.fitted[name]``.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from ..catch.factors import CONTACT_PRIMITIVE, FACTOR_NAMES, catch_in_motion_units, contact_frame, has_ball
from ..catch.generate import generate_catch
from ..catch.hands import hand_point_names
from ..catch.reach import nearest_reach
from ..errors import MrhmmError, check_whole
from ..generation.generate import Generation
from ..io.corpus import Corpus, Take
from ..model.model import Model
from ..model.train import TrainConfig, train
from ..motion.motion import Motion, frame_rate
from .baselines import REGRESSORS, FittedRegressor, fit_regressor, knn_blend
from .metrics import per_joint_rmse, score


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


@dataclass(frozen=True, eq=False)
class Trained:
    """Everything the methods are built from for one training set: the MRHMM, the plain HMM, the training takes, k of
    the k-NN blend, the practitioners' methods fitted on those takes (by name), and what the registry's own ``fit``
    hooks returned on them (``fitted``, by method name)."""

    mr: Model
    plain: Model
    takes: list[Take]
    k: int
    regressors: dict[str, FittedRegressor] = field(default_factory=dict)
    fitted: dict[str, Any] = field(default_factory=dict)
    _last: dict[int, tuple] = field(default_factory=dict, init=False, repr=False)  # ``constrained``'s: a thread's last case, generation

    def constrained(self, case: Case) -> Generation:
        """The constrained MRHMM's generation of ``case``, made once however often it is asked for in a row: the
        method's scores, the per-joint errors and the reach oracle all read it (a catch outside the training range can
        take seconds). Held for each thread's last case only (by identity; a Dask worker may run cases of one
        training set in several threads), so a training set's cases do not pile up."""
        thread = threading.get_ident()
        last = self._last.get(thread)
        if last is None or last[0] is not case:
            last = self._last[thread] = (case, _generated(self.mr, case, constraints=True))
        return last[1]

    @classmethod
    def on(cls, corpus: Corpus, config: TrainConfig, k: int, unit_cm: float, model: Model | None = None,
           methods: Sequence[Method] | None = None) -> Trained:
        """Train every method on ``corpus`` (``model``: the MRHMM, if already trained with ``config``), then run the
        ``fit`` of each of ``methods`` (default METHODS) that has one, in order, each seeing what the earlier ones fitted."""
        mr = model if model is not None else train(corpus, config)
        plain = train(corpus, config.plain(mr.counts))
        takes = list(corpus.takes)
        seq = mr.default_sequence
        regs = {name: fit_regressor(name, mr, [t for t in takes if t.sequence == seq], seq, unit_cm) for name in REGRESSORS}
        trained = cls(mr, plain, takes, k, regs)
        for m in METHODS if methods is None else methods:
            if m.fit is not None:
                trained.fitted[m.name] = m.fit(trained)
        return trained


def _generated(model: Model, case: Case, constraints: bool = False):
    return generate_catch(model, dict(zip(model.factor_names, case.factors)), sequence=case.sequence,
                          primitive_frames=case.lengths, allow_extrapolation=True, constraints=constraints)


@dataclass(frozen=True)
class Method:
    """One row of the evaluation: ``motion(trained, case)`` generates the case at its primitive lengths; ``timing``
    gives the model whose own durations are checked against the reference's contact frame (None: not a duration model);
    ``fit(trained)``, if given, learns from one training set's takes once, before its cases (``Trained.on``), and
    ``motion`` finds its result as ``trained.fitted[name]`` (on a Dask cluster it travels to the workers: picklable)."""

    name: str
    motion: Callable[[Trained, Case], Motion]
    timing: Callable[[Trained], Model] | None = None
    fit: Callable[[Trained], Any] | None = None


#: the methods compared, in table order; REFERENCE is paired against every other one
METHODS: list[Method] = [
    Method("MRHMM", lambda tr, c: tr.constrained(c).motion, lambda tr: tr.mr),
    Method("MRHMM unconstrained", lambda tr, c: _generated(tr.mr, c).motion),
    Method("plain HMM", lambda tr, c: _generated(tr.plain, c).motion, lambda tr: tr.plain),
    Method("nearest take", lambda tr, c: knn_blend(tr.mr, tr.takes, c.factors, c.sequence, c.lengths, 1)),
    Method("k-NN blend", lambda tr, c: knn_blend(tr.mr, tr.takes, c.factors, c.sequence, c.lengths, min(tr.k, len(tr.takes)))),
    *[Method(name, lambda tr, c, name=name: tr.regressors[name].motion(c.factors, c.lengths)) for name in REGRESSORS],
]
#: the built-in methods' names (the report describes them; a method of one's own is appended after them)
BUILT_IN = tuple(m.name for m in METHODS)
REFERENCE = "MRHMM unconstrained"  # the model itself, without contact or foot corrections (the issue #14 comparison)


def method_names() -> list[str]:
    return [m.name for m in METHODS]


def added_methods(names: list[str]) -> list[str]:
    """Of a report's ``methods``, those a caller appended to the registry (not BUILT_IN)."""
    return [m for m in names if m not in BUILT_IN]


def checked_motion(method: Method, case: Case, motion) -> Motion:
    """``motion``, a method's answer on ``case``, if it can be scored against the case's reference: a Motion of the
    reference's frames, joints and frame time (the metrics compare frame by frame; jerk divides by the frame time
    cubed); else MrhmmError naming the method, the case and what differs (it was numpy's broadcast error, or an
    IndexError, or a jerk eight times too large for a motion at 60 fps)."""
    ref = case.reference
    where = f"method {method.name!r} on {case.name}"
    if not isinstance(motion, Motion):
        raise MrhmmError(f"{where}: returned {type(motion).__name__}, not a Motion")
    if motion.n_frames != ref.n_frames:
        raise MrhmmError(f"{where}: {motion.n_frames} frames, where the reference has {ref.n_frames} (the case's primitive "
                         f"lengths {list(case.lengths)}, contact at frame {case.contact})")
    got, want = list(motion.skeleton.names), list(ref.skeleton.names)
    if got != want:
        first = next((i for i, (a, b) in enumerate(zip(got, want)) if a != b), min(len(got), len(want)))
        raise MrhmmError(f"{where}: its joints differ from the reference's at joint {first} ({len(got)} joints against "
                         f"{len(want)}; {got[first] if first < len(got) else 'none'!r} where {want[first] if first < len(want) else 'none'!r})")
    if abs(motion.frame_time - ref.frame_time) > 1e-5 * ref.frame_time:
        raise MrhmmError(f"{where}: frame time {motion.frame_time:g} s, where the reference's is {ref.frame_time:g} s")
    return motion


def run_methods(case: Case, trained: Trained, unit_cm: float, methods: list[Method] | None = None) -> dict:
    """Every method's Scores on one case, and the contact-time error (frames) of each duration model's own timing.
    ``methods``: the registry as the caller has it (default METHODS): on a Dask worker the module's own list knows
    only the built-in methods, so ``evaluate`` sends its own."""
    mr = trained.mr
    catch, _ = catch_in_motion_units(mr.factor_names, case.factors, mr.factor_units, mr.unit_cm)
    out: dict = {}
    keep = (case.contact, case.contact + case.lengths[case.sequence.index("keep")]) if "keep" in case.sequence else None
    for method in METHODS if methods is None else methods:
        motion = checked_motion(method, case, method.motion(trained, case))
        out[method.name] = score(motion, case.reference, case.contact, catch, unit_cm, keep)
        if method.timing is not None:
            model = method.timing(trained)
            free = generate_catch(model, dict(zip(model.factor_names, case.factors)), sequence=case.sequence,
                                  allow_extrapolation=True, constraints=False)
            out[f"{method.name} contact-time error (frames)"] = (float(free.contact_frame - case.contact)
                                                                 if free.contact_frame is not None else None)
    return out


def take_case(take: Take) -> Case:
    """A held-out take as a case: its labelled frames (labels may leave a head or a tail of the take unlabelled, which
    no method generates), its factors, primitives and their lengths, the contact frame within them."""
    c = contact_frame(take.segments)
    if c is None:
        raise MrhmmError(f"take {take.name!r} has no '{CONTACT_PRIMITIVE}' primitive: the contact frame is its first frame")
    span = take.labelled
    return Case(take.name, take.motion.normalized().slice(span.start, span.stop), take.factors, take.sequence,
                [s.length for s in take.segments], c - span.start)


#: balls drawn at most for the unseen cases inside the training range (the built-in corpus takes ~2 a ball; 10⁶ draws
#: take ~40 s here, so a narrow range that used to finish slowly still does)
MAX_DRAWS = 1_000_000


def unseen_cases(corpus: Corpus, n_balls: int, seed: int) -> list[Case]:
    """Balls in no take (the simulated performer's ground truth): n_balls inside the training range, 3 outside."""
    from ..sim import Style, corpus_factors, draw_ball, ground_truth

    rng = np.random.default_rng(seed)
    lo, hi = corpus.factors.min(axis=0), corpus.factors.max(axis=0)
    fps = frame_rate(corpus.frame_time)  # 30 for a Frame Time of 0.0333333, as the takes were made (1 / it, 30.00003,
    # made every reference's follow-through a frame longer than the takes': 0.55 s × 30.00003 = 16.5000165 rounds up)
    inside: list[np.ndarray] = []
    draws = 0
    while len(inside) < n_balls:
        p, v = draw_ball(rng, Style(), fps)
        f = corpus_factors(p, v)  # in the simulated corpus's units (cm, m/s)
        if np.all((f >= lo) & (f <= hi)):
            inside.append(f)
        draws += 1
        if draws >= MAX_DRAWS and len(inside) < n_balls:  # a range the performer's balls (almost) never fall in: it hung
            raise MrhmmError(f"{corpus.root}: {len(inside)} of {draws:,} balls the simulated performer threw fell inside the "
                             f"takes' range of every factor; the unseen balls need {n_balls} (a factor with a narrow range?)")
    centre = (lo + hi) / 2
    outside = []
    for k, push in ((0, 0.3), (1, -0.3), (5, 0.3)):  # wider, lower, slower than anything in training
        f = centre.copy()
        f[k] = (hi[k] if push > 0 else lo[k]) + push * (hi[k] - lo[k])
        outside.append(f)
    cases = []
    names = list(corpus.takes[0].motion.normalized().skeleton.names)
    for k, f in enumerate(inside + outside):
        gt = ground_truth(f, fps=fps)
        truth = gt.motion if list(gt.motion.skeleton.names) == names else gt.motion.select_joints(names)  # the corpus' --joints
        cases.append(Case(f"ball{k + 1:02d}", truth, f, tuple(s.name for s in gt.segments), [s.length for s in gt.segments],
                          gt.contact_frame, k < len(inside)))
    return cases


def paired(results: list[dict], metric: str) -> dict[str, dict]:
    """Per method other than REFERENCE: on how many cases REFERENCE's ``metric`` is lower (ties count for neither),
    and the two-sided Wilcoxon signed-rank p-value of the paired differences (None for fewer than 6 cases)."""
    from scipy.stats import wilcoxon

    out = {}
    ref = np.array([getattr(r[REFERENCE], metric) for r in results])
    for name in method_names():
        if name == REFERENCE:
            continue
        other = np.array([getattr(r[name], metric) for r in results])
        diff = ref - other
        p = None
        if len(diff) >= 6 and np.any(diff != 0):
            p = float(wilcoxon(ref, other).pvalue)
        out[name] = {"better": int(np.sum(diff < 0)), "worse": int(np.sum(diff > 0)), "cases": len(diff), "wilcoxon_p": p}
    return out


def summarise(results: list[dict]) -> dict:
    """Mean of every metric per method over the cases (and the median hands-to-ball distance), the contact-time error
    of the duration models, and the paired comparison of REFERENCE with every other method."""
    out = {}
    for m in METHODS:
        rows = [r[m.name] for r in results]
        out[m.name] = {key: float(np.mean([getattr(s, key) for s in rows])) for key in asdict(rows[0])}
        out[m.name]["contact_cm_median"] = float(np.median([s.contact_cm for s in rows]))
        if m.timing is not None:
            key = f"{m.name} contact-time error (frames)"
            errs = [r[key] for r in results if r[key] is not None]
            out[m.name]["contact_time_mae_frames"] = float(np.mean(np.abs(errs))) if errs else None
    out["paired"] = {"position_rmse": paired(results, "position_rmse"), "contact_cm": paired(results, "contact_cm")}
    return out


def _settings(trained: Trained) -> dict:
    """The settings each method's leave-one-take-out chose (for the report)."""
    mr = trained.mr
    return {"MRHMM": {"basis": mr.basis.kind, "states": list(mr.counts), "ridge": mr.settings.get("ridge_used", mr.settings.get("ridge")),
                      "ridge_nonlinear": mr.settings.get("ridge_nonlinear_used"),
                      "rbf_width": np.asarray(mr.basis.width, dtype=float).tolist() if mr.basis.kind == "rbf" else None,
                      "factor_names": list(mr.factor_names)},
            **{name: {"setting": r.setting, "loto_cm": r.loto_cm} for name, r in trained.regressors.items()}}


def loto_fold(n: int, corpus: Corpus, config: TrainConfig, unit: float, k: int,
              methods: list[Method] | None = None) -> tuple[dict, np.ndarray, dict]:
    """Leave take ``n`` out: train every method on the rest and score them on take n. Returns its results, the
    constrained MRHMM's per-joint RMSE (J,) and the settings chosen. Runs in-process or on a Dask worker."""
    rest = corpus.subset([i for i in range(len(corpus.takes)) if i != n])
    trained = Trained.on(rest, config, k, unit, methods=methods)
    case = take_case(corpus.takes[n])
    res = run_methods(case, trained, unit, methods)
    res["case"], res["factors"] = case.name, case.factors.tolist()
    joint = per_joint_rmse(trained.constrained(case).motion, case.reference, unit)
    return res, joint, _settings(trained)


def unseen_case(case: Case, trained: Trained, unit: float, methods: list[Method] | None = None) -> dict:
    """Every method's results on one unseen ball; for a ball outside the training range also ``reach_cm``, the
    nearest any pose brings the hands to it standing where the constrained MRHMM's feet stand (``catch.reach``:
    whether the ball is within the arms' reach; None where the oracle has no contact to reach or no start ended
    feasible), and ``reach_feasible``, the oracle's starts that ended feasible."""
    res = run_methods(case, trained, unit, methods)
    res["case"], res["factors"], res["inside"] = case.name, case.factors.tolist(), case.inside
    if not case.inside:
        reach = nearest_reach(trained.mr, trained.constrained(case))
        res["reach_cm"] = None if reach is None or not reach.feasible else reach.midpoint_cm  # no start feasible: no verdict
        res["reach_feasible"] = None if reach is None else reach.feasible
    return res


#: unseen balls at most (each is generated by every method: about a second each here)
MAX_BALLS = 10_000


def check_evaluation(corpus: Corpus, n_balls: int = 20, seed: int = 0, k: int = 3, loto: bool = True) -> None:
    """``evaluate``'s refusals, before any work: a corpus without the catch factors or with fewer than 3 takes, a
    non-simulated corpus without leave-one-take-out, ``n_balls`` outside 1 … MAX_BALLS, ``k`` below 1, a negative
    ``seed``."""
    if not has_ball(corpus.factor_names):
        raise MrhmmError(f"{corpus.root}: evaluation needs the catch factors {', '.join(FACTOR_NAMES)}")
    check_whole(n_balls, "n_balls", 1, MAX_BALLS)
    check_whole(k, "k", 1)
    check_whole(seed, "seed", 0)
    if len(corpus.takes) < 3:
        raise MrhmmError(f"{corpus.root}: evaluation needs at least 3 takes, found {len(corpus.takes)}"
                         + ("" if loto else " (the baselines' settings are chosen by leave-one-take-out on the training takes)"))
    if not loto and corpus.meta.get("generator") != "mrhmm.synth":
        raise MrhmmError(f"{corpus.root}: without leave-one-take-out there is nothing to evaluate: unseen balls need a "
                         "simulated corpus (`mrhmm synth`)")
    flat = [n for n, col in zip(corpus.factor_names, corpus.factors.T) if len(col) and col.min() == col.max()]
    if flat and corpus.meta.get("generator") == "mrhmm.synth":  # no ball it draws falls inside a range of one value: a hang
        raise MrhmmError(f"{corpus.root}: {', '.join(flat)} {'is' if len(flat) == 1 else 'are'} the same in every take, so no "
                         "unseen ball falls inside the training range; give takes that vary it")
    sk = corpus.takes[0].motion.skeleton
    if hand_point_names(sk) is None:  # was found after the training: "operands could not be broadcast (116,3) (116,57)"
        lost = [n for n in ("LeftHand", "RightHand") if n not in sk.names]
        raise MrhmmError(f"{corpus.root}: evaluation measures the catch by the hands; its skeleton of {sk.n_joints} "
                         f"joint{'s' if sk.n_joints != 1 else ''} has no {' or '.join(lost)} (keep them in `joints`, or "
                         "import the hands under these names)")


def evaluate(corpus: Corpus, config: TrainConfig | None = None, n_balls: int = 20, seed: int = 0, k: int = 3,
             unit_cm: float | None = None, model: Model | None = None, loto: bool = True, client=None,
             progress: Callable[[int, int], None] | None = None,
             ball_progress: Callable[[int, int], None] | None = None) -> dict:
    """Leave-one-take-out on the corpus, and (for a simulated corpus) unseen balls; all methods, all metrics.

    ``model``: the model trained on all takes with ``config``, if the caller has it already (else trained here).
    ``loto`` False: the unseen balls only (a simulated corpus; the leave-one-take-out retrains every method per take).
    ``client``: a ``dask.distributed.Client``; the folds and the unseen balls then run on its workers (the results
    are the same). ``progress(done, total)`` is called as folds finish, ``ball_progress(done, total)`` as unseen
    balls do.
    """
    config = TrainConfig() if config is None else config
    check_evaluation(corpus, n_balls, seed, k, loto)
    simulated = corpus.meta.get("generator") == "mrhmm.synth"
    unit = unit_cm if unit_cm is not None else float(corpus.meta.get("unit_cm", 1.0))
    from .._version import __version__

    report = {"corpus": str(corpus.root), "takes": len(corpus.takes), "frames": corpus.n_frames, "unit_cm": unit,
              "config": asdict(config), "k": k, "methods": method_names(), "seed": seed, "balls": n_balls,
              "mrhmm": __version__}
    if loto:
        report.update(_leave_one_take_out(corpus, config, k, unit, client, progress))
    if simulated:
        trained = Trained.on(corpus, config, k, unit, model, list(METHODS))
        cases = unseen_cases(corpus, n_balls, seed)
        finished = [0]

        def ball_done(_result=None) -> None:
            finished[0] += 1
            if ball_progress:
                ball_progress(finished[0], len(cases))

        if client is None:
            unseen = []
            for case in cases:
                unseen.append(unseen_case(case, trained, unit))
                ball_done()
        else:
            from ..model.distributed import map_in_order

            unseen = map_in_order(client, unseen_case, cases, trained, unit, list(METHODS), on_result=ball_done)
        report["unseen"] = {
            "settings": _settings(trained),
            "inside": {"cases": [r for r in unseen if r["inside"]], "mean": summarise([r for r in unseen if r["inside"]])},
            "outside": {"cases": [r for r in unseen if not r["inside"]], "mean": summarise([r for r in unseen if not r["inside"]])},
        }
    return report


def _leave_one_take_out(corpus: Corpus, config: TrainConfig, k: int, unit: float, client=None,
                        progress: Callable[[int, int], None] | None = None) -> dict:
    """Every take generated by every method trained on the others: cases, means, settings, per-joint MRHMM error.
    With a Dask ``client`` the folds run on its workers, in any order; the report keeps the takes' order."""
    folds = list(range(len(corpus.takes)))
    done = [0]

    def tick(_result=None) -> None:
        done[0] += 1
        if progress:
            progress(done[0], len(folds))

    if client is None:
        results = []
        for n in folds:
            results.append(loto_fold(n, corpus, config, unit, k))
            tick()
    else:
        from ..model.distributed import map_in_order

        results = map_in_order(client, loto_fold, folds, corpus, config, unit, k, list(METHODS), on_result=tick)
    loto = [r for r, _, _ in results]
    return {"loto": {"cases": loto, "mean": summarise(loto), "settings": [st for _, _, st in results]},
            "joints": list(corpus.takes[0].motion.normalized().skeleton.names),
            "per_joint_rmse_cm": np.mean([j for _, j, _ in results], axis=0).tolist()}

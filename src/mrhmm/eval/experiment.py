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

import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from .._atomic import atomic_path, write_text_atomic
from ..catch.contact import correct_contact
from ..catch.factors import CONTACT_PRIMITIVE, FACTOR_NAMES, catch_of, contact_frame, has_ball
from ..catch.generate import generate_catch
from ..catch.hands import hand_points, miss_distance
from ..errors import MrhmmError
from ..io.corpus import Corpus, Take
from ..model.model import Model
from ..model.train import TrainConfig, train
from ..motion.features import wrap_degrees
from ..motion.motion import Motion

METHODS = ("MRHMM", "MRHMM + contact IK", "plain HMM", "nearest take", "k-NN blend")


# ------------------------------------------------------------------------------------------- metrics


def _rmse(pa: np.ndarray, pb: np.ndarray, axis: int | None = None) -> np.ndarray:
    """√(mean |p_a − p_b|²) over frames and joints (axis None) or over frames only (axis 0), positions (F, J, 3)."""
    return np.sqrt(np.mean(np.sum((pa - pb) ** 2, axis=-1), axis=axis))


def _jerk(p: np.ndarray, frame_time: float) -> float:
    """Mean |d³p/dt³| (units/s³) of positions (F, J, 3), by third differences."""
    return float(np.mean(np.linalg.norm(np.diff(p, 3, axis=0), axis=-1))) / frame_time**3 if len(p) >= 4 else 0.0


def position_rmse(a: Motion, b: Motion, unit_cm: float = 1.0) -> float:
    """√(mean over frames and joints of |p_a − p_b|²), in cm."""
    return float(_rmse(a.positions(), b.positions())) * unit_cm


def pose_rmse(a: Motion, b: Motion, unit_cm: float = 1.0) -> float:
    """Position RMSE with each frame's root moved to the origin (the pose, without where it stands), in cm."""
    pa, pb = a.positions(), b.positions()
    return float(_rmse(pa - pa[:, :1], pb - pb[:, :1])) * unit_cm


def per_joint_rmse(a: Motion, b: Motion, unit_cm: float = 1.0) -> np.ndarray:
    """Position RMSE of every joint (J,), in cm."""
    return _rmse(a.positions(), b.positions(), axis=0) * unit_cm


def angle_rmse(a: Motion, b: Motion) -> float:
    """RMSE of all rotation channels (degrees), differences wrapped into (−180, 180]."""
    va, vb = a.normalized().values[:, 3:], b.normalized().values[:, 3:]
    return float(np.sqrt(np.mean(wrap_degrees(va - vb) ** 2)))


def contact_distance(motion: Motion, frame: int, point: np.ndarray, unit_cm: float = 1.0) -> float:
    """Distance (cm) between the midpoint of the hand points and ``point`` at ``frame``."""
    hands = hand_points(motion)
    if hands is None:
        raise MrhmmError("the skeleton has no LeftHand/RightHand joints to measure the catch with")
    return miss_distance(hands, frame, point) * unit_cm


def mean_abs_jerk(motion: Motion, unit_cm: float = 1.0) -> float:
    """Mean |d³p/dt³| over joints and frames (m/s³), by third differences."""
    return _jerk(motion.positions(), motion.frame_time) * unit_cm / 100.0


@dataclass(frozen=True)
class Scores:
    """One method on one case: RMSEs (cm, degrees), contact distance (cm), jerk (m/s³) of generated and reference."""

    position_rmse: float
    pose_rmse: float
    angle_rmse: float
    contact_cm: float
    jerk: float
    jerk_reference: float


def score(gen: Motion, ref: Motion, contact: int, point: np.ndarray, unit_cm: float) -> Scores:
    """All metrics of one generated motion against its reference (forward kinematics once for each)."""
    pg, pr = gen.positions(), ref.positions()
    return Scores(float(_rmse(pg, pr)) * unit_cm, float(_rmse(pg - pg[:, :1], pr - pr[:, :1])) * unit_cm, angle_rmse(gen, ref),
                  contact_distance(gen, contact, point, unit_cm), _jerk(pg, gen.frame_time) * unit_cm / 100.0,
                  _jerk(pr, ref.frame_time) * unit_cm / 100.0)


# ----------------------------------------------------------------------------------------- baselines


def resample(x: np.ndarray, n: int) -> np.ndarray:
    """Linear time-normalisation of (L, D) to (n, D)."""
    if len(x) == 1:
        return np.repeat(x, n, axis=0)
    src = np.linspace(0.0, 1.0, len(x))
    dst = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(dst, src, x[:, d]) for d in range(x.shape[1])], axis=1)


def warped_take(model: Model, take: Take, sequence: tuple[str, ...], lengths: list[int]) -> np.ndarray:
    """A training take's static features (T, D), primitive by primitive warped to ``lengths``."""
    static = model.representation.encode(take.motion)
    pieces, used = [], {}
    for name, n in zip(sequence, lengths):
        k = used.get(name, 0)
        segs = [s for s in take.segments if s.name == name]
        if not segs:
            raise MrhmmError(f"take {take.name!r} has no {name!r} primitive to warp")
        s = segs[min(k, len(segs) - 1)]
        used[name] = k + 1
        pieces.append(resample(static[s.start : s.end], n))
    return np.concatenate(pieces)


def nearest_takes(train_takes: list[Take], factors: np.ndarray, k: int) -> tuple[list[Take], np.ndarray]:
    """The k training takes nearest in standardised factors, and their distances."""
    f = np.array([t.factors for t in train_takes])
    scale = np.where(f.std(axis=0) > 1e-12, f.std(axis=0), 1.0)
    d = np.linalg.norm((f - factors) / scale, axis=1)
    order = np.argsort(d)[:k]
    return [train_takes[i] for i in order], d[order]


def baseline(model: Model, train_takes: list[Take], factors: np.ndarray, sequence: tuple[str, ...], lengths: list[int],
             k: int) -> Motion:
    """Nearest take (k = 1) or the inverse-distance blend of the k nearest, time-warped to ``lengths``."""
    takes, d = nearest_takes(train_takes, factors, k)
    w = 1.0 / (d + 1e-6)
    w /= w.sum()
    static = sum(wi * warped_take(model, t, sequence, lengths) for wi, t in zip(w, takes))
    return model.representation.decode(static, model.frame_time, "baseline")


# ---------------------------------------------------------------------------------------- evaluation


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
    catch, _ = catch_of(mr.factor_names, case.factors)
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
        out[name] = score(baseline(mr, train_takes, case.factors, case.sequence, case.lengths, min(kk, len(train_takes))),
                          case.reference, case.contact, catch, unit_cm)
    return out, gens["MRHMM"].motion


def take_case(take: Take) -> Case:
    c = contact_frame(take.segments)
    if c is None:
        raise MrhmmError(f"take {take.name!r} has no '{CONTACT_PRIMITIVE}' primitive: the contact frame is its first frame")
    return Case(take.name, take.motion.normalized(), take.factors, take.sequence, [s.length for s in take.segments], c)


def unseen_cases(corpus: Corpus, n_balls: int, seed: int) -> list[Case]:
    """Balls in no take (the simulated performer's ground truth): n_balls inside the training range, 3 outside."""
    from ..sim import Style, draw_ball, ground_truth

    rng = np.random.default_rng(seed)
    lo, hi = corpus.factors.min(axis=0), corpus.factors.max(axis=0)
    fps = 1 / corpus.frame_time
    inside: list[np.ndarray] = []
    while len(inside) < n_balls:
        p, v = draw_ball(rng, Style(), fps)
        f = np.concatenate([p, v])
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


def evaluate(corpus: Corpus, config: TrainConfig = TrainConfig(), n_balls: int = 20, seed: int = 0, k: int = 3,
             unit_cm: float | None = None) -> dict:
    """Leave-one-take-out on the corpus, and (for a simulated corpus) unseen balls; all methods, all metrics."""
    if not has_ball(corpus.factor_names):
        raise MrhmmError(f"{corpus.root}: evaluation needs the catch factors {', '.join(FACTOR_NAMES)}")
    if n_balls < 1 or k < 1:
        raise MrhmmError(f"--balls and k must be at least 1, got {n_balls} and {k}")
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
        mr, plain = train(corpus, config), train(corpus, plain_cfg)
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


# --------------------------------------------------------------------------------------------- report


def table(mean: dict) -> str:
    """A markdown table of the methods' mean metrics."""
    lines = ["| method | joint position RMSE (cm) | pose RMSE, root-relative (cm) | joint angle RMSE (°) | hands to ball at contact (cm) "
             "| jerk (m/s³) | contact-time error (frames) |", "|---|---|---|---|---|---|---|"]
    ref_jerk = mean["MRHMM"]["jerk_reference"]
    for m in METHODS:
        s = mean[m]
        ct = s.get("contact_time_mae_frames")
        lines.append(f"| {m} | {s['position_rmse']:.1f} | {s['pose_rmse']:.1f} | {s['angle_rmse']:.1f} | {s['contact_cm']:.1f} | {s['jerk']:.1f} | "
                     f"{'' if ct is None else f'{ct:.1f}'} |")
    lines.append(f"| *recorded / ground truth* | 0 | 0 | 0 | — | {ref_jerk:.1f} | 0 |")
    return "\n".join(lines)


def _jsonable(obj):
    if isinstance(obj, Scores):
        return asdict(obj)
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    return obj


def write_report(report: dict, corpus: Corpus, out_dir: str | Path, config: TrainConfig = TrainConfig()) -> Path:
    """report.md, metrics.json and the plots into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    plots = make_plots(report, corpus, out, config)
    n = report["takes"]
    md = [f"# mrhmm evaluation: {report['corpus']}", "",
          f"{n} takes, {report['frames']} frames. Methods: MRHMM (the paper's model with mrhmm's defaults), the plain HMM "
          "without regression, the nearest take time-warped primitive by primitive, and the inverse-distance blend of the "
          f"{report['k']} nearest takes. Durations are the reference's own (so frames align); the contact-time error is "
          "measured separately with the model's durations.", "",
          "## Leave one take out", "", "Each take is generated from a model trained on the others, with its own factors.", "",
          table(report["loto"]["mean"]), ""]
    if n < 8:
        md += [f"**Caveat:** with {n} takes each fold trains a {len(corpus.factor_names)}-factor regression on {n - 1} takes; "
               "the regression is held up by the ridge and extrapolates to the held-out take, so these numbers say little "
               "about unseen balls. Where takes stand at different places in the capture volume, the joint-position RMSE "
               "is mostly that offset; the root-relative pose RMSE shows the pose alone.", ""]
    if "unseen" in report:
        ins, outs = report["unseen"]["inside"], report["unseen"]["outside"]
        md += ["## Unseen balls", "",
               f"{len(ins['cases'])} balls inside the training range, drawn like the session's; the reference is the simulated "
               "performer's noise-free catch of the same ball. Models trained on all takes.", "", table(ins["mean"]), "",
               f"### Outside the training range ({len(outs['cases'])} balls: wider, lower, slower)", "", table(outs["mean"]), ""]
    md += ["## Plots", ""] + [f"![{p.stem}]({p.name})" for p in plots] + [""]
    write_text_atomic(out / "report.md", "\n".join(md))
    write_text_atomic(out / "metrics.json", json.dumps(_jsonable(report), indent=1))
    return out / "report.md"


def make_plots(report: dict, corpus: Corpus, out: Path, config: TrainConfig) -> list[Path]:
    """Error against each factor, per-joint error, hand paths against ball paths, a contact sheet."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    cases = report["unseen"]["inside"]["cases"] if "unseen" in report else report["loto"]["cases"]
    f = np.array([c["factors"] for c in cases])
    fig, axes = plt.subplots(2, 3, figsize=(11, 6))
    for k, ax in enumerate(axes.flat[: len(corpus.factor_names)]):
        for m, mk in (("MRHMM", "o"), ("MRHMM + contact IK", "s"), ("plain HMM", "x"), ("k-NN blend", "^")):
            ax.scatter(f[:, k], [c[m].contact_cm for c in cases], marker=mk, label=m, s=18)
        ax.set_xlabel(corpus.factor_names[k])
        ax.set_ylabel("hands to ball (cm)")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("contact distance against each factor")
    fig.tight_layout()
    paths.append(_save(fig, out / "error_by_factor.png"))
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(10, 3.5))
    ax.bar(report["joints"], report["per_joint_rmse_cm"])
    ax.set_ylabel("position RMSE (cm)")
    ax.set_title("MRHMM per-joint error, leave one take out")
    ax.tick_params(axis="x", rotation=60, labelsize=7)
    fig.tight_layout()
    paths.append(_save(fig, out / "per_joint_error.png"))
    plt.close(fig)

    model = train(corpus, config)
    picks = cases[:3]
    fig, axes = plt.subplots(1, len(picks), figsize=(4 * len(picks), 3.8), squeeze=False)
    for ax, c in zip(axes[0], picks):
        gen = generate_catch(model, dict(zip(model.factor_names, c["factors"])), allow_extrapolation=True)
        hands = hand_points(gen.motion).mean(axis=1)
        ax.plot(hands[:, 2], hands[:, 1], label="generated hands")
        if "unseen" in report:
            from ..sim import ground_truth

            truth = hand_points(ground_truth(np.array(c["factors"]), fps=1 / corpus.frame_time).motion).mean(axis=1)
            ax.plot(truth[:, 2], truth[:, 1], ":", label="performer's hands")
        if gen.ball is not None:
            ax.plot(gen.ball[: gen.contact_frame + 1, 2], gen.ball[: gen.contact_frame + 1, 1], "--", label="ball (in)")
        ax.plot(c["factors"][2], c["factors"][1], "k*", ms=10, label="catch point")
        ax.set_xlabel("Z (forward)")
        ax.set_ylabel("Y (up)")
        ax.set_title(c["case"], fontsize=9)
        ax.set_xlim(-40, 160)
        ax.set_ylim(40, 220)
        ax.set_aspect("equal")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    paths.append(_save(fig, out / "hand_paths.png"))
    plt.close(fig)

    if "unseen" in report:
        from ..sim import ground_truth
        from ..viz.scene import Scene
        from ..viz.video import render

        c = picks[0]
        gt = ground_truth(np.array(c["factors"]), fps=1 / corpus.frame_time)
        gen = generate_catch(model, dict(zip(model.factor_names, c["factors"])), sequence=tuple(s.name for s in gt.segments),
                         primitive_frames=[s.length for s in gt.segments], allow_extrapolation=True)
        labels = [s.name for s in gen.segments for _ in range(s.length)]
        paths.append(render(Scene(gen.motion, labels, gen.ball, None), out / "sheet_generated_vs_truth.png", compare=gt.motion,
                            size=(200, 280), sheet=8, view=(25.0, 8.0, None, 40.0)))
    return paths


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=90)
    return path

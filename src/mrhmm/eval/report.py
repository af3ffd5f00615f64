"""The evaluation report: markdown tables, metrics.json and the plots (eval.plots), written atomically."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from .._atomic import staged
from .._outputs import marked
from ..catch.reach import STARTS
from ..io.corpus import Corpus
from ..model.model import Model
from .experiment import REFERENCE, added_methods, method_names
from .metrics import Scores
from .plots import make_plots, plot_names


def table(mean: dict) -> str:
    """A markdown table of the methods' mean metrics, with the paired comparison against REFERENCE per case."""
    lines = [("| method | joint position RMSE (cm) | pose RMSE, root-relative (cm) | joint angle RMSE (°) "
              "| hands to ball at contact, mean / median (cm) | jerk (m/s³) | foot skating (cm/frame) "
              f"| contact-time error (frames) | {REFERENCE} lower joint RMSE / hands to ball (cases) |"),
             "|---|---|---|---|---|---|---|---|---|"]
    ref = mean[REFERENCE]
    pairs = mean.get("paired", {})
    for m in method_names():
        s = mean[m]
        ct = s.get("contact_time_mae_frames")
        vs = ""
        if m != REFERENCE and pairs:
            j, h = pairs["position_rmse"][m], pairs["contact_cm"][m]
            p = f" (p = {j['wilcoxon_p']:.1g})" if j["wilcoxon_p"] is not None else ""
            vs = f"{j['better']} / {h['better']} of {j['cases']}{p}"
        lines.append(f"| {m} | {s['position_rmse']:.2f} | {s['pose_rmse']:.2f} | {s['angle_rmse']:.1f} | "
                     f"{s['contact_cm']:.1f} / {s['contact_cm_median']:.1f} | {s['jerk']:.1f} | {s['foot_skating']:.3f} | "
                     f"{'' if ct is None else f'{ct:.1f}'} | {vs} |")
    lines.append(f"| *recorded / ground truth* | 0 | 0 | 0 | — | {ref['jerk_reference']:.1f} | {ref['foot_skating_reference']:.3f} "
                 "| 0 | |")
    return "\n".join(lines)


def _widths(mr: dict) -> str:
    """The radial widths as the report prints them: one, or one per factor (named)."""
    w = mr["rbf_width"]
    if not isinstance(w, list):
        return f", radial width {w:.3g}"
    return ", radial widths " + ", ".join(f"{n} {x:.3g}" for n, x in zip(mr.get("factor_names", [f"f{k}" for k in range(len(w))]), w))


def settings_text(settings: dict) -> str:
    """One line per method: the setting its leave-one-take-out chose, and the errors of those it tried."""
    mr = settings["MRHMM"]
    out = [f"* MRHMM: basis {mr['basis']}, states {' '.join(map(str, mr['states']))}, ridge {mr['ridge']:.3g}"
           + (f", nonlinear ridge {mr['ridge_nonlinear']:.3g}" if mr.get("ridge_nonlinear") is not None else "")
           + (_widths(mr) if mr.get("rbf_width") is not None else "")]
    for name, r in settings.items():
        if name != "MRHMM":
            # a setting whose fit failed on some fold scores inf: said so, not printed as a number
            tried = ", ".join(f"{k} {v:.2f}" if np.isfinite(v) else f"{k} (its fit failed on a fold)" for k, v in r["loto_cm"].items())
            out.append(f"* {name}: {r['setting']} (" + (f"leave-one-take-out joint RMSE, cm: {tried})" if tried else
                                                        "too few takes to choose: the first setting)"))
    return "\n".join(out)


def catch_table(cases: list[dict]) -> str:
    """The catch's own measures per method over ``cases``: hands to ball at contact (median, 95th percentile), the held
    ball's worst gap through keep (metrics.hold_gap) and foot skating (mean and worst case, cm/frame)."""
    lines = [("| method | hands to ball at contact, median / p95 (cm) | held ball gap, worst frame of keep, worst case (cm) "
              "| foot skating, mean / worst case (cm/frame) |"), "|---|---|---|---|"]
    for m in method_names():
        c = [r[m].contact_cm for r in cases]
        lines.append(f"| {m} | {np.median(c):.2f} / {np.percentile(c, 95):.2f} | {max(r[m].hold_gap_cm for r in cases):.2f} | "
                     f"{np.mean([r[m].foot_skating for r in cases]):.3f} / {max(r[m].foot_skating for r in cases):.3f} |")
    sk = [r["MRHMM"].foot_skating_reference for r in cases]
    lines.append(f"| *recorded / ground truth* | 0 | 0 | {np.mean(sk):.3f} / {max(sk):.3f} |")
    return "\n".join(lines)


#: a ball outside the training range is within the arms' reach where some pose brings the hands this near (the
#: target of issue #15 for such balls: the constrained MRHMM's hands within 2 cm of it there)
WITHIN_REACH_CM = 2.0


def reach_table(cases: list[dict]) -> str:
    """Per ball outside the range: the nearest reach of any pose (``reach_cm``, catch.reach), whether that puts it
    within the arms' reach (≤ WITHIN_REACH_CM), and the constrained and unconstrained MRHMM's hands to ball."""
    lines = ["| ball | nearest any pose reaches (cm) | within reach | MRHMM hands to ball (cm) | MRHMM unconstrained (cm) |",
             "|---|---|---|---|---|"]
    for r in cases:
        near = r.get("reach_cm") if r.get("reach_feasible") else None  # no start ended feasible: no verdict
        within = "—" if near is None else ("yes" if near <= WITHIN_REACH_CM else "no")
        lines.append(f"| {r['case']} | {'—' if near is None else f'{near:.2f}'} | {within} | {r['MRHMM'].contact_cm:.2f} | "
                     f"{r['MRHMM unconstrained'].contact_cm:.2f} |")
    return "\n".join(lines)


REACH_TEXT = ("The nearest any pose reaches: the least distance from the hands' midpoint to the catch point of a pose of "
              "the contact frame with the hands a ball's diameter apart that stands where the constrained MRHMM's feet "
              "stand, keeps the feet above the floor and every joint angle within the training range (catch.reach, SLSQP "
              f"from {STARTS} starts; a static bound for any motion under those rules, up to local minima). A ball is within the "
              f"arms' reach where that is at most {WITHIN_REACH_CM:g} cm (— : no verdict: no start ended feasible, or no contact "
              "frame to reach).")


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


def output_names(loto: bool, unseen: bool = True) -> list[str]:
    """The files an evaluation writes (``write_report``), known before it runs: the plots, metrics.json, report.md."""
    return plot_names(loto, unseen) + ["metrics.json", "report.md"]


def write_report(report: dict, corpus: Corpus, out_dir: str | Path, model: Model) -> Path:
    """report.md, metrics.json and the plots into ``out_dir``, all or nothing (a failed plot or a Ctrl-C replaces
    none of them: a folder's plots match its tables); ``model`` is the one trained on all takes (for the plots)."""
    out = Path(out_dir)
    names = output_names("loto" in report, "unseen" in report)
    plots = [out / n for n in plot_names("loto" in report, "unseen" in report)]
    n = report["takes"]
    md = [f"# mrhmm evaluation: {report['corpus']}", "",
          (f"{n} takes, {report['frames']} frames. Methods: MRHMM (trained with the settings given — basis, ridges "
           "and states per primitive as listed under the tables, chosen by leave-one-take-out where they are 'auto'; generated under the catch's contact, holding, planted-feet and floor "
           "constraints), MRHMM unconstrained (the paper's plain MLPG from the same model), the plain HMM without regression, the nearest take "
           f"time-warped primitive by primitive, the inverse-distance blend of the {report['k']} nearest takes, and the "
           "practitioners' methods over takes time-normalised at their label boundaries: RBF interpolation (scipy, "
           "degree-1 polynomial), contextual ProMP (movement_primitives weights conditioned on the factors by their joint "
           "Gaussian) and GP regression (scikit-learn). Each baseline's one setting (RBF kernel, ProMP weights per channel, "
           "GP kernel) is chosen by leave-one-take-out on the training takes only, never on the test cases. Every method "
           "is given the reference's primitive lengths (so frames align); the contact-time error is measured separately "
           "with the model's own durations. The last column: on how many cases the unconstrained MRHMM's joint RMSE / hands-to-ball "
           "distance is lower than that method's (Wilcoxon signed-rank p of the joint RMSE)."
           + (f" Added to the registry by the caller: {', '.join(own)}." if (own := added_methods(report["methods"])) else "")),
          ""]
    if "loto" in report:
        md += ["## Leave one take out", "", "Each take is generated from a model trained on the others, with its own factors.",
               "", table(report["loto"]["mean"]), "", catch_table(report["loto"]["cases"]), ""]
    if "unseen" in report:
        md += ["Settings chosen on all takes (for the unseen balls):", "", settings_text(report["unseen"]["settings"]), ""]
    if n < 8 and "loto" in report:
        md += [(f"**Caveat:** with {n} takes each fold trains a {len(corpus.factor_names)}-factor regression on {n - 1} takes; "
                "the regression is held up by the ridge and extrapolates to the held-out take, so these numbers say little "
                "about unseen balls. Where takes stand at different places in the capture volume, the joint-position RMSE "
                "is mostly that offset; the root-relative pose RMSE shows the pose alone."), ""]
    if "unseen" in report:
        ins, outs = report["unseen"]["inside"], report["unseen"]["outside"]
        md += ["## Unseen balls", "",
               (f"{len(ins['cases'])} balls inside the training range, drawn like the session's; the reference is the simulated "
                "performer's noise-free catch of the same ball. Models trained on all takes."), "", table(ins["mean"]), "",
               catch_table(ins["cases"]), "",
               f"### Outside the training range ({len(outs['cases'])} balls: wider, lower, slower)", "", table(outs["mean"]), "",
               catch_table(outs["cases"]), "", REACH_TEXT, "", reach_table(outs["cases"]), ""]
    md += ["## Plots", ""] + [f"![{p.stem}]({p.name})" for p in plots] + [""]
    with staged([out / name for name in names]) as tmps:
        tmp = dict(zip(names, tmps))
        make_plots(report, corpus, model, tmp)
        tmp["metrics.json"].write_text(json.dumps(_jsonable(report), indent=1), encoding="utf-8")
        with open(tmp["report.md"], "w", encoding="utf-8", newline="\n") as fh:
            fh.write("\n".join(md))
    for name in set(plot_names(True, True)) - set(names):  # an earlier run's plot this one does not make (a full run's
        stale = out / name  # per-joint errors beside an --unseen-only report): mrhmm's own, marked, so removed
        if stale.is_file() and not stale.is_symlink() and marked(stale):
            stale.unlink(missing_ok=True)
    return out / "report.md"

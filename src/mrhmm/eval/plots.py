"""The evaluation's plots: error against each factor, per-joint error, hand paths, a generated-vs-truth sheet."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._outputs import IMAGE_MARK
from ..catch.generate import generate_catch
from ..catch.hands import hand_points
from ..io.corpus import Corpus
from ..model.model import Model
from ..motion.motion import frame_rate
from ..units import labelled
from .experiment import added_methods


def plot_names(loto: bool, unseen: bool) -> list[str]:
    """The plots' file names of an evaluation with a leave-one-take-out part and/or unseen balls, in report order:
    known before any work, so that the outputs are checked first and written together (``report.write_report``)."""
    return ["error_by_factor.png"] + (["per_joint_error.png"] if loto else []) + ["hand_paths.png"] + \
        (["sheet_generated_vs_truth.png"] if unseen else [])


def _save(fig, path: Path) -> None:
    """A figure as a PNG carrying mrhmm's image mark (``_outputs.IMAGE_MARK``, as the Software text; matplotlib's own
    otherwise), so that the next evaluation replaces it as its own output, without a backup."""
    fig.savefig(path, dpi=90, metadata={"Software": IMAGE_MARK.decode()})


def make_plots(report: dict, corpus: Corpus, model: Model, paths: dict[str, Path]) -> None:
    """Error against each factor, per-joint error, hand paths against ball paths, a contact sheet, each written to
    ``paths[name]`` (names: ``plot_names``).

    ``model`` is trained on all takes: the hand paths and the sheet are its generations.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = report["unseen"]["inside"]["cases"] if "unseen" in report else report["loto"]["cases"]
    fps = frame_rate(corpus.frame_time)  # the takes' rate, as the evaluation's references were made at
    f = np.array([c["factors"] for c in cases])
    fig, axes = plt.subplots(2, 3, figsize=(11, 6))
    drawn = ["MRHMM", "MRHMM unconstrained", "plain HMM", "k-NN blend", *added_methods(report["methods"])]  # a caller's too
    for k, ax in enumerate(axes.flat[: len(corpus.factor_names)]):
        for m, mk in zip(drawn, "osx^DvP*<>"):
            ax.scatter(f[:, k], [c[m].contact_cm for c in cases], marker=mk, label=m, s=18)
        ax.set_xlabel(labelled(corpus.factor_names, corpus.factor_units)[k])
        ax.set_ylabel("hands to ball (cm)")
    axes.flat[0].legend(fontsize=7)
    fig.suptitle("contact distance against each factor")
    fig.tight_layout()
    _save(fig, paths["error_by_factor.png"])
    plt.close(fig)

    if "loto" in report:
        fig, ax = plt.subplots(figsize=(10, 3.5))
        ax.bar(report["joints"], report["per_joint_rmse_cm"])
        ax.set_ylabel("position RMSE (cm)")
        ax.set_title("MRHMM per-joint error, leave one take out")
        ax.tick_params(axis="x", rotation=60, labelsize=7)
        fig.tight_layout()
        _save(fig, paths["per_joint_error.png"])
        plt.close(fig)

    picks = cases[:3]
    fig, axes = plt.subplots(1, len(picks), figsize=(4 * len(picks), 3.8), squeeze=False)
    for ax, c in zip(axes[0], picks):
        gen = generate_catch(model, dict(zip(model.factor_names, c["factors"])), allow_extrapolation=True)
        hands = hand_points(gen.motion).mean(axis=1)
        ax.plot(hands[:, 2], hands[:, 1], label="generated hands")
        if "unseen" in report:
            from ..sim import ground_truth

            truth = hand_points(ground_truth(np.array(c["factors"]), fps=fps).motion).mean(axis=1)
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
    _save(fig, paths["hand_paths.png"])
    plt.close(fig)

    if "unseen" in report:
        from ..sim import ground_truth
        from ..viz.scene import Scene
        from ..viz.video import render

        c = picks[0]
        gt = ground_truth(np.array(c["factors"]), fps=fps)
        gen = generate_catch(model, dict(zip(model.factor_names, c["factors"])), sequence=tuple(s.name for s in gt.segments),
                         primitive_frames=[s.length for s in gt.segments], allow_extrapolation=True)
        labels = [s.name for s in gen.segments for _ in range(s.length)]
        render(Scene(gen.motion, labels, gen.ball, None), paths["sheet_generated_vs_truth.png"], compare=gt.motion,
               size=(200, 280), sheet=8, view=(25.0, 8.0, None, 40.0))

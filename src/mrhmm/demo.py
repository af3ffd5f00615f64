"""The reference job behind `make demo`: simulate the capture session, train, generate an unseen catch, report."""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from ._atomic import write_files
from .catch.factors import FACTOR_NAMES
from .catch.generate import generate_catch
from .catch.hands import contact_distances
from .eval.metrics import foot_skating
from .generation.generate import write_generation
from .io.bvh import format_bvh, read_bvh
from .io.corpus import Corpus
from .io.labels import format_lab
from .model.train import TrainConfig, train
from .motion.motion import frame_rate
from .sim import Style, corpus_factors, draw_ball, ground_truth, write_corpus
from .sim.session import ball_json
from .viz.scene import load_scene
from .viz.video import render

DEMO_SEED = 2026


def unseen_ball(corpus: Corpus, seed: int = DEMO_SEED) -> np.ndarray:
    """Factors of a ball in no training take but inside the training range of every factor."""
    rng = np.random.default_rng(seed)
    lo, hi = corpus.factors.min(axis=0), corpus.factors.max(axis=0)
    while True:
        p, v = draw_ball(rng, Style(), frame_rate(corpus.frame_time))  # the rate the takes were made at
        f = corpus_factors(p, v)  # cm, m/s
        if np.all((f > lo) & (f < hi)):
            return f


def run_demo(out: Path) -> dict:
    """Run the whole job into ``out``; prints what it did and where the results are."""
    t0 = time.perf_counter()
    corpus_dir = write_corpus(out / "corpus", n_takes=14, seed=0)
    corpus = Corpus.load(corpus_dir)
    print(f"1. simulated capture session: {len(corpus.takes)} takes, {corpus.n_frames} frames -> {corpus_dir}")
    model = train(corpus, progress=lambda it, ll: print(f"   EM iteration {it:2d}  log-likelihood {ll:.1f}"))
    model = replace(model, baseline=train(corpus, TrainConfig().plain(model.counts)))
    model.save(out / "model.npz")
    print(f"2. trained a {len(model.primitives)}-primitive MRHMM (and the plain HMM as its baseline) -> {out / 'model.npz'}")
    f = unseen_ball(corpus)
    gen = generate_catch(model, dict(zip(FACTOR_NAMES, f)))
    paths = write_generation(gen, out / "catch.bvh")
    gt = ground_truth(f, frames=gen.motion.n_frames)
    write_files({out / "ground_truth.bvh": format_bvh(gt.motion),  # a simulated take, with its ball: mrhmm's own output,
                 out / "ground_truth.lab": format_lab(list(gt.segments), gt.motion.frame_time),  # replaced by the
                 out / "ground_truth.ball.json": ball_json(gt)})  # next demo without a backup (it kept one each run)
    err, err_free = contact_distances(model, gen)
    free = gen.unconstrained if gen.unconstrained is not None else gen.motion
    err_free = err if err_free is None else err_free
    print(f"3. generated a catch for an unseen ball: position {np.round(f[:3], 1).tolist()} cm, "
          f"velocity {np.round(f[3:], 2).tolist()} m/s ({np.linalg.norm(f[3:]):.1f} m/s)")
    print(f"   hands-to-ball distance at the contact frame ({gen.contact_frame}): constrained (the default) {err:.2f} cm, "
          f"unconstrained MLPG (--no-constraints, the paper's) {err_free:.1f} cm, performer's ground truth {gt.contact_error:.2f} cm")
    print(f"   foot skating: constrained {foot_skating(gen.motion):.3f} cm/frame, unconstrained {foot_skating(free):.3f}, "
          f"performer {foot_skating(gt.motion):.3f}")
    outputs = list(paths) + [out / "ground_truth.bvh", out / "ground_truth.lab", out / "ground_truth.ball.json"]
    outputs += render_files(out / "catch.bvh", out / "catch.json", out, compare=out / "ground_truth.bvh")
    print("4. rendered the catch (ground truth as a green ghost)")
    print(f"done in {time.perf_counter() - t0:.1f} s. Results in {out}/:")
    for p in outputs:
        print(f"   {p}")
    return {"contact_error_cm": err, "unconstrained_contact_error_cm": err_free, "ground_truth_contact_error_cm": gt.contact_error, "factors": f.tolist()}


def render_files(bvh: Path, ball_json: Path | None, out_dir: Path, compare: Path | None = None, sheet: int = 8) -> list[Path]:
    """The demo's renders: an MP4 of the motion (with a ghost of ``compare``) and a contact sheet PNG."""
    scene = load_scene(bvh, ball_json)
    other = read_bvh(compare) if compare else None
    video = render(scene, out_dir / f"{bvh.stem}.mp4", compare=other, progress=True)
    png = render(scene, out_dir / f"{bvh.stem}_sheet.png", size=(240, 320), sheet=sheet, view=(25.0, 8.0, None, 40.0))
    return [video, png]

"""Catches out of the arms' reach: time and distances of the README's table ("Aimed at the nearest reach").

    python benchmarks/run.py reach [--save DIR | --compare DIR]

Trains the default and the paper's model on the built-in corpus (14 takes, seed 0), then generates each case once
with the default constraints and prints its time, the hands' midpoint to the ball at the contact frame (and the
unconstrained MLPG's), the largest distance left on any other constraint, and whether the aimed motion was kept.
``--save DIR`` writes every case's motion (``.npy``); ``--compare DIR`` says, case by case, whether this code's
motion equals the saved one bit for bit — a change to the solve held against the code before it (run one with
``--save`` from a checkout of the old code, the other with ``--compare`` from the new). About two minutes here.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from mrhmm import Corpus, TrainConfig, train
from mrhmm.catch.generate import generate_catch
from mrhmm.catch.hands import contact_distances
from mrhmm.sim import write_corpus


def lower_ball(model) -> dict:
    """The evaluation's "lower" ball (``eval.experiment``): the centre of the training factors' box, with ``catch_y``
    30 % of its range below the lowest."""
    lo, hi = model.train_factors.min(0), model.train_factors.max(0)
    ball = dict(zip(model.factor_names, (lo + hi) / 2))
    k = model.factor_names.index("catch_y")
    ball["catch_y"] = lo[k] - 0.3 * (hi[k] - lo[k])
    return ball


def cases(default, paper) -> list[tuple[str, object, dict, int | None]]:
    """(name, model, factors, frames): the README table's catches (the viewer's sliders reach 25 % of each factor's
    training range beyond it) and a ball 150 cm out to the side."""
    lo, hi = default.train_factors.min(0), default.train_factors.max(0)
    w = hi - lo
    slo, shi = lo - 0.25 * w, hi + 0.25 * w
    names = default.factor_names

    def at(**over) -> dict:
        f = dict(zip(names, default.train_factors.mean(0)))
        f.update(over)
        return f

    paper_lower = {"catch_x": 4.8, "catch_y": 42.2, "catch_z": 44.4, "vel_x": 0.1, "vel_y": -4.6, "vel_z": -7.5}  # the tests'
    return [("seed 0's lower ball, default length", default, lower_ball(default), None),
            ("the paper model's lower ball", paper, paper_lower, None),
            ("corner low-left-near", default, at(catch_x=slo[0], catch_y=slo[1], catch_z=slo[2]), None),
            ("corner low-right-far", default, at(catch_x=shi[0], catch_y=slo[1], catch_z=shi[2]), None),
            ("corner low-right-near, 100 frames", default, at(catch_x=shi[0], catch_y=slo[1], catch_z=slo[2]), 100),
            ("catch_y at its slider's lowest", default, at(catch_y=slo[1]), None),
            ("150 cm out to the side, 100 frames", default, at(catch_x=(lo[0] + hi[0]) / 2 + 150.0), 100)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="benchmarks/run.py reach", description=__doc__.split("\n\n")[0])
    ap.add_argument("--save", type=Path, metavar="DIR", help="write every case's motion here (.npy)")
    ap.add_argument("--compare", type=Path, metavar="DIR", help="compare every case's motion with the one saved here, bit for bit")
    args = ap.parse_args(argv)
    if args.compare and not (args.compare / "case0.npy").is_file():  # before two minutes of work, not after
        ap.error(f"--compare {args.compare}: no saved motions there (case0.npy, …); make them with --save")
    with tempfile.TemporaryDirectory() as tmp:
        corpus = Corpus.load(write_corpus(Path(tmp) / "corpus", n_takes=14, seed=0))
    default, paper = train(corpus), train(corpus, TrainConfig().paper())
    for model in (default, paper):  # numba's kernels loaded, not timed
        generate_catch(model, frames=100)
    if args.save:
        args.save.mkdir(parents=True, exist_ok=True)
    print(f"{'catch out of reach':<38} {'time':>7}  {'hands to ball':>13}  {'MLPG':>8}  {'other, most':>11}  aimed")
    same = []
    for k, (name, model, factors, frames) in enumerate(cases(default, paper)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the range, and the constraints that cannot be met
            t0 = time.perf_counter()
            gen = generate_catch(model, factors, frames, allow_extrapolation=True)
            took = time.perf_counter() - t0
        near, free = contact_distances(model, gen)
        others = [r for c, r in zip(gen.constraints, gen.remaining) if not c.name.startswith("contact")]
        rest = max(others) * model.unit_cm
        aimed = any("the motion aimed there is returned" in w for w in gen.warnings)
        print(f"{name:<38} {took:6.2f}s  {near:10.2f} cm  {free:5.2f} cm  {rest:8.3g} cm  {'yes' if aimed else 'no'}", flush=True)
        if args.save:
            np.save(args.save / f"case{k}.npy", gen.motion.values)
        if args.compare:
            same.append(np.array_equal(np.load(args.compare / f"case{k}.npy"), gen.motion.values))
    if args.compare:
        print(f"the same motion bit for bit as in {args.compare}: {sum(same)} of {len(same)}"
              + ("" if all(same) else f" (different: cases {[k for k, s in enumerate(same) if not s]})"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Speed benchmarks: mrhmm against the reference libraries, measured in the same run (`make bench`).

1. One EM iteration on the built-in 14-take corpus against hmmlearn's GaussianHMM (18 states,
   left-to-right, diagonal) on the same 180-dim frames; target ≥ 10× faster.
2. MLPG for 60 dimensions at T = 100 and T = 10,000 against nnmnkwii.paramgen.mlpg; target ≥ 10×.
3. `generate` of a 100-frame catch end to end (factors -> Motion), the paper's plain MLPG; target < 1 ms (the default, auto-selected
   model); and
   ``mrhmm.generate``'s default for a catch model, under contact, holding and planted-feet constraints (and
   under contact and holding only); target < 2 ms. And, with no target, the slow path a user meets at the edge of
   the viewer's sliders: a ball below the arms' reach (seconds: the search for the nearest motion, the reach oracle).
   `train` on the built-in corpus with the default search of basis and ridges (and with the states' search too);
   target < 10 s.
4. Rendering 100 frames at 640×480; target well under 10 s.
5. Why numba: the forward–backward kernel against a vectorised numpy version (defined here).
6. Scale (benchmarks/scale.py): synth, train time and peak memory from 10⁴ to 10⁶ frames, in-process and on Dask.
7. ``run.py reach`` only (benchmarks/reach.py): the README's catches out of the arms' reach, timed, and their motions
   saved or compared bit for bit with a saved set (a change to the solve against the code before it).

`python benchmarks/run.py [speed] [scale]` runs the sections named (default both).
"""

from __future__ import annotations

import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from mrhmm import Corpus, _reference
from mrhmm.generation.generate import generate
from mrhmm.generation.mlpg import mlpg
from mrhmm.model.hmm import chain_forward_backward
from mrhmm.model.train import TrainConfig, train
from mrhmm.motion.features import deltas
from mrhmm.sim import write_corpus


def best_time(fn, repeat: int = 5, number: int = 1) -> float:
    """Seconds per call: the best of ``repeat`` runs of ``number`` calls."""
    fn()
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        out.append((time.perf_counter() - t0) / number)
    return min(out)


def row(name: str, ours: float, ref: float | None, ref_name: str, target: str) -> None:
    ratio = f"{ref / ours:7.1f}×" if ref else "    —   "
    ref_txt = f"{ref * 1e3:9.3f} ms" if ref else "        —   "
    print(f"{name:<44} {ours * 1e3:9.3f} ms  {ref_name:<22} {ref_txt}  {ratio}  {target}")


def em_iteration(corpus: Corpus, mode: str) -> float:
    """Seconds per EM iteration: (time of 11 iterations − time of 1) / 10, all else equal."""
    cfg = {"mode": mode, "tol": -1e30, "basis": "linear", "n_states": 3, "ridge": 1e-3}  # the paper's model, 18 states
    t11 = best_time(lambda: train(corpus, TrainConfig(iterations=11, **cfg)), repeat=3)
    t1 = best_time(lambda: train(corpus, TrainConfig(iterations=1, **cfg)), repeat=3)
    return (t11 - t1) / 10


def hmmlearn_iteration(corpus: Corpus) -> float | None:
    try:
        from hmmlearn.hmm import GaussianHMM
    except ImportError:
        return None
    model = train(corpus, TrainConfig(iterations=0).paper())
    X = np.concatenate([deltas(model.representation.encode(t.motion)) for t in corpus.takes])
    lengths = [t.motion.n_frames for t in corpus.takes]
    K = 18
    trans = np.zeros((K, K))
    for k in range(K):
        trans[k, k] = 0.8 if k + 1 < K else 1.0
        if k + 1 < K:
            trans[k, k + 1] = 0.2
    start = np.zeros(K)
    start[0] = 1.0
    seq = np.linspace(0, K, len(X), endpoint=False).astype(int)
    means = np.array([X[seq == k].mean(axis=0) for k in range(K)])
    covars = np.array([X[seq == k].var(axis=0) + 1e-2 for k in range(K)])

    def fit(n_iter: int) -> None:
        h = GaussianHMM(n_components=K, covariance_type="diag", n_iter=n_iter, init_params="", params="stmc", tol=-np.inf)
        h.startprob_, h.transmat_, h.means_, h.covars_ = start, trans, means, covars
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            h.fit(X, lengths)

    # per iteration: (3 iterations − 1) / 2, so set-up and the final scoring cancel
    return (best_time(lambda: fit(3), repeat=5) - best_time(lambda: fit(1), repeat=5)) / 2


def main() -> int:
    if sys.argv[1:2] == ["reach"]:  # catches out of reach (benchmarks/reach.py), with its own options; not by default
        import reach

        return reach.main(sys.argv[2:])
    sections = sys.argv[1:] or ["speed", "scale"]
    if "speed" in sections:
        speed()
    if "scale" in sections:
        import scale

        scale.main()
    return 0


def speed() -> None:
    print(f"mrhmm benchmarks (python {sys.version.split()[0]}, numpy {np.__version__}); times are the best of several runs\n")
    print(f"{'what':<44} {'mrhmm':>12}  {'reference':<22} {'':>12}  {'ratio':>8}  target")
    with tempfile.TemporaryDirectory() as tmp:
        corpus = Corpus.load(write_corpus(Path(tmp) / "corpus", n_takes=14, seed=0))
    ref = hmmlearn_iteration(corpus)
    for mode in ("isolated", "embedded"):
        row(f"EM iteration, 14 takes, {corpus.n_frames} frames, {mode}", em_iteration(corpus, mode), ref,
            "hmmlearn GaussianHMM", "≥ 10×")
    try:
        from nnmnkwii.paramgen import mlpg as nn_mlpg
    except ImportError:
        nn_mlpg = None
    windows = [(0, 0, np.array([1.0])), (1, 1, np.array([-0.5, 0.0, 0.5])), (1, 1, np.array([1.0, -2.0, 1.0]))]
    rng = np.random.default_rng(0)
    for T in (100, 10_000):
        means, var = rng.normal(size=(T, 180)), rng.uniform(0.5, 2.0, (T, 180))
        ours = best_time(lambda means=means, var=var: mlpg(means, var), repeat=7, number=20 if T == 100 else 2)
        theirs = best_time(lambda means=means, var=var: nn_mlpg(means, var, windows), repeat=5, number=5 if T == 100 else 1) if nn_mlpg else None
        row(f"MLPG, 60 dims, T = {T}", ours, theirs, "nnmnkwii mlpg", "≥ 10×")
    row("train, 14 takes, the paper's configuration", best_time(lambda: train(corpus, TrainConfig().paper()), repeat=2), None, "", "")
    row("train, 14 takes, default (LOTO search of basis)", best_time(lambda: train(corpus), repeat=2), None, "", "< 10 s")
    search = TrainConfig(n_states=None)
    row("train, 14 takes, … and --states auto", best_time(lambda: train(corpus, search), repeat=2), None, "", "< 10 s")
    model = train(corpus)
    factors = dict(zip(model.factor_names, model.train_factors.mean(axis=0)))
    row(f"generate, 100-frame catch, {model.basis.kind} basis, {model.offsets[-1]} states", best_time(lambda: generate(model, factors, frames=100), repeat=7, number=50),
        None, "", "< 1 ms")
    import mrhmm
    from mrhmm.catch.constraints import contact_constraints
    from mrhmm.catch.factors import catch_in_motion_units
    from mrhmm.generation.generate import generate_detailed

    row("generate, 100 frames, constrained (default)", best_time(lambda: mrhmm.generate(model, factors, frames=100), repeat=7, number=5),
        None, "", "< 2 ms")
    # at the training mean the bounds (the training range of each joint) are not reached; at other balls they often
    # are, and their rounds cost most of the time: 20 balls drawn uniformly from the training factors' box
    rng = np.random.default_rng(1)
    lo, hi = model.train_factors.min(axis=0), model.train_factors.max(axis=0)
    balls = [dict(zip(model.factor_names, rng.uniform(lo, hi))) for _ in range(20)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # a ball out of the arms' reach would warn (and be timed with its search; none here is)
        per_ball = [best_time(lambda f=f: mrhmm.generate(model, f, frames=100), repeat=3) for f in balls]
    row("  … 20 random in-range balls: median", float(np.median(per_ball)), None, "", "< 2 ms")
    row("  … 20 random in-range balls: slowest", max(per_ball), None, "", "")
    unit = float(model.settings.get("unit_cm", 1.0))
    catch, _ = catch_in_motion_units(model.factor_names, model.train_factors.mean(axis=0), model.factor_units, unit)
    hands_only = lambda gen: contact_constraints(gen.motion, gen.segments, catch, unit)
    row("  … contact and holding only, no feet", best_time(lambda: generate_detailed(model, factors, frames=100, constraints=hands_only),
                                                       repeat=7, number=5), None, "", "< 2 ms")
    # the slow path, timed so that it is seen: a catch the arms cannot reach (the evaluation's "lower" ball, 30 % of the
    # training range below it: eval.experiment) — the solve, its search for the nearest motion (``_reach``), the floor's
    # rounds, the reach oracle and the solve aimed at its pose (README, "Aimed at the nearest reach"). One call, no
    # warm-up: it takes seconds, and numba's kernels come from its disk cache (the rows above have loaded most)
    from reach import lower_ball

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # it warns: the range, and the constraints it cannot meet
        t0 = time.perf_counter()
        mrhmm.generate(model, lower_ball(model), frames=100, allow_extrapolation=True)
        far = time.perf_counter() - t0
    row("  … a ball below the arms' reach, one run", far, None, "", "")
    from mrhmm.viz.raycast import render_frames

    motion = generate(model, factors, frames=100)
    row("render 100 frames at 640×480 (ray-caster)", best_time(lambda: render_frames(motion, size=(640, 480)), repeat=2),
        None, "", "well under 10 s")
    logb = rng.normal(-50, 10, (1500, 21))
    stay = np.full(21, 0.8)
    chain = (np.log(stay), np.log1p(-stay), np.r_[0.0, np.full(20, -np.inf)], np.r_[np.full(20, -np.inf), np.log(0.2)])
    row("forward-backward, 1500 frames × 21 states", best_time(lambda: chain_forward_backward(logb, *chain), repeat=7, number=10),
        best_time(lambda: _reference.forward_backward(logb, *chain), repeat=5), "mrhmm._reference (numpy)", "numba pays")


if __name__ == "__main__":
    sys.exit(main())

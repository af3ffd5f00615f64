"""Test helpers: the shared data (skipping where it is absent), random BVH skeletons with mixed channel orders, small corpora."""

from __future__ import annotations

import contextlib
import itertools
import signal
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from mrhmm.motion.skeleton import Skeleton

SHARED = Path(__file__).resolve().parents[2] / "shared"  # the project's shared/ folder, beside the repository
CMU = sorted((SHARED / "data" / "cmu").glob("*.bvh"))  # empty where shared/ is absent: those tests skip
NO_SHARED = f"needs the CMU files of {SHARED / 'data' / 'cmu'} (the shared/ folder beside the repository)"
needs_shared = pytest.mark.skipif(not CMU, reason=NO_SHARED)
#: for parametrize: every CMU file, or one skipped case that says why
CMU_CASES = CMU or [pytest.param(None, marks=pytest.mark.skip(reason=NO_SHARED), id="no-shared")]
#: the evaluation's "lower" ball of the built-in corpus (30 cm below any in training): out of reach on the paper's model
LOWER_BALL = {"catch_x": 4.8, "catch_y": 42.2, "catch_z": 44.4, "vel_x": 0.1, "vel_y": -4.6, "vel_z": -7.5}


@contextlib.contextmanager
def sigint_for_children() -> Iterator[None]:
    """Children started in this block take Ctrl-C as at a terminal. A shell starts background jobs (a CI runner under
    nohup, `make test &`) with SIGINT ignored, which a child inherits through exec and Python keeps, so the command
    would run to its end and exit 0; a handler set here instead is reset to the default by exec (in this process's
    main thread: no preexec_fn, which is unsafe beside threads)."""
    ignored = signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        if ignored:
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def cmu(prefix: str) -> Path:
    """The shared CMU file whose name starts with ``prefix``; skips the test where shared/ is absent."""
    path = next((p for p in CMU if p.name.startswith(prefix)), None)
    if path is None:
        pytest.skip(NO_SHARED)
    return path
ORDERS = ["".join(p) for p in itertools.permutations("XYZ")]


def random_bvh_text(rng: np.random.Generator, n_joints: int = 8, n_frames: int = 5, rotation_first_root: bool = False,
                    orders: list[str] | None = None, sep: str = " ") -> str:
    """A random tree of joints, each with its own rotation order (cycling through all six), and random motion."""
    orders = orders or ORDERS
    parents = [-1] + [int(rng.integers(0, j)) for j in range(1, n_joints)]
    children = {j: [k for k in range(n_joints) if parents[k] == j] for j in range(n_joints)}
    chans = []
    lines = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "  " * depth
        order = orders[j % len(orders)]
        rot = [f"{a}rotation" for a in order]
        if j == 0:
            pos = ["Xposition", "Yposition", "Zposition"]
            names = rot + pos if rotation_first_root else pos + rot
        else:
            names = rot
        chans.append(names)
        off = rng.normal(0, 5, 3) if j else np.zeros(3)
        lines.append(f"{pad}{'ROOT' if j == 0 else 'JOINT'} J{j}")
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {off[0]:.5f} {off[1]:.5f} {off[2]:.5f}")
        lines.append(f"{pad}  CHANNELS {len(names)} {' '.join(names)}")
        for k in children[j]:
            emit(k, depth + 1)
        if not children[j]:
            e = rng.normal(0, 3, 3)
            lines.append(f"{pad}  End Site\n{pad}  {{\n{pad}    OFFSET {e[0]:.5f} {e[1]:.5f} {e[2]:.5f}\n{pad}  }}")
        lines.append(f"{pad}}}")

    emit(0, 0)
    n_ch = sum(len(c) for c in chans)
    lines += ["MOTION", f"Frames: {n_frames}", "Frame Time: 0.0333333"]
    for _ in range(n_frames):
        lines.append(sep.join(f"{v:.6f}" for v in rng.uniform(-170, 170, n_ch)))
    return "\n".join(lines) + "\n"


def make_corpus(folder: Path, rng: np.random.Generator, n_takes: int = 3, n_frames: int = 12) -> Path:
    """A small valid corpus: takes sharing one skeleton, labels a|b|c, two factors."""
    folder.mkdir(parents=True, exist_ok=True)
    base = random_bvh_text(np.random.default_rng(7), n_joints=5, n_frames=n_frames)
    head, _, _ = base.partition("MOTION")
    n_ch = 6 + 3 * 4
    u = round(1e7 / 30)
    rows = ["take,bvh,labels,fx,fy"]
    for k in range(n_takes):
        frames = "\n".join(" ".join(f"{v:.4f}" for v in rng.uniform(-30, 30, n_ch)) for _ in range(n_frames))
        (folder / f"t{k}.bvh").write_text(f"{head}MOTION\nFrames: {n_frames}\nFrame Time: 0.0333333\n{frames}\n")
        (folder / f"t{k}.lab").write_text(f"0 {4 * u} a\n{4 * u} {8 * u} b\n{8 * u} {n_frames * u} c\n")
        rows.append(f"take{k},t{k}.bvh,t{k}.lab,{k * 1.5},{-k}")
    (folder / "takes.csv").write_text("\n".join(rows) + "\n")
    (folder / "corpus.toml").write_text('units = "cm"\nup_axis = "Y"\n')
    return folder


def three_missing() -> str | None:
    """Why the viewer's three.js cannot be served here (None if it can): the page's tests need it, the API's do not."""
    from mrhmm.errors import MrhmmError
    from mrhmm.viz.server.app import find_three

    try:
        find_three()
    except MrhmmError as exc:
        return str(exc)
    return None


needs_three = pytest.mark.skipif(three_missing() is not None, reason=f"{three_missing()}")


ROOT = Skeleton(("Root",), (-1,), np.zeros((1, 3)), (("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation"),),
                (0,), np.array([[0.0, 10.0, 0.0]]))


def known_model(rng, n_prims=2, S=3, D=6, m=2, k=None):
    """True regression matrices H (P·S, D, k) for the static features, well-separated state means (k = m + 1: linear)."""
    k = m + 1 if k is None else k
    H = np.zeros((n_prims * S, D, k))
    H[:, :, 0] = rng.uniform(-40, 40, (n_prims * S, D))
    H[:, :, 1:] = rng.uniform(-8, 8, (n_prims * S, D, k - 1))
    return H


def sample_corpus(folder, rng, H, n_takes=24, S=3, noise=0.3, durations=(5, 8), basis=None):
    """Takes of primitives a, b whose static vectors are H_s ξ + noise, state durations drawn from ``durations``;
    ξ = [1, z] of the standardised factors z, or ``basis.features(z)`` (a mrhmm.model.basis.Basis)."""
    from mrhmm import Corpus, Motion, Segment, write_bvh, write_lab
    from mrhmm.io.corpus import write_takes_csv

    folder.mkdir(parents=True, exist_ok=True)
    factors = rng.normal(0, 1, (n_takes, 2)) * [20.0, 5.0] + [100.0, -3.0]
    mean, scale = factors.mean(axis=0), factors.std(axis=0)
    rows = []
    for n, v in enumerate(factors):
        z = (v - mean) / scale
        xi = np.concatenate([[1.0], z]) if basis is None else basis.features(z)
        statics, segs = [], []
        for p, name in enumerate(("a", "b")):
            start = sum(len(s) for s in statics)
            for k in range(S):
                d = int(rng.integers(durations[0], durations[1]))
                statics.append(np.tile(H[p * S + k] @ xi, (d, 1)) + rng.normal(0, noise, (d, H.shape[1])))
            segs.append(Segment(start, sum(len(s) for s in statics), name))
        c = np.concatenate(statics)
        values = np.concatenate([c[:, 3:], c[:, :3]], axis=1)  # static layout is [angles | root position]
        write_bvh(Motion(ROOT, values, 1 / 30, "0.0333333"), folder / f"t{n}.bvh")
        write_lab(segs, 1 / 30, folder / f"t{n}.lab")
        rows.append((f"t{n}", f"t{n}.bvh", f"t{n}.lab", v.tolist()))
    write_takes_csv(folder / "takes.csv", rows, ["f1", "f2"])
    return Corpus.load(folder), mean, scale


def sample_segments(rng, H, var, stay, n_takes=120, xi=None):
    """Observations sampled from a known MR-HMM: per take ξ_n (given, or [1, z] with z ~ N(0, I)), primitives a and b
    as isolated segments; each a left-to-right path (stay with a_ii, else move on; leave the last state at the end)
    with o_t ~ N(H_s ξ_n, U_s). Returns the TrainingChains and ξ."""
    from mrhmm.model.train import TrainingChains

    S, m = 3, H.shape[2] - 1
    if xi is None:
        xi = np.concatenate([np.ones((n_takes, 1)), rng.normal(0, 1, (n_takes, m))], axis=1)
    frames, bounds, take, chain, states = [], [0], [], [0], []
    for n in range(len(xi)):
        for p in range(H.shape[0] // S):
            ids = [p * S + k for k in range(S)]
            path = []
            for s in ids:
                path.append(s)
                while rng.random() < stay[s]:
                    path.append(s)
            path = np.array(path)
            frames.append(np.einsum("tdk,k->td", H[path], xi[n]) + rng.normal(0, 1, (len(path), H.shape[1])) * np.sqrt(var[path]))
            bounds.append(bounds[-1] + len(path))
            take.append(n)
            states += ids
            chain.append(len(states))
    seg = TrainingChains(np.concatenate(frames), np.array(bounds), np.array(take), np.array(chain), np.array(states),
                         tuple(f"segment {g}" for g in range(len(take))))
    return seg, xi

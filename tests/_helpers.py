"""Test helpers: the shared data (skipping where it is absent), random BVH skeletons with mixed channel orders, small corpora."""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

SHARED = Path(__file__).resolve().parents[2] / "shared"  # the project's shared/ folder, beside the repository
CMU = sorted((SHARED / "data" / "cmu").glob("*.bvh"))  # empty where shared/ is absent: those tests skip
NO_SHARED = f"needs the CMU files of {SHARED / 'data' / 'cmu'} (the shared/ folder beside the repository)"
needs_shared = pytest.mark.skipif(not CMU, reason=NO_SHARED)
#: for parametrize: every CMU file, or one skipped case that says why
CMU_CASES = CMU or [pytest.param(None, marks=pytest.mark.skip(reason=NO_SHARED), id="no-shared")]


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

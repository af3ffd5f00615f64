"""The ``mrhmm`` command: a thin layer over the Python API. Errors print one line and exit with status 2."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from pathlib import Path

from .errors import MrhmmError

def _fmt_range(lo: float, hi: float) -> str:
    return f"{lo:.4g} .. {hi:.4g}"


def describe_bvh(path: Path) -> str:
    """A human summary of a BVH file: joints, channel orders, frames, rate, duration."""
    from .bvh import read_bvh

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = read_bvh(path)
    skel = m.skeleton
    orders: dict[str, list[str]] = {}
    for j in range(skel.n_joints):
        orders.setdefault(skel.rotation_order(j) or "-", []).append(skel.names[j])
    root_pos = "".join(c[0] for c in skel.channels[0] if c.endswith("position"))
    moving = m.moving_joints()
    lines = [
        f"BVH file     {path}",
        f"joints       {skel.n_joints} ({len(skel.end_parents)} End Sites), {skel.n_channels} channels per frame",
        f"root         {skel.names[0]}, channels {' '.join(skel.channels[0])}" + (f" (positions {root_pos})" if root_pos else " (no position channels)"),
        "rotation orders " + "; ".join(f"{o}: {len(n)} joint(s)" for o, n in orders.items()),
        f"frames       {m.n_frames} at {m.fps:.4g} fps (Frame Time {m.frame_time_text}), {m.duration:.3f} s",
        f"moving       {len(moving)} joints ({3 * len(moving) + 3} static values): {' '.join(moving)}",
        "joint list   " + " ".join(skel.names),
    ]
    lines += [f"warning      {w.message}" for w in caught]
    return "\n".join(lines)


def describe_corpus(path: Path) -> str:
    """A human summary of a corpus folder: takes, frames, primitives, factor ranges."""
    from .corpus import Corpus

    c = Corpus.load(path)
    counts = c.primitive_counts()
    lines = [
        f"corpus       {path}",
        f"takes        {len(c.takes)}, {c.n_frames} frames at {1 / c.frame_time:.4g} fps ({c.n_frames * c.frame_time:.1f} s)",
        f"skeleton     {c.skeleton.n_joints} joints from {c.takes[0].bvh_path.name}",
        "primitives   " + (", ".join(f"{p} ×{counts[p]}" for p in c.primitives) or "(no labels)"),
    ]
    if any(t.segments for t in c.takes):
        lines.append("sequence     " + " ".join(c.most_common_sequence()) + " (most common)")
    f = c.factors
    for k, name in enumerate(c.factor_names):
        lines.append(f"factor       {name:<10} {_fmt_range(f[:, k].min(), f[:, k].max())}  (mean {f[:, k].mean():.4g})")
    unlabelled = [t.name for t in c.takes if not t.segments]
    if unlabelled:
        lines.append(f"unlabelled   {', '.join(unlabelled)}")
    for key, val in c.meta.items():
        if not isinstance(val, dict):
            lines.append(f"meta         {key} = {val}")
    return "\n".join(lines)


def _info(args: argparse.Namespace) -> int:
    path = Path(args.path)
    if path.is_dir():
        print(describe_corpus(path))
    elif path.is_file():
        print(describe_bvh(path))
    else:
        raise MrhmmError(f"{path}: no such file or folder")
    return 0


def _synth(args: argparse.Namespace) -> int:
    from .synth import write_corpus

    out = write_corpus(args.out_dir, args.takes, args.seed, args.fps)
    print(describe_corpus(out))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mrhmm", description="Motion synthesis with multiple-regression HMMs.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("info", help="describe a BVH file, a corpus folder or a model file")
    p.add_argument("path", help="a .bvh file, a corpus folder or a model .npz")
    p.set_defaults(func=_info)

    p = sub.add_parser("synth", help="write a simulated catch-and-throw corpus (the built-in default corpus)")
    p.add_argument("out_dir", help="corpus folder to write (created; an existing corpus there is replaced take by take)")
    p.add_argument("--takes", type=int, default=14, help="number of takes (default 14, as in the paper)")
    p.add_argument("--seed", type=int, default=0, help="random seed; the same seed writes the same corpus")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (default 30)")
    p.set_defaults(func=_synth)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MrhmmError as exc:
        print(f"mrhmm: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"mrhmm: error: {exc.filename or ''}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("mrhmm: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

"""What is drawn: a motion with its labels and the ball, loaded from a BVH and the files beside it."""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from .._outputs import is_file
from ..errors import MrhmmError
from ..io.bvh import read_bvh
from ..io.labels import frame_labels, read_lab
from ..motion.motion import Motion


@dataclass(frozen=True, eq=False)
class Scene:
    """A motion with what is drawn beside it: its labels, the ball (F, 3) and its radius."""

    motion: Motion
    labels: list[str | None] | None
    ball: np.ndarray | None
    ball_radius: float | None


def load_scene(bvh: str | Path, ball_json: str | Path | None = None) -> Scene:
    """A BVH with its .lab beside it (if any) and the ball: from a generation or corpus JSON (given, or beside
    it), else from the take's factors when the BVH is in a corpus folder.

    Only the BVH and a ``ball_json`` asked for must be read: what is found beside the BVH (its labels, a JSON, the
    corpus of its folder) annotates the picture, so where it cannot be read it is warned about, naming the file, and
    the motion is drawn without it (a broken takes.csv, or another take's bad labels, stopped the render)."""
    bvh = Path(bvh)
    motion = read_bvh(bvh)
    lab = bvh.with_suffix(".lab")
    labels = _beside(lambda: frame_labels(read_lab(lab, motion.frame_time, motion.n_frames), motion.n_frames),
                     "its phase labels") if lab.is_file() else None
    if ball_json:
        ball, radius = _ball_file(Path(ball_json), bvh, motion, asked=True)
        return Scene(motion, labels, ball, radius)
    for js in (bvh.with_suffix(".json"), bvh.with_suffix(".ball.json")):
        if is_file(js):
            ball, radius = _beside(lambda js=js: _ball_file(js, bvh, motion, asked=False), "the ball") or (None, None)
            if ball is not None:
                return Scene(motion, labels, ball, radius)
            break
    return Scene(motion, labels, _beside(lambda: corpus_ball(bvh, motion), "the ball"), None)


def _beside(read, what: str):
    """``read()``, or None with a warning naming the file where it fails (MrhmmError: its message names it)."""
    try:
        return read()
    except MrhmmError as exc:
        warnings.warn(f"{exc}; drawn without {what}", stacklevel=3)
        return None


def _ball_file(js: Path, bvh: Path, motion: Motion, asked: bool) -> tuple[np.ndarray | None, float | None]:
    """The ball (F, 3) and its radius from a generation's OUT.json ("ball") or a take's ball JSON ("positions");
    (None, None) for a JSON that holds no ball, unless it was ``asked`` for (then MrhmmError, as for any fault)."""
    if not js.is_file():
        raise MrhmmError(f"{js}: no such file")
    try:
        info = json.loads(js.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as exc:
        raise MrhmmError(f"{js}: not valid JSON: {str(exc)[:100] or 'nested too deeply'}") from None
    holder = info.get("ball", info) if isinstance(info, dict) else None
    positions = holder.get("positions") if isinstance(holder, dict) else None
    if positions is None:
        # the file asked for holds no ball, or one beside holds a "ball" or "positions" that is none: said (a JSON of
        # another kind beside, a non-catch model's OUT.json, is passed over in silence)
        if asked or (isinstance(info, dict) and ("ball" in info or "positions" in info)):
            raise MrhmmError(f"{js}: no ball in it (expected a generation's OUT.json with a \"ball\" holding \"positions\", "
                             f"or a take's \"positions\")")
        return None, None
    ball = _positions(positions, js)
    if len(ball) != motion.n_frames:
        raise MrhmmError(f"{js}: the ball has {len(ball)} positions but {bvh} has {motion.n_frames} frames")
    radius = holder.get("radius")
    if radius is not None and (isinstance(radius, bool) or not isinstance(radius, (int, float))
                               or not (finite_number(radius) and radius > 0)):
        raise MrhmmError(f"{js}: the ball radius must be a positive number, got {radius!r}")
    return ball, radius


def finite_number(v: float) -> bool:
    """Whether a JSON number is a finite float (an integer of 400 digits is none: it overflows a float)."""
    try:
        return math.isfinite(v)
    except OverflowError:
        return False


def _positions(positions: object, js: Path) -> np.ndarray:
    """(F, 3) ball centres from a JSON list of [x, y, z] or null (hidden); MrhmmError naming the file otherwise."""
    if not isinstance(positions, list):
        raise MrhmmError(f"{js}: the ball's positions must be a list of [x, y, z] (or null), got {type(positions).__name__}")
    rows = []
    for k, p in enumerate(positions):
        if p is None:
            rows.append([np.nan] * 3)
        elif (isinstance(p, list) and len(p) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in p)
              and all(finite_number(v) for v in p)):
            rows.append([float(v) for v in p])
        else:
            raise MrhmmError(f"{js}: ball position {k} must be [x, y, z] (finite numbers) or null, got {str(p)[:40]}")
    return np.array(rows, dtype=float).reshape(-1, 3)


def length_unit_of(bvh: str | Path) -> float | None:
    """The length unit (cm) a BVH's numbers are in, where mrhmm can know it: its generation's OUT.json beside it
    (``length_unit_cm``), else the ``unit_cm`` of the corpus in its folder (corpus.toml; 1 where it says none); None
    otherwise (a file of yours: BVH carries no unit)."""
    from ..io.corpus import _read_meta

    bvh = Path(bvh)
    js = bvh.with_suffix(".json")
    try:
        info = json.loads(js.read_text(encoding="utf-8")) if js.is_file() else None
    except (OSError, ValueError, RecursionError):
        info = None
    if isinstance(info, dict) and isinstance(info.get("length_unit_cm"), (int, float)) and finite_number(info["length_unit_cm"]) \
            and info["length_unit_cm"] > 0:
        return float(info["length_unit_cm"])
    toml = bvh.parent / "corpus.toml"
    if (bvh.parent / "takes.csv").is_file() and toml.is_file():
        try:  # the corpus's own reading of it (its unit_cm checked there)
            return float(_read_meta(toml).get("unit_cm", 1.0))
        except (OSError, MrhmmError):
            return None
    return None


def scaled(motion: Motion, factor: float) -> Motion:
    """``motion`` with every length times ``factor`` (offsets, End Sites, the root's positions): another length unit."""
    m = motion.normalized()
    values = m.values.copy()
    values[:, :3] *= factor  # the root's positions, first in mrhmm's layout
    sk = replace(m.skeleton, offsets=m.skeleton.offsets * factor, end_offsets=m.skeleton.end_offsets * factor)
    return replace(m, skeleton=sk, values=values)


def corpus_ball(bvh: Path, motion: Motion) -> np.ndarray | None:
    """The ball of a corpus take, from its factors in the takes.csv beside it (None if there is none)."""
    from ..catch.ball import ball_path
    from ..catch.factors import catch_in_motion_units, has_ball
    from ..io.corpus import Corpus

    if not (bvh.parent / "takes.csv").is_file():
        return None
    corpus = Corpus.load(bvh.parent)
    take = next((t for t in corpus.takes if t.bvh_path.resolve() == bvh.resolve()), None)
    if take is None or not has_ball(corpus.factor_names) or not take.segments:
        return None
    unit_cm = float(corpus.meta.get("unit_cm", 1.0))
    catch, velocity = catch_in_motion_units(corpus.factor_names, take.factors, corpus.factor_units, unit_cm)
    return ball_path(motion, take.segments, catch, velocity, unit_cm)[0]

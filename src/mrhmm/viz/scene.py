"""What is drawn: a motion with its labels and the ball, loaded from a BVH and the files beside it."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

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
    it), else from the take's factors when the BVH is in a corpus folder."""
    bvh = Path(bvh)
    motion = read_bvh(bvh)
    lab = bvh.with_suffix(".lab")
    labels = frame_labels(read_lab(lab, motion.frame_time, motion.n_frames), motion.n_frames) if lab.is_file() else None
    ball = radius = None
    candidates = [Path(ball_json)] if ball_json else [bvh.with_suffix(".json"), bvh.with_suffix(".ball.json")]
    for js in candidates:
        if js.is_file():
            try:
                info = json.loads(js.read_text())
            except json.JSONDecodeError as exc:
                raise MrhmmError(f"{js}: not valid JSON: {exc}") from None
            positions = info.get("ball", info).get("positions") if isinstance(info, dict) else None
            if positions is not None:
                ball = np.array([[np.nan] * 3 if p is None else p for p in positions], dtype=float)
                if len(ball) != motion.n_frames:
                    raise MrhmmError(f"{js}: the ball has {len(ball)} positions but {bvh} has {motion.n_frames} frames")
                radius = info.get("ball", info).get("radius")
            break
        elif ball_json:
            raise MrhmmError(f"{js}: no such file")
    if ball is None:
        ball = corpus_ball(bvh, motion)
    return Scene(motion, labels, ball, radius)


def corpus_ball(bvh: Path, motion: Motion) -> np.ndarray | None:
    """The ball of a corpus take, from its factors in the takes.csv beside it (None if there is none)."""
    from ..catch.ball import ball_path
    from ..catch.factors import catch_of, has_ball
    from ..io.corpus import Corpus

    if not (bvh.parent / "takes.csv").is_file():
        return None
    corpus = Corpus.load(bvh.parent)
    take = next((t for t in corpus.takes if t.bvh_path.resolve() == bvh.resolve()), None)
    if take is None or not has_ball(corpus.factor_names) or not take.segments:
        return None
    catch, velocity = catch_of(corpus.factor_names, take.factors)
    return ball_path(motion, take.segments, catch, velocity, float(corpus.meta.get("unit_cm", 1.0)))[0]

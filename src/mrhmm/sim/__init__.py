"""The simulated capture session: a catch-and-throw performer, its ground truth, and the built-in corpus."""

from ..catch.ball import ballistic
from .body import HAND_POINTS, performer_skeleton
from .performer import BALL_RADIUS, GRAVITY, PRIMITIVES, SEQUENCE, Performance, Style, perform, phase_frames
from .session import FACTOR_NAMES, REGION, corpus_factors, draw_ball, ground_truth, simulate_takes, write_corpus

__all__ = [
    "BALL_RADIUS", "FACTOR_NAMES", "GRAVITY", "HAND_POINTS", "PRIMITIVES", "REGION", "SEQUENCE", "Performance", "Style",
    "ballistic", "corpus_factors", "draw_ball", "ground_truth", "perform", "performer_skeleton", "phase_frames", "simulate_takes",
    "write_corpus",
]

"""Example-based baselines: the nearest training take and the k-NN blend, each time-warped primitive by primitive.

Each takes the training takes' static features (the model's representation), warps every primitive of a
take linearly to the target's primitive lengths, and (for the blend) averages the k nearest takes with
inverse-distance weights in standardised factor space.
"""

from __future__ import annotations

import numpy as np

from ..errors import MrhmmError
from ..io.corpus import Take
from ..model.model import Model
from ..motion.motion import Motion


def resample(x: np.ndarray, n: int) -> np.ndarray:
    """Linear time-normalisation of (L, D) to (n, D)."""
    if len(x) == 1:
        return np.repeat(x, n, axis=0)
    src = np.linspace(0.0, 1.0, len(x))
    dst = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(dst, src, x[:, d]) for d in range(x.shape[1])], axis=1)


def warped_take(model: Model, take: Take, sequence: tuple[str, ...], lengths: list[int]) -> np.ndarray:
    """A training take's static features (T, D), primitive by primitive warped to ``lengths``."""
    static = model.representation.encode(take.motion)
    pieces, used = [], {}
    for name, n in zip(sequence, lengths):
        k = used.get(name, 0)
        segs = [s for s in take.segments if s.name == name]
        if not segs:
            raise MrhmmError(f"take {take.name!r} has no {name!r} primitive to warp")
        s = segs[min(k, len(segs) - 1)]
        used[name] = k + 1
        pieces.append(resample(static[s.start : s.end], n))
    return np.concatenate(pieces)


def nearest_takes(train_takes: list[Take], factors: np.ndarray, k: int) -> tuple[list[Take], np.ndarray]:
    """The k training takes nearest in standardised factors, and their distances."""
    f = np.array([t.factors for t in train_takes])
    scale = np.where(f.std(axis=0) > 1e-12, f.std(axis=0), 1.0)
    d = np.linalg.norm((f - factors) / scale, axis=1)
    order = np.argsort(d)[:k]
    return [train_takes[i] for i in order], d[order]


def knn_blend(model: Model, train_takes: list[Take], factors: np.ndarray, sequence: tuple[str, ...], lengths: list[int],
              k: int) -> Motion:
    """Nearest take (k = 1) or the inverse-distance blend of the k nearest, time-warped to ``lengths``."""
    takes, d = nearest_takes(train_takes, factors, k)
    w = 1.0 / (d + 1e-6)
    w /= w.sum()
    static = sum(wi * warped_take(model, t, sequence, lengths) for wi, t in zip(w, takes))
    return model.representation.decode(static, model.frame_time, "baseline")

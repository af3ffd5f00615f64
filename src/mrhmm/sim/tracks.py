"""Keyframe tracks: piecewise quintic Hermite curves through knots (C² continuous, no jumps)."""

from __future__ import annotations

import numpy as np


def quintic_hermite(times: np.ndarray, values: np.ndarray, velocities: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Evaluate the curve through knots (times (K,), values (K, n), velocities (K, n)) at t (F,), zero acceleration at knots.

    Each segment is the quintic with the knots' positions, velocities and zero accelerations at both
    ends, so position, velocity and acceleration are continuous; outside the knots the curve is held.
    """
    t = np.clip(t, times[0], times[-1])
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    h = times[k + 1] - times[k]
    s = ((t - times[k]) / h)[:, None]
    h = h[:, None]
    h00 = 1 - 10 * s**3 + 15 * s**4 - 6 * s**5
    h10 = s - 6 * s**3 + 8 * s**4 - 3 * s**5
    h01 = 10 * s**3 - 15 * s**4 + 6 * s**5
    h11 = -4 * s**3 + 7 * s**4 - 3 * s**5
    return h00 * values[k] + h10 * h * velocities[k] + h01 * values[k + 1] + h11 * h * velocities[k + 1]


def catmull_rom_velocities(times: np.ndarray, values: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Knot velocities from the neighbouring knots (zero at the ends), times ``scale`` (less overshoot below 1)."""
    v = np.zeros_like(values, dtype=float)
    v[1:-1] = (values[2:] - values[:-2]) / (times[2:] - times[:-2])[:, None]
    return scale * v


class Track:
    """A vector-valued curve through knots; velocities default to Catmull–Rom, and can be pinned per knot."""

    def __init__(self, times: list[float], values: list, pinned: dict[int, np.ndarray] | None = None,
                 scale: float = 0.8) -> None:
        self.times = np.asarray(times, dtype=float)
        if np.any(np.diff(self.times) <= 0):
            raise ValueError(f"knot times must increase: {self.times}")
        self.values = np.atleast_2d(np.asarray(values, dtype=float))
        if self.values.shape[0] != len(self.times):
            self.values = self.values.T
        self.velocities = catmull_rom_velocities(self.times, self.values, scale)
        for k, v in (pinned or {}).items():
            self.velocities[k] = v

    def __call__(self, t: np.ndarray) -> np.ndarray:
        return quintic_hermite(self.times, self.values, self.velocities, np.atleast_1d(np.asarray(t, dtype=float)))

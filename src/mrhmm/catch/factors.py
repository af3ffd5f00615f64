"""The catch task's factors and its contact rule: the one place that says what a catch factor is.

A catch model's factors are the ball's position and velocity at the moment it is caught
(``FACTOR_NAMES``). The moment of contact is the first frame of the ``keep`` primitive.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..io.labels import Segment
from ..units import cm_per

FACTOR_NAMES = ("catch_x", "catch_y", "catch_z", "vel_x", "vel_y", "vel_z")
#: The catch factors' units: the simulated corpus's, and what `corpus factors --from-hands` writes (#16).
FACTOR_UNITS = ("cm", "cm", "cm", "m/s", "m/s", "m/s")
#: What a model or corpus without declared units meant by them (mrhmm before #16): cm and cm/s.
LEGACY_UNITS = ("cm", "cm", "cm", "cm/s", "cm/s", "cm/s")
CONTACT_PRIMITIVE = "keep"  # the ball is in the hands from the first frame of this primitive


def has_ball(factor_names: Sequence[str]) -> bool:
    """Whether the factors include every catch factor (FACTOR_NAMES)."""
    return all(n in factor_names for n in FACTOR_NAMES)


def catch_of(names: Sequence[str], factors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The catch position (3,) and velocity (3,) out of a factor vector (m,) named by ``names``."""
    idx = [list(names).index(n) for n in FACTOR_NAMES]
    f = np.asarray(factors, dtype=float)[idx]
    return f[:3], f[3:]


def catch_in_motion_units(names: Sequence[str], factors: np.ndarray, units: Sequence[str], unit_cm: float = 1.0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """The catch position (3,) and velocity (3,) in the motion's units (per second), from factors in their declared units.

    A factor in a length (speed) unit is converted by cm_per(unit) / unit_cm, with unit_cm the centimetres in one
    motion unit; a factor without a declared unit is taken to be in motion units already.
    """
    idx = [list(names).index(n) for n in FACTOR_NAMES]
    f = np.asarray(factors, dtype=float)[idx]
    scale = np.array([1.0 if cm_per(units[i]) is None else cm_per(units[i]) / unit_cm for i in idx])
    f = f * scale
    return f[:3], f[3:]


def contact_segment(segments: Sequence[Segment]) -> Segment | None:
    """The first ``keep`` segment (the contact frame is its start), or None if there is none."""
    return next((s for s in segments if s.name == CONTACT_PRIMITIVE), None)


def contact_frame(segments: Sequence[Segment]) -> int | None:
    """The contact frame: the first frame of the first ``keep`` segment; None if there is none."""
    keep = contact_segment(segments)
    return None if keep is None else keep.start

"""Catch generation: the generic generation plus the ball's path and, on request, contact correction."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

from ..errors import MrhmmError
from ..generation.generate import MAX_FRAMES, Generation, check_finite, generate_detailed
from ..model.model import Model
from .ball import ball_path, path_json
from .contact import correct_contact
from .factors import FACTOR_NAMES, catch_in_motion_units, has_ball


@dataclass(frozen=True, eq=False)
class CatchGeneration(Generation):
    """A generation with the ball: its centre per frame (F, 3), NaN where hidden, and the contact frame."""

    ball: np.ndarray | None = None
    contact_frame: int | None = None

    def info(self) -> dict:
        """Generation.info() with the ball's contact frame and positions."""
        info = super().info()
        if self.ball is not None:
            info["ball"] = {"contact_frame": self.contact_frame, "positions": path_json(self.ball, 3)}
        return info


def generate_catch(model: Model, factors: Mapping[str, float] | None = None, frames: int | None = None,
                   sequence: str | tuple[str, ...] | None = None, allow_extrapolation: bool = False,
                   primitive_frames: list[int] | None = None, contact_ik: bool = False,
                   max_frames: int = MAX_FRAMES) -> CatchGeneration:
    """``generate_detailed`` and, for a model whose factors are the catch factors, the ball's path.

    ``contact_ik`` moves the arms so that the hands meet the ball at contact (catch.contact; beyond the paper).
    A model without catch factors gives a CatchGeneration without a ball.
    """
    gen = generate_detailed(model, factors, frames, sequence, allow_extrapolation, primitive_frames, max_frames)
    out = CatchGeneration(**{f: getattr(gen, f) for f in Generation.__dataclass_fields__})
    if not has_ball(model.factor_names):
        if contact_ik:
            raise MrhmmError(f"contact_ik needs the catch factors {', '.join(FACTOR_NAMES)}")
        return out
    unit_cm = float(model.settings.get("unit_cm", 1.0))
    catch, velocity = catch_in_motion_units(model.factor_names, np.array(list(gen.factors.values())), model.factor_units, unit_cm)
    motion = correct_contact(gen.motion, gen.segments, catch) if contact_ik else gen.motion
    ball, contact = ball_path(motion, gen.segments, catch, velocity, unit_cm)
    if not np.all(np.isfinite(ball) | np.isnan(ball)):  # NaN marks a hidden ball; ±inf is an overflow
        raise MrhmmError("the ball's path at these factors is not finite: too far outside the training range to generate")
    return replace(out, motion=check_finite(motion), ball=ball, contact_frame=contact)

"""The catch-and-throw task: factor names, the contact-frame rule, the hand points, the ball's path, the constraints.

The only layer that knows about balls; the generic stages (io, motion, model, generation) never import it.

* ``factors``  — FACTOR_NAMES (catch position and velocity) and the contact rule (first frame of ``keep``)
* ``hands``    — the hand points, the miss distance, catch factors read off a recorded take's hands
* ``ball``     — the ball's path: ballistic in, held through ``keep``/``throw``, ballistic out
* ``constraints`` — the catch's kinematic constraints: contact, holding, planted feet, the floor
* ``generate`` — ``generate_catch``: generic generation under those constraints, plus the ball
* ``reach``    — ``nearest_reach``: how near any pose of the contact frame can bring the hands to the ball, standing
  where the feet stand (is a ball the constrained catch misses within the arms' reach?)
"""

from .factors import CONTACT_PRIMITIVE, FACTOR_NAMES, catch_of, contact_frame, has_ball
from .generate import CatchGeneration, generate_catch
from .reach import Reach, nearest_reach

__all__ = ["CONTACT_PRIMITIVE", "FACTOR_NAMES", "CatchGeneration", "Reach", "catch_of", "contact_frame", "generate_catch", "has_ball",
           "nearest_reach"]

"""mrhmm: motion synthesis with multiple-regression hidden Markov models.

The pipeline: BVH / labels / corpus in -> features -> train (EM) -> generate (durations, MLPG) -> BVH,
video, evaluation. Everything a user needs is importable from here.
"""

from .catch.generate import generate, generate_catch
from .errors import BvhError, CorpusError, FactorError, LabelError, ModelError, MrhmmError
from .generation.constrained import PointConstraint, midpoint, offset, pin, solve_constrained
from .generation.generate import Generation, generate_detailed, write_generation
from .generation.mlpg import mlpg
from .io.bvh import format_bvh, parse_bvh, read_bvh, write_bvh
from .io.corpus import Corpus, Take
from .io.labels import Segment, format_lab, read_lab, write_lab
from .model.model import Model
from .model.train import TrainConfig, train
from .motion.features import Representation, deltas, fit_representation, unwrap_degrees, wrap_degrees
from .motion.motion import Motion
from .motion.skeleton import Skeleton, euler_to_matrix, forward_kinematics
from .viz.raycast import render_frames
from .viz.scene import load_scene
from .viz.video import render

__version__ = "0.1.0"

__all__ = [
    "BvhError",
    "Corpus",
    "CorpusError",
    "FactorError",
    "Generation",
    "LabelError",
    "Model",
    "ModelError",
    "Motion",
    "PointConstraint",
    "MrhmmError",
    "Representation",
    "Segment",
    "Skeleton",
    "Take",
    "TrainConfig",
    "deltas",
    "euler_to_matrix",
    "fit_representation",
    "format_bvh",
    "format_lab",
    "forward_kinematics",
    "generate",
    "generate_catch",
    "generate_detailed",
    "load_scene",
    "midpoint",
    "mlpg",
    "offset",
    "parse_bvh",
    "pin",
    "read_bvh",
    "read_lab",
    "render",
    "render_frames",
    "solve_constrained",
    "train",
    "unwrap_degrees",
    "wrap_degrees",
    "write_bvh",
    "write_generation",
    "write_lab",
]

"""mrhmm: motion synthesis with multiple-regression hidden Markov models.

The pipeline: BVH / labels / corpus in -> features -> train (EM) -> generate (durations, MLPG) -> BVH,
video, evaluation. Everything a user needs is importable from here.
"""

from .io.bvh import Motion, format_bvh, parse_bvh, read_bvh, write_bvh
from .io.corpus import Corpus, Take
from .errors import BvhError, CorpusError, FactorError, LabelError, ModelError, MrhmmError
from .motion.features import Representation, deltas, fit_representation, unwrap_degrees, wrap_degrees
from .generation.generate import Generation, generate, synthesize, write_generation
from .io.labels import Segment, format_lab, read_lab, write_lab
from .generation.mlpg import mlpg
from .model.model import Model
from .viz.render import load_scene, render, render_frames
from .motion.skeleton import Skeleton, euler_to_matrix, forward_kinematics
from .model.train import TrainConfig, train

__version__ = "0.1.0"

__all__ = [
    "BvhError", "Corpus", "CorpusError", "FactorError", "Generation", "LabelError", "Model", "ModelError", "Motion",
    "MrhmmError", "Representation", "Segment", "Skeleton", "Take", "TrainConfig", "deltas", "euler_to_matrix",
    "fit_representation", "format_bvh", "format_lab", "forward_kinematics", "generate", "load_scene", "mlpg",
    "parse_bvh", "read_bvh", "read_lab", "render", "render_frames", "synthesize", "train", "unwrap_degrees",
    "wrap_degrees", "write_bvh", "write_generation", "write_lab",
]

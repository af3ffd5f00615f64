"""mrhmm: motion synthesis with multiple-regression hidden Markov models.

Public API: BVH I/O and kinematics, labels, corpora and features (the pipeline's front end).
"""

from .bvh import Motion, format_bvh, parse_bvh, read_bvh, write_bvh
from .corpus import Corpus, Take
from .errors import BvhError, CorpusError, FactorError, LabelError, ModelError, MrhmmError
from .features import Representation, deltas, fit_representation, unwrap_degrees, wrap_degrees
from .labels import Segment, format_lab, read_lab, write_lab
from .skeleton import Skeleton, euler_to_matrix, forward_kinematics

__version__ = "0.1.0"

__all__ = [
    "BvhError", "Corpus", "CorpusError", "FactorError", "LabelError", "ModelError", "Motion", "MrhmmError",
    "Representation", "Segment", "Skeleton", "Take", "deltas", "euler_to_matrix", "fit_representation",
    "format_bvh", "format_lab", "forward_kinematics", "parse_bvh", "read_bvh", "read_lab", "unwrap_degrees",
    "wrap_degrees", "write_bvh", "write_lab",
]

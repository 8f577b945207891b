"""Everything that consumes motion: features, the thesis pipeline, the live processor and
monitor, the ``kfm`` CLI.

``stream`` may import ``replay``; ``replay`` never imports ``stream``.
"""

from .cartesian import Cartesian
from .events import KeyframeEvent
from .lri import BLEND, LRI, feature_graph, feature_joints
from .processor import KeyframeProcessor, ProcessorConfig
from .reduction import PCA, components_for, fit_pca, standardize
from .selection import cosine_turn, select_in_clusters
from .thesis import FEATURES, Keyframes, extract_keyframes, pose_features

__version__ = "0.1.0"

__all__ = [
    "BLEND",
    "Cartesian",
    "FEATURES",
    "KeyframeEvent",
    "KeyframeProcessor",
    "Keyframes",
    "LRI",
    "PCA",
    "ProcessorConfig",
    "components_for",
    "cosine_turn",
    "extract_keyframes",
    "feature_graph",
    "feature_joints",
    "fit_pca",
    "pose_features",
    "select_in_clusters",
    "standardize",
]

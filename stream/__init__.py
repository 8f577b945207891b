"""Everything that consumes motion: features, the thesis pipeline, the live processor and
monitor, the ``kfm`` CLI.

``stream`` may import ``replay``; ``replay`` never imports ``stream``.
"""

from stream.features.cartesian import Cartesian
from stream.features.lri import BLEND, LRI, feature_graph, feature_joints
from stream.features.reduction import PCA, components_for, fit_pca, standardize
from stream.live.events import KeyframeEvent
from stream.live.processor import KeyframeProcessor, ProcessorConfig
from stream.selection.clustering import FEATURES, Keyframes, extract_keyframes, pose_features
from stream.selection.cosine import cosine_turn, select_in_clusters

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

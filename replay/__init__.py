"""Recorded motion: the data model, the BVH and ASF/AMC readers, forward kinematics.

``replay`` never imports ``stream``.
"""

from .asfamc import AMC_DEFAULT_FPS, read_amc, read_asf
from .bvh import parse_bvh, read_bvh, write_bvh
from .errors import MocapFormatError
from .kinematics import forward_kinematics
from .load import find_asf, load_motion
from .skeleton import UNITS, Motion, Skeleton, body_height, body_root

__all__ = [
    "AMC_DEFAULT_FPS",
    "MocapFormatError",
    "Motion",
    "Skeleton",
    "UNITS",
    "body_height",
    "body_root",
    "find_asf",
    "forward_kinematics",
    "load_motion",
    "parse_bvh",
    "read_amc",
    "read_asf",
    "read_bvh",
    "write_bvh",
]

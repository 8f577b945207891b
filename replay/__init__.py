"""Recorded motion: the data model, the BVH and ASF/AMC readers, forward kinematics.

``replay`` never imports ``stream``.
"""

from replay.errors import MocapFormatError
from replay.formats.asfamc import AMC_DEFAULT_FPS, read_amc, read_asf
from replay.formats.bvh import parse_bvh, read_bvh, write_bvh
from replay.formats.load import find_asf, load_motion
from replay.kinematics import forward_kinematics
from replay.skeleton import UNITS, Motion, Skeleton, body_height, body_root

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

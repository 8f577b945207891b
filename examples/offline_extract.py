#!/usr/bin/env python3
"""The thesis pipeline on a file with LRI and with Cartesian features: both keyframe sets and their errors.

The error is the motion rebuilt by linear interpolation between the key poses,
compared with the original (mean per-joint position error, in file units and
in % of body height).

    python examples/offline_extract.py tests/data/cmu/16_15.amc -k 5   (the CMU walk the project ships as ASF/AMC)
"""

import argparse

from replay import load_motion
from stream import extract_keyframes
from stream.evaluation.metrics import reconstruction_error


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file", help="a .bvh file or an .amc trial (its folder's .asf is the skeleton)")
    parser.add_argument("-k", type=int, default=5, help="keyframes per set")
    args = parser.parse_args(argv)

    motion = load_motion(args.file)
    joints = ~motion.skeleton.end_site
    print(f"{args.file}: {motion.n_frames} frames, body height {motion.height:.1f} {motion.unit}")
    for features in ("lri", "cartesian"):
        keys = extract_keyframes(motion, k=args.k, features=features)
        err = reconstruction_error(motion.positions, keys.indices, motion.height, joints)
        print(
            f"{features:>9}: keyframes {' '.join(map(str, keys.indices))}  (PCA {keys.pca_dims} dims)  "
            f"MPJPE {err.mpjpe:.2f} {motion.unit} = {err.mpjpe_pct:.2f}% of height, worst frame {err.worst_frame}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

#!/usr/bin/env python3
"""Run the live keyframe processor on a file from Python, without sockets, printing keyframes as found.

python examples/live_in_process.py replay/data/cmu_16_15_mb75.bvh --batch 1
"""

import argparse

from replay import load_motion
from stream import KeyframeProcessor, ProcessorConfig
from stream.live.config import ModelConfig


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("file", help="a .bvh file or an .amc trial")
    parser.add_argument("--batch", type=int, default=1, help="frames per call: 1 is learn_one, more is learn_many")
    parser.add_argument("-k", type=int, default=8, help="clusters")
    args = parser.parse_args(argv)

    motion = load_motion(args.file)
    processor = KeyframeProcessor(motion.skeleton, motion.fps, "file", ProcessorConfig(model=ModelConfig(k=args.k)))

    def show(events):
        for e in events:
            print(
                f"keyframe {e.seq:>5} at {e.time:7.3f} s  cluster {e.cluster}  "
                f"segment {e.segment_start}-{e.segment_end}  decided {e.latency_frames} frames later"
            )

    for start in range(0, motion.n_frames, args.batch):
        chunk = motion.positions[start : start + args.batch]
        show(processor.learn_one(chunk[0]) if len(chunk) == 1 else processor.learn_many(chunk))
    show(processor.flush())  # the end of the stream emits the keyframes still pending
    print(
        f"{processor.frames} frames, {processor.events} keyframes, PCA {processor.pca_dims} dims, "
        f"{processor.refits} model updates"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""``kfm compare``: the original motion flanked by two keyframe sets, looping, as in the thesis' survey.

The thesis showed participants the original motion with the LRI and the
Cartesian keyframe sets on either side, each keyframe held for a second. Here
the three skeletons stand side by side on the timeline ``stream_time``: the
LRI set on the left, the original in the middle, the Cartesian set on the
right, for ``loops`` passes over the motion.
"""

from __future__ import annotations

import numpy as np

from replay.skeleton import Motion
from stream.selection.clustering import Keyframes

__all__ = ["log_comparison"]


def log_comparison(
    rec, motion: Motion, lri: Keyframes, cartesian: Keyframes, loops: int = 2, hold: float = 1.0
) -> None:
    """Log the comparison to ``rec``: the original plays at its frame rate; each set shows its
    keyframes in order, each held ``hold`` seconds, both repeated for as long as the original plays."""
    import rerun as rr
    import rerun.blueprint as rrb

    skeleton = motion.skeleton
    bones = [(int(p), j) for j, p in enumerate(skeleton.parents) if p >= 0]
    spread = 0.8 * motion.height
    centre = np.median(motion.positions[:, 0], axis=0) * np.array([1.0, 0.0, 1.0])
    colours = {"lri": (90, 170, 255), "original": (220, 220, 220), "cartesian": (255, 170, 60)}
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    for k, (name, colour) in enumerate(colours.items()):
        rec.log(
            name,
            rr.AnnotationContext(
                [rr.ClassDescription(info=rr.AnnotationInfo(id=k, color=colour), keypoint_connections=bones)]
            ),
            static=True,
        )
    n = motion.n_frames * loops
    seq = np.arange(n)
    t = seq / motion.fps
    joints = skeleton.n_joints
    shift = {"lri": np.array([-spread, 0, 0]), "original": np.zeros(3), "cartesian": np.array([spread, 0, 0])}
    sets = {"lri": lri.indices, "cartesian": cartesian.indices}
    frames = {"original": seq % motion.n_frames}
    for name, keys in sets.items():
        frames[name] = keys[(t // hold).astype(int) % len(keys)]
    for k, name in enumerate(colours):
        pos = (motion.positions[frames[name]] - centre + shift[name]) * motion.metres_per_unit  # metres, +Y up
        rec.send_columns(
            f"{name}/skeleton",
            indexes=[rr.TimeColumn("frame", sequence=seq), rr.TimeColumn("stream_time", duration=t)],
            columns=rr.Points3D.columns(
                positions=pos.reshape(-1, 3),
                keypoint_ids=np.tile(np.arange(joints), n),
                class_ids=np.full(n * joints, k, dtype=np.uint16),
            ).partition(np.full(n, joints)),
        )
    for name, result in (("lri", lri), ("cartesian", cartesian)):
        rec.log(
            f"{name}/keys",
            rr.TextDocument(f"{name}: keyframes {', '.join(map(str, result.indices))} (PCA {result.pca_dims} dims)"),
            static=True,
        )
    rec.send_blueprint(
        rrb.Blueprint(
            rrb.Vertical(
                rrb.Spatial3DView(name="LRI | original | Cartesian", origin="/"),
                rrb.Horizontal(
                    rrb.TextDocumentView(origin="/lri/keys"), rrb.TextDocumentView(origin="/cartesian/keys")
                ),
                row_shares=[5, 1],
            ),
            collapse_panels=True,
        )
    )

"""``kfm compare``: the original motion flanked by two keyframe sets, looping, as in the thesis' survey.

The thesis showed participants the original motion with the LRI and the
Cartesian keyframe sets on either side, each keyframe held for a second. Here
the three performers stand side by side, each in its own view that follows it
(the LRI set on the left, the original in the middle, the Cartesian set on the
right), for ``loops`` passes over the motion on the timeline ``stream_time``;
under them, each set's keyframes as a film strip in time order, labelled with
time and cluster, the key being held marked.

Entity tree (metres, +Y up; ``<set>`` is ``lri``, ``original`` or ``cartesian``)::

    <set>/performer            Transform3D: the root's ground point, every frame
    <set>/performer/skeleton   Points3D joints, relative to it; <set>/performer/bones the bones
    path                       the original's root path on the floor (static)
    <set>/strip/bones          the set's keyframes (lri, cartesian) side by side, static, and <set>/strip/labels
    <set>/strip/now            a bar on the floor under the key being held, every frame
    <set>/keys                 TextDocument: the set's frames and PCA dimension (also the strip's title)
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Motion
from stream.selection.clustering import Keyframes
from stream.view.figures import LIVE, bone_pairs, bones, ground_point, height_of, strip_layout
from stream.view.layout import segments, strip_figure

__all__ = ["COLOURS", "log_comparison"]

#: Each set's colour: the same in its performer view and its strip.
COLOURS = {"lri": (90, 170, 255), "original": LIVE, "cartesian": (255, 170, 60)}
SPACING = 1.3  # between the strip's poses, in body heights


def log_comparison(
    rec, motion: Motion, lri: Keyframes, cartesian: Keyframes, loops: int = 2, hold: float = 1.0
) -> None:
    """Log the comparison to ``rec``: the original plays at its frame rate; each set shows its
    keyframes in order, each held ``hold`` seconds, both repeated for as long as the original plays."""
    import rerun as rr

    pairs = bone_pairs(motion.skeleton.parents)
    metres = motion.positions * motion.metres_per_unit
    h = height_of(metres[0])
    n = motion.n_frames * loops
    seq = np.arange(n)
    t = seq / motion.fps
    times = [rr.TimeColumn("frame", sequence=seq), rr.TimeColumn("stream_time", duration=t)]
    sets = {"lri": lri, "cartesian": cartesian}
    held = {name: (t // hold).astype(int) % len(keys.indices) for name, keys in sets.items()}
    frames = {"lri": lri.indices[held["lri"]], "original": seq % motion.n_frames}
    frames["cartesian"] = cartesian.indices[held["cartesian"]]
    rec.log("/", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    rec.log("path", rr.LineStrips3D([ground_point(metres)], radii=0.008, colors=[(90, 110, 150)]), static=True)
    for name, colour in COLOURS.items():
        _log_performer(rr, rec, name, colour, metres[frames[name]], pairs, times)
    for name, keys in sets.items():
        _log_strip(rr, rec, name, keys, metres, motion.fps, pairs, held[name], h, times)
    rec.send_blueprint(_blueprint(h, sets))


def _log_performer(rr, rec, name: str, colour, pos: NDArray, pairs: NDArray, times: list) -> None:
    """One set's performer: poses ``pos`` (n, J, 3) in metres, one per frame of ``times``, moved along
    the ground and drawn as joints and bones in ``colour``."""
    n, joints = pos.shape[:2]
    ground = ground_point(pos)
    local = pos - ground[:, None]
    rec.send_columns(f"{name}/performer", indexes=times, columns=rr.Transform3D.columns(translation=ground))
    rec.log(
        f"{name}/performer/skeleton",
        rr.Points3D.from_fields(radii=[0.03], colors=[colour], show_labels=False),
        static=True,
    )
    rec.send_columns(
        f"{name}/performer/skeleton",
        indexes=times,
        columns=rr.Points3D.columns(positions=local.reshape(-1, 3)).partition(np.full(n, joints)),
    )
    rec.log(f"{name}/performer/bones", rr.LineStrips3D.from_fields(radii=[0.022], colors=[colour]), static=True)
    rec.send_columns(
        f"{name}/performer/bones",
        indexes=times,
        columns=rr.LineStrips3D.columns(strips=segments(bones(local, pairs).reshape(-1, 2, 3))).partition(
            np.full(n, len(pairs))
        ),
    )


def _log_strip(
    rr, rec, name: str, keys: Keyframes, metres: NDArray, fps: float, pairs: NDArray, held: NDArray, h: float, times
) -> None:
    """One set's strip: its key poses in a row, labelled with their time and cluster, a bar under
    the key ``held`` (n,) at each frame, and the list of its keys. ``h`` the body's height (m)."""
    colour = COLOURS[name]
    n = len(held)
    strip = strip_layout(metres[keys.indices], SPACING * h)
    labels = [f"{f / fps:.2f} s · {c}" for f, c in zip(keys.indices, keys.clusters, strict=True)]
    figure, names = strip_figure(rr, strip, pairs, [colour] * len(strip), labels, h)
    rec.log(f"{name}/strip/bones", figure, static=True)
    rec.log(f"{name}/strip/labels", names, static=True)
    x = held * SPACING * h  # a bar on the floor under the key being held
    bar = np.zeros((n, 2, 3))
    bar[:, 0, 0], bar[:, 1, 0] = x - 0.3 * h, x + 0.3 * h
    rec.log(f"{name}/strip/now", rr.LineStrips3D.from_fields(radii=[0.02], colors=[(255, 255, 255)]), static=True)
    rec.send_columns(
        f"{name}/strip/now",
        indexes=times,
        columns=rr.LineStrips3D.columns(strips=segments(bar)).partition(np.ones(n, int)),
    )
    rec.log(
        f"{name}/keys",
        rr.TextDocument(f"{name}: keyframes {', '.join(map(str, keys.indices))} (PCA {keys.pca_dims} dims)"),
        static=True,
    )


def _blueprint(h: float, sets: dict[str, Keyframes]):
    """Three performer views side by side, each following its performer; the two strips under them,
    named with their set's frames and PCA dimension."""
    import rerun.blueprint as rrb

    def performer(name: str, title: str):
        return rrb.Spatial3DView(
            name=title,
            origin=f"/{name}/performer",
            contents=[f"/{name}/performer/**", "/path"],
            eye_controls=rrb.EyeControls3D(
                position=(0.9 * h, 0.75 * h, 2.0 * h), look_target=(0.0, 0.5 * h, 0.0), eye_up=(0.0, 1.0, 0.0)
            ),
        )

    def strip(name: str, title: str):
        keys = sets[name]
        title = f"{title}: frames {', '.join(map(str, keys.indices))} (PCA {keys.pca_dims} dims)"
        width = SPACING * h * (len(keys.indices) - 1)
        middle = width / 2
        return rrb.Spatial3DView(
            name=title,
            origin=f"/{name}/strip",
            line_grid=False,
            eye_controls=rrb.EyeControls3D(
                position=(middle, 0.55 * h, max(1.6 * h, (width + 1.2 * h) / 6)),  # strips are wide: 6:1 or more
                look_target=(middle, 0.5 * h, 0.0),
                eye_up=(0.0, 1.0, 0.0),
            ),
        )

    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                performer("lri", "LRI keyframes"),
                performer("original", "original"),
                performer("cartesian", "Cartesian"),
            ),
            strip("lri", "LRI keyframe strip"),
            strip("cartesian", "Cartesian keyframe strip"),
            row_shares=[10, 3, 3],
        ),
        collapse_panels=True,
    )

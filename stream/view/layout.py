"""The view's layout: how much it shows (the sizes below), each stream's tab of views with its
cameras placed for the performer, and the two figures it draws from arrays (bones as line
segments, the film strip). Used by the live view (:mod:`stream.view.sink`) and ``kfm compare``
(:mod:`stream.view.compare`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from stream.view.figures import GHOST, LIVE, POSE_BOX, bones
from stream.view.signals import SIGNALS, Signal

__all__ = [
    "GHOSTS",
    "PATH_SECONDS",
    "RECENT",
    "SERIES_SECONDS",
    "STRIP",
    "STRIP_SPACING",
    "TRAIL",
    "blueprint",
    "log_styles",
    "segments",
    "strip_figure",
]

TRAIL = 24  # frames in the pose-space trail
RECENT = 600  # frames of pose space shown at a time (5 s at 120 Hz)
GHOSTS = 4  # keyframe ghosts in the performer view: the current key and three fading
STRIP = 8  # key poses in the film strip
STRIP_SPACING = 1.1  # between them, in body heights
SERIES_SECONDS = 10.0  # of the time series shown
PATH_SECONDS = 10.0  # of floor path behind the performer
MARKS = ("keyframe", "candidate", "retracted")  # on the selection plot, over the selector's signal


#: Bone and joint radii, in metres.
LIVE_BONE, LIVE_JOINT, GHOST_BONE, KEY_BONE, STRIP_BONE = 0.022, 0.03, 0.01, 0.018, 0.016


#: Where the pose space's eye is, looking at the middle of its box (None: Rerun's own framing).
POSE_EYE: tuple[float, float, float] | None = (0.6, 0.55, 2.75)


def _stream_layout(stream: str, height: float, fps: float, signal: Signal):
    """One stream's tab: the performer and the film strip under it; pose space, the time series and
    the log beside them. ``height``: the performer's, in metres, to place the cameras; ``fps``: the
    stream's rate, for the series' window of the last ``SERIES_SECONDS`` on either timeline;
    ``signal``: what the selection plot shows."""
    import rerun.blueprint as rrb

    performer, strip = _bodies(rrb, stream, height)
    return rrb.Horizontal(
        rrb.Vertical(performer, strip, row_shares=[3, 1]),
        rrb.Vertical(
            rrb.Spatial3DView(
                name="pose space",
                origin=f"/{stream}/pose_space",
                line_grid=False,
                # the coordinates are scaled to fill a box of POSE_BOX (figures.pose_frame): the eye frames it
                eye_controls=None
                if POSE_EYE is None
                else rrb.EyeControls3D(position=POSE_EYE, look_target=(0.0, 0.0, 0.0), eye_up=(0.0, 1.0, 0.0)),
            ),
            _series(rrb, stream, fps, signal),
            rrb.TextLogView(name="keyframes", origin=f"/{stream}/log"),
            row_shares=[2, 3, 1],
        ),
        column_shares=[3, 2],
        name=stream,
    )


def _bodies(rrb, stream: str, h: float):
    """The performer's view, its camera following the root's ground point, and the film strip's,
    for a performer ``h`` metres tall."""
    performer = rrb.Spatial3DView(
        name="performer",
        origin=f"/{stream}/performer",  # the root's ground point: the camera follows the performer
        contents=[f"/{stream}/performer/**", f"/{stream}/ghosts/**", f"/{stream}/candidates/**", f"/{stream}/world/**"],
        eye_controls=rrb.EyeControls3D(
            position=(1.0 * h, 0.75 * h, 1.8 * h), look_target=(0.0, 0.5 * h, 0.0), eye_up=(0.0, 1.0, 0.0)
        ),
    )
    middle = STRIP_SPACING * h * (STRIP - 1) / 2  # the strip's centre
    strip = rrb.Spatial3DView(
        name="keyframe strip",
        origin=f"/{stream}/strip",
        line_grid=False,
        eye_controls=rrb.EyeControls3D(
            position=(middle, 0.55 * h, 1.9 * h), look_target=(middle, 0.45 * h, 0.0), eye_up=(0.0, 1.0, 0.0)
        ),
    )
    return performer, strip


def _series(rrb, stream: str, fps: float, signal: Signal):
    """The time series, one plot per unit (so that no signal is a flat line beside another's
    scale), each showing the last ``SERIES_SECONDS`` on either timeline."""
    window = [
        rrb.VisibleTimeRange(
            "stream_time",
            start=rrb.TimeRangeBoundary.cursor_relative(seconds=-SERIES_SECONDS),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        ),
        rrb.VisibleTimeRange(
            "frame",
            start=rrb.TimeRangeBoundary.cursor_relative(seq=-int(SERIES_SECONDS * fps)),
            end=rrb.TimeRangeBoundary.cursor_relative(),
        ),
    ]

    def plot(name: str, *entities: str):
        return rrb.TimeSeriesView(
            name=name,
            origin=f"/{stream}/series",
            contents=[f"/{stream}/series/{e}" for e in entities],
            time_ranges=window,
            # a legend only where the plot has more than one series: the title names a single one
            plot_legend=rrb.PlotLegend(visible=len(entities) > 1),
        )

    return rrb.Vertical(
        plot(signal.title, signal.entity, *(["price"] if signal.entity == "error" else []), *MARKS),
        plot("cluster", "cluster"),
        plot("motion energy, m/s", "motion_energy"),
        # the health row, in two so that every title and its unit can be read beside its plot
        rrb.Grid(
            plot("latency, ms", "latency_ms"),
            plot("candidates, ms", "candidate_ms"),
            plot("rate, frames/s", "frames_per_s"),
            plot("retracts per key", "retracts_per_key"),
            plot("PCA dimensions", "pca_dims"),
            grid_columns=3,
            name="health",
        ),
        row_shares=[3, 2, 2, 3],
        name="time series",
    )


def blueprint(
    streams: list[str],
    heights: dict[str, float] | None = None,
    rates: dict[str, float] | None = None,
    signal: Signal = SIGNALS["error"],
):
    """The layout: a tab per stream, each the same (:func:`_stream_layout`); the newest tab active.
    ``heights``: each performer's height in metres (default 1.7), to place the cameras; ``rates``:
    each stream's frames per second (default 120); ``signal``: the live selector's, which the
    selection plot shows (stream.view.signals.SIGNALS; the default selector's by default)."""
    import rerun.blueprint as rrb

    heights, rates = heights or {}, rates or {}
    tabs = [_stream_layout(s, heights.get(s, 1.7), rates.get(s, 120.0), signal) for s in streams or ["mocap"]]
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=len(tabs) - 1), collapse_panels=True)


def segments(strips: np.ndarray) -> Any:
    """Line strips of two points each, (N, 2, 3), as the Arrow array of Rerun's LineStrip3D component
    (what ``LineStrips3D(strips=...)`` takes), built from the arrays: rerun's own conversion loops
    over the strips in Python."""
    import pyarrow as pa
    from rerun.components import LineStrip3DBatch
    from rerun.encodings import Vec3DBatch

    n = len(strips)
    points = Vec3DBatch(np.ascontiguousarray(strips, dtype=np.float32).reshape(-1, 3)).as_arrow_array()
    offsets = pa.array(np.arange(0, 2 * n + 1, 2, dtype=np.int32))
    return pa.ListArray.from_arrays(offsets, points, type=LineStrip3DBatch._ARROW_DATATYPE)


def strip_figure(rr, poses: np.ndarray, pairs: np.ndarray, colours: list, labels: list[str], height: float):
    """A film strip as two archetypes: the bones of ``poses`` (m, J, 3), laid out already
    (:func:`~stream.view.figures.strip_layout`), each pose in its colour, and a label under each.
    ``height``: the performer's, in metres."""
    lines = rr.LineStrips3D(
        segments(bones(poses, pairs).reshape(-1, 2, 3)),
        colors=np.repeat(colours, len(pairs), axis=0),
        radii=STRIP_BONE,
    )
    feet = np.zeros((len(poses), 3))
    feet[:, 0], feet[:, 1] = poses[:, 0, 0], -0.08 * height
    return lines, rr.Points3D(feet, radii=0.01, colors=colours, labels=labels, show_labels=True)


def log_styles(rr, rec, stream: str, names: tuple[str, ...], colours: list) -> None:
    """How a stream's entities look, logged static to ``rec``: the performer's joints (labelled with
    the skeleton's joint ``names``) and bones, the floor path, the pose space's cluster colours
    (``colours``, by cluster id), every series' line or marker."""
    rec.log(f"{stream}", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
    rec.log(
        f"{stream}/performer/skeleton",
        rr.AnnotationContext(
            [
                rr.ClassDescription(
                    info=rr.AnnotationInfo(id=0, label=stream, color=LIVE),
                    keypoint_annotations=[rr.AnnotationInfo(id=j, label=n) for j, n in enumerate(names)],
                )
            ]
        ),
        static=True,
    )
    rec.log(f"{stream}/performer/skeleton", rr.Points3D.from_fields(radii=[LIVE_JOINT], show_labels=False), static=True)
    rec.log(f"{stream}/performer/bones", rr.LineStrips3D.from_fields(radii=[LIVE_BONE], colors=[LIVE]), static=True)
    rec.log(f"{stream}/world/path", rr.LineStrips3D.from_fields(radii=[0.008], colors=[(90, 110, 150)]), static=True)
    rec.log(
        f"{stream}/pose_space",
        rr.AnnotationContext([rr.AnnotationInfo(id=i, label=f"cluster {i}", color=c) for i, c in enumerate(colours)]),
        static=True,
    )
    box = rr.Boxes3D(half_sizes=[POSE_BOX], colors=[(58, 62, 72)], radii=[0.004])
    rec.log(f"{stream}/pose_space/bounds", box, static=True)
    for name, colour in (
        ("score", (80, 160, 255)),
        ("error", (80, 160, 255)),
        ("price", (150, 150, 150)),
        ("motion_energy", (120, 220, 120)),
        ("pca_dims", (200, 200, 80)),
        ("latency_ms", (255, 120, 80)),
        ("frames_per_s", (200, 200, 200)),
        ("candidate_ms", (255, 190, 90)),
        ("retracts_per_key", (200, 120, 200)),
    ):
        rec.log(f"{stream}/series/{name}", rr.SeriesLines(colors=[colour], names=[name]), static=True)
    rec.log(f"{stream}/series/keyframe", rr.SeriesPoints(names=["keyframe"], marker_sizes=[6.0]), static=True)
    rec.log(
        f"{stream}/series/candidate",
        rr.SeriesPoints(names=["candidate"], markers=["cross"], marker_sizes=[7.0]),
        static=True,
    )
    rec.log(
        f"{stream}/series/retracted",
        rr.SeriesPoints(names=["retracted"], markers=["cross"], marker_sizes=[7.0], colors=[GHOST]),
        static=True,
    )
    rec.log(f"{stream}/series/cluster", rr.SeriesPoints(names=["cluster"], marker_sizes=[2.5]), static=True)

"""The Rerun sink (a :class:`~stream.live.ports.ViewSink`): what the monitor sees, logged to a
``RecordingStream`` it is given.

The processor never imports rerun; the monitor hands this sink each stream's
skeleton, every processed batch (positions, PCA coordinates, clusters,
scores), every refit (the K-means centres) and every keyframe event. Batches
go out with ``send_columns`` (one call per entity for the whole batch), so
logging keeps up at any rate the processor does: every frame is logged, and
buffered frames go out at most ``FLUSH_HZ`` times a second (the pose-space
cloud, the world path, the ghosts and the strip are snapshots). The monitor
wraps it in a :class:`~stream.view.background.BackgroundSink`, so all of this
runs off the processing path.

The performer view follows the performer: ``<s>/performer`` is a transform to the root's
ground point, the skeleton is logged relative to it, and the view's origin is that transform,
so the camera frames the performer wherever they walk, from the same side; the floor path and
the keyframe ghosts are in world coordinates, so they stay where they happened and pass by.

Entity tree, per stream ``<s>``, in metres, +Y up, on timelines ``frame`` (sequence) and
``stream_time`` (duration)::

    <s>/performer                Transform3D: the root's ground point (x, 0, z), every frame
    <s>/performer/skeleton       Points3D joints with keypoint ids (names), relative to the ground point
    <s>/performer/bones          LineStrips3D, one segment per bone, thick, near white
    <s>/world/path               the root's path on the floor over the last PATH_SECONDS
    <s>/ghosts                   the last GHOSTS keyframes' bones where they happened, newest first: the
                                 current key in its cluster's colour, older ones fading to the background
    <s>/candidates               the pending candidates' bones, faint, in their cluster's colour: each
                                 appears when announced and goes when confirmed (a ghost) or retracted
    <s>/strip/bones              the film strip: the last STRIP key poses side by side, oldest first, each
    <s>/strip/labels             in its cluster's colour and labelled with its time and cluster
    <s>/log                      TextLog, one line per keyframe
    <s>/pose_space/frames        first three PCA coordinates of recent frames, coloured by cluster
    <s>/pose_space/trail         the current frame's recent path
    <s>/pose_space/centres       K-means centres, after each refit, labelled by cluster id
    <s>/series/score             the cosine score; <s>/series/keyframe the keys, in their cluster's colour;
                                 <s>/series/candidate each candidate as a cross where it was announced,
                                 <s>/series/retracted a grey cross over it when it is withdrawn
    <s>/series/cluster           the cluster lanes: each frame at its cluster id's height, in its colour
    <s>/series/<name>            motion_energy, latency_ms, frames_per_s, pca_dims, candidate_ms (a
                                 candidate's frame to its announcement), retracts_per_key
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import numpy as np

from stream.live.events import CandidateEvent, KeyframeEvent, LiveEvent, RetractEvent
from stream.view.figures import (
    GHOST,
    LIVE,
    bone_pairs,
    bones,
    cluster_colour,
    cluster_colours,
    fade,
    ground_point,
    height_of,
    strip_layout,
)

__all__ = ["GHOSTS", "STRIP", "RerunSink", "blueprint", "cluster_colours", "segments", "strip_figure"]

TRAIL = 24  # frames in the pose-space trail
FLUSH_HZ = 30.0  # buffered frames go out at most this often (every frame is logged; snapshots decimate)
RECENT = 600  # frames of pose space shown at a time (5 s at 120 Hz)
GHOSTS = 4  # keyframe ghosts in the performer view: the current key and three fading
STRIP = 8  # key poses in the film strip
STRIP_SPACING = 1.1  # between them, in body heights
SERIES_SECONDS = 10.0  # of the time series shown
PATH_SECONDS = 10.0  # of floor path behind the performer


#: Cluster colours as Rerun packs them (0xRRGGBBAA), indexed by cluster id.
_CLUSTER_RGBA = np.array([(r << 24) | (g << 16) | (b << 8) | 255 for r, g, b in cluster_colours()], dtype=np.uint32)
#: Bone and joint radii, in metres.
LIVE_BONE, LIVE_JOINT, GHOST_BONE, KEY_BONE, STRIP_BONE = 0.022, 0.03, 0.01, 0.018, 0.016


def _stream_layout(stream: str, height: float, fps: float):
    """One stream's tab: the performer and the film strip under it; pose space, the time series and
    the log beside them. ``height``: the performer's, in metres, to place the cameras; ``fps``: the
    stream's rate, for the series' window of the last ``SERIES_SECONDS`` on either timeline."""
    import rerun.blueprint as rrb

    h = height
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
        )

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
    # one plot per unit, so that no signal is a flat line beside another's scale
    series = rrb.Vertical(
        plot(
            "selection: cosine score, keys (dots) and candidates (crosses)",
            "score",
            "keyframe",
            "candidate",
            "retracted",
        ),
        plot("cluster", "cluster"),
        plot("motion energy, m/s", "motion_energy"),
        rrb.Horizontal(
            plot("latency, ms", "latency_ms"),
            plot("candidate after its frame, ms", "candidate_ms"),
            plot("retracts per key", "retracts_per_key"),
            plot("rate, frames/s", "frames_per_s"),
            plot("PCA dims", "pca_dims"),
            name="health",
        ),
        name="time series",
    )
    return rrb.Horizontal(
        rrb.Vertical(performer, strip, row_shares=[3, 1]),
        rrb.Vertical(
            rrb.Spatial3DView(name="pose space", origin=f"/{stream}/pose_space"),
            series,
            rrb.TextLogView(name="keyframes", origin=f"/{stream}/log"),
            row_shares=[2, 3, 1],
        ),
        column_shares=[3, 2],
        name=stream,
    )


def blueprint(streams: list[str], heights: dict[str, float] | None = None, rates: dict[str, float] | None = None):
    """The layout: a tab per stream, each the same (:func:`_stream_layout`); the newest tab active.
    ``heights``: each performer's height in metres (default 1.7), to place the cameras; ``rates``:
    each stream's frames per second (default 120)."""
    import rerun.blueprint as rrb

    heights, rates = heights or {}, rates or {}
    tabs = [_stream_layout(s, heights.get(s, 1.7), rates.get(s, 120.0)) for s in streams or ["mocap"]]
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


class _Frames(NamedTuple):
    """A processed batch waiting to be sent: seq (n,), positions (n, J, 3), the first three PCA
    coordinates (n, 3), clusters (n,), the PCA dimension in use."""

    seq: np.ndarray
    positions: np.ndarray
    y3: np.ndarray
    labels: np.ndarray
    pca_dims: float


class _Timing(NamedTuple):
    seq: np.ndarray
    latency_ms: np.ndarray
    rate: np.ndarray  # frames per second of each frame's batch


class _Scores(NamedTuple):
    seq: np.ndarray
    scores: np.ndarray


class _Key(NamedTuple):
    """A keyframe as the view keeps it: frame, time in s, cluster, pose (J, 3) in metres."""

    seq: int
    time: float
    cluster: int
    pose: np.ndarray


@dataclass
class _StreamView:
    """One stream's state in the view: its rate, scale and bones, what waits to be sent, what is shown."""

    fps: float
    scale: float  # metres per file unit
    pairs: np.ndarray  # (B, 2) bones
    height: float | None = None  # metres, from the first frame
    keys: int = 0
    retracts: int = 0
    pending: dict = field(default_factory=dict)  # candidate id -> _Key, announced and not yet settled
    candidate_score: dict = field(default_factory=dict)  # candidate id -> the value its cross was drawn at
    recent_keys: deque = field(default_factory=lambda: deque(maxlen=max(GHOSTS, STRIP)))
    recent_y: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    recent_label: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    path: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    last_pos: np.ndarray | None = None
    frames: list[_Frames] = field(default_factory=list)
    buffered: int = 0  # frames in ``frames``
    timing: list[_Timing] = field(default_factory=list)
    scores: list[_Scores] = field(default_factory=list)
    flushed: float = 0.0


class RerunSink:
    """Logs streams to ``recording`` (a ``rerun.RecordingStream``; never the global one)."""

    def __init__(self, recording) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = recording
        self.streams: dict[str, _StreamView] = {}
        self.colours = cluster_colours()

    def send_blueprint(self) -> None:
        heights = {s: v.height for s, v in self.streams.items() if v.height is not None}
        self.rec.send_blueprint(blueprint(list(heights), heights, {s: self.streams[s].fps for s in heights}))

    def skeleton(self, stream: str, skeleton, fps: float, metres_per_unit: float) -> None:
        rr, rec = self.rr, self.rec
        rec.log(f"{stream}", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        rec.log(
            f"{stream}/performer/skeleton",
            rr.AnnotationContext(
                [
                    rr.ClassDescription(
                        info=rr.AnnotationInfo(id=0, label=stream, color=LIVE),
                        keypoint_annotations=[rr.AnnotationInfo(id=j, label=n) for j, n in enumerate(skeleton.names)],
                    )
                ]
            ),
            static=True,
        )
        rec.log(
            f"{stream}/performer/skeleton", rr.Points3D.from_fields(radii=[LIVE_JOINT], show_labels=False), static=True
        )
        rec.log(f"{stream}/performer/bones", rr.LineStrips3D.from_fields(radii=[LIVE_BONE], colors=[LIVE]), static=True)
        rec.log(
            f"{stream}/world/path", rr.LineStrips3D.from_fields(radii=[0.008], colors=[(90, 110, 150)]), static=True
        )
        rec.log(
            f"{stream}/pose_space",
            rr.AnnotationContext(
                [rr.AnnotationInfo(id=i, label=f"cluster {i}", color=c) for i, c in enumerate(self.colours)]
            ),
            static=True,
        )
        for name, colour in (
            ("score", (80, 160, 255)),
            ("motion_energy", (120, 220, 120)),
            ("pca_dims", (200, 200, 80)),
            ("latency_ms", (255, 120, 80)),
            ("frames_per_s", (160, 160, 160)),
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
        height = None
        if stream in self.streams:  # a new instance or skeleton: same tab
            self._flush(stream)
            height = self.streams[stream].height
        self.streams[stream] = _StreamView(
            fps=fps, scale=metres_per_unit, pairs=bone_pairs(skeleton.parents), height=height
        )

    def frames(
        self, stream: str, seq: np.ndarray, positions: np.ndarray, y: np.ndarray, labels: np.ndarray, pca_dims: int
    ) -> None:
        """One processed batch: seq (n,), positions (n, J, 3), PCA coordinates y (n, d), clusters (n,).
        Buffered: every frame is logged, in columns, at most ``FLUSH_HZ`` times a second."""
        st = self.streams[stream]
        y3 = np.zeros((len(seq), 3))
        y3[:, : min(3, y.shape[1])] = y[:, :3]
        st.frames.append(
            _Frames(np.array(seq), np.array(positions, dtype=np.float32), y3, np.array(labels), float(pca_dims))
        )
        st.buffered += len(seq)
        self._maybe_flush(stream)

    def timing(self, stream: str, seq: np.ndarray, latency_ms: np.ndarray, rate: float) -> None:
        """Processing latency per frame, and the frames per second the batch was processed at."""
        self.streams[stream].timing.append(_Timing(np.array(seq), np.array(latency_ms), np.full(len(seq), rate)))

    def scores(self, stream: str, seq: np.ndarray, scores: np.ndarray) -> None:
        """Cosine scores, known one frame after their frame."""
        self.streams[stream].scores.append(_Scores(np.array(seq), np.array(scores)))

    def _maybe_flush(self, stream: str) -> None:
        now = time.perf_counter()
        st = self.streams[stream]
        if now - st.flushed >= 1.0 / FLUSH_HZ or st.buffered >= 4096:
            self.flush(stream)
            st.flushed = now

    def flush(self, stream: str | None = None) -> None:
        """Send what is buffered (all streams by default)."""
        for name in [stream] if stream else list(self.streams):
            self._flush(name)

    def _columns(self, seq: np.ndarray, fps: float) -> list:
        rr = self.rr
        return [rr.TimeColumn("frame", sequence=seq), rr.TimeColumn("stream_time", duration=seq / fps)]

    def _at(self, seq: int, fps: float) -> None:
        self.rec.set_time("frame", sequence=int(seq))
        self.rec.set_time("stream_time", duration=float(seq / fps))

    def _flush(self, stream: str) -> None:
        rr, rec = self.rr, self.rec
        st = self.streams[stream]
        fps = st.fps
        if st.frames:
            seq = np.concatenate([b.seq for b in st.frames])
            positions = np.concatenate([b.positions for b in st.frames]) * np.float32(st.scale)  # metres
            y3 = np.concatenate([b.y3 for b in st.frames])
            labels = np.concatenate([b.labels for b in st.frames]).astype(int)
            dims = np.concatenate([np.full(len(b.seq), b.pca_dims) for b in st.frames])
            st.frames.clear()
            st.buffered = 0
            n, j = positions.shape[:2]
            times = self._columns(seq, fps)
            ground = ground_point(positions)
            local = positions - ground[:, None].astype(np.float32)
            rec.send_columns(f"{stream}/performer", indexes=times, columns=rr.Transform3D.columns(translation=ground))
            rec.send_columns(
                f"{stream}/performer/skeleton",
                indexes=times,
                columns=rr.Points3D.columns(
                    positions=local.reshape(-1, 3),
                    keypoint_ids=np.tile(np.arange(j), n),
                    class_ids=np.zeros(n * j, dtype=np.uint16),
                ).partition(np.full(n, j)),
            )
            b = len(st.pairs)
            rec.send_columns(
                f"{stream}/performer/bones",
                indexes=times,
                columns=rr.LineStrips3D.columns(strips=segments(bones(local, st.pairs).reshape(-1, 2, 3))).partition(
                    np.full(n, b)
                ),
            )
            # motion energy: mean joint speed in m/s, against the previous frame
            prev = st.last_pos if st.last_pos is not None else positions[0]
            step = np.diff(np.concatenate([prev[None], positions]), axis=0)
            energy = np.linalg.norm(step, axis=2).mean(axis=1) * fps
            st.last_pos = positions[-1]
            for name, values in (("motion_energy", energy), ("pca_dims", dims)):
                rec.send_columns(f"{stream}/series/{name}", indexes=times, columns=rr.Scalars.columns(scalars=values))
            # the cluster lanes: each frame at its cluster id's height, in that cluster's colour
            rec.send_columns(
                f"{stream}/series/cluster",
                indexes=times,
                columns=[
                    *rr.Scalars.columns(scalars=labels.astype(float)),
                    *rr.SeriesPoints.columns(colors=_CLUSTER_RGBA[labels % len(_CLUSTER_RGBA)]),
                ],
            )
            # snapshots: the pose space's recent frames and the current frame's trail, the floor path
            st.recent_y = np.concatenate([st.recent_y, y3])[-RECENT:]
            st.recent_label = np.concatenate([st.recent_label, labels])[-RECENT:]
            st.path = np.concatenate([st.path, ground])[-max(2, int(PATH_SECONDS * fps)) :]
            self._at(int(seq[-1]), fps)
            rec.log(f"{stream}/pose_space/frames", rr.Points3D(st.recent_y, class_ids=st.recent_label, radii=0.05))
            rec.log(f"{stream}/pose_space/trail", rr.LineStrips3D([st.recent_y[-TRAIL:]], colors=[(255, 255, 255)]))
            rec.log(f"{stream}/world/path", rr.LineStrips3D.from_fields(strips=[st.path]))
            if st.height is None:  # the stream's first frames: its tab, with the cameras placed for its size
                st.height = height_of(positions[0])
                self.send_blueprint()
        if st.timing:
            seq = np.concatenate([b.seq for b in st.timing])
            latency = np.concatenate([b.latency_ms for b in st.timing])
            rate = np.concatenate([b.rate for b in st.timing])
            st.timing.clear()
            rec.send_columns(
                f"{stream}/series/latency_ms",
                indexes=self._columns(seq, fps),
                columns=rr.Scalars.columns(scalars=latency),
            )
            ok = np.isfinite(rate)
            if ok.any():
                rec.send_columns(
                    f"{stream}/series/frames_per_s",
                    indexes=self._columns(seq[ok], fps),
                    columns=rr.Scalars.columns(scalars=rate[ok]),
                )
        if st.scores:
            seq = np.concatenate([b.seq for b in st.scores])
            scores = np.concatenate([b.scores for b in st.scores])
            st.scores.clear()
            ok = ~np.isnan(scores)
            if ok.any():
                rec.send_columns(
                    f"{stream}/series/score",
                    indexes=self._columns(seq[ok], fps),
                    columns=rr.Scalars.columns(scalars=scores[ok]),
                )

    def refit(self, stream: str, seq: int, centres: np.ndarray) -> None:
        self._flush(stream)  # frames before the refit were labelled by the old centres
        c3 = np.zeros((len(centres), 3))
        c3[:, : min(3, centres.shape[1])] = centres[:, :3]
        self._at(seq, self.streams[stream].fps)
        self.rec.log(
            f"{stream}/pose_space/centres",
            self.rr.Points3D(
                c3, class_ids=np.arange(len(centres)), radii=0.25, labels=[f"{i}" for i in range(len(centres))]
            ),
        )

    def events(self, events: list[LiveEvent]) -> None:
        rr, rec = self.rr, self.rec
        for e in events:
            st = self.streams.get(e.stream)
            if st is None:
                continue
            self._flush(e.stream)
            self._at(e.seq, st.fps)
            rec.set_time("stream_time", duration=float(e.time))
            if not isinstance(e, KeyframeEvent):
                self._candidate(e, st)
                continue
            if e.candidate is not None and st.pending.pop(e.candidate, None) is not None:
                st.candidate_score.pop(e.candidate, None)
                self._candidates(e.stream, st)
            st.recent_keys.append(_Key(int(e.seq), float(e.time), int(e.cluster), np.asarray(e.pose) * st.scale))
            st.keys += 1
            self._ghosts(e.stream, st)
            self._strip(e.stream, st)
            score = "-" if e.score is None else f"{e.score:.3f}"
            rec.log(
                f"{e.stream}/log",
                rr.TextLog(
                    f"keyframe {e.seq} t={e.time:.3f}s cluster {e.cluster} score {score} "
                    f"segment {e.segment_start}-{e.segment_end} latency {e.latency_frames} frames"
                ),
            )
            rec.log(
                f"{e.stream}/series/keyframe",
                rr.Scalars(0.0 if e.score is None else e.score),
                rr.SeriesPoints(colors=[cluster_colour(e.cluster)]),
            )
            rec.log(f"{e.stream}/series/retracts_per_key", rr.Scalars(st.retracts / st.keys))

    def _candidate(self, e: CandidateEvent | RetractEvent, st: _StreamView) -> None:
        """A candidate appears (a faint ghost, a cross on the score plot) or is withdrawn."""
        rr, rec = self.rr, self.rec
        if isinstance(e, CandidateEvent):
            value = 0.0 if e.score is None else e.score
            st.pending[e.id] = _Key(int(e.seq), float(e.time), int(e.cluster), np.asarray(e.pose) * st.scale)
            st.candidate_score[e.id] = value
            rec.log(
                f"{e.stream}/series/candidate", rr.Scalars(value), rr.SeriesPoints(colors=[cluster_colour(e.cluster)])
            )
            rec.log(f"{e.stream}/series/candidate_ms", rr.Scalars(e.latency_ms))
        else:
            st.retracts += 1
            st.pending.pop(e.id, None)
            rec.log(f"{e.stream}/series/retracted", rr.Scalars(st.candidate_score.pop(e.id, 0.0)))
        self._candidates(e.stream, st)

    def _candidates(self, stream: str, st: _StreamView) -> None:
        """The pending candidates, faint: one entity re-logged at every change."""
        if not st.pending:
            self.rec.log(f"{stream}/candidates", self.rr.Clear(recursive=False))
            return
        keys = list(st.pending.values())
        b = len(st.pairs)
        colours = [(*fade(cluster_colour(k.cluster), 0, 1), 110) for k in keys]
        self.rec.log(
            f"{stream}/candidates",
            self.rr.LineStrips3D(
                segments(bones(np.stack([k.pose for k in keys]), st.pairs).reshape(-1, 2, 3)),
                colors=np.repeat(colours, b, axis=0),
                radii=GHOST_BONE,
            ),
        )

    def _ghosts(self, stream: str, st: _StreamView) -> None:
        """The last GHOSTS keys where they happened, newest first: the current one in its cluster's
        colour, older ones grey and fading; one entity re-logged at each key, so the view never piles up."""
        recent = list(st.recent_keys)[-GHOSTS:][::-1]
        b = len(st.pairs)
        colours = [cluster_colour(recent[0].cluster)] + [fade(GHOST, age, GHOSTS) for age in range(1, len(recent))]
        radii = [KEY_BONE] + [GHOST_BONE] * (len(recent) - 1)
        self.rec.log(
            f"{stream}/ghosts",
            self.rr.LineStrips3D(
                segments(bones(np.stack([k.pose for k in recent]), st.pairs).reshape(-1, 2, 3)),
                colors=np.repeat(colours, b, axis=0),
                radii=np.repeat(radii, b),
            ),
        )

    def _strip(self, stream: str, st: _StreamView) -> None:
        """The film strip: the last STRIP key poses side by side, oldest first, each in its cluster's
        colour and labelled with its time and cluster (one entity for the bones, one for the labels)."""
        rr = self.rr
        keys = list(st.recent_keys)[-STRIP:]
        height = st.height or 1.7
        poses = strip_layout(np.stack([k.pose for k in keys]), STRIP_SPACING * height)
        colours = [cluster_colour(k.cluster) for k in keys]
        labels = [f"{k.time:.2f} s · cluster {k.cluster}" for k in keys]
        figure, names = strip_figure(rr, poses, st.pairs, colours, labels, height)
        self.rec.log(f"{stream}/strip/bones", figure)
        self.rec.log(f"{stream}/strip/labels", names)

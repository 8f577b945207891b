"""The Rerun sink (a :class:`~stream.live.ports.ViewSink`): what the monitor sees, logged to a
``RecordingStream`` it is given.

The processor never imports rerun; the monitor hands this sink each stream's
skeleton, every processed batch (positions, PCA coordinates, clusters,
scores), every refit (the K-means centres) and every keyframe event. Batches
go out with ``send_columns`` (one call per entity for the whole batch), so
logging keeps up at any rate the processor does: every frame is logged, and
buffered frames go out at most ``FLUSH_HZ`` times a second (the pose-space
cloud is a snapshot per flush).

Entity tree, per stream ``<s>``, on timelines ``frame`` (sequence) and
``stream_time`` (duration)::

    <s>/skeleton            Points3D with keypoint ids, in metres, +Y up; bones from the AnnotationContext
    <s>/keyframes/<n>       each keyframe's pose, a ghost skeleton kept from its time on
    <s>/log                 TextLog, one line per keyframe
    <s>/pose_space/frames   first three PCA coordinates of recent frames, coloured by cluster
    <s>/pose_space/trail    the current frame's recent path
    <s>/pose_space/centres  K-means centres, after each refit
    <s>/series/<name>       score, motion_energy, cluster, pca_dims, latency_ms, frames_per_s, keyframe
"""

from __future__ import annotations

import colorsys
import time
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from stream.live.events import KeyframeEvent

__all__ = ["RerunSink", "blueprint", "cluster_colours"]

TRAIL = 24  # frames in the pose-space trail
FLUSH_HZ = 30.0  # buffered frames go out at most this often (every frame is logged; snapshots decimate)
RECENT = 600  # frames of pose space shown at a time (5 s at 120 Hz)


def cluster_colours(k: int = 64) -> list[tuple[int, int, int]]:
    """Fixed, well-separated colours by cluster id (golden-ratio hues), stable across refits."""
    rgb = [colorsys.hsv_to_rgb((i * 0.618034) % 1.0, 0.75, 0.95) for i in range(k)]
    return [(int(255 * r), int(255 * g), int(255 * b)) for r, g, b in rgb]


def blueprint(streams: list[str]):
    """The layout: the 3D skeleton large; pose space, the time series (the last 10 s, one plot per
    unit: the selection signal with its keys, the cluster id, the motion energy, the latency and the
    rate) and the log beside it."""
    import rerun.blueprint as rrb

    first = streams[0] if streams else "mocap"
    window = rrb.VisibleTimeRange(
        "stream_time",
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-10.0),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    # one plot per unit, so that no signal is a flat line beside another's scale
    plots = (
        ("selection: cosine score, keys", ("score", "keyframe")),
        ("cluster", ("cluster",)),
        ("motion energy, m/s", ("motion_energy",)),
        ("latency, ms", ("latency_ms",)),
        ("rate, frames/s", ("frames_per_s",)),
    )
    series = [
        rrb.TimeSeriesView(
            name=name,
            origin=f"/{first}/series",
            contents=[f"/{first}/series/{entity}" for entity in entities],
            time_ranges=[window],
        )
        for name, entities in plots
    ]
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="performer",
                origin="/",
                contents=[f"/{s}/skeleton" for s in streams] + [f"/{s}/keyframes/**" for s in streams],
            ),
            rrb.Vertical(
                rrb.Spatial3DView(name="pose space", origin=f"/{first}/pose_space"),
                rrb.Vertical(*series, name="time series"),
                rrb.TextLogView(name="keyframes", origin="/", contents=[f"/{s}/log" for s in streams]),
                row_shares=[2, 3, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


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


@dataclass
class _StreamView:
    """One stream's state in the view: its rate and scale, what waits to be sent, what is shown."""

    fps: float
    scale: float  # metres per file unit
    keys: int = 0
    recent_y: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    recent_label: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    last_pos: np.ndarray | None = None
    frames: list[_Frames] = field(default_factory=list)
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
        self.rec.send_blueprint(blueprint(list(self.streams)))

    def skeleton(self, stream: str, skeleton, fps: float, metres_per_unit: float) -> None:
        rr, rec = self.rr, self.rec
        bones = [(int(p), j) for j, p in enumerate(skeleton.parents) if p >= 0]
        rec.log(f"{stream}", rr.ViewCoordinates.RIGHT_HAND_Y_UP, static=True)
        rec.log(
            f"{stream}/skeleton",
            rr.AnnotationContext(
                [
                    rr.ClassDescription(
                        info=rr.AnnotationInfo(id=0, label=stream, color=(200, 200, 210)),
                        keypoint_annotations=[rr.AnnotationInfo(id=j, label=n) for j, n in enumerate(skeleton.names)],
                        keypoint_connections=bones,
                    )
                ]
            ),
            static=True,
        )
        rec.log(
            f"{stream}/keyframes",
            rr.AnnotationContext(
                [
                    rr.ClassDescription(
                        info=rr.AnnotationInfo(id=1, label="keyframe", color=(255, 170, 40)), keypoint_connections=bones
                    )
                ]
            ),
            static=True,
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
            ("cluster", (220, 120, 220)),
            ("pca_dims", (200, 200, 80)),
            ("latency_ms", (255, 120, 80)),
            ("frames_per_s", (160, 160, 160)),
        ):
            rec.log(f"{stream}/series/{name}", rr.SeriesLines(colors=[colour], names=[name]), static=True)
        rec.log(
            f"{stream}/series/keyframe",
            rr.SeriesPoints(colors=[(255, 170, 40)], names=["keyframe"], marker_sizes=[6.0]),
            static=True,
        )
        if stream in self.streams:
            self._flush(stream)
        self.streams[stream] = _StreamView(fps=fps, scale=metres_per_unit)
        self.send_blueprint()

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
        if now - st.flushed >= 1.0 / FLUSH_HZ or sum(len(b.seq) for b in st.frames) >= 4096:
            self.flush(stream)
            st.flushed = now

    def flush(self, stream: str | None = None) -> None:
        """Send what is buffered (all streams by default)."""
        for name in [stream] if stream else list(self.streams):
            self._flush(name)

    def _columns(self, seq: np.ndarray, fps: float) -> list:
        rr = self.rr
        return [rr.TimeColumn("frame", sequence=seq), rr.TimeColumn("stream_time", duration=seq / fps)]

    def _flush(self, stream: str) -> None:
        rr, rec = self.rr, self.rec
        st = self.streams[stream]
        fps = st.fps
        if st.frames:
            seq = np.concatenate([b.seq for b in st.frames])
            positions = np.concatenate([b.positions for b in st.frames])
            y3 = np.concatenate([b.y3 for b in st.frames])
            labels = np.concatenate([b.labels for b in st.frames])
            dims = np.concatenate([np.full(len(b.seq), b.pca_dims) for b in st.frames])
            st.frames.clear()
            n, j = positions.shape[:2]
            times = self._columns(seq, fps)
            rec.send_columns(
                f"{stream}/skeleton",
                indexes=times,
                columns=rr.Points3D.columns(
                    positions=positions.reshape(-1, 3) * st.scale,
                    keypoint_ids=np.tile(np.arange(j), n),
                    class_ids=np.zeros(n * j, dtype=np.uint16),
                ).partition(np.full(n, j)),
            )
            # motion energy: mean joint speed in m/s, against the previous frame
            prev = st.last_pos if st.last_pos is not None else positions[0]
            step = np.diff(np.concatenate([prev[None], positions]), axis=0)
            energy = np.linalg.norm(step, axis=2).mean(axis=1) * fps * st.scale
            st.last_pos = positions[-1]
            for name, values in (("motion_energy", energy), ("cluster", labels.astype(float)), ("pca_dims", dims)):
                rec.send_columns(f"{stream}/series/{name}", indexes=times, columns=rr.Scalars.columns(scalars=values))
            # pose space: the recent frames (one snapshot per flush) and the current frame's trail
            st.recent_y = np.concatenate([st.recent_y, y3])[-RECENT:]
            st.recent_label = np.concatenate([st.recent_label, labels])[-RECENT:]
            rec.set_time("frame", sequence=int(seq[-1]))
            rec.set_time("stream_time", duration=float(seq[-1] / fps))
            rec.log(f"{stream}/pose_space/frames", rr.Points3D(st.recent_y, class_ids=st.recent_label, radii=0.05))
            rec.log(f"{stream}/pose_space/trail", rr.LineStrips3D([st.recent_y[-TRAIL:]], colors=[(255, 255, 255)]))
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
        fps = self.streams[stream].fps
        self.rec.set_time("frame", sequence=int(seq))
        self.rec.set_time("stream_time", duration=float(seq / fps))
        self.rec.log(
            f"{stream}/pose_space/centres",
            self.rr.Points3D(
                c3, class_ids=np.arange(len(centres)), radii=0.25, labels=[f"{i}" for i in range(len(centres))]
            ),
        )

    def events(self, events: list[KeyframeEvent]) -> None:
        rr, rec = self.rr, self.rec
        for e in events:
            st = self.streams.get(e.stream)
            if st is None:
                continue
            self._flush(e.stream)
            rec.set_time("frame", sequence=int(e.seq))
            rec.set_time("stream_time", duration=float(e.time))
            pose = np.asarray(e.pose) * st.scale
            rec.log(
                f"{e.stream}/keyframes/{st.keys}",
                rr.Points3D(pose, keypoint_ids=np.arange(len(pose)), class_ids=np.ones(len(pose), dtype=np.uint16)),
            )
            st.keys += 1
            score = "-" if e.score is None else f"{e.score:.3f}"
            rec.log(
                f"{e.stream}/log",
                rr.TextLog(
                    f"keyframe {e.seq} t={e.time:.3f}s cluster {e.cluster} score {score} "
                    f"segment {e.segment_start}-{e.segment_end} latency {e.latency_frames} frames"
                ),
            )
            rec.log(f"{e.stream}/series/keyframe", rr.Scalars(0.0 if e.score is None else e.score))

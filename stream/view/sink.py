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
    <s>/pose_space/frames        first three PCA coordinates of recent frames, coloured by cluster, the
                                 oldest faded, centred and scaled to their current spread (followed
                                 smoothly) so that they fill the box
    <s>/pose_space/bounds        that box, static: the view frames it on any clip
    <s>/pose_space/trail         the current frame's recent path
    <s>/pose_space/centres       K-means centres, labelled by cluster id, on the same scale
    <s>/series/error, price      the error selector's signal (stream.view.signals): each frame's
                                 reconstruction error by the committed keys and the key price, cm
    <s>/series/score             the thesis rule's: the cosine score
    <s>/series/keyframe          the keys on the selection plot, in their cluster's colour;
                                 <s>/series/candidate each candidate as a cross where it was announced,
                                 <s>/series/retracted a grey cross over it when it is withdrawn
    <s>/series/cluster           the cluster lanes: each frame at its cluster id's height, in its colour
    <s>/series/<name>            motion_energy, latency_ms, frames_per_s, pca_dims, candidate_ms (a
                                 candidate's frame to its announcement), retracts_per_key
"""

from __future__ import annotations

import time

import numpy as np

from stream.live.config import ProcessorConfig
from stream.live.events import CandidateEvent, KeyframeEvent, LiveEvent, RetractEvent
from stream.live.selector import ErrorParams
from stream.view.figures import (
    GHOST,
    aged_colours,
    bone_pairs,
    bones,
    cluster_colour,
    cluster_colours,
    fade,
    ground_point,
    height_of,
    in_box,
    pose_frame,
    strip_layout,
)
from stream.view.layout import (
    GHOST_BONE,
    GHOSTS,
    KEY_BONE,
    PATH_SECONDS,
    RECENT,
    STRIP,
    STRIP_SPACING,
    TRAIL,
    blueprint,
    log_styles,
    segments,
    strip_figure,
)
from stream.view.signals import SIGNALS, KeyedError
from stream.view.state import Frames, Key, Scores, StreamView, Timing

__all__ = ["FLUSH_HZ", "RerunSink"]

FLUSH_HZ = 30.0  # buffered frames go out at most this often (every frame is logged; snapshots decimate)
#: Cluster colours as Rerun packs them (0xRRGGBBAA), indexed by cluster id.
_CLUSTER_RGBA = np.array([(r << 24) | (g << 16) | (b << 8) | 255 for r, g, b in cluster_colours()], dtype=np.uint32)


class RerunSink:
    """Logs streams to ``recording`` (a ``rerun.RecordingStream``; never the global one). ``config``: the
    monitor's processor configuration, whose selector's signal the selection plot shows (default: the
    default selector's)."""

    def __init__(self, recording, config: ProcessorConfig | None = None) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = recording
        self.streams: dict[str, StreamView] = {}
        self.colours = cluster_colours()
        config = config or ProcessorConfig()
        self.signal = SIGNALS[config.selector.name]
        params = config.selector
        self.key_error = params.key_error if isinstance(params, ErrorParams) else None

    def send_blueprint(self) -> None:
        heights = {s: v.height for s, v in self.streams.items() if v.height is not None}
        rates = {s: self.streams[s].fps for s in heights}
        self.rec.send_blueprint(blueprint(list(heights), heights, rates, self.signal))

    def skeleton(self, stream: str, skeleton, fps: float, metres_per_unit: float) -> None:
        log_styles(self.rr, self.rec, stream, skeleton.names, self.colours)
        height = None
        if stream in self.streams:  # a new instance or skeleton: same tab
            self._flush(stream)
            height = self.streams[stream].height
        errors = KeyedError(np.flatnonzero(~skeleton.end_site)) if self.key_error is not None else None
        self.streams[stream] = StreamView(
            fps=fps, scale=metres_per_unit, pairs=bone_pairs(skeleton.parents), height=height, errors=errors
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
            Frames(np.array(seq), np.array(positions, dtype=np.float32), y3, np.array(labels), float(pca_dims))
        )
        st.buffered += len(seq)
        if st.errors is not None:
            self._errors(st, *st.errors.frames(seq, positions))
        self._maybe_flush(stream)

    def _errors(self, st: StreamView, seq: np.ndarray, error: np.ndarray) -> None:
        """Reconstruction errors (file units) of frames the keys now rebuild, buffered as the signal in cm."""
        if len(seq):
            st.scores.append(Scores(seq, error * (100.0 * st.scale)))

    def timing(self, stream: str, seq: np.ndarray, latency_ms: np.ndarray, rate: float) -> None:
        """Processing latency per frame, and the frames per second the batch was processed at."""
        self.streams[stream].timing.append(Timing(np.array(seq), np.array(latency_ms), np.full(len(seq), rate)))

    def scores(self, stream: str, seq: np.ndarray, scores: np.ndarray) -> None:
        """Cosine scores, known one frame after their frame: the signal unless the selector has its own."""
        if self.signal.entity == "score":
            self.streams[stream].scores.append(Scores(np.array(seq), np.array(scores)))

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
        st = self.streams[stream]
        if st.frames:
            self._flush_frames(stream, st)
        if st.timing:
            self._flush_timing(stream, st)
        if st.scores:
            self._flush_scores(stream, st)

    def _flush_frames(self, stream: str, st: StreamView) -> None:
        """The buffered frames: the performer and its bones in columns, the series they feed, then
        the snapshots (pose space, the floor path); the stream's tab at its first frames."""
        fps = st.fps
        seq = np.concatenate([b.seq for b in st.frames])
        positions = np.concatenate([b.positions for b in st.frames]) * np.float32(st.scale)  # metres
        y3 = np.concatenate([b.y3 for b in st.frames])
        labels = np.concatenate([b.labels for b in st.frames]).astype(int)
        dims = np.concatenate([np.full(len(b.seq), b.pca_dims) for b in st.frames])
        st.frames.clear()
        st.buffered = 0
        times = self._columns(seq, fps)
        ground = ground_point(positions)
        self._send_performer(stream, st, times, positions, ground)
        self._send_frame_series(stream, st, times, positions, labels, dims)
        # snapshots: the pose space's recent frames and the current frame's trail, the floor path
        rr, rec = self.rr, self.rec
        st.recent_y = np.concatenate([st.recent_y, y3])[-RECENT:]
        st.recent_label = np.concatenate([st.recent_label, labels])[-RECENT:]
        st.path = np.concatenate([st.path, ground])[-max(2, int(PATH_SECONDS * fps)) :]
        self._at(int(seq[-1]), fps)
        self._send_pose_space(stream, st)
        rec.log(f"{stream}/world/path", rr.LineStrips3D.from_fields(strips=[st.path]))
        if st.height is None:  # the stream's first frames: its tab, with the cameras placed for its size
            st.height = height_of(positions[0])
            self.send_blueprint()

    def _send_performer(
        self, stream: str, st: StreamView, times: list, positions: np.ndarray, ground: np.ndarray
    ) -> None:
        """Frames (n, J, 3) in metres: the ground point's transform, the joints and the bones relative to it."""
        rr, rec = self.rr, self.rec
        n, j = positions.shape[:2]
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
        strips = segments(bones(local, st.pairs).reshape(-1, 2, 3))
        rec.send_columns(
            f"{stream}/performer/bones",
            indexes=times,
            columns=rr.LineStrips3D.columns(strips=strips).partition(np.full(n, len(st.pairs))),
        )

    def _send_frame_series(
        self, stream: str, st: StreamView, times: list, positions: np.ndarray, labels: np.ndarray, dims: np.ndarray
    ) -> None:
        """The per-frame series: motion energy, the PCA dimension, the cluster lanes."""
        rr, rec = self.rr, self.rec
        # motion energy: mean joint speed in m/s, against the previous frame
        prev = st.last_pos if st.last_pos is not None else positions[0]
        step = np.diff(np.concatenate([prev[None], positions]), axis=0)
        energy = np.linalg.norm(step, axis=2).mean(axis=1) * st.fps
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

    def _flush_timing(self, stream: str, st: StreamView) -> None:
        rr, rec = self.rr, self.rec
        seq = np.concatenate([b.seq for b in st.timing])
        latency = np.concatenate([b.latency_ms for b in st.timing])
        rate = np.concatenate([b.rate for b in st.timing])
        st.timing.clear()
        indexes = self._columns(seq, st.fps)
        rec.send_columns(f"{stream}/series/latency_ms", indexes=indexes, columns=rr.Scalars.columns(scalars=latency))
        ok = np.isfinite(rate)
        if ok.any():
            rec.send_columns(
                f"{stream}/series/frames_per_s",
                indexes=self._columns(seq[ok], st.fps),
                columns=rr.Scalars.columns(scalars=rate[ok]),
            )

    def _flush_scores(self, stream: str, st: StreamView) -> None:
        seq = np.concatenate([b.seq for b in st.scores])
        scores = np.concatenate([b.scores for b in st.scores])
        st.scores.clear()
        ok = ~np.isnan(scores)
        if ok.any():
            indexes = self._columns(seq[ok], st.fps)
            columns = self.rr.Scalars.columns(scalars=scores[ok])
            self.rec.send_columns(f"{stream}/series/{self.signal.entity}", indexes=indexes, columns=columns)
            if self.key_error is not None and st.height is not None:  # the price: a second at this error
                price = np.full(int(ok.sum()), 100.0 * self.key_error * st.height)
                self.rec.send_columns(
                    f"{stream}/series/price", indexes=indexes, columns=self.rr.Scalars.columns(scalars=price)
                )

    def _send_pose_space(self, stream: str, st: StreamView) -> None:
        """The recent frames, their trail and the centres, divided by the current spread."""
        rr, rec = self.rr, self.rec
        st.box = pose_frame(st.recent_y, st.box)
        y = in_box(st.recent_y, st.box)
        colours = aged_colours(st.recent_label)  # and the ids: hovering a point names its cluster
        points = rr.Points3D(y, colors=colours, class_ids=st.recent_label, radii=0.018)
        rec.log(f"{stream}/pose_space/frames", points)
        rec.log(f"{stream}/pose_space/trail", rr.LineStrips3D([y[-TRAIL:]], colors=[(255, 255, 255)]))
        if st.centres is not None:
            k = len(st.centres)
            rec.log(
                f"{stream}/pose_space/centres",
                rr.Points3D(
                    in_box(st.centres, st.box), class_ids=np.arange(k), radii=0.05, labels=[f"{i}" for i in range(k)]
                ),
            )

    def refit(self, stream: str, seq: int, centres: np.ndarray) -> None:
        self._flush(stream)  # frames before the refit were labelled by the old centres
        st = self.streams[stream]
        st.centres = np.zeros((len(centres), 3))
        st.centres[:, : min(3, centres.shape[1])] = centres[:, :3]
        self._at(seq, st.fps)
        self._send_pose_space(stream, st)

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
            if st.errors is not None:
                self._errors(st, *st.errors.key(e.seq, np.asarray(e.pose)))
            st.recent_keys.append(Key(int(e.seq), float(e.time), int(e.cluster), np.asarray(e.pose) * st.scale))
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
                rr.Scalars(self._mark(e.score)),
                rr.SeriesPoints(colors=[cluster_colour(e.cluster)]),
            )
            rec.log(f"{e.stream}/series/retracts_per_key", rr.Scalars(st.retracts / st.keys))

    def _candidate(self, e: CandidateEvent | RetractEvent, st: StreamView) -> None:
        """A candidate appears (a faint ghost, a cross on the selection plot) or is withdrawn."""
        rr, rec = self.rr, self.rec
        if isinstance(e, CandidateEvent):
            value = self._mark(e.score)
            st.pending[e.id] = Key(int(e.seq), float(e.time), int(e.cluster), np.asarray(e.pose) * st.scale)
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

    def _mark(self, score: float | None) -> float:
        """Where a key or candidate sits on the selection plot: at its cosine score, or at no error."""
        return 0.0 if score is None or self.signal.entity == "error" else score

    def _candidates(self, stream: str, st: StreamView) -> None:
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

    def _ghosts(self, stream: str, st: StreamView) -> None:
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

    def _strip(self, stream: str, st: StreamView) -> None:
        """The film strip: the last STRIP key poses side by side, oldest first, each in its cluster's
        colour and labelled with its time and cluster (one entity for the bones, one for the labels)."""
        rr = self.rr
        keys = list(st.recent_keys)[-STRIP:]
        height = st.height or 1.7
        poses = strip_layout(np.stack([k.pose for k in keys]), STRIP_SPACING * height)
        colours = [cluster_colour(k.cluster) for k in keys]
        labels = [f"{k.time:.2f} s · {k.cluster}" for k in keys]  # short: the strip is narrow in a browser
        figure, names = strip_figure(rr, poses, st.pairs, colours, labels, height)
        self.rec.log(f"{stream}/strip/bones", figure)
        self.rec.log(f"{stream}/strip/labels", names)

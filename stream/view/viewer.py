"""Rerun sink: what the monitor sees, logged to a ``RecordingStream`` it is given.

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
    """The layout: the 3D skeleton large; pose space, time series (the last 10 s) and the log beside it."""
    import rerun.blueprint as rrb

    first = streams[0] if streams else "mocap"
    window = rrb.VisibleTimeRange(
        "stream_time",
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-10.0),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                name="performer",
                origin="/",
                contents=[f"/{s}/skeleton" for s in streams] + [f"/{s}/keyframes/**" for s in streams],
            ),
            rrb.Vertical(
                rrb.Spatial3DView(name="pose space", origin=f"/{first}/pose_space"),
                rrb.TimeSeriesView(name="time series", origin=f"/{first}/series", time_ranges=[window]),
                rrb.TextLogView(name="keyframes", origin="/", contents=[f"/{s}/log" for s in streams]),
                row_shares=[2, 2, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=True,
    )


class RerunSink:
    """Logs streams to ``recording`` (a ``rerun.RecordingStream``; never the global one)."""

    def __init__(self, recording) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = recording
        self.streams: dict[str, dict] = {}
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
        self.streams[stream] = {
            "joints": skeleton.n_joints,
            "fps": fps,
            "keys": 0,
            "scale": metres_per_unit,
            "recent_y": np.zeros((0, 3)),
            "recent_label": np.zeros(0, dtype=int),
            "last_pos": None,
            "buf": [],
            "timing": [],
            "scores": [],
            "flushed": 0.0,
        }
        self.send_blueprint()

    def frames(
        self, stream: str, seq: np.ndarray, positions: np.ndarray, y: np.ndarray, labels: np.ndarray, pca_dims: int
    ) -> None:
        """One processed batch: seq (n,), positions (n, J, 3), PCA coordinates y (n, d), clusters (n,).
        Buffered: every frame is logged, in columns, at most ``FLUSH_HZ`` times a second."""
        st = self.streams[stream]
        y3 = np.zeros((len(seq), 3))
        y3[:, : min(3, y.shape[1])] = y[:, :3]
        st["buf"].append((np.array(seq), np.array(positions, dtype=np.float32), y3, np.array(labels), float(pca_dims)))
        self._maybe_flush(stream)

    def timing(self, stream: str, seq: np.ndarray, latency_ms: np.ndarray, rate: float) -> None:
        """Processing latency per frame, and the frames per second the batch was processed at."""
        self.streams[stream]["timing"].append((np.array(seq), np.array(latency_ms), np.full(len(seq), rate)))

    def scores(self, stream: str, seq: np.ndarray, scores: np.ndarray) -> None:
        """Cosine scores, known one frame after their frame."""
        self.streams[stream]["scores"].append((np.array(seq), np.array(scores)))

    def _maybe_flush(self, stream: str) -> None:
        now = time.perf_counter()
        st = self.streams[stream]
        if now - st["flushed"] >= 1.0 / FLUSH_HZ or sum(len(b[0]) for b in st["buf"]) >= 4096:
            self.flush(stream)
            st["flushed"] = now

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
        fps = st["fps"]
        if st["buf"]:
            seq = np.concatenate([b[0] for b in st["buf"]])
            positions = np.concatenate([b[1] for b in st["buf"]])
            y3 = np.concatenate([b[2] for b in st["buf"]])
            labels = np.concatenate([b[3] for b in st["buf"]])
            dims = np.concatenate([np.full(len(b[0]), b[4]) for b in st["buf"]])
            st["buf"].clear()
            n, j = positions.shape[:2]
            times = self._columns(seq, fps)
            rec.send_columns(
                f"{stream}/skeleton",
                indexes=times,
                columns=rr.Points3D.columns(
                    positions=positions.reshape(-1, 3) * st["scale"],
                    keypoint_ids=np.tile(np.arange(j), n),
                    class_ids=np.zeros(n * j, dtype=np.uint16),
                ).partition(np.full(n, j)),
            )
            # motion energy: mean joint speed in m/s, against the previous frame
            prev = st["last_pos"] if st["last_pos"] is not None else positions[0]
            step = np.diff(np.concatenate([prev[None], positions]), axis=0)
            energy = np.linalg.norm(step, axis=2).mean(axis=1) * fps * st["scale"]
            st["last_pos"] = positions[-1]
            for name, values in (("motion_energy", energy), ("cluster", labels.astype(float)), ("pca_dims", dims)):
                rec.send_columns(f"{stream}/series/{name}", indexes=times, columns=rr.Scalars.columns(scalars=values))
            # pose space: the recent frames (one snapshot per flush) and the current frame's trail
            st["recent_y"] = np.concatenate([st["recent_y"], y3])[-RECENT:]
            st["recent_label"] = np.concatenate([st["recent_label"], labels])[-RECENT:]
            rec.set_time("frame", sequence=int(seq[-1]))
            rec.set_time("stream_time", duration=float(seq[-1] / fps))
            rec.log(
                f"{stream}/pose_space/frames", rr.Points3D(st["recent_y"], class_ids=st["recent_label"], radii=0.05)
            )
            rec.log(f"{stream}/pose_space/trail", rr.LineStrips3D([st["recent_y"][-TRAIL:]], colors=[(255, 255, 255)]))
        if st["timing"]:
            seq = np.concatenate([b[0] for b in st["timing"]])
            latency = np.concatenate([b[1] for b in st["timing"]])
            rate = np.concatenate([b[2] for b in st["timing"]])
            st["timing"].clear()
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
        if st["scores"]:
            seq = np.concatenate([b[0] for b in st["scores"]])
            scores = np.concatenate([b[1] for b in st["scores"]])
            st["scores"].clear()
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
        fps = self.streams[stream]["fps"]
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
            pose = np.asarray(e.pose) * st["scale"]
            rec.log(
                f"{e.stream}/keyframes/{st['keys']}",
                rr.Points3D(pose, keypoint_ids=np.arange(len(pose)), class_ids=np.ones(len(pose), dtype=np.uint16)),
            )
            st["keys"] += 1
            score = "-" if e.score is None else f"{e.score:.3f}"
            rec.log(
                f"{e.stream}/log",
                rr.TextLog(
                    f"keyframe {e.seq} t={e.time:.3f}s cluster {e.cluster} score {score} "
                    f"segment {e.segment_start}-{e.segment_end} latency {e.latency_frames} frames"
                ),
            )
            rec.log(f"{e.stream}/series/keyframe", rr.Scalars(0.0 if e.score is None else e.score))


RERUN_MODES = ("none", "spawn", "save", "serve", "connect")
#: Rerun's own defaults: the viewer's gRPC port and the web viewer's HTTP port.
VIEWER_PORT = 9876
WEB_VIEWER_PORT = 9090
#: How long a viewer gets to start listening, and to take what is left at exit.
START_TIMEOUT = 10.0
CLOSE_TIMEOUT = 1.0


class ViewerUnavailable(Exception):
    """The viewer could not be started or reached; ``str()`` is one line."""


def viewer_executable() -> str:
    """The ``rerun`` CLI installed with the package (beside ``sys.executable``: a venv's
    ``bin`` need not be on PATH), else the one on PATH."""
    import shutil
    import sys
    from pathlib import Path

    found = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if not found:
        raise ViewerUnavailable("no rerun executable beside this Python or on PATH (pip install rerun-sdk)")
    return found


def open_hint(path: str) -> str:
    """How to open a saved recording: the viewer command (as installed) and the browser variant."""
    import os

    try:
        exe = viewer_executable()
    except ViewerUnavailable:
        exe = "rerun"
    rel = os.path.relpath(exe)
    exe = rel if not rel.startswith("..") else exe
    return f"open it with `{exe} {path}`, or serve it to a browser with `{exe} --web-viewer --bind 127.0.0.1 {path}`"


def _listening(host: str, port: int, timeout: float = 0.5) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _wait_listening(host: str, port: int, seconds: float, process=None) -> None:
    """Return once ``host:port`` accepts connections; ViewerUnavailable after ``seconds`` or when
    ``process`` exits first."""
    import time

    deadline = time.monotonic() + seconds
    while not _listening(host, port):
        if process is not None and process.poll() is not None:
            raise ViewerUnavailable(f"the viewer exited at start (status {process.returncode}){_last_words(process)}")
        if time.monotonic() >= deadline:
            raise ViewerUnavailable(f"nothing listens on {host}:{port} after {seconds:g} s")
        time.sleep(0.05)


def _start_viewer(args: list[str]):
    """The viewer process (its own session: it outlives us, as ``rr.spawn``'s does); its stderr goes to a
    temporary file, so that a viewer that fails at start can say why."""
    import subprocess
    import tempfile

    errors = tempfile.TemporaryFile()
    process = subprocess.Popen(
        [viewer_executable(), *args],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=errors,
        start_new_session=True,
    )
    process.errors = errors  # type: ignore[attr-defined]
    return process


def _last_words(process) -> str:
    """The last line the viewer wrote to stderr, as ``: line`` (empty if none)."""
    import re

    errors = getattr(process, "errors", None)
    if errors is None:
        return ""
    errors.seek(0)
    lines = [
        re.sub(r"\x1b\[[0-9;]*m", "", line).strip()
        for line in errors.read()[-4000:].decode(errors="replace").splitlines()
    ]
    lines = [line for line in lines if line]
    return f": {lines[-1][:200]}" if lines else ""


def _grpc_address(url: str | None) -> tuple[str, int, str]:
    """(host, port, url) of a ``rerun+http://HOST:PORT/proxy`` URL (default: the local viewer)."""
    from urllib.parse import urlparse

    url = url or f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"
    u = urlparse(url)
    try:
        port = u.port or VIEWER_PORT
    except ValueError:
        raise ValueError(f"--rerun connect: bad URL {url!r}; expected rerun+http://HOST:PORT/proxy") from None
    if u.scheme not in ("rerun+http", "rerun+https", "rerun") or not u.hostname:
        raise ValueError(f"--rerun connect: bad URL {url!r}; expected rerun+http://HOST:PORT/proxy")
    return u.hostname, port, url


def _port(arg: str | None, mode: str) -> int:
    if not arg:
        return VIEWER_PORT
    try:
        port = int(arg)
    except ValueError:
        raise ValueError(f"--rerun {mode}: port {arg!r} is not a number") from None
    if not 0 < port < 65536:
        raise ValueError(f"--rerun {mode}: port {port} out of range")
    return port


_SERVED: list = []  # the `serve` mode's rerun processes, ended with us


def stop_served() -> None:
    """End the rerun servers of ``serve`` mode (the rerun script runs the viewer binary as a child: the
    whole process group). Registered at exit, and called by a caller that exits with :func:`os._exit`."""
    import os
    import signal

    while _SERVED:
        server = _SERVED.pop()
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGTERM)


def close_recording(rec, timeout: float = CLOSE_TIMEOUT) -> bool:
    """Flush and disconnect within about ``timeout`` seconds. False when that did not finish in time: the
    gRPC client of a viewer that went away waits 5 s for it, of one that never answers for ever (even at
    interpreter exit), so the work runs on a daemon thread and the caller should then end the process
    without waiting for it (:func:`os._exit`)."""
    if rec is None:
        return True
    import threading

    ok = []

    def close() -> None:
        try:
            rec.flush(timeout_sec=timeout)
        except RuntimeError:  # "Flush timed out - not all log messages were sent"
            return
        rec.disconnect()
        ok.append(True)

    worker = threading.Thread(target=close, name="rerun-close", daemon=True)
    worker.start()
    worker.join(timeout + 0.5)
    return bool(ok)


def open_recording(mode: str, arg: str | None = None, application_id: str = "kfm", blueprint_streams=None):
    """A ``RecordingStream`` for ``--rerun MODE [ARG]`` (None for ``none``), and a line saying where it goes.

    ``spawn [PORT]`` starts a native viewer (the ``rerun`` installed with the package) or uses one already
    listening on PORT (default 9876); ``save PATH`` writes an .rrd; ``serve [PORT]`` hosts a gRPC server and a web
    viewer, both on 127.0.0.1; ``connect URL`` streams to a running viewer (default: the local one).
    ValueError for a bad argument; :class:`ViewerUnavailable` when a viewer cannot be started or reached
    (within :data:`START_TIMEOUT`): the caller decides whether to go on without it.
    """
    if mode == "none":
        return None, ""
    if mode not in RERUN_MODES:
        raise ValueError(f"--rerun: unknown mode {mode!r}; one of {', '.join(RERUN_MODES)}")
    import os
    from pathlib import Path

    import rerun as rr

    bp = blueprint(blueprint_streams or [])
    if mode == "save":
        if not arg:
            raise ValueError("--rerun save needs a PATH")
        folder = Path(arg).resolve().parent
        if not folder.is_dir() or not os.access(folder, os.W_OK):
            raise ValueError(f"cannot save {arg}: {folder} is not a writable folder")
        rec = rr.RecordingStream(application_id)
        rec.save(arg, default_blueprint=bp)
        return rec, f"rerun: saving to {arg} ({open_hint(arg)})"
    if mode == "connect":
        host, port, url = _grpc_address(arg)
        if not _listening(host, port, timeout=1.0):
            raise ViewerUnavailable(f"no Rerun viewer listening at {url}")
        rec = rr.RecordingStream(application_id)
        rec.connect_grpc(url, default_blueprint=bp)
        return rec, f"rerun: connected to {url}"
    if mode == "spawn":
        port = _port(arg, "spawn")
        if not _listening("127.0.0.1", port):
            viewer = _start_viewer(
                ["--port", str(port), "--bind", "127.0.0.1", "--memory-limit", "75%", "--expect-data-soon"]
            )
            _wait_listening("127.0.0.1", port, START_TIMEOUT, viewer)
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        rec = rr.RecordingStream(application_id)
        rec.connect_grpc(url, default_blueprint=bp)
        return rec, f"rerun: viewer at {url}"
    # serve: rr.serve_web_viewer binds every interface; the rerun CLI takes --bind, so it hosts both the gRPC
    # server and the web viewer on 127.0.0.1, and the recording streams to it
    import atexit

    port = _port(arg, "serve")
    server = _start_viewer(
        ["--serve-web", "--bind", "127.0.0.1", "--port", str(port), "--web-viewer-port", str(WEB_VIEWER_PORT)]
    )
    _SERVED.append(server)
    if len(_SERVED) == 1:
        atexit.register(stop_served)
    _wait_listening("127.0.0.1", port, START_TIMEOUT, server)
    url = f"rerun+http://127.0.0.1:{port}/proxy"
    rec = rr.RecordingStream(application_id)
    rec.connect_grpc(url, default_blueprint=bp)
    return rec, (
        f"rerun: serving {url}; web viewer at http://127.0.0.1:{WEB_VIEWER_PORT}/?url={url} (until this process ends)"
    )

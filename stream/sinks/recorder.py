"""Recording what arrives: every stream, from any source, to ``DIR/<stream>.bvh`` as it comes, and its
keyframe events to ``DIR/<stream>.keys.jsonl``.

When the stream's frames carry local rotations (its skeleton message says so: ``kfm replay`` of a
BVH or ASF/AMC over ZeroMQ), the BVH is the standard rig an animation tool imports: the root has
``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, every other joint ``Zrotation
Xrotation Yrotation`` (intrinsic, degrees), the skeleton's end sites are ``End Site`` blocks at
their rest offsets and a leaf that is not one gets an ``End Site`` at ``OFFSET 0 0 0``. A joint's own
translation is its rest offset then; when the skeleton says its joints do not keep their rest
offsets (``offsets_fixed: false``: a VMC avatar, whose humanoid bones skip joints of the body),
every joint gets ``Xposition Yposition Zposition`` channels before its rotations instead, so the
take is exact either way.

Without rotations the BVH holds positions only, an honest encoding any BVH reader takes: every
joint (the skeleton's end sites too, so their positions are kept) is a ``JOINT`` with the channels
``Xposition Yposition Zposition``, its position relative to its parent's (the root's in the world),
and each leaf ends in an ``End Site`` at its own position (``OFFSET 0 0 0``). Either way offsets are
the skeleton's rest offsets and units the stream's; the BVH's channels say which kind it is.

Frames are written once a second (and at the end) in one ``write`` of whole lines, then the
``Frames:`` count is updated in place: after Ctrl-C or SIGTERM the file is complete; after SIGKILL
at most the last second is missing and, if the process died between the two writes, the count is
behind the lines, which ``kfm repair FILE.bvh`` fixes (:class:`replay.formats.bvh.BvhWriter` writes
it). A stream's new instance or skeleton starts a new file (``NAME-2.bvh``, ...): nothing is
overwritten. With ``export_gltf``, a stream that ends (or the monitor) also gets ``NAME.glb``: the
recording keyed at its keyframes (:mod:`replay.formats.gltf`).
"""

from __future__ import annotations

import os
import re
import time
from array import array
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.formats.bvh import BvhWriter
from replay.skeleton import Skeleton
from replay.wire import SkeletonMessage
from stream.live.events import KeyframeEvent, LiveEvent, event_text
from stream.live.ports import Warn

__all__ = ["FLUSH_EVERY", "Recorder", "RecorderConfig"]

#: Seconds between writes of a stream's frames (what SIGKILL can lose).
FLUSH_EVERY = 1.0


def _safe(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9._-]", "_", name)[:100] or "stream"


class _Take:
    """One stream instance's files."""

    def __init__(self, folder: Path, msg: SkeletonMessage) -> None:
        stem, n = _safe(msg.stream), 1
        while (folder / f"{stem}.bvh").exists() or (folder / f"{stem}.keys.jsonl").exists():
            n += 1
            stem = f"{_safe(msg.stream)}-{n}"
        self.path = folder / f"{stem}.bvh"
        self.keys_path = folder / f"{stem}.keys.jsonl"
        self.instance, self.skeleton_id = msg.instance, msg.skeleton_id
        self.msg = msg
        self.parents = msg.skeleton.parents
        self.rotations = msg.rotations
        self.rotated = np.flatnonzero(~msg.skeleton.end_site)  # the joints with rotation channels
        self.both = msg.rotations and not msg.offsets_fixed  # every joint's translation channels too
        self.keys: list[str] = []
        # the seq of every frame written, in order, packed (8 bytes a frame: 3.5 MB an hour at 120 Hz; a
        # list of one small array per batch took 15 times that, 100 MB in the 16-stream soak)
        self.seqs = array("q")
        self.key_seqs: list[int] = []
        self.flushed = time.monotonic()
        recorded = _rotation_skeleton(msg, self.both) if msg.rotations else _position_skeleton(msg)
        self.bvh = BvhWriter(self.path, recorded, msg.fps)
        self.keys_fd = os.open(self.keys_path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)

    def add(self, seq: NDArray, positions: NDArray, rotations: NDArray | None = None) -> None:
        self.seqs.frombytes(np.ascontiguousarray(seq, dtype=np.int64).tobytes())
        if self.rotations and rotations is not None and self.both:
            values = _translation_rotation_channels(self.msg.skeleton, positions, rotations)
        elif self.rotations and rotations is not None:
            values = _rotation_channels(positions, rotations, self.rotated)
        else:
            values = positions.astype(np.float64)
            values[:, 1:] -= positions[:, self.parents[1:]]
        self.bvh.add(values)
        if time.monotonic() - self.flushed >= FLUSH_EVERY:
            self.flush()

    def flush(self) -> None:
        self.bvh.flush()
        if self.keys:
            os.write(self.keys_fd, "".join(self.keys).encode())
            self.keys = []
        self.flushed = time.monotonic()

    def close(self) -> None:
        self.flush()
        self.bvh.close()
        os.close(self.keys_fd)


def _joint_names(names: tuple[str, ...]) -> list[str]:
    """The names as BVH tokens (no whitespace or braces), unique."""
    out: list[str] = []
    for j, name in enumerate(names):
        token = re.sub(r"[\s{}]", "_", name) or f"joint{j}"
        while token in out:
            token += f"_{j}"
        out.append(token)
    return out


_POSITION = ("Xposition", "Yposition", "Zposition")


def _position_skeleton(msg: SkeletonMessage) -> Skeleton:
    """A positions take's skeleton: the stream's with position channels on every joint (end sites
    too) and a zero ``End Site`` under each leaf."""
    s = msg.skeleton
    leaves = [j for j in range(s.n_joints) if not np.any(s.parents == j)]
    tips = len(leaves)
    return Skeleton(
        tuple(_joint_names(s.names)) + tuple(f"end site {k}" for k in range(tips)),  # tips' names are not written
        np.concatenate([s.parents, np.array(leaves, dtype=np.intp)]),
        np.concatenate([s.offsets, np.zeros((tips, 3))]),
        tuple(_POSITION for _ in s.names) + tuple(() for _ in range(tips)),
        np.concatenate([np.zeros(s.n_joints, dtype=bool), np.ones(tips, dtype=bool)]),
    )


_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
_ROTATION = ("Zrotation", "Xrotation", "Yrotation")


def _rotation_skeleton(msg: SkeletonMessage, both: bool = False) -> Skeleton:
    """A rotation take's skeleton: the root's position and every joint's rotation channels, the
    skeleton's end sites as ``End Site`` blocks, a zero ``End Site`` under any other leaf. With
    ``both``, every joint has translation channels before its rotations (an end site: a joint with
    translations only)."""
    s = msg.skeleton
    end = s.end_site & (not both)
    tips = [j for j in range(s.n_joints) if not end[j] and not np.any(s.parents == j)]
    channels: tuple[tuple[str, ...], ...]
    if both:
        channels = tuple(_POSITION if s.end_site[j] else _ROOT_CHANNELS for j in range(s.n_joints))
    else:
        channels = tuple(() if end[j] else _ROOT_CHANNELS if j == 0 else _ROTATION for j in range(s.n_joints))
    return Skeleton(
        tuple(_joint_names(s.names)) + tuple(f"end site {k}" for k in range(len(tips))),
        np.concatenate([s.parents, np.array(tips, dtype=np.intp)]),
        np.concatenate([s.offsets, np.zeros((len(tips), 3))]),
        channels + tuple(() for _ in tips),
        np.concatenate([end, np.ones(len(tips), dtype=bool)]),
    )


def _unit(rotations: NDArray) -> NDArray:
    """Quaternions (..., 4) as float64 of unit length again (float32 on the wire)."""
    q = rotations.astype(np.float64)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _zxy_degrees(q: NDArray) -> NDArray:
    """BVH's ``Zrotation Xrotation Yrotation`` angles (..., 3), degrees, of unit quaternions (..., 4)."""
    import warnings

    from replay.kinematics import quat_to_euler

    with warnings.catch_warnings():  # a joint straight up gimbal-locks: the angles still rebuild it
        warnings.simplefilter("ignore", UserWarning)
        return quat_to_euler(q.reshape(-1, 4), "ZXY").reshape(q.shape[:-1] + (3,))


def _rotation_channels(positions: NDArray, rotations: NDArray, rotated: NDArray) -> NDArray:
    """Channel values (n, 3 + 3 R) of a rotation take: the root's position, then the ``ZXY`` Euler
    angles (degrees) of the R joints with rotation channels, in order."""
    angles = _zxy_degrees(_unit(rotations[:, rotated])).reshape(len(positions), -1)
    return np.concatenate([positions[:, 0].astype(np.float64), angles], axis=1)


def _translation_rotation_channels(skeleton: Skeleton, positions: NDArray, rotations: NDArray) -> NDArray:
    """Channel values of a take with every joint's translation: per joint its translation (3) in
    its parent's frame (the root's: its position) and, unless an end site, its ``ZXY`` angles (3)."""
    from replay.kinematics import forward_kinematics, quat_conj, quat_rotate

    J, parents = skeleton.n_joints, skeleton.parents
    q = _unit(rotations)
    world = forward_kinematics(parents, np.broadcast_to(skeleton.offsets, q.shape[:2] + (3,)), q)[1]
    t = positions.astype(np.float64)
    t[:, 1:] = quat_rotate(quat_conj(world[:, parents[1:]]), t[:, 1:] - t[:, parents[1:]])
    keep = np.ones((J, 6), dtype=bool)
    keep[skeleton.end_site, 3:] = False  # an end site: its translation only
    return np.concatenate([t, _zxy_degrees(q)], axis=2)[:, keep]


@dataclass(frozen=True)
class RecorderConfig:
    """The folder the recorder writes under (created if missing); ``export_gltf``: each take's
    keyed glTF beside its BVH when it ends."""

    folder: str
    export_gltf: bool = False

    def open(self, context: Any = None, warn: Warn | None = None) -> Recorder:
        return Recorder(self.folder, warn, self.export_gltf)


class Recorder:
    """Writes every stream's frames and events under ``folder`` (created if missing): a frame tap
    of the monitor (:class:`~stream.live.ports.FrameTap`), which hands it each stream's skeleton,
    frames, events and end in order. What goes wrong (a full disk) is said to ``warn``."""

    name = "record"

    def __init__(self, folder: str | os.PathLike, warn: Warn | None = None, export_gltf: bool = False) -> None:
        self.export_gltf = export_gltf
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.address = str(self.folder)
        self.takes: dict[str, _Take] = {}
        self.paths: list[Path] = []
        self.warn = warn or (lambda line: None)

    def _finish(self, stream: str, take: _Take) -> None:
        """Close a take's files, and with ``export_gltf`` write its keyed glTF beside the BVH."""
        try:
            take.close()
        except OSError as e:
            self._failed(stream, e)
            return
        if not self.export_gltf:
            return
        from replay.errors import MocapFormatError
        from replay.formats.bvh import read_bvh
        from replay.formats.gltf import write_gltf

        seqs = np.frombuffer(take.seqs, dtype=np.int64) if len(take.seqs) else np.zeros(0, dtype=np.int64)
        index = np.searchsorted(seqs, np.unique(take.key_seqs))
        keys = index[(index < len(seqs)) & (seqs[np.minimum(index, len(seqs) - 1)] == np.unique(take.key_seqs))]
        if not len(keys):
            self.warn(f"stream {stream!r}: no keyframes, so no glTF")
            return
        try:
            write_gltf(take.path.with_suffix(".glb"), read_bvh(take.path), keys)
        except (OSError, MocapFormatError, ValueError) as e:
            self.warn(f"stream {stream!r}: no glTF: {e}")

    def _failed(self, stream: str, error: OSError) -> None:
        """A file that cannot be written (a full disk) stops that stream's recording, said once; the
        monitor goes on."""
        self.takes.pop(stream, None)
        self.warn(f"recording of stream {stream!r} stopped: {error.strerror or error}")

    # -- the frame tap (the monitor calls these, in its order) -----------------------------------

    def skeleton(self, msg: SkeletonMessage) -> None:
        take = self.takes.get(msg.stream)
        if take is not None:
            if take.instance == msg.instance and take.skeleton_id == msg.skeleton_id:
                return
            self._finish(msg.stream, take)
        try:
            self.takes[msg.stream] = _Take(self.folder, msg)
        except OSError as e:
            self._failed(msg.stream, e)
            return
        self.paths.append(self.takes[msg.stream].path)

    def frames(self, stream: str, seq: NDArray, positions: NDArray, rotations: NDArray | None = None) -> None:
        take = self.takes.get(stream)
        if take is not None:
            try:
                take.add(seq, positions, rotations)
            except OSError as e:
                self._failed(stream, e)

    def end(self, stream: str) -> None:
        take = self.takes.pop(stream, None)
        if take is not None:
            self._finish(stream, take)

    def events(self, events: Sequence[LiveEvent]) -> None:
        for e in events:
            if not isinstance(e, KeyframeEvent):
                continue  # a take's keys are the committed ones
            take = self.takes.get(e.stream)
            if take is not None:
                take.keys.append(event_text(e.to_json(lists=False)) + "\n")
                take.key_seqs.append(e.seq)

    def close(self) -> None:
        for stream, take in list(self.takes.items()):
            self._finish(stream, take)
        self.takes.clear()

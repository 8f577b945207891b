"""Lab Streaming Layer (LSL) for mocap: a skeleton's stream description, and reading one back.

A mocap stream is an LSL stream of type ``MoCap`` with float32 channels, three per joint (x, y, z
in metres, right-handed, Y up) at the file's nominal rate. Its ``desc`` follows the XDF MoCap
convention, so LabRecorder and other tools read it: ``<channels>`` holds one ``<channel>`` per
channel with ``<label>`` (``Hips_X``), ``<marker>`` (the joint, ``Hips``), ``<type>``
(``PositionX``) and ``<unit>`` (``meters``). This project adds ``<skeleton>``: one ``<joint>`` per
joint with ``<name>``, ``<parent>`` (its index, -1 for the root), ``<offset>`` (three numbers, in
metres) and ``<end_site>`` (``0`` or ``1``), so a receiver rebuilds the hierarchy.

A foreign position stream (Qualisys, Vicon, OptiTrack, Xsens through their LSL apps) has no
hierarchy: :func:`match_channels` maps its channels onto the joints of a skeleton the user names
(``kfm monitor --lsl --skeleton FILE.bvh``).

pylsl (which ships liblsl) is loaded by :func:`load_pylsl`, which every caller uses: liblsl
prints its own INFO and ERR lines on stderr (a stream that ends is "Stream transmission broke
off ... re-connecting"), and the commands say what matters themselves, so unless the user's
liblsl configuration sets a log level, liblsl is told to print only fatal errors. Otherwise this
module only reads and writes the description through the ``XMLElement`` interface pylsl gives.

Receiving, :class:`LslDecoder` (sans-IO): a stream's info (name, channels, rate, description, uid)
gives its skeleton message, and each chunk of samples with their timestamps its frame messages
(the timestamp is the frame's time and its arrival); :mod:`stream.sources.lsl` only pulls samples.
"""

from __future__ import annotations

import os
import tempfile
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.limits import MAX_FPS, MAX_JOINTS, MAX_VALUE, MIN_FPS, within_bounds
from replay.skeleton import Skeleton
from replay.wire.messages import EndMessage, FrameMessage, ProtocolError, SkeletonMessage, skeleton_header

__all__ = [
    "AXES",
    "MOCAP_TYPE",
    "LslDecoder",
    "describe",
    "liblsl_config",
    "load_pylsl",
    "match_channels",
    "read_channels",
    "read_skeleton",
]

MOCAP_TYPE = "MoCap"
AXES = ("X", "Y", "Z")
#: liblsl's log level when the user's configuration sets none: fatal errors only (-3).
QUIET = -3


def liblsl_config(environ: Mapping[str, str] | None = None, home: Path | None = None) -> str | None:
    """The configuration file liblsl would read (``LSLAPICFG``, else ``./lsl_api.cfg``,
    ``~/lsl_api/lsl_api.cfg``, ``/etc/lsl_api/lsl_api.cfg``, the first that exists), or None."""
    env: Mapping[str, str] = os.environ if environ is None else environ
    if env.get("LSLAPICFG"):
        return env["LSLAPICFG"]
    home = Path.home() if home is None else home
    for path in (Path("lsl_api.cfg"), home / "lsl_api" / "lsl_api.cfg", Path("/etc/lsl_api/lsl_api.cfg")):
        if path.is_file():
            return str(path)
    return None


def load_pylsl():
    """``import pylsl``, with liblsl's own logging quiet unless the user's configuration sets its
    level: then ``LSLAPICFG`` points at a copy of their file (if any) with ``[log] level = -3``
    added. Call it before pylsl is first imported (liblsl reads its configuration once)."""
    import sys

    if "pylsl" not in sys.modules:
        own = liblsl_config()
        text = Path(own).read_text(errors="replace") if own and Path(own).is_file() else ""
        if "[log]" not in text.replace(" ", "").lower():
            fd, quiet = tempfile.mkstemp(prefix="kfm-lsl-", suffix=".cfg")
            with os.fdopen(fd, "w") as f:
                f.write(f"{text.rstrip()}\n\n[log]\nlevel = {QUIET}\n")
            os.environ["LSLAPICFG"] = quiet
    import pylsl

    return pylsl


def describe(desc: Any, skeleton: Skeleton, metres_per_unit: float) -> None:
    """Fill a stream's ``desc`` (pylsl ``XMLElement``) with its channels and its skeleton."""
    channels = desc.append_child("channels")
    for name in skeleton.names:
        for axis in AXES:
            c = channels.append_child("channel")
            c.append_child_value("label", f"{name}_{axis}")
            c.append_child_value("marker", name)
            c.append_child_value("type", f"Position{axis}")
            c.append_child_value("unit", "meters")
    tree = desc.append_child("skeleton")
    for name, parent, offset, end in zip(skeleton.names, skeleton.parents, skeleton.offsets, skeleton.end_site):
        j = tree.append_child("joint")
        j.append_child_value("name", name)
        j.append_child_value("parent", str(int(parent)))
        j.append_child_value("offset", " ".join(repr(float(v) * metres_per_unit) for v in offset))
        j.append_child_value("end_site", "1" if end else "0")
    acquisition = desc.append_child("acquisition")
    acquisition.append_child_value("manufacturer", "keyframe-mocap")
    acquisition.append_child_value("model", "kfm replay")


def _children(element: Any, name: str) -> list[Any]:
    out = []
    c = element.child(name).first_child() if not element.child(name).empty() else None
    while c is not None and not c.empty():
        out.append(c)
        if len(out) > 3 * MAX_JOINTS:
            raise ProtocolError(f"more than {3 * MAX_JOINTS} <{name}> entries")
        c = c.next_sibling()
    return out


def read_channels(desc: Any) -> list[tuple[str, str, str]]:
    """(label, marker, type) of each channel in ``desc``'s ``<channels>``, in order (empty: none)."""
    return [
        (c.child_value("label"), c.child_value("marker"), c.child_value("type")) for c in _children(desc, "channels")
    ]


def read_skeleton(desc: Any, channel_count: int) -> Skeleton | None:
    """The skeleton in ``desc`` (None when there is none); ProtocolError naming what is wrong."""
    joints = _children(desc, "skeleton")
    if not joints:
        return None
    if 3 * len(joints) != channel_count:
        raise ProtocolError(f"the skeleton has {len(joints)} joints, the stream {channel_count} channels (3 per joint)")
    names, parents, offsets, end_site = [], [], [], []
    for k, j in enumerate(joints):
        try:
            parents.append(int(j.child_value("parent")))
            offset = [float(v) for v in j.child_value("offset").split()]
        except ValueError:
            raise ProtocolError(f"skeleton joint {k}: parent and offset must be numbers") from None
        if len(offset) != 3 or not all(np.isfinite(v) and abs(v) <= MAX_VALUE for v in offset):
            raise ProtocolError(f"skeleton joint {k}: offset must be three finite numbers")
        names.append(j.child_value("name"))
        offsets.append(offset)
        end_site.append(j.child_value("end_site") == "1")
    try:
        channels = tuple(() for _ in names)
        return Skeleton(tuple(names), np.array(parents), np.array(offsets), channels, np.array(end_site))
    except ValueError as e:
        raise ProtocolError(f"skeleton: {e}") from None


def _joint_of(label: str, marker: str) -> tuple[str, str] | None:
    """(joint, axis) a channel stands for: its marker and the axis its type or label ends with."""
    for suffix, axis in ((s, a) for a in AXES for s in (f"_{a}", f".{a}", f"_{a.lower()}", f".{a.lower()}", a)):
        if label.endswith(suffix) and len(label) > len(suffix):
            return (marker or label[: -len(suffix)]), axis
    return None


def match_channels(channels: list[tuple[str, str, str]], skeleton: Skeleton) -> NDArray[np.intp]:
    """The column of each joint's x, y and z, (J, 3), for a stream without a hierarchy.

    A channel stands for joint ``J``, axis ``A`` when its ``<type>`` is ``PositionA`` and its
    ``<marker>`` is ``J``, or, without them, when its label is ``J_A``, ``J.A`` or ``JA`` (A in
    X, Y, Z, either case). Names match case-insensitively. Every joint of the skeleton needs its
    three channels (ValueError listing the first joints without them); channels that name no
    joint are left out.
    """
    by_name: dict[tuple[str, str], int] = {}
    for k, (label, marker, kind) in enumerate(channels):
        axis = kind[-1:].upper() if kind.lower().startswith("position") and kind[-1:].upper() in AXES else ""
        found = (marker, axis) if marker and axis else _joint_of(label, marker if axis else "")
        if found is not None:
            by_name.setdefault((found[0].lower(), found[1]), k)
    columns = np.full((len(skeleton.names), 3), -1, dtype=np.intp)
    for j, name in enumerate(skeleton.names):
        for a, axis in enumerate(AXES):
            columns[j, a] = by_name.get((name.lower(), axis), -1)
    missing = [skeleton.names[j] for j in np.flatnonzero((columns < 0).any(axis=1))]
    if missing:
        shown = ", ".join(missing[:5]) + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")
        raise ValueError(
            f"the stream has no x, y and z channels for {len(missing)} of the skeleton's joints: {shown} "
            "(a channel names its joint by its <marker>, or by a label such as Hips_X)"
        )
    return columns


def _reduced(skeleton: Skeleton, keep: NDArray[np.bool_]) -> Skeleton:
    """The skeleton without the joints not kept (end sites only: leaves)."""
    index = np.cumsum(keep) - 1
    parents = [int(index[p]) if p >= 0 else -1 for p in skeleton.parents[keep]]
    names = tuple(n for n, k in zip(skeleton.names, keep) if k)
    return Skeleton(names, np.array(parents), skeleton.offsets[keep], tuple(() for _ in names), skeleton.end_site[keep])


class LslDecoder:
    """One LSL mocap stream, sans-IO: made from its info, :meth:`feed` turns its samples into frames.

    ``name``, ``channel_count``, ``fps`` (its nominal rate; ``irregular``: pylsl's value for an
    irregular one), ``desc`` (its description's ``XMLElement``) and ``uid`` are the stream info's;
    ``skeleton`` (with ``scale``, its metres per unit) the hierarchy for a stream whose description
    has none, its joints matched to the channels by name (end sites the stream has no channels for
    are left out, positions in metres). ProtocolError, one line, for a stream that cannot be taken.
    :attr:`skeleton` is its skeleton message; the instance comes from the uid (a restarted outlet
    is a new instance)."""

    def __init__(
        self,
        name: str,
        channel_count: int,
        fps: float,
        desc: Any,
        uid: str,
        skeleton: Skeleton | None = None,
        scale: float = 1.0,
        irregular: float = 0.0,
    ) -> None:
        if fps == irregular or not MIN_FPS <= fps <= MAX_FPS:
            raise ProtocolError(f"LSL stream {name!r}: a rate of {fps:g} Hz; mocap needs a regular one")
        described = read_skeleton(desc, channel_count)
        self.columns: NDArray[np.intp] | None = None
        if described is None:
            described, self.columns = self._matched(name, channel_count, desc, skeleton, scale)
        instance = zlib.crc32(uid.encode()) & 0x7FFFFFFF
        header = skeleton_header(name, instance, described, fps, "m", 1.0)
        self.skeleton = SkeletonMessage(name, instance, header["skeleton_id"], float(fps), "m", 1.0, described)
        self.seq = 0

    @staticmethod
    def _matched(
        name: str, count: int, desc: Any, given: Skeleton | None, scale: float
    ) -> tuple[Skeleton, NDArray[np.intp]]:
        """``given``'s joints on the stream's channels: the skeleton (in metres) and each joint's columns."""
        if given is None:
            raise ProtocolError(
                f"LSL stream {name!r}: {count} channels and no skeleton in its description; "
                "name one with --skeleton FILE.bvh"
            )
        channels = read_channels(desc)
        if len(channels) != count:
            channels = [(f"channel{k}", "", "") for k in range(count)]
        keep = np.ones(given.n_joints, dtype=bool)
        try:
            columns = match_channels(channels, given)
        except ValueError:
            keep = ~given.end_site  # end sites the stream has no channels for are left out
            try:
                columns = match_channels(channels, _reduced(given, keep))
            except ValueError as e:
                raise ProtocolError(f"LSL stream {name!r}: {e}") from None
        s = _reduced(given, keep)
        return Skeleton(s.names, s.parents, s.offsets * scale, s.channels, s.end_site), columns

    def feed(self, samples: Any, stamps: Any) -> list[tuple[FrameMessage | ProtocolError, float]]:
        """Samples (n, channels) and their LSL timestamps (n,): a frame each, in order, its time and
        arrival its timestamp; samples with NaN, inf or values past the bounds are not used, said
        first as one ProtocolError."""
        s = self.skeleton
        values = np.asarray(samples, dtype=np.float64)
        joints = s.skeleton.n_joints
        frames = values[:, self.columns] if self.columns is not None else values.reshape(len(values), joints, 3)
        good = within_bounds(frames)
        out: list[tuple[FrameMessage | ProtocolError, float]] = []
        if not good.all():
            bad = int((~good).sum())
            out.append((ProtocolError(f"LSL stream {s.stream!r}: {bad} samples with NaN or inf, not used"), 0.0))
        for p, t in zip(frames[good].astype(np.float32), np.asarray(stamps, dtype=np.float64)[good]):
            out.append((FrameMessage(s.stream, s.instance, self.seq, float(t), s.skeleton_id, p), float(t)))
            self.seq += 1
        return out

    def end(self) -> EndMessage | None:
        """The stream's end message (None if it sent no frame)."""
        s = self.skeleton
        return EndMessage(s.stream, s.instance, self.seq - 1) if self.seq else None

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
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.limits import MAX_JOINTS, MAX_VALUE
from replay.skeleton import Skeleton
from replay.wire.messages import ProtocolError

__all__ = [
    "AXES",
    "MOCAP_TYPE",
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

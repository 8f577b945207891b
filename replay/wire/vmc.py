"""The VMC protocol (Virtual Motion Capture, OSC over UDP): a motion's humanoid bones as VMC sends
them, and what each VMC message says. Pure: the OSC bytes are :mod:`replay.wire.osc`'s, the bones
:mod:`replay.humanoid`'s; :mod:`replay.playback.senders` sends, :mod:`stream.sources.vmc` receives.

VMC (protocol.vmc.info) sends, usually as one OSC bundle per frame:

- ``/VMC/Ext/Root/Pos`` ``s`` name, ``f`` px py pz, qx qy qz qw (v2.1 adds scale and offset: 13 floats);
- ``/VMC/Ext/Bone/Pos`` ``s`` a Unity ``HumanBodyBones`` name, ``f`` px py pz, qx qy qz qw: the
  bone's LOCAL position and rotation (relative to its parent bone; the hips to the root);
- ``/VMC/Ext/OK`` ``i`` loaded (more ints in later versions) and ``/VMC/Ext/T`` ``f`` time.

Unity's coordinates are left-handed, Y up, metres. This project's are right-handed, Y up: a point
(x, y, z) is (-x, y, z) on the other side, and a rotation's quaternion (qx, qy, qz, qw) is
(qx, -qy, -qz, qw) (the mirror through the YZ plane; exact, so a round trip loses nothing).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from replay.humanoid import HUMAN_PARENT
from replay.limits import MAX_VALUE
from replay.wire.messages import ProtocolError
from replay.wire.osc import bundle, message

__all__ = ["DEFAULT_PORT", "frame_bundle", "unity_to_right_handed", "vmc_message"]

#: Where VMC receivers listen (the protocol's default for a performer's data).
DEFAULT_PORT = 39539


def unity_to_right_handed(positions: NDArray, rotations: NDArray) -> tuple[NDArray, NDArray]:
    """Mirror through the YZ plane, either way: (..., 3) points and (..., 4) quaternions."""
    return positions * np.array([-1.0, 1.0, 1.0]), rotations * np.array([1.0, -1.0, -1.0, 1.0])


def frame_bundle(bones: tuple[str, ...], positions: NDArray, rotations: NDArray, time: float) -> bytes:
    """One frame as one OSC bundle (timetag "immediately"): the root at the origin, every bone's
    local transform (right-handed in, Unity's out), ``/VMC/Ext/OK 1`` and ``/VMC/Ext/T time``."""
    pos, rot = unity_to_right_handed(positions, rotations)
    root: list[tuple[str, str | float]] = [("s", "root"), *(("f", v) for v in (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))]
    parts = [message("/VMC/Ext/Root/Pos", root)]
    for name, p, q in zip(bones, pos.tolist(), rot.tolist()):
        parts.append(message("/VMC/Ext/Bone/Pos", [("s", name), *(("f", v) for v in (*p, *q))]))
    parts.append(message("/VMC/Ext/OK", [("i", 1)]))
    parts.append(message("/VMC/Ext/T", [("f", float(time))]))
    return bundle(parts)


def _transform(address: str, args: list[object]) -> tuple[float, ...]:
    """px py pz qx qy qz qw as plain floats, checked, the quaternion normalised (Python floats:
    numpy's per-call cost would dominate seven numbers)."""
    values = args[1:8]
    if not all(type(v) is float or type(v) is int for v in values):
        raise ProtocolError(f"{address}: expected a name and 7 numbers")
    v = [float(x) for x in values]  # type: ignore[arg-type]
    if not all(math.isfinite(x) and -MAX_VALUE <= x <= MAX_VALUE for x in v):
        raise ProtocolError(f"{address}: numbers must be finite and within +-{MAX_VALUE:g}")
    norm = math.sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6])
    if not 0.5 <= norm <= 2.0:  # a unit quaternion, give or take float32 rounding and sloppy senders
        raise ProtocolError(f"{address}: rotation of norm {norm:.3g} is not a unit quaternion")
    return (v[0], v[1], v[2], v[3] / norm, v[4] / norm, v[5] / norm, v[6] / norm)


def vmc_message(address: str, args: list[object]) -> tuple:
    """What one VMC message says: ``("bone", name, transform)`` and ``("root", transform)``, a
    transform being (px, py, pz, qx, qy, qz, qw) in Unity's coordinates, as sent, ``("ok",)``, ``("time", t)``,
    or ``("other", address)`` for VMC messages that carry no motion (blend shapes, cameras,
    devices, ...). ProtocolError for anything malformed or not VMC."""
    if address == "/VMC/Ext/Bone/Pos":
        if len(args) != 8 or type(args[0]) is not str:
            raise ProtocolError(f"{address}: expected a bone name and 7 numbers, got {len(args)} arguments")
        if args[0] not in HUMAN_PARENT:
            raise ProtocolError(f"{address}: {args[0][:40]!r} is not a HumanBodyBones name")
        return ("bone", args[0], _transform(address, args))
    if address == "/VMC/Ext/Root/Pos":
        if len(args) not in (8, 14) or type(args[0]) is not str:
            raise ProtocolError(f"{address}: expected a name and 7 (or 13) numbers, got {len(args)} arguments")
        return ("root", _transform(address, args))
    if address == "/VMC/Ext/OK":
        return ("ok",)
    if address == "/VMC/Ext/T":
        if len(args) != 1 or type(args[0]) is not float or not np.isfinite(args[0]):
            raise ProtocolError(f"{address}: expected one finite float")
        return ("time", float(args[0]))
    if address.startswith("/VMC/"):
        return ("other", address)
    raise ProtocolError(f"not a VMC message: {address[:60]!r}")

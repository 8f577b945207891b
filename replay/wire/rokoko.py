"""Rokoko Studio Live's custom streaming, JSON version 3 (UDP, port 14043 by default), plain or as an
LZ4 frame (newer Studio versions; Rokoko's own Blender add-on decompresses with ``lz4.frame``).
Pure: :mod:`stream.sources.rokoko` receives, :mod:`replay.playback.studio` sends a file as Studio would.

Rokoko's "Custom Streaming" article gives the form (its JSON v3 sample)::

    {version: 3, fps: 60, scene: {timestamp: 0, actors: [{name, color, meta: {hasGloves, hasLeftGlove,
     hasRightGlove, hasBody, hasFace}, dimensions: {totalHeight, hipHeight}, body: {hip: {position:
     {x, y, z}, rotation: {x, y, z, w}}, spine: {...}, ...}, face: {...}}], props: [...]}}

Positions are in metres, Y up, Z forward: Unity's left-handed axes, which this module mirrors
into right-handed ones as VMC's (x -> -x; a quaternion's y and z negated). Each body joint's
position and rotation are world ones.
"""

from __future__ import annotations

import json
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from replay.limits import MAX_FPS, MAX_VALUE, MIN_FPS
from replay.wire.messages import ProtocolError

__all__ = ["BODY", "DEFAULT_PORT", "PARENT", "Actor", "Scene", "decode", "encode"]

DEFAULT_PORT = 14043
#: An LZ4 frame starts with these bytes.
LZ4_MAGIC = b"\x04\x22\x4d\x18"
#: Largest datagram after decompression.
MAX_JSON = 1 << 20


def _tree() -> dict[str, str | None]:
    parent: dict[str, str | None] = {"hip": None, "spine": "hip", "chest": "spine", "neck": "chest", "head": "neck"}
    for side in ("left", "right"):
        parent |= {f"{side}Shoulder": "chest", f"{side}UpperArm": f"{side}Shoulder"}
        parent |= {f"{side}LowerArm": f"{side}UpperArm", f"{side}Hand": f"{side}LowerArm"}
    for side in ("left", "right"):
        parent |= {f"{side}UpLeg": "hip", f"{side}Leg": f"{side}UpLeg", f"{side}Foot": f"{side}Leg"}
        parent |= {f"{side}Toe": f"{side}Foot", f"{side}ToeEnd": f"{side}Toe"}
    for side in ("left", "right"):
        for finger in ("Thumb", "Index", "Middle", "Ring", "Little"):
            up = f"{side}Hand"
            for part in ("Proximal", "Medial", "Distal", "Tip"):
                parent[f"{side}{finger}{part}"] = up
                up = f"{side}{finger}{part}"
    return parent


#: Studio's body joints and each one's parent, parents first (the fingers: with gloves).
PARENT: dict[str, str | None] = _tree()
BODY: tuple[str, ...] = tuple(PARENT)
_MIRROR_P = np.array([-1.0, 1.0, 1.0])
_MIRROR_Q = np.array([1.0, -1.0, -1.0, 1.0])


class Actor(NamedTuple):
    name: str
    joints: tuple[str, ...]  # in BODY order
    positions: NDArray  # (J, 3) metres, right-handed Y up
    rotations: NDArray  # (J, 4) x y z w, world
    unknown: tuple[str, ...]  # body keys that are not Studio's joints
    face: bool


class Scene(NamedTuple):
    fps: float
    timestamp: float
    actors: tuple[Actor, ...]
    props: int
    compressed: bool


def _number(v, what: str) -> float:
    """A JSON number within +-MAX_VALUE (a huge integer, which JSON allows, is refused, not overflowed)."""
    if type(v) not in (int, float) or not -MAX_VALUE <= v <= MAX_VALUE:  # nan compares False
        raise ProtocolError(f"Rokoko: {what} {str(v)[:30]!r} is not a number within +-{MAX_VALUE:g}")
    return float(v)


def _vector(d, keys: str, what: str) -> list[float]:
    if not isinstance(d, dict):
        raise ProtocolError(f"Rokoko: {what} is not an object of {', '.join(keys)}")
    return [_number(d.get(k), f"{what}.{k}") for k in keys]


def decode(data: bytes) -> Scene:
    """One datagram (JSON or LZ4-framed JSON); ProtocolError for anything malformed."""
    compressed = data[:4] == LZ4_MAGIC
    doc = _document(_decompress(data) if compressed else data)
    fps = _number(doc.get("fps"), "fps")
    if not MIN_FPS <= fps <= MAX_FPS:
        raise ProtocolError(f"Rokoko: fps {fps:g} is outside {MIN_FPS:g} to {MAX_FPS:g}")
    scene = doc.get("scene")
    if not isinstance(scene, dict) or not isinstance(scene.get("actors", []), list):
        raise ProtocolError("Rokoko: no scene object with a list of actors")
    timestamp = _number(scene.get("timestamp", 0.0), "scene.timestamp")
    actors = tuple(_actor(a) for a in scene.get("actors", [])[:64])
    props = scene.get("props", [])
    return Scene(fps, timestamp, actors, len(props) if isinstance(props, list) else 0, compressed)


def _decompress(data: bytes) -> bytes:
    """An LZ4 frame's JSON, at most ``MAX_JSON`` bytes."""
    try:
        from lz4 import frame
    except ImportError:
        raise ProtocolError("Rokoko: an LZ4 datagram, and the lz4 package is missing: pip install lz4") from None
    try:
        data = frame.LZ4FrameDecompressor().decompress(data, max_length=MAX_JSON)
    except RuntimeError as e:
        raise ProtocolError(f"Rokoko: not a valid LZ4 frame ({str(e)[:60]})") from None
    if len(data) >= MAX_JSON:
        raise ProtocolError(f"Rokoko: more than {MAX_JSON} bytes once decompressed")
    return data


def _document(data: bytes) -> dict:
    """The JSON object of version 3 that ``data`` holds."""
    try:
        doc = json.loads(data)
    except (UnicodeDecodeError, ValueError) as e:
        raise ProtocolError(f"Rokoko: not JSON ({str(e)[:60]})") from None
    except RecursionError:  # the parser recurses per bracket
        raise ProtocolError("Rokoko: JSON nested too deeply") from None
    if not isinstance(doc, dict) or doc.get("version") != 3:
        version = doc.get("version") if isinstance(doc, dict) else None
        raise ProtocolError(
            f"Rokoko: JSON version {str(version)[:20]}, expected 3 (Studio's custom streaming, JSON v3)"
        )
    return doc


def _actor(a) -> Actor:
    """One actor of the scene: its body's joints (those of ``BODY`` it has), their world positions
    and rotations turned into our frame."""
    if not isinstance(a, dict) or type(a.get("name")) is not str or not a["name"]:
        raise ProtocolError("Rokoko: an actor without a name")
    body = a.get("body") or {}
    if not isinstance(body, dict):
        raise ProtocolError(f"Rokoko actor {a['name'][:40]!r}: body is not an object")
    joints = tuple(j for j in BODY if j in body)
    p = np.array(
        [
            _vector(body[j].get("position") if isinstance(body[j], dict) else None, "xyz", f"{j}.position")
            for j in joints
        ]
    )
    q = np.array(
        [
            _vector(body[j].get("rotation") if isinstance(body[j], dict) else None, "xyzw", f"{j}.rotation")
            for j in joints
        ]
    )
    unknown = tuple(sorted(k[:40] for k in body if k not in PARENT))[:16]
    return Actor(
        a["name"][:128], joints, p.reshape(-1, 3) * _MIRROR_P, q.reshape(-1, 4) * _MIRROR_Q, unknown, "face" in a
    )


def encode(
    fps: float, timestamp: float, actors: list[tuple[str, tuple[str, ...], NDArray, NDArray]], lz4: bool = False
) -> bytes:
    """A datagram of ``actors`` as (name, joints, world positions (J, 3), world rotations (J, 4)),
    right-handed Y up in, Studio's axes out; ``lz4``: as an LZ4 frame."""
    listed = []
    for name, joints, p, q in actors:
        up = np.asarray(p) * _MIRROR_P
        turn = np.asarray(q) * _MIRROR_Q
        body = {
            j: {"position": dict(zip("xyz", map(float, up[k]))), "rotation": dict(zip("xyzw", map(float, turn[k])))}
            for k, j in enumerate(joints)
        }
        height = float(np.ptp(np.asarray(p)[:, 1])) if len(joints) else 0.0
        meta = {"hasGloves": False, "hasLeftGlove": False, "hasRightGlove": False, "hasBody": True, "hasFace": False}
        listed.append(
            {
                "name": name,
                "color": [255, 140, 0],
                "meta": meta,
                "dimensions": {"totalHeight": height, "hipHeight": float(np.asarray(p)[0, 1])},
                "body": body,
            }
        )
    doc = {"version": 3, "fps": float(fps), "scene": {"timestamp": float(timestamp), "actors": listed, "props": []}}
    raw = json.dumps(doc, separators=(",", ":")).encode()
    if lz4:
        from lz4 import frame

        return frame.compress(raw)
    return raw

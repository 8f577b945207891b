"""The VMC protocol (Virtual Motion Capture, OSC over UDP): a motion's humanoid bones as VMC sends
them, and what each VMC message says. Pure: the OSC bytes are :mod:`replay.wire.osc`'s, the bones
:mod:`replay.humanoid`'s; :mod:`replay.playback.senders` sends, :class:`VmcDecoder` decodes what arrives.

VMC (protocol.vmc.info) sends, usually as one OSC bundle per frame:

- ``/VMC/Ext/Root/Pos`` ``s`` name, ``f`` px py pz, qx qy qz qw (v2.1 adds scale and offset: 13 floats);
- ``/VMC/Ext/Bone/Pos`` ``s`` a Unity ``HumanBodyBones`` name, ``f`` px py pz, qx qy qz qw: the
  bone's LOCAL position and rotation (relative to its parent bone; the hips to the root);
- ``/VMC/Ext/OK`` ``i`` loaded (more ints in later versions) and ``/VMC/Ext/T`` ``f`` time.

Unity's coordinates are left-handed, Y up, metres. This project's are right-handed, Y up: a point
(x, y, z) is (-x, y, z) on the other side, and a rotation's quaternion (qx, qy, qz, qw) is
(qx, -qy, -qz, qw) (the mirror through the YZ plane; exact, so a round trip loses nothing).

Receiving, :class:`VmcDecoder` (sans-IO: datagrams in with their sender and arrival time, the
project's skeleton, frame and end messages out; :mod:`stream.sources.vmc` reads the socket). Per
sender:

- a frame is a bundle that moves any bone (its timetag is ignored: handled on arrival), or, from
  a sender that does not bundle, the bone messages up to a ``/VMC/Ext/OK`` or ``/VMC/Ext/T``;
- a bone missing from a frame keeps its last transform; the skeleton is the bones seen so far
  (the hips at least), in the humanoid tree, with their first local positions as offsets, and is
  rebuilt when a new bone appears (at most once per humanoid bone);
- positions are forward kinematics of the local transforms, mirrored from Unity's left-handed
  coordinates into right-handed Y up, in metres; every frame carries the bones' local rotations
  too (the hips': the avatar root's rotation and its own, composed), so that a joint is at its
  parent's position plus its parent's world rotation applied to its translation, which changes
  as the body joints a humanoid bone skips move: the skeleton says ``offsets_fixed: false`` (a
  recording of it has translation and rotation channels on every joint);
- the frame rate is ``fps`` when given, else estimated from the first :data:`RATE_FRAMES`
  frames (by the sender's ``/VMC/Ext/T`` times when it sends them, else by arrival), and taken
  as the common rate within 2% of it when there is one (30, 60, 120, ...); the frames wait
  for it and are then processed in order;
- a sender silent for :data:`IDLE_END` seconds has ended (VMC has no end message): its stream is
  flushed, and a sender that comes back starts a new instance.
"""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay import humanoid
from replay.humanoid import HUMAN_PARENT
from replay.kinematics import forward_kinematics, quat_mul
from replay.limits import MAX_FPS, MAX_VALUE, MIN_FPS
from replay.skeleton import Skeleton
from replay.wire import osc
from replay.wire.messages import (
    Decoded,
    EndMessage,
    FrameMessage,
    Message,
    ProtocolError,
    SkeletonMessage,
    Warn,
    skeleton_header,
)
from replay.wire.osc import bundle, message

__all__ = [
    "COMMON_RATES",
    "DEFAULT_PORT",
    "IDLE_END",
    "RATE_FRAMES",
    "VmcDecoder",
    "common_rate",
    "host_of",
    "frame_bundle",
    "unity_to_right_handed",
    "vmc_message",
]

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


# -- receiving: the sans-IO decoder ---------------------------------------------------------------

#: Seconds of silence after which a sender's stream has ended.
IDLE_END = 2.0
#: Frames whose times estimate a sender's rate (its stream starts once they are in).
RATE_FRAMES = 30
#: Rates an estimate within 2% of is taken to be.
COMMON_RATES = (24.0, 25.0, 30.0, 48.0, 50.0, 60.0, 72.0, 90.0, 100.0, 120.0, 144.0, 180.0, 240.0, 360.0, 480.0)
#: Senders followed at once (more are refused, one line each).
MAX_SENDERS = 64


def where(sender: Any) -> str:
    """A sender as ``host:port`` (a (host, port) pair) or as it is."""
    return f"{sender[0]}:{sender[1]}" if isinstance(sender, tuple) and len(sender) == 2 else str(sender)


def host_of(sender: Any) -> str:
    """A sender's host: the first of a (host, port) pair, else the sender as text."""
    return sender[0] if isinstance(sender, tuple) else str(sender)


class _Sender:
    """One sender's state: the latest transform of every bone, the frames waiting to be sent."""

    def __init__(self, sender: Any, now: float) -> None:
        self.sender = sender
        self.stream = ""  # named at its first skeleton
        self.instance = random.SystemRandom().randrange(1, 2**31)
        self.transform: dict[str, tuple[float, ...]] = {}  # latest local transform per bone, as sent (Unity)
        self.root: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        self.moved = False  # bone or root messages since the last frame
        self.bones: tuple[str, ...] = ()  # the skeleton's bones
        self.skeleton: SkeletonMessage | None = None
        self.fps: float | None = None
        self.seq = 0
        self.last = now  # arrival of its latest datagram
        self.sender_time: float | None = None  # its latest /VMC/Ext/T
        # frames not yet sent: (bones, their local transforms, the root's, arrival, sender time), as sent
        self.frames: list[tuple[tuple[str, ...], list[tuple[float, ...]], tuple[float, ...], float, float | None]] = []


def common_rate(estimate: float) -> float:
    """The common rate within 2% of ``estimate``, else the estimate (within the wire's bounds)."""
    near = min(COMMON_RATES, key=lambda r: abs(r - estimate))
    rate = near if abs(near - estimate) <= 0.02 * near else estimate
    return float(min(max(rate, MIN_FPS), MAX_FPS))


class VmcDecoder:
    """Sans-IO VMC: :meth:`feed` takes a datagram and gives what it made (a malformed one: its
    ProtocolError, as an item), :meth:`tick` ends silent senders and gives their end messages
    (:meth:`datagram` and :meth:`messages` are the two halves of :meth:`feed`). A stream is named by
    its sender's host and bone set, so a sender that restarts (on a new port) keeps its name:
    ``vmc-HOST`` for a host's first bone set, ``vmc-HOST-2``, ... for others; ``stream`` names the
    first instead (others ``NAME-2``, ...). ``fps`` fixes the rate."""

    def __init__(self, stream: str | None = None, fps: float | None = None, warn: Warn | None = None) -> None:
        self.stream, self.fixed_fps = stream, fps
        self.warn = warn or (lambda line: None)
        self.senders: dict[Any, _Sender] = {}
        self._out: list[tuple[Message, float]] = []
        self._others: set[str] = set()  # VMC addresses that carry no motion, said once each
        self._names: dict[tuple, str] = {}  # (host, bones) -> its stream name, kept across restarts

    def _name(self, sender: Any, bones: tuple[str, ...]) -> str:
        host = host_of(sender)
        key = (host, bones)
        name = self._names.get(key)
        if name is None:
            first = self.stream or f"vmc-{host}"
            used = set(self._names.values())
            name, n = first, 2
            while name in used:  # another bone set from this host (or another host's, under one --vmc-stream)
                name, n = f"{first}-{n}", n + 1
            if len(self._names) < MAX_SENDERS:  # bounded: hosts and bone sets are the peers' to choose
                self._names[key] = name
        live = {s.stream for s in self.senders.values() if s.stream and s.sender != sender}
        return name if name not in live else f"{name}-{where(sender).rsplit(':', 1)[-1]}"  # the same app twice

    def datagram(self, data: bytes, sender: Any, arrival: float) -> None:
        """One packet from ``sender`` (any hashable: a (host, port) pair). ProtocolError when it
        is malformed: nothing of it is used."""
        updates = [vmc_message(address, args) for address, args in osc.read_packet(data)]
        s = self.senders.get(sender)
        if s is None:
            if len(self.senders) >= MAX_SENDERS:
                raise ProtocolError(f"VMC from {where(sender)}: refused, {MAX_SENDERS} senders are followed already")
            s = self.senders[sender] = _Sender(sender, arrival)
        s.last = arrival
        bundled = bytes(data[:8]) == b"#bundle\0"
        for update in updates:
            kind = update[0]
            if kind == "bone":
                s.transform[update[1]] = update[2]
                s.moved = True
            elif kind == "root":
                s.root = update[1]
                s.moved = True
            elif kind == "time":
                s.sender_time = update[1]
                if not bundled:
                    self._frame(s, arrival)
            elif kind == "ok":
                if not bundled:
                    self._frame(s, arrival)
            elif update[1] not in self._others and len(self._others) < 64:  # bounded: addresses are the peer's
                self._others.add(update[1])
                self.warn(f"VMC: {update[1][:80]} carries no motion; ignored")
        if bundled:
            self._frame(s, arrival)

    def _frame(self, s: _Sender, arrival: float) -> None:
        if not s.moved:
            return
        s.moved = False
        if "Hips" not in s.transform:
            raise ProtocolError(f"VMC from {where(s.sender)}: bones without the Hips, no skeleton to put them on")
        if len(s.transform) != len(s.bones):
            bones = tuple(b for b in humanoid.HUMAN_BONES if b in s.transform)
        else:
            bones = s.bones
        local = [s.transform[b] for b in bones]
        s.frames.append((bones, local, s.root, arrival, s.sender_time))
        self._send(s, final=False)

    def _send(self, s: _Sender, final: bool) -> None:
        """Frames whose rate is known become messages (a new skeleton first when the bones changed)."""
        if s.fps is None:
            if self.fixed_fps is not None:
                s.fps = float(self.fixed_fps)
            elif len(s.frames) >= RATE_FRAMES or (final and len(s.frames) >= 2):
                s.fps = self._estimate(s)
            else:
                return
        run: list[int] = []
        for k, frame in enumerate(s.frames):
            if frame[0] != s.bones:
                self._positions(s, run)
                run = []
                self._skeleton(s, frame)
            run.append(k)
        self._positions(s, run)
        s.frames.clear()

    def _estimate(self, s: _Sender) -> float:
        sent = [f[4] for f in s.frames]
        times: list[float] = [f[3] for f in s.frames]
        clock = "arrival"
        if all(t is not None for t in sent):
            told = [float(t) for t in sent if t is not None]
            if all(b > a for a, b in zip(told, told[1:])):
                times, clock = told, "its /VMC/Ext/T times"
        span = times[-1] - times[0]
        estimate = (len(times) - 1) / span if span > 0 else MAX_FPS
        fps = common_rate(estimate)
        self.warn(f"VMC from {where(s.sender)}: {estimate:.2f} fps by {clock}, taken as {fps:g}")
        return fps

    def _skeleton(self, s: _Sender, frame: tuple) -> None:
        bones = frame[0]
        local = np.array(frame[1])
        pos, _ = unity_to_right_handed(local[:, :3], local[:, 3:])
        if not s.stream:
            s.stream = self._name(s.sender, bones)
            self.warn(f"VMC from {where(s.sender)}: stream {s.stream!r}")
        present = set(bones)
        parents = np.array(
            [-1] + [bones.index(humanoid.human_parent(b, present)) for b in bones[1:]],  # type: ignore[arg-type]
            dtype=np.intp,
        )
        skeleton = Skeleton(bones, parents, pos, tuple(() for _ in bones), np.zeros(len(bones), dtype=bool))
        assert s.fps is not None
        header = skeleton_header(s.stream, s.instance, skeleton, s.fps, "m", 1.0, True, offsets_fixed=False)
        if s.bones:
            self.warn(f"VMC stream {s.stream!r}: {len(bones)} bones now (was {len(s.bones)}), new skeleton")
        s.bones = bones
        sid = header["skeleton_id"]
        s.skeleton = SkeletonMessage(s.stream, s.instance, sid, s.fps, "m", 1.0, skeleton, True, False)
        self._out.append((s.skeleton, frame[3]))

    def _positions(self, s: _Sender, run: list[int]) -> None:
        """World positions of a run of frames with the same bones, by one forward kinematics."""
        if not run or s.skeleton is None:
            return
        assert s.fps is not None  # known before any frame is sent
        fps = s.fps
        frames = [s.frames[k] for k in run]
        local = np.array([f[1] for f in frames])  # (n, B, 7), one conversion for the run
        roots = np.array([f[2] for f in frames])  # (n, 7)
        translations, rotations = unity_to_right_handed(local[..., :3], local[..., 3:])
        root_pos, root_rot = unity_to_right_handed(roots[:, :3], roots[:, 3:])
        positions, _ = forward_kinematics(s.skeleton.skeleton.parents, translations, rotations)
        world = humanoid.apply_root(root_pos, root_rot, positions).astype(np.float32)
        rotations[:, 0] = quat_mul(root_rot, rotations[:, 0])  # the hips' turn from the world's axes
        q = rotations.astype(np.float32)
        sid = s.skeleton.skeleton_id
        for f, p, r in zip(frames, world, q):
            self._out.append((FrameMessage(s.stream, s.instance, s.seq, s.seq / fps, sid, p, r), f[3]))
            s.seq += 1

    def messages(self) -> list[tuple[Message, float]]:
        """What the packets since the last call made, as (message, arrival) pairs in order."""
        out, self._out = self._out, []
        return out

    def feed(self, data: bytes, sender: Any, arrival: float) -> list[Decoded]:
        """One datagram from ``sender`` at ``arrival``: the (message, arrival) pairs it made, in
        order, and its ProtocolError last when it was malformed (nothing of it used)."""
        try:
            self.datagram(data, sender, arrival)
        except ProtocolError as e:
            return [*self.messages(), (e, arrival)]
        return list(self.messages())

    def tick(self, now: float) -> list[tuple[Message, float]]:
        """End the streams of senders silent for :data:`IDLE_END` seconds: what that made (their
        last frames, their end messages), and anything else not yet taken."""
        for key, s in list(self.senders.items()):
            if now - s.last >= IDLE_END:
                self._send(s, final=True)
                if s.skeleton is not None and s.seq:
                    self._out.append((EndMessage(s.stream, s.instance, s.seq - 1), now))
                    self.warn(f"VMC stream {s.stream!r}: silent for {IDLE_END:g} s, ended after {s.seq} frames")
                else:
                    self.warn(
                        f"VMC from {where(s.sender)}: ended after {len(s.frames)} frame(s), too few to know its rate"
                    )
                del self.senders[key]
        return self.messages()

"""Mocap frames from VMC senders (VirtualMotionCapture, VSeeFace, Waidayo, webcam trackers, ``kfm
replay --vmc``): OSC over UDP, the protocol in :mod:`replay.wire.vmc`.

:class:`VmcReceiver` is sans-IO: datagrams in (with their sender and arrival time), the
project's own skeleton, frame and end messages out, which the monitor handles as it does those of
any source. Per sender:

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

import random
from dataclasses import dataclass
from typing import Any

import numpy as np

from replay import humanoid
from replay.kinematics import forward_kinematics, quat_mul
from replay.limits import MAX_FPS, MIN_FPS
from replay.skeleton import Skeleton
from replay.wire import EndMessage, FrameMessage, Message, ProtocolError, SkeletonMessage, osc, skeleton_header, vmc
from stream.live.ports import Item, Warn
from stream.sources.receive import bind_udp, count_left, take

__all__ = ["COMMON_RATES", "IDLE_END", "RATE_FRAMES", "VmcConfig", "VmcReceiver", "VmcSource"]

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


class VmcReceiver:
    """Sans-IO VMC: :meth:`datagram` takes packets, :meth:`messages` gives what they made,
    :meth:`tick` ends silent senders. A stream is named by its sender's host and bone set, so a
    sender that restarts (on a new port) keeps its name: ``vmc-HOST`` for a host's first bone
    set, ``vmc-HOST-2``, ... for others; ``stream`` names the first instead (others ``NAME-2``, ...).
    ``fps`` fixes the rate."""

    def __init__(self, stream: str | None = None, fps: float | None = None, warn=None) -> None:
        self.stream, self.fixed_fps = stream, fps
        self.warn = warn or (lambda line: None)
        self.senders: dict[Any, _Sender] = {}
        self._out: list[tuple[Message, float]] = []
        self._others: set[str] = set()  # VMC addresses that carry no motion, said once each
        self._names: dict[tuple, str] = {}  # (host, bones) -> its stream name, kept across restarts

    def _name(self, sender: Any, bones: tuple[str, ...]) -> str:
        host = sender[0] if isinstance(sender, tuple) else str(sender)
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
        updates = [vmc.vmc_message(address, args) for address, args in osc.read_packet(data)]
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
        pos, _ = vmc.unity_to_right_handed(local[:, :3], local[:, 3:])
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
        translations, rotations = vmc.unity_to_right_handed(local[..., :3], local[..., 3:])
        root_pos, root_rot = vmc.unity_to_right_handed(roots[:, :3], roots[:, 3:])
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

    def tick(self, now: float) -> None:
        """End the streams of senders silent for :data:`IDLE_END` seconds."""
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


@dataclass(frozen=True)
class VmcConfig:
    """The UDP port the VMC input binds (0: a free one; VMC's own is 39539,
    :data:`replay.wire.vmc.DEFAULT_PORT`) on ``host``; ``stream`` names the first sender's
    stream (default ``vmc-HOST``), ``fps`` fixes the senders' rate (default: estimated)."""

    port: int = vmc.DEFAULT_PORT
    host: str = "127.0.0.1"
    stream: str | None = None
    fps: float | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> VmcSource:
        return VmcSource(self.host, self.port, self.stream, self.fps, warn)


class VmcSource:
    """A UDP socket bound to ``host:port`` for VMC senders (port 0: any free one); its notes (a
    sender's rate, a new skeleton) go to ``warn``."""

    name = "vmc_port"

    def __init__(
        self, host: str, port: int, stream: str | None = None, fps: float | None = None, warn: Warn | None = None
    ) -> None:
        self.socket = bind_udp(host, port)
        self.address = self.socket.getsockname()[1]
        self.receiver = VmcReceiver(stream, fps, warn)

    def pollable(self) -> object:
        return self.socket

    def receive(self, limit: int) -> list[Item]:
        out: list[Item] = []
        for (data, sender), arrival in take(lambda: self.socket.recvfrom(65535), BlockingIOError, limit):
            try:
                self.receiver.datagram(data, sender, arrival)
            except ProtocolError as e:
                out += self.receiver.messages()
                out.append((e, arrival))
        return out + self.receiver.messages()

    def tick(self, now: float) -> list[Item]:
        self.receiver.tick(now)
        return list(self.receiver.messages())

    def leftover(self) -> int:
        # every datagram waiting is a frame (a bundle), and so is each frame held while a rate is estimated
        held = sum(len(s.frames) for s in self.receiver.senders.values())
        return held + count_left(lambda: self.socket.recvfrom(65535), BlockingIOError, lambda d: True)

    def close(self) -> None:
        self.socket.close()

"""Bodies from Xsens MVN, Rokoko Studio Live and Axis Neuron: each a UDP port that the application
sends to, one sans-IO receiver per protocol (:class:`MvnReceiver`, :class:`RokokoReceiver`,
:class:`NeuronReceiver`: datagrams in, :class:`~stream.sources.bodies.BodyStreams` messages out)
and one socket adapter for the three (:class:`UdpBodySource`).

- **MVN** (:mod:`replay.wire.mvn`): a stream per sender and character, named by the character's
  meta data (``name:``) when it came first, else ``mvn-ID``; its segments as MVN names them (or as
  its scale datagram's null pose does), world positions and quaternions (type 02) or positions
  only (type 03); props and finger segments are skipped, said once; the sample counter numbers
  the frames, the time code times them.
- **Rokoko** (:mod:`replay.wire.rokoko`): a stream per sender and actor, named as the actor; the
  body's joints (with gloves, the fingers too), world transforms; faces and props are skipped,
  said once; the rate is the ``fps`` Studio says.
- **Axis Neuron** (:mod:`replay.wire.neuron`): a stream per sender and avatar, named as the avatar;
  the standard 59-bone hierarchy, its offsets from the first frame's displacement, or the actor's
  BVH exported from Axis (``skeleton``: needed for data without displacement); local transforms;
  the frame index numbers the frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from replay.skeleton import Skeleton
from replay.wire import ProtocolError, mvn, neuron, rokoko
from stream.live.ports import Item, Warn
from stream.sources.bodies import BodyStreams
from stream.sources.receive import bind_udp, count_left, take

__all__ = [
    "MvnConfig",
    "MvnReceiver",
    "NeuronConfig",
    "NeuronReceiver",
    "RokokoConfig",
    "RokokoReceiver",
    "UdpBodySource",
]


def _host(sender: Any) -> str:
    return sender[0] if isinstance(sender, tuple) else str(sender)


def _parents(names: tuple[str, ...], parent: dict) -> list[int]:
    """Each name's nearest ancestor among ``names`` (``parent``: the full tree), -1 for the root."""
    out = []
    for name in names:
        up = parent.get(name)
        while up is not None and up not in names:
            up = parent.get(up)
        out.append(-1 if up is None else names.index(up))
    return out


class _Receiver:
    system = ""

    def __init__(self, fps: float | None = None, warn: Warn | None = None) -> None:
        self.warn = warn or (lambda line: None)
        self.bodies = BodyStreams(self.system, fps, self.warn)
        self._said: set[str] = set()

    def _once(self, line: str) -> None:
        if line not in self._said and len(self._said) < 256:
            self._said.add(line)
            self.warn(line)

    def messages(self) -> list[Item]:
        return self.bodies.messages()

    def tick(self, now: float) -> None:
        self.bodies.tick(now)

    def frames_in(self, data: bytes) -> int:
        """How many frames a datagram left unread at shutdown held (for the count that says so)."""
        return 1


_MVN_TREE = {mvn.SEGMENTS[i]: mvn.SEGMENTS.get(p) for i, p in mvn.PARENT.items()}


class MvnReceiver(_Receiver):
    system = "MVN"

    def frames_in(self, data: bytes) -> int:
        return int(bytes(data[:6]) in (b"MXTP02", b"MXTP03"))  # not the meta and scale datagrams

    def __init__(self, fps: float | None = None, warn: Warn | None = None) -> None:
        super().__init__(fps, warn)
        self.meta: dict[tuple, str] = {}  # (host, character) -> name
        self.names: dict[tuple, dict[int, str]] = {}  # (host, character) -> segment names (scale datagram)
        self._bodies: dict[tuple, tuple] = {}  # ((host, character), segment IDs) -> (names, parents, named)

    def datagram(self, data: bytes, sender: Any, arrival: float) -> None:
        d = mvn.decode(data)
        key = (_host(sender), d.character)
        if d.kind == 12:
            if "name" in d.meta and len(self.meta) < 64:  # type: ignore[operator]
                self.meta[key] = d.meta["name"]  # type: ignore[index]
            return
        if d.kind == 13:
            if len(self.names) < 64:
                self.names[key] = d.names or {}
            return
        if d.kind not in (2, 3):
            self._once(f"MVN: MXTP{d.kind:02d} datagrams carry no pose this monitor reads; skipped")
            return
        if d.extra:
            self._once(f"MVN character {d.character}: {d.extra} prop and finger segment(s) skipped, the body kept")
        assert d.ids is not None and d.positions is not None
        order = np.argsort(d.ids)
        ids = d.ids[order].tolist()
        named = self.names.get(key, {})
        names = tuple(named.get(i) or mvn.SEGMENTS[i] for i in ids)
        if len(set(names)) != len(names):
            names = tuple(mvn.SEGMENTS[i] for i in ids)
        parents = _parents(
            tuple(mvn.SEGMENTS[i] for i in ids), {mvn.SEGMENTS[i]: mvn.SEGMENTS.get(p) for i, p in mvn.PARENT.items()}
        )
        if parents.count(-1) != 1:
            raise ProtocolError(f"MVN character {d.character}: the segments sent {ids[:8]} have no single root")
        name = self.meta.get(key) or f"mvn-{d.character}"
        self.bodies.body(key, name, names, parents, None, arrival)
        q = None if d.rotations is None else d.rotations[order]
        self.bodies.world(key, d.positions[order], q, arrival, d.time, d.sample)


class RokokoReceiver(_Receiver):
    system = "Rokoko"

    def __init__(self, fps: float | None = None, warn: Warn | None = None) -> None:
        super().__init__(fps, warn)
        self._parents: dict[tuple, list[int]] = {}  # a joint set -> its parents (one object per set)
        self._joints: dict[tuple, tuple] = {}  # a joint set -> the one tuple object that stands for it

    def datagram(self, data: bytes, sender: Any, arrival: float) -> None:
        scene = rokoko.decode(data)
        if scene.props:
            self._once(f"Rokoko: {scene.props} prop(s) in the scene: skipped, actors' bodies are followed")
        for actor in scene.actors:
            if actor.face:
                self._once(f"Rokoko actor {actor.name!r}: its face is skipped, its body followed")
            if actor.unknown:
                self._once(f"Rokoko actor {actor.name!r}: {', '.join(actor.unknown)} are not Studio's joints: skipped")
            if not actor.joints:
                self._once(f"Rokoko actor {actor.name!r}: no body (a face or gloves only?): not followed")
                continue
            if actor.joints[0] != "hip":
                raise ProtocolError(f"Rokoko actor {actor.name[:40]!r}: a body without its hip")
            key = (_host(sender), actor.name)
            parents = self._parents.get(actor.joints)
            if parents is None:
                if len(self._parents) >= 64:  # bounded: the joint sets are the sender's to choose
                    self._parents.clear()
                parents = self._parents[actor.joints] = _parents(actor.joints, rokoko.PARENT)
            joints = self._joints.setdefault(actor.joints, actor.joints) if len(self._joints) < 64 else actor.joints
            self.bodies.body(key, actor.name, joints, parents, None, arrival)
            self.bodies.rate(key, scene.fps)
            self.bodies.world(key, actor.positions, actor.rotations, arrival, scene.timestamp)


class NeuronReceiver(_Receiver):
    """``skeleton``: the actor's hierarchy (from its BVH), else Axis Neuron's standard one."""

    system = "Axis Neuron"

    def __init__(
        self, fps: float | None = None, warn: Warn | None = None, skeleton: Skeleton | None = None, metres_per_unit=0.01
    ):
        super().__init__(fps, warn)
        self.skeleton, self.metres_per_unit = skeleton, metres_per_unit
        self.body: tuple = (neuron.BONES, np.array(_parents(neuron.BONES, neuron.PARENT)), None)
        if skeleton is not None:
            self.body = (skeleton.names, skeleton.parents, skeleton.offsets * metres_per_unit)

    def datagram(self, data: bytes, sender: Any, arrival: float) -> None:
        names, parents, offsets = self.body  # the same objects each time: the body is described once
        f = neuron.decode(data, len(names))
        if not f.displacement and offsets is None:
            raise ProtocolError(
                "Axis Neuron: data without displacement needs the actor's skeleton: --neuron-skeleton FILE.bvh, "
                "exported from Axis, or turn displacement on in its BVH broadcast"
            )
        key = (_host(sender), f.avatar)
        self.bodies.body(key, f.name or f"neuron-{f.avatar}", names, parents, offsets, arrival)
        t = f.translations
        if not f.displacement:
            assert offsets is not None and t is not None
            t = np.concatenate([t, offsets[1:]])
        self.bodies.local(key, t, f.rotations, arrival, None, f.frame)


@dataclass(frozen=True)
class MvnConfig:
    """The UDP port MVN's network streamer sends to (its default 9763; 0: a free one) on ``host``."""

    port: int = mvn.DEFAULT_PORT
    host: str = "127.0.0.1"
    fps: float | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> UdpBodySource:
        return UdpBodySource("mvn", self.host, self.port, MvnReceiver(self.fps, warn))


@dataclass(frozen=True)
class RokokoConfig:
    """The UDP port Rokoko Studio's custom streaming sends to (its default 14043; 0: a free one)."""

    port: int = rokoko.DEFAULT_PORT
    host: str = "127.0.0.1"
    fps: float | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> UdpBodySource:
        return UdpBodySource("rokoko", self.host, self.port, RokokoReceiver(self.fps, warn))


@dataclass(frozen=True)
class NeuronConfig:
    """The UDP port Axis Neuron's BVH broadcast sends to (its default 7002; 0: a free one); ``skeleton``:
    a BVH exported from Axis for the actor's own hierarchy and offsets."""

    port: int = neuron.DEFAULT_PORT
    host: str = "127.0.0.1"
    fps: float | None = None
    skeleton: str | None = None

    def open(self, context: Any = None, warn: Warn | None = None) -> UdpBodySource:
        skeleton, unit = None, 0.01
        if self.skeleton:
            from replay import load_motion

            motion = load_motion(self.skeleton)
            skeleton, unit = motion.skeleton, motion.metres_per_unit
        return UdpBodySource("neuron", self.host, self.port, NeuronReceiver(self.fps, warn, skeleton, unit))


class UdpBodySource:
    """A UDP socket bound to ``host:port`` feeding one of the receivers above."""

    def __init__(self, name: str, host: str, port: int, receiver) -> None:
        self.name = name
        self.socket = bind_udp(host, port)
        self.address = self.socket.getsockname()[1]
        self.receiver = receiver

    def pollable(self) -> object:
        return self.socket

    def receive(self, limit: int) -> list[Item]:
        out: list[Item] = []
        for (data, sender), arrival in take(lambda: self.socket.recvfrom(1 << 16), BlockingIOError, limit):
            try:
                self.receiver.datagram(data, sender, arrival)
            except ProtocolError as e:
                out += self.receiver.messages()
                out.append((e, arrival))
        return out + self.receiver.messages()

    def tick(self, now: float) -> list[Item]:
        self.receiver.tick(now)
        return self.receiver.messages()

    def leftover(self) -> int:
        held = self.receiver.bodies.held()
        return held + count_left(lambda: self.socket.recv(1 << 16), BlockingIOError, self.receiver.frames_in)

    def close(self) -> None:
        self.socket.close()

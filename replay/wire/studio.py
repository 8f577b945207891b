"""Bodies from Xsens MVN, Rokoko Studio Live and Axis Neuron, decoded: one sans-IO decoder per
protocol (:class:`MvnDecoder`, :class:`RokokoDecoder`, :class:`NeuronDecoder`: datagrams in,
:class:`~replay.wire.bodies.BodyStreams` messages out), which :mod:`stream.sources.studio` feeds
from a UDP port that the application sends to.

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

from typing import Any

import numpy as np

from replay.skeleton import Skeleton
from replay.wire import mvn, neuron, rokoko
from replay.wire.bodies import BodyDecoder, parents_among
from replay.wire.messages import ProtocolError, Warn
from replay.wire.vmc import host_of

__all__ = ["MvnDecoder", "NeuronDecoder", "RokokoDecoder"]


_MVN_TREE = {mvn.SEGMENTS[i]: mvn.SEGMENTS.get(p) for i, p in mvn.PARENT.items()}


class MvnDecoder(BodyDecoder):
    """Xsens MVN's network streamer (:mod:`replay.wire.mvn`)."""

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
        key = (host_of(sender), d.character)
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
        parents = parents_among(
            tuple(mvn.SEGMENTS[i] for i in ids), {mvn.SEGMENTS[i]: mvn.SEGMENTS.get(p) for i, p in mvn.PARENT.items()}
        )
        if parents.count(-1) != 1:
            raise ProtocolError(f"MVN character {d.character}: the segments sent {ids[:8]} have no single root")
        name = self.meta.get(key) or f"mvn-{d.character}"
        self.bodies.body(key, name, names, parents, None, arrival)
        q = None if d.rotations is None else d.rotations[order]
        self.bodies.world(key, d.positions[order], q, arrival, d.time, d.sample)


class RokokoDecoder(BodyDecoder):
    """Rokoko Studio Live, JSON v3 (:mod:`replay.wire.rokoko`)."""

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
            key = (host_of(sender), actor.name)
            parents = self._parents.get(actor.joints)
            if parents is None:
                if len(self._parents) >= 64:  # bounded: the joint sets are the sender's to choose
                    self._parents.clear()
                parents = self._parents[actor.joints] = parents_among(actor.joints, rokoko.PARENT)
            joints = self._joints.setdefault(actor.joints, actor.joints) if len(self._joints) < 64 else actor.joints
            self.bodies.body(key, actor.name, joints, parents, None, arrival)
            self.bodies.rate(key, scene.fps)
            self.bodies.world(key, actor.positions, actor.rotations, arrival, scene.timestamp)


class NeuronDecoder(BodyDecoder):
    """Axis Neuron's BVH broadcast (:mod:`replay.wire.neuron`); ``skeleton``: the actor's hierarchy
    (from its BVH), else Axis Neuron's standard one."""

    system = "Axis Neuron"

    def __init__(
        self, fps: float | None = None, warn: Warn | None = None, skeleton: Skeleton | None = None, metres_per_unit=0.01
    ):
        super().__init__(fps, warn)
        self.skeleton, self.metres_per_unit = skeleton, metres_per_unit
        self.body: tuple = (neuron.BONES, np.array(parents_among(neuron.BONES, neuron.PARENT)), None)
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
        key = (host_of(sender), f.avatar)
        self.bodies.body(key, f.name or f"neuron-{f.avatar}", names, parents, offsets, arrival)
        t = f.translations
        if not f.displacement:
            assert offsets is not None and t is not None
            t = np.concatenate([t, offsets[1:]])
        self.bodies.local(key, t, f.rotations, arrival, None, f.frame)

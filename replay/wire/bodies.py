"""Streams of bodies whose senders describe each frame by its bones' transforms: the part of the
studio systems' decoders (NatNet, Xsens MVN, Rokoko Studio Live, Axis Neuron) that is the same for
each. Sans-IO: a protocol's decoder (:class:`BodyDecoder`) hands it decoded bodies and frames, it
gives the project's own skeleton, frame and end messages, which the monitor handles as it does
those of any source.

A decoder says, per stream (a hashable ``key`` of its choosing: a sender and an actor):

- :meth:`BodyStreams.body`: the bones' names, parents (parents first) and rest offsets in metres,
  right-handed Y up, or no offsets (they are then the first frame's); a different body later is a
  new skeleton on the same stream (a skeleton added in Motive, a glove put on);
- each frame, either the bones' local transforms (:meth:`BodyStreams.local`: translations (J, 3)
  and rotations (J, 4) relative to the parent, the root's to the world) or their world transforms
  (:meth:`BodyStreams.world`: positions (J, 3), rotations (J, 4) or none), with the sender's own
  frame counter and clock where it has them.

Out come frames with world positions and each bone's local rotation (the skeleton says
``offsets_fixed: false``: a body's bones need not stay at their rest offsets, so a recording of it
has translation channels on every joint), numbered by the sender's counter where it sends one, so
that a lost datagram is a gap the monitor counts. The rate is the one given, else estimated from
the first :data:`~replay.wire.vmc.RATE_FRAMES` frames' sender times (or, for a sender without a
clock, a quarter of a second of arrivals) and taken as the common rate near it; frames wait for it.
A stream silent for :data:`IDLE_END` seconds has ended; a counter that jumps back, or ahead by
more than :data:`MAX_JUMP` frames, starts a new instance (the sender restarted).
"""

from __future__ import annotations

import random
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.kinematics import depth_levels, forward_positions, quat_conj, quat_mul, quat_rotate
from replay.limits import MAX_FPS, MAX_JOINTS, MAX_VALUE
from replay.skeleton import Skeleton
from replay.wire.messages import (
    Decoded,
    EndMessage,
    FrameMessage,
    ProtocolError,
    SkeletonMessage,
    Warn,
    skeleton_header,
)
from replay.wire.vmc import IDLE_END, RATE_FRAMES, common_rate

__all__ = ["IDLE_END", "MAX_JUMP", "MAX_STREAMS", "BodyDecoder", "BodyStreams", "parents_among"]


#: Streams followed at once (more are refused, one error each).
MAX_STREAMS = 64
#: A counter ahead by more than this many frames is a restarted sender, not lost datagrams.
MAX_JUMP = 100_000
#: Seconds of arrivals a rate is estimated from when the sender has no clock of its own.
ARRIVAL_SPAN = 0.25
#: Frames held for a rate at most (then it is estimated from what there is).
MAX_HELD = 4096


@dataclass
class _Stream:
    key: Any
    name: str
    system: str
    names: tuple[str, ...] = ()
    parents: NDArray = field(default_factory=lambda: np.zeros(0, dtype=np.intp))
    offsets: NDArray | None = None  # (J, 3) metres, None: the first frame's
    instance: int = 0
    skeleton: SkeletonMessage | None = None
    fps: float | None = None
    base: int | None = None  # the sender's counter at seq 0
    seq: int = -1  # the last seq sent
    last: float = 0.0  # arrival of its latest frame
    # frames not yet sent: (kind, a, b, arrival, sender time, counter)
    held: list = field(default_factory=list)
    given: tuple | None = None  # the objects the receiver described the body with, as given
    levels: list = field(default_factory=list)  # the tree's levels (forward kinematics a level at a time)


def _check(what: str, array: NDArray, shape: tuple[int, ...]) -> NDArray:
    a = np.asarray(array, dtype=np.float64)
    if a.shape != shape:
        raise ProtocolError(f"{what}: expected shape {shape}, got {a.shape}")
    if not np.isfinite(a).all() or np.abs(a).max(initial=0.0) > MAX_VALUE:
        raise ProtocolError(f"{what}: values must be finite and within +-{MAX_VALUE:g}")
    return a


def _unit(what: str, q: NDArray) -> NDArray:
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not ((norm >= 0.5) & (norm <= 2.0)).all():  # unit, give or take float32 rounding and sloppy senders
        raise ProtocolError(f"{what}: rotations must be unit quaternions")
    return q / norm


class BodyStreams:
    """Sans-IO bodies to messages; ``system`` names the protocol in lines (``NatNet``, ``MVN``, ...),
    ``fps`` fixes every stream's rate (default: the one a frame gives, else estimated); lines the
    user should see go to ``warn``."""

    def __init__(self, system: str, fps: float | None = None, warn: Warn | None = None) -> None:
        self.system, self.fixed_fps = system, fps
        self.warn = warn or (lambda line: None)
        self.streams: dict[Any, _Stream] = {}
        self._out: list[Decoded] = []

    def _stream(self, key: Any, name: str) -> _Stream:
        s = self.streams.get(key)
        if s is None:
            if len(self.streams) >= MAX_STREAMS:
                raise ProtocolError(f"{self.system} {name[:60]!r}: refused, {MAX_STREAMS} streams are followed already")
            used = {t.name for t in self.streams.values()}
            unique, n = name, 2
            while unique in used:  # two actors (or senders) of one name
                unique, n = f"{name}-{n}", n + 1
            s = self.streams[key] = _Stream(key, unique, self.system, instance=_instance())
            self.warn(f"{self.system}: stream {unique!r}")
        return s

    def body(self, key: Any, name: str, names, parents, offsets: NDArray | None, arrival: float) -> None:
        """Stream ``key`` (named ``name`` when new) has this body; a changed one is a new skeleton.
        A receiver that gives the very same objects again (each frame of a body it keeps) costs a lookup."""
        s = self.streams.get(key)
        if (
            s is not None
            and s.given is not None
            and s.given[0] is names
            and s.given[1] is parents
            and s.given[2] is offsets
        ):
            return
        given = (names, parents, offsets)
        names = tuple(names)
        j = len(names)
        if not 1 <= j <= MAX_JOINTS:
            raise ProtocolError(f"{self.system} {name[:60]!r}: {j} bones, expected 1 to {MAX_JOINTS}")
        parents = np.asarray(parents, dtype=np.intp)
        if (
            parents.shape != (j,)
            or parents[0] != -1
            or np.any(parents[1:] < 0)
            or np.any(parents[1:] >= np.arange(1, j))
        ):
            raise ProtocolError(f"{self.system} {name[:60]!r}: bones must list one root first and parents first")
        if len(set(names)) != j:
            raise ProtocolError(f"{self.system} {name[:60]!r}: bone names must be unique")
        if offsets is not None:
            offsets = _check(f"{self.system} {name[:60]!r} offsets", offsets, (j, 3))
        s = self._stream(key, name)
        s.given = None
        same = s.names == names and np.array_equal(s.parents, parents)
        if same and (offsets is None or (s.offsets is not None and np.allclose(s.offsets, offsets, atol=1e-6))):
            s.given = given
            return
        self._flush(s)  # frames of the old body go out on the old skeleton
        if s.names:
            self.warn(f"{self.system} stream {s.name!r}: a new body of {j} bones (was {len(s.names)}), new skeleton")
        s.names, s.parents, s.offsets, s.skeleton = names, parents, offsets, None
        s.levels = depth_levels(parents)
        s.given = given

    def local(self, key, translations, rotations, arrival: float, time: float | None = None, counter=None) -> None:
        """One frame of stream ``key``'s local bone transforms (metres; the root's to the world)."""
        s = self._known(key)
        j = len(s.names)
        t = _check(f"{self.system} {s.name!r} translations", translations, (j, 3))
        q = _unit(f"{self.system} {s.name!r}", _check(f"{self.system} {s.name!r} rotations", rotations, (j, 4)))
        self._hold(s, ("local", t, q, arrival, time, counter))

    def world(self, key, positions, rotations, arrival: float, time: float | None = None, counter=None) -> None:
        """One frame of stream ``key``'s world bone transforms (metres), ``rotations`` None for positions only."""
        s = self._known(key)
        j = len(s.names)
        p = _check(f"{self.system} {s.name!r} positions", positions, (j, 3))
        q = None
        if rotations is not None:
            q = _unit(f"{self.system} {s.name!r}", _check(f"{self.system} {s.name!r} rotations", rotations, (j, 4)))
        self._hold(s, ("world", p, q, arrival, time, counter))

    def rate(self, key: Any, fps: float) -> None:
        """The sender says stream ``key``'s rate (Rokoko's ``fps``)."""
        s = self._known(key)
        if s.fps is None and self.fixed_fps is None:
            s.fps = common_rate(float(fps))

    def _known(self, key: Any) -> _Stream:
        s = self.streams.get(key)
        if s is None or not s.names:
            raise ProtocolError(f"{self.system}: a frame of a body not yet described")
        return s

    def _hold(self, s: _Stream, frame: tuple) -> None:
        if s.held and (frame[0] != s.held[0][0] or (frame[2] is None) != (s.held[0][2] is None)):
            self._flush(s)
        s.held.append(frame)
        s.last = frame[3]

    def messages(self) -> list[Decoded]:
        """What the frames since the last call made, as (message, arrival) pairs in order."""
        for s in self.streams.values():
            self._flush(s)
        out, self._out = self._out, []
        return out

    def tick(self, now: float) -> None:
        """End the streams silent for :data:`IDLE_END` seconds."""
        for key, s in list(self.streams.items()):
            if s.held and now - s.last >= IDLE_END:
                self._flush(s, final=True)
            if s.skeleton is not None and s.seq >= 0 and now - s.last >= IDLE_END:
                self._out.append((EndMessage(s.name, s.instance, s.seq), now))
                self.warn(f"{self.system} stream {s.name!r}: silent for {IDLE_END:g} s, ended after {s.seq + 1} frames")
                s.skeleton, s.seq, s.base, s.instance = None, -1, None, _instance()
                del self.streams[key]

    def held(self) -> int:
        """Frames waiting for their stream's rate."""
        return sum(len(s.held) for s in self.streams.values())

    # ---------------------------------------------------------------------------------------------

    def _flush(self, s: _Stream, final: bool = False) -> None:
        if not s.held:
            return
        if s.fps is None:
            if self.fixed_fps is not None:
                s.fps = float(self.fixed_fps)
            elif (len(s.held) >= RATE_FRAMES and self._spanned(s)) or (final and len(s.held) >= 2):
                s.fps = self._estimate(s)
            elif final:
                self.warn(f"{self.system} stream {s.name!r}: ended after 1 frame, too few to know its rate")
                s.held.clear()
                return
            else:
                return
        held, s.held = s.held, []
        kind = held[0][0]
        a = np.stack([f[1] for f in held])
        with_rotations = held[0][2] is not None
        b = np.stack([f[2] for f in held]) if with_rotations else None
        rotations: NDArray | None = b
        if kind == "local":
            assert b is not None  # local frames always have rotations
            positions = forward_positions(s.parents, s.levels, a, b)
        else:
            positions, rotations = a, None if b is None else self._locals(s, b)
        if s.skeleton is None:
            self._skeleton(s, kind, a[0], positions[0], None if b is None else b[0], held[0][3])
        assert s.skeleton is not None and s.fps is not None
        sid, fps = s.skeleton.skeleton_id, s.fps
        p32 = positions.astype(np.float32)
        q32 = None if rotations is None else rotations.astype(np.float32)
        for k, f in enumerate(held):
            seq = self._seq(s, f[5])
            if seq is None:  # the sender restarted: the frames after this one are a new instance
                self._out.append((EndMessage(s.name, s.instance, s.seq), f[3]))
                s.instance, s.base, s.seq = _instance(), f[5], -1
                self._skeleton(s, kind, a[k], positions[k], None if b is None else b[k], f[3])
                sid = s.skeleton.skeleton_id  # type: ignore[union-attr]
                seq = 0
            s.seq = max(s.seq, seq)
            self._out.append(
                (FrameMessage(s.name, s.instance, seq, seq / fps, sid, p32[k], None if q32 is None else q32[k]), f[3])
            )

    def _seq(self, s: _Stream, counter) -> int | None:
        if counter is None:
            return s.seq + 1
        if s.base is None:
            s.base = int(counter)
        seq = int(counter) - s.base
        if seq < 0 or seq > s.seq + MAX_JUMP:
            self.warn(
                f"{self.system} stream {s.name!r}: its frame counter went from {s.base + s.seq} to {counter}: restarted"
            )
            return None
        return seq

    def _locals(self, s: _Stream, world: NDArray) -> NDArray:
        """Local rotations (n, J, 4) from world ones: each bone's from its parent's."""
        local = world.copy()
        child = np.flatnonzero(s.parents >= 0)
        local[:, child] = quat_mul(quat_conj(world[:, s.parents[child]]), world[:, child])
        return local

    def _skeleton(self, s: _Stream, kind: str, sent: NDArray, positions: NDArray, rotations, arrival: float) -> None:
        """The stream's skeleton: its rest offsets as given, else this frame's: the local translations
        ``sent`` (J, 3), or from world ``positions`` (J, 3) and ``rotations`` (J, 4) or None."""
        offsets = s.offsets
        if offsets is None and kind == "local":
            offsets = sent
        elif offsets is None:
            child = np.flatnonzero(s.parents >= 0)
            offsets = np.zeros((len(s.names), 3))
            offsets[0] = positions[0]
            delta = positions[child] - positions[s.parents[child]]
            # in the parent's frame: its world rotation (without rotations, the world's)
            offsets[child] = delta if rotations is None else quat_rotate(quat_conj(rotations[s.parents[child]]), delta)
        j = len(s.names)
        skeleton = Skeleton(s.names, s.parents, offsets, tuple(() for _ in range(j)), np.zeros(j, dtype=bool))
        assert s.fps is not None
        with_rotations = rotations is not None
        header = skeleton_header(s.name, s.instance, skeleton, s.fps, "m", 1.0, with_rotations, offsets_fixed=False)
        s.skeleton = SkeletonMessage(
            s.name, s.instance, header["skeleton_id"], s.fps, "m", 1.0, skeleton, with_rotations, not with_rotations
        )
        self._out.append((s.skeleton, arrival))

    def _spanned(self, s: _Stream) -> bool:
        """Enough frames to time: by the sender's clock, :data:`RATE_FRAMES`; by arrival, also
        :data:`ARRIVAL_SPAN` seconds of them (a burst after a stall says nothing of the rate)."""
        if all(f[4] is not None for f in s.held):
            return True
        return s.held[-1][3] - s.held[0][3] >= ARRIVAL_SPAN or len(s.held) >= MAX_HELD

    def _estimate(self, s: _Stream) -> float:
        sent = [f[4] for f in s.held]
        times: list[float] = [f[3] for f in s.held]
        clock = "arrival"
        if all(t is not None for t in sent):
            told = [float(t) for t in sent]
            if all(b > a for a, b in zip(told, told[1:])):
                times, clock = told, "its own clock"
        span = times[-1] - times[0]
        counters = [f[5] for f in s.held]
        steps = len(times) - 1
        if all(c is not None for c in counters) and counters[-1] > counters[0]:
            steps = int(counters[-1]) - int(counters[0])  # lost datagrams are frames all the same
        estimate = steps / span if span > 0 else MAX_FPS
        fps = common_rate(estimate)
        self.warn(f"{self.system} stream {s.name!r}: {estimate:.2f} fps by {clock}, taken as {fps:g}")
        return fps


def _instance() -> int:
    return random.SystemRandom().randrange(1, 2**31)


def parents_among(names: tuple[str, ...], parent: dict) -> list[int]:
    """Each name's nearest ancestor among ``names`` (``parent``: the full tree), -1 for the root."""
    out = []
    for name in names:
        up = parent.get(name)
        while up is not None and up not in names:
            up = parent.get(up)
        out.append(-1 if up is None else names.index(up))
    return out


class BodyDecoder:
    """A studio system's sans-IO decoder: :meth:`feed` takes a datagram and gives what it made (a
    malformed one: its ProtocolError, as an item), :meth:`tick` ends silent streams and gives what
    that made; :meth:`datagram` (the protocol's own, in each subclass) and :meth:`messages` are
    the two halves of :meth:`feed`. Its :class:`BodyStreams` are ``bodies``; ``system`` names the
    protocol in lines; ``fps`` fixes the rate; lines the user should read go to ``warn``, each
    notice once."""

    system = ""

    def __init__(self, fps: float | None = None, warn: Warn | None = None) -> None:
        self.warn = warn or (lambda line: None)
        self.bodies = BodyStreams(self.system, fps, self.warn)
        self._said: set[str] = set()

    def _once(self, line: str) -> None:
        if line not in self._said and len(self._said) < 256:
            self._said.add(line)
            self.warn(line)

    def datagram(self, data: bytes, sender: Any, arrival: float) -> None:
        """One datagram from ``sender`` (a (host, port) pair); ProtocolError when it is malformed."""
        raise NotImplementedError

    def feed(self, data: bytes, sender: Any, arrival: float) -> list[Decoded]:
        """One datagram from ``sender`` at ``arrival``: the (message, arrival) pairs it made, in
        order, and its ProtocolError last when it was malformed (nothing of it used)."""
        return self.feed_many([(data, sender, arrival)])

    def feed_many(self, datagrams: Iterable[tuple[bytes, Any, float]]) -> list[Decoded]:
        """``(data, sender, arrival)`` datagrams in arrival order: what they made, each malformed
        one's ProtocolError in its place. The frames held between errors are turned into messages
        together (one forward kinematics for a socket's backlog, not one per datagram)."""
        out: list[Decoded] = []
        for data, sender, arrival in datagrams:
            try:
                self.datagram(data, sender, arrival)
            except ProtocolError as e:
                out += self.messages()
                out.append((e, arrival))
        return out + self.messages()

    def messages(self) -> list[Decoded]:
        """What the datagrams since the last call made, in order."""
        return self.bodies.messages()

    def tick(self, now: float) -> list[Decoded]:
        """End the streams silent for :data:`IDLE_END` seconds: what that made."""
        self.bodies.tick(now)
        return self.bodies.messages()

    def frames_in(self, data: bytes) -> int:
        """How many frames a datagram left unread at shutdown held (for the count that says so)."""
        return 1

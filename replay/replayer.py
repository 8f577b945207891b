"""Put recorded motion on the wire as if it came from a stage.

:class:`Replayer` paces frames on an absolute schedule: frame ``n`` leaves at
``t0 + n / (fps x speed)``, so a slow send never accumulates into drift;
``speed=0`` sends as fast as the transport takes them. The skeleton goes
first and again at least once a second. A finished (not looped) replay ends
with an end-of-stream message. Transports are thin adapters with a ``send``
for each message kind: :class:`ZmqSender`, :class:`OscSender`, :class:`VmcSender` and
:class:`LslSender`.
"""

from __future__ import annotations

import random
import socket
import sys
import threading
import time
from dataclasses import dataclass

import numpy as np

from replay import protocol
from replay.skeleton import Motion

__all__ = [
    "DEFAULT_ZMQ",
    "LslSender",
    "OscSender",
    "ReplayStats",
    "Replayer",
    "VmcSender",
    "ZmqSender",
    "parse_host_port",
]

#: Where ``kfm monitor`` listens and ``kfm replay`` sends by default.
DEFAULT_ZMQ = "tcp://127.0.0.1:5570"
#: Messages a ZeroMQ socket queues before a PUB drops (about 60 MB of 31-joint frames).
HWM = 100_000


def parse_host_port(text: str, default_host: str = "127.0.0.1") -> tuple[str, int]:
    """``HOST:PORT`` or ``PORT`` -> (host, port); ValueError with the reason."""
    host, _, port = text.rpartition(":")
    try:
        number = int(port)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, not {text!r}") from None
    if not 0 < number < 65536:
        raise ValueError(f"port {number} out of range")
    return host or default_host, number


class ZmqSender:
    """A ZeroMQ XPUB that connects to a monitor (which binds); ``bind=True`` binds instead.

    XPUB rather than PUB so that :meth:`wait_for_subscriber` can see the
    subscription arrive instead of sleeping and hoping (the slow joiner).
    A PUB drops messages once ``HWM`` are queued for a slow subscriber, as a
    stage would; ``block=True`` (``kfm replay --speed 0``) waits for room
    instead, so an unpaced replay is sent "as fast as the socket takes" and
    loses nothing.
    """

    def __init__(self, endpoint: str = DEFAULT_ZMQ, bind: bool = False, context=None, block: bool = False) -> None:
        import zmq

        self._zmq = zmq
        self._own_context = context is None
        self.context = context or zmq.Context()
        self.socket = self.context.socket(zmq.XPUB)
        self.socket.setsockopt(zmq.SNDHWM, HWM)
        self.block = block
        if block:  # wait for room instead of dropping when the subscriber's queue is full
            self.socket.setsockopt(zmq.XPUB_NODROP, 1)
        (self.socket.bind if bind else self.socket.connect)(endpoint)
        self.endpoint = endpoint

    def wait_for_subscriber(self, timeout: float) -> bool:
        """True once a subscription arrives, False after ``timeout`` seconds."""
        if self.socket.poll(int(timeout * 1000), self._zmq.POLLIN):
            self.socket.recv()
            return True
        return False

    def skeleton(self, header: dict) -> None:
        self.socket.send_multipart(protocol.encode_skeleton(header))

    def frame(self, stream, instance, seq, fps, skeleton_id, positions) -> None:
        self.socket.send_multipart(
            protocol.encode_frame(stream, instance, seq, fps, skeleton_id, positions), copy=False
        )

    def end(self, stream, instance, seq) -> None:
        self.socket.send_multipart(protocol.encode_end(stream, instance, seq))

    def close(self, linger: float | None = None) -> None:
        """Close; queued messages get ``linger`` seconds to leave (default: 30 when
        blocking, so an unpaced replay's tail and its end message are not lost, else 2)."""
        if linger is None:
            linger = 30.0 if self.block else 2.0
        self.socket.close(linger=int(linger * 1000))
        if self._own_context:
            self.context.term()  # returns once the queue has left (or lingered out); exiting without it loses the tail


class OscSender:
    """OSC over UDP to ``host:port``."""

    def __init__(self, host: str, port: int) -> None:
        self.address = (host, port)
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def wait_for_subscriber(self, timeout: float) -> bool:
        return True  # UDP has no subscribers to wait for

    def skeleton(self, header: dict) -> None:
        for dgram in protocol.skeleton_osc(header):
            self.socket.sendto(dgram, self.address)

    def frame(self, stream, instance, seq, fps, skeleton_id, positions) -> None:
        self.socket.sendto(protocol.frame_osc(stream, instance, seq, fps, skeleton_id, positions), self.address)

    def end(self, stream, instance, seq) -> None:
        self.socket.sendto(protocol.end_osc(stream, instance, seq), self.address)

    def close(self, linger: float | None = None) -> None:
        self.socket.close()


class VmcSender:
    """A motion as VMC over UDP to ``host:port``: one bundle per frame with the local transforms
    of the humanoid bones its joints map to (:func:`replay.vmc.bone_map`, extended by
    ``extra``); frame ``seq`` is the motion's frame ``seq % n_frames``. VMC has no skeleton or
    end message: receivers learn the bones from the frames (and see a stream end when it falls
    silent)."""

    def __init__(self, motion: Motion, host: str, port: int, extra: dict[str, str] | None = None) -> None:
        from replay import vmc

        pairs = vmc.bone_map(motion.skeleton.names, motion.skeleton.parents, extra)
        self.bones = tuple(b for b, _ in pairs)
        self.joints = tuple(j for _, j in pairs)
        self.positions, self.rotations = vmc.humanoid_transforms(motion, pairs)
        self._bundle = vmc.frame_bundle
        self.address = (host, port)
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def wait_for_subscriber(self, timeout: float) -> bool:
        return True  # UDP has no subscribers to wait for

    def skeleton(self, header: dict) -> None:
        pass  # VMC carries the bones in every frame

    def frame(self, stream, instance, seq, fps, skeleton_id, positions) -> None:
        i = seq % len(self.positions)
        self.socket.sendto(self._bundle(self.bones, self.positions[i], self.rotations[i], seq / fps), self.address)

    def end(self, stream, instance, seq) -> None:
        pass  # VMC has no end of stream

    def close(self, linger: float | None = None) -> None:
        self.socket.close()


class LslSender:
    """A motion as a Lab Streaming Layer outlet named ``name``: type ``MoCap``, three float32
    channels per joint (metres), the file's nominal rate, the skeleton in the stream's ``desc``
    (:mod:`replay.lsl`). Each frame is stamped with the LSL clock when it is pushed. LSL has no
    end-of-stream message: an inlet sees the outlet go (and ``kfm monitor`` a stream fall silent)."""

    def __init__(self, motion: Motion, name: str, source_id: str | None = None) -> None:
        from replay.lsl import load_pylsl

        pylsl = load_pylsl()

        from replay import lsl

        # in metres from the file's float64 positions (the float32 frames the replayer hands every
        # sender would be rounded twice); frame ``seq`` is the motion's ``seq % n_frames``
        self.metres = (motion.positions * motion.metres_per_unit).astype(np.float32).reshape(motion.n_frames, -1)
        j = motion.skeleton.n_joints
        info = pylsl.StreamInfo(name, lsl.MOCAP_TYPE, 3 * j, motion.fps, "float32", source_id or f"kfm-{name}")
        lsl.describe(info.desc(), motion.skeleton, motion.metres_per_unit)
        self.outlet = pylsl.StreamOutlet(info, chunk_size=1, max_buffered=60)
        self.name = name

    def wait_for_subscriber(self, timeout: float) -> bool:
        return bool(self.outlet.wait_for_consumers(timeout))

    def skeleton(self, header: dict) -> None:
        pass  # the stream's desc holds it

    def frame(self, stream, instance, seq, fps, skeleton_id, positions) -> None:
        self.outlet.push_sample(self.metres[seq % len(self.metres)])

    def end(self, stream, instance, seq) -> None:
        pass  # LSL has no end of stream

    def close(self, linger: float | None = None) -> None:
        """Give the last samples ``linger`` seconds (default 0.5) to reach the inlets, then go."""
        if self.outlet.have_consumers():
            time.sleep(0.5 if linger is None else linger)  # liblsl has no flush; an outlet's end drops its queue
        del self.outlet


@dataclass
class ReplayStats:
    frames: int = 0
    skeletons: int = 0
    started: float = 0.0
    elapsed: float = 0.0
    max_lag: float = 0.0  # seconds a frame left after its scheduled time, at most

    @property
    def rate(self) -> float:
        return self.frames / self.elapsed if self.elapsed > 0 else 0.0


class Replayer:
    """Send ``motion`` through ``sender`` as stream ``stream``.

    ``speed`` scales time (0: unpaced); ``loop`` starts over at the end with
    the sequence numbers running on; ``frames`` caps how many frames go out
    (None: the file once, or forever with ``loop``).
    """

    def __init__(
        self,
        motion: Motion,
        sender,
        stream: str = "mocap",
        speed: float = 1.0,
        loop: bool = False,
        frames: int | None = None,
        instance: int | None = None,
    ) -> None:
        if not (speed >= 0 and np.isfinite(speed)):
            raise ValueError(f"speed must be 0 or positive, not {speed}")
        self.motion = motion
        self.sender = sender
        self.stream = stream
        self.speed = speed
        self.loop = loop
        self.limit = frames
        self.instance = instance if instance is not None else random.SystemRandom().randrange(1, 2**31)
        self.header = protocol.skeleton_header(
            stream, self.instance, motion.skeleton, motion.fps, motion.unit, motion.metres_per_unit
        )
        self.positions = np.ascontiguousarray(motion.positions, dtype=np.float32)
        self.stats = ReplayStats()

    def run(self, stop: threading.Event | None = None, progress=None) -> ReplayStats:
        """Send until done or ``stop`` is set; ``progress(stats, lag)`` is called about 5 times a second."""
        stop = stop or threading.Event()
        m, send = self.motion, self.sender
        total = None if self.loop else m.n_frames
        if self.limit is not None:
            total = self.limit if total is None else min(self.limit, total)
        period = 0.0 if self.speed == 0 else 1.0 / (m.fps * self.speed)
        s = self.stats
        s.started = time.perf_counter()
        send.skeleton(self.header)
        s.skeletons += 1
        last_skeleton = last_progress = s.started
        seq = 0
        sid = self.header["skeleton_id"]
        try:
            while (total is None or seq < total) and not stop.is_set():
                now = time.perf_counter()
                if period:
                    due = s.started + seq * period
                    if due > now:
                        time.sleep(due - now)
                        now = time.perf_counter()
                    lag = now - due
                    s.max_lag = max(s.max_lag, lag)
                else:
                    lag = 0.0
                if now - last_skeleton >= 1.0:  # re-sent at least once a second, for late subscribers
                    send.skeleton(self.header)
                    s.skeletons += 1
                    last_skeleton = now
                send.frame(self.stream, self.instance, seq, m.fps, sid, self.positions[seq % m.n_frames])
                seq += 1
                s.frames = seq
                if progress is not None and now - last_progress >= 0.2:
                    s.elapsed = now - s.started
                    progress(s, lag)
                    last_progress = now
        finally:
            s.elapsed = time.perf_counter() - s.started
            if seq:
                send.end(self.stream, self.instance, seq - 1)
        return s


def terminal_progress(stats: ReplayStats, lag: float) -> None:
    """One updating line on stderr: frames, rate, lag."""
    sys.stderr.write(f"\r{stats.frames:>9} frames  {stats.rate:>9,.0f} fr/s  lag {lag * 1000:6.2f} ms ")
    sys.stderr.flush()

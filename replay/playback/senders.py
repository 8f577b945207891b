"""The transports a replay sends through, thin adapters with one ``send`` per message kind
(``skeleton``, ``frame``, ``frames``: several consecutive frames at once, ``end``) around the pure
codecs of :mod:`replay.wire`: :class:`ZmqSender`, :class:`OscSender`, :class:`VmcSender` and
:class:`LslSender`. :class:`~replay.playback.pacing.Replayer` decides when."""

from __future__ import annotations

import socket
import time

import numpy as np

from replay import bonemap, humanoid
from replay.skeleton import Motion
from replay.wire import osc, vmc, zeromq
from replay.wire.endpoints import DEFAULT_ZMQ, HWM

__all__ = ["LslSender", "OscSender", "VmcSender", "ZmqSender"]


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
        self.socket.send_multipart(zeromq.encode_skeleton(header))

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        parts = zeromq.encode_frame(stream, instance, seq, fps, skeleton_id, positions, rotations)
        self.socket.send_multipart(parts, copy=False)

    def frames(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        """Frames ``seq`` .. (positions (n, J, 3), rotations (n, J, 4) or None) as one batched message."""
        parts = zeromq.encode_frames(stream, instance, seq, fps, skeleton_id, positions, rotations)
        self.socket.send_multipart(parts, copy=False)

    def end(self, stream, instance, seq) -> None:
        self.socket.send_multipart(zeromq.encode_end(stream, instance, seq))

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
        for dgram in osc.skeleton_osc(header):
            self.socket.sendto(dgram, self.address)

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        self.socket.sendto(osc.frame_osc(stream, instance, seq, fps, skeleton_id, positions, rotations), self.address)

    def frames(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        """As many frames in each datagram as fit the safe size (with their rotations, if given)."""
        for dgram in osc.frames_osc(stream, instance, seq, fps, skeleton_id, positions, rotations):
            self.socket.sendto(dgram, self.address)

    def end(self, stream, instance, seq) -> None:
        self.socket.sendto(osc.end_osc(stream, instance, seq), self.address)

    def close(self, linger: float | None = None) -> None:
        self.socket.close()


class VmcSender:
    """A motion as VMC over UDP to ``host:port``: one bundle per frame with the local transforms
    of the humanoid bones its joints map to (:func:`replay.bonemap.map_skeleton`, extended by
    ``extra``); frame ``seq`` is the motion's frame ``seq % n_frames``. VMC has no skeleton or
    end message: receivers learn the bones from the frames (and see a stream end when it falls
    silent)."""

    def __init__(self, motion: Motion, host: str, port: int, extra: dict[str, str] | None = None) -> None:
        self.map = bonemap.map_skeleton(motion.skeleton, extra, motion.positions[0] if motion.n_frames else None)
        pairs = self.map.pairs
        self.bones = tuple(b for b, _ in pairs)
        self.joints = tuple(j for _, j in pairs)
        self.positions, self.rotations = humanoid.humanoid_transforms(motion, pairs)
        self._bundle = vmc.frame_bundle
        self.address = (host, port)
        self.socket = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def wait_for_subscriber(self, timeout: float) -> bool:
        return True  # UDP has no subscribers to wait for

    def skeleton(self, header: dict) -> None:
        pass  # VMC carries the bones in every frame

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        i = seq % len(self.positions)
        self.socket.sendto(self._bundle(self.bones, self.positions[i], self.rotations[i], seq / fps), self.address)

    def frames(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        for k in range(len(positions)):  # VMC has one bundle per frame
            self.frame(stream, instance, seq + k, fps, skeleton_id, positions[k])

    def end(self, stream, instance, seq) -> None:
        pass  # VMC has no end of stream

    def close(self, linger: float | None = None) -> None:
        self.socket.close()


class LslSender:
    """A motion as a Lab Streaming Layer outlet named ``name``: type ``MoCap``, three float32
    channels per joint (metres), the file's nominal rate, the skeleton in the stream's ``desc``
    (:mod:`replay.wire.lsl`). Each frame is stamped with the LSL clock when it is pushed. LSL has no
    end-of-stream message: an inlet sees the outlet go (and ``kfm monitor`` a stream fall silent)."""

    def __init__(self, motion: Motion, name: str, source_id: str | None = None) -> None:
        from replay.wire import lsl

        pylsl = lsl.load_pylsl()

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

    def frame(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        self.outlet.push_sample(self.metres[seq % len(self.metres)])

    def frames(self, stream, instance, seq, fps, skeleton_id, positions, rotations=None) -> None:
        for k in range(len(positions)):  # each sample stamped as it is pushed, as a live outlet does
            self.frame(stream, instance, seq + k, fps, skeleton_id, positions[k])

    def end(self, stream, instance, seq) -> None:
        pass  # LSL has no end of stream

    def close(self, linger: float | None = None) -> None:
        """Give the last samples ``linger`` seconds (default 0.5) to reach the inlets, then go."""
        if self.outlet.have_consumers():
            time.sleep(0.5 if linger is None else linger)  # liblsl has no flush; an outlet's end drops its queue
        del self.outlet

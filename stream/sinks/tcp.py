"""Live events as newline-delimited JSON over TCP, for a program that has only the standard library
(Blender's own Python, a shell with ``nc``): ``kfm monitor --events-tcp [[HOST:]PORT]``.

A client connects and reads lines, each one JSON object with a ``type``:

- ``skeleton``: a stream's skeleton, first for every stream already open, then whenever a stream
  starts or its skeleton changes: the fields of the wire protocol's skeleton header (``stream``,
  ``instance``, ``skeleton_id``, ``fps``, ``names``, ``parents``, ``offsets``, ``end_site``, ``unit``,
  ``metres_per_unit``, ``rotations`` and ``offsets_fixed`` when its frames carry rotations; rest
  rotations are the identity: the rest pose is the offsets) and ``humanoid``, each joint's humanoid
  bone (Unity's ``HumanBodyBones``) where the bone map finds one;
- ``keyframe``, ``candidate``, ``retract``: the events, as ZeroMQ carries them (``kfm listen``),
  poses included;
- ``end``: a stream ended (``stream``, ``instance``).

The monitor never waits for a client: it is a frame tap that writes what each socket takes at once
and queues the rest, at most ``backlog`` bytes per client; an event that does not fit is dropped
for that client and counted (said in a line once per burst, and when the client goes); skeleton and
end lines are always queued. New connections are taken as the monitor handles input (within a
frame while a stream plays), at most :data:`MAX_CLIENTS`; one that closes or fails is dropped.
"""

from __future__ import annotations

import json
import select
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from numpy.typing import NDArray

from replay.wire import SkeletonMessage, skeleton_header
from stream.live.events import LiveEvent, event_bytes
from stream.live.ports import Warn

__all__ = ["DEFAULT_PORT", "MAX_CLIENTS", "TcpEvents", "TcpEventsConfig", "skeleton_line"]

DEFAULT_PORT = 5572
MAX_CLIENTS = 32
#: Bytes queued per client at most (about two thousand events with their poses).
BACKLOG = 4 << 20


def skeleton_line(msg: SkeletonMessage) -> bytes:
    """A stream's ``skeleton`` line: its header's fields and each joint's humanoid bone."""
    from replay.bonemap import map_skeleton

    header = skeleton_header(
        msg.stream, msg.instance, msg.skeleton, msg.fps, msg.unit, msg.metres_per_unit, msg.rotations, msg.offsets_fixed
    )
    header["skeleton_id"] = msg.skeleton_id  # as the stream's frames and events name it
    header.pop("v", None)
    humanoid = {msg.skeleton.names[j]: bone for bone, j in map_skeleton(msg.skeleton).pairs}
    return _line({**header, "humanoid": humanoid})


def _line(doc: dict) -> bytes:
    return json.dumps(doc, separators=(",", ":"), allow_nan=False).encode() + b"\n"


def event_line(event: LiveEvent) -> bytes:
    doc = event.to_json(lists=False)
    if event.kind == "keyframe":  # the other kinds' objects start with their type
        doc = {"type": event.kind, **doc}
    return event_bytes(doc) + b"\n"  # as every sink writes an event (a NaN would be null on the wire)


class _Client:
    def __init__(self, sock: socket.socket, peer: Any) -> None:
        self.sock, self.peer = sock, peer
        self.out = bytearray()
        self.dropped = 0  # events that did not fit its queue
        self.behind = False  # dropping now (said once per burst)


@dataclass(frozen=True)
class TcpEventsConfig:
    """Where the monitor listens for NDJSON clients (port 0: a free one); ``backlog``: bytes queued
    per client at most."""

    port: int = DEFAULT_PORT
    host: str = "127.0.0.1"
    backlog: int = BACKLOG

    def open(self, context: Any = None, warn: Warn | None = None) -> TcpEvents:
        return TcpEvents(self.host, self.port, self.backlog, warn)


class TcpEvents:
    """The listening socket and its clients (see the module docstring); a frame tap of the monitor."""

    name = "events_tcp"

    def __init__(self, host: str, port: int, backlog: int = BACKLOG, warn: Warn | None = None) -> None:
        self.warn = warn or (lambda line: None)
        self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        try:
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind((host, port))
            self.listener.listen(16)
        except OSError:
            self.listener.close()
            raise
        self.listener.setblocking(False)
        bound = self.listener.getsockname()
        self.address = f"tcp://{bound[0]}:{bound[1]}"
        self.port = bound[1]
        self.backlog = backlog
        self.clients: list[_Client] = []
        self.skeletons: dict[str, bytes] = {}  # stream -> its skeleton line, for clients that come later
        self.dropped = 0  # events dropped for any client, all told
        self._closed = False

    # -- the frame tap ---------------------------------------------------------------------------

    def skeleton(self, msg: SkeletonMessage) -> None:
        self._accept()
        line = skeleton_line(msg)
        self.skeletons[msg.stream] = line
        self._queue(line, always=True)
        self._send()

    def frames(self, stream: str, seq: NDArray, positions: NDArray, rotations: NDArray | None = None) -> None:
        self._accept()
        if any(c.out for c in self.clients):
            self._send()

    def events(self, events: Sequence[LiveEvent]) -> None:
        self._accept()
        for e in events:
            self._queue(event_line(e))
        self._send()

    def end(self, stream: str) -> None:
        line = self.skeletons.pop(stream, None)
        if line is None:
            return
        instance = json.loads(line)["instance"]
        self._queue(_line({"type": "end", "stream": stream, "instance": instance}), always=True)
        self._send()

    def close(self, timeout: float = 2.0) -> None:
        """Send what is queued for ``timeout`` seconds at most (a stream's last keys and its end),
        then close every connection."""
        if self._closed:
            return
        self._closed = True
        deadline = time.monotonic() + timeout
        while (waiting := [c.sock for c in self.clients if c.out]) and (left := deadline - time.monotonic()) > 0:
            select.select([], waiting, [], left)
            self._send()
        for c in list(self.clients):
            self._drop(c, "the monitor stopped")
        self.listener.close()

    # -- the sockets -------------------------------------------------------------------------------

    def _accept(self) -> None:
        while True:
            try:
                sock, peer = self.listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:  # too many open files, ...: said, and tried again at the next call
                self.warn(f"events over TCP: cannot accept a client: {e}")
                return
            if len(self.clients) >= MAX_CLIENTS:
                self.warn(f"events over TCP: {peer[0]}:{peer[1]} refused, {MAX_CLIENTS} clients already")
                sock.close()
                continue
            sock.setblocking(False)
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(sock, peer)
            client.out += b"".join(self.skeletons.values())
            self.clients.append(client)
            self.warn(f"events over TCP: {peer[0]}:{peer[1]} connected ({len(self.clients)} clients)")

    def _queue(self, line: bytes, always: bool = False) -> None:
        for c in list(self.clients):
            if not always and c.out and len(c.out) + len(line) > self.backlog:
                self._send_to(c)  # what the socket takes now makes room
            if always or len(c.out) + len(line) <= self.backlog:
                c.out += line
                c.behind = False
                continue
            c.dropped += 1
            self.dropped += 1
            if not c.behind:
                c.behind = True
                self.warn(
                    f"events over TCP: {c.peer[0]}:{c.peer[1]} reads too slowly ({len(c.out):,} bytes queued): "
                    "dropping its events until it catches up"
                )

    def _send(self) -> None:
        for c in list(self.clients):
            if c.out:
                self._send_to(c)

    def _send_to(self, c: _Client) -> None:
        """What ``c``'s socket takes now, without waiting."""
        try:
            sent = c.sock.send(c.out)
        except (BlockingIOError, InterruptedError):
            return
        except OSError as e:
            self._drop(c, f"gone ({e.strerror or e})")
            return
        del c.out[:sent]

    def _drop(self, c: _Client, why: str) -> None:
        if c not in self.clients:
            return
        dropped = f", {c.dropped} events dropped for it" if c.dropped else ""
        self.warn(f"events over TCP: {c.peer[0]}:{c.peer[1]} {why}{dropped}")
        c.sock.close()
        self.clients.remove(c)

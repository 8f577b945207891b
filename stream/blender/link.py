"""The live link's socket side, the standard library only (it runs inside Blender's own Python): a
thread that reads the monitor's JSON lines (``kfm monitor --events-tcp``, docs/protocol.md) into a
bounded queue, and :meth:`Link.take` for Blender's main thread, which applies what came. Nothing
here touches Blender's data: :mod:`.scene` does, on the main thread, from a timer.

The thread connects, reads lines and parses them; a line that is not a JSON object with a known
``type`` is counted (``bad``) and skipped; a full queue (Blender stalled for seconds) drops the
oldest events, counted (``dropped``), never a skeleton or an end. A monitor that goes away, or
never answers, ends the thread with a status line and no traceback; :meth:`Link.stop` ends it at
once (the socket is shut down under the blocked read).
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections import deque

__all__ = ["KINDS", "Link"]

#: The line types the add-on reads.
KINDS = ("skeleton", "keyframe", "candidate", "retract", "end")
#: Lines held for the main thread at most (about a minute of keys and candidates from a few performers).
MAX_QUEUED = 20_000
#: A line longer than this is refused (a skeleton of 4,096 joints is about 1 MB).
MAX_LINE = 4 << 20


class Link:
    """A connection to ``host:port`` on a thread of its own; ``status`` says what it is doing."""

    def __init__(self, host: str, port: int, timeout: float = 5.0) -> None:
        self.host, self.port, self.timeout = host, int(port), timeout
        self.status = f"connecting to {host}:{port}"
        self.connected = False
        self.bad = 0  # lines that were not a known JSON object
        self.dropped = 0  # events dropped because Blender did not take them in time
        self.lines = 0
        self._queue: deque[tuple[float, dict]] = deque()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._arrived = threading.Event()  # set while lines wait, or once the thread has ended
        self._ended = False
        self._sock: socket.socket | None = None
        self._thread = threading.Thread(target=self._run, name="kfm-live-link", daemon=True)
        self._thread.start()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    @property
    def queued(self) -> int:
        """Lines read and not yet taken."""
        return len(self._queue)

    def take(self, limit: int = 5000) -> list[tuple[float, dict]]:
        """Up to ``limit`` parsed lines, oldest first, each with its arrival (``time.perf_counter``
        seconds), for the main thread."""
        with self._lock:
            n = min(limit, len(self._queue))
            out = [self._queue.popleft() for _ in range(n)]
            if not self._queue and not self._ended:
                self._arrived.clear()
            return out

    def wait(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a line to take (or the connection's end); whether one came."""
        return self._arrived.wait(timeout)

    def stop(self, timeout: float = 2.0) -> None:
        """Close the connection and end the thread (bounded)."""
        self._stop.set()
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._thread.join(timeout)

    def _put(self, doc: dict) -> None:
        with self._lock:
            if len(self._queue) >= MAX_QUEUED and doc["type"] not in ("skeleton", "end"):
                for k, (_, old) in enumerate(self._queue):  # the oldest event goes, not a skeleton
                    if old["type"] not in ("skeleton", "end"):
                        del self._queue[k]
                        self.dropped += 1
                        break
            self._queue.append((time.perf_counter(), doc))
            self._arrived.set()

    def _run(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.timeout)
        except OSError as e:
            self.status = (
                f"no monitor at {self.host}:{self.port} ({e.strerror or e}): is kfm monitor --events-tcp running?"
            )
            self._end()
            return
        self._sock = sock
        sock.settimeout(None)  # reads block; stop() shuts the socket down under them
        self.connected = True
        self.status = f"connected to {self.host}:{self.port}"
        buffer = b""
        try:
            while not self._stop.is_set():
                data = sock.recv(1 << 16)
                if not data:
                    self.status = f"the monitor at {self.host}:{self.port} closed the connection"
                    break
                *lines, buffer = (buffer + data).split(b"\n")
                if len(buffer) > MAX_LINE:
                    self.bad += 1
                    buffer = b""
                for line in lines:
                    self._line(line)
        except OSError as e:
            if not self._stop.is_set():
                self.status = f"the connection to {self.host}:{self.port} broke ({e.strerror or e})"
        finally:
            self.connected = False
            if self._stop.is_set():
                self.status = "disconnected"
            sock.close()
            self._end()

    def _end(self) -> None:
        with self._lock:
            self._ended = True
            self._arrived.set()

    def _line(self, line: bytes) -> None:
        if not line.strip():
            return
        try:
            doc = json.loads(line)
        except (ValueError, RecursionError):  # not JSON, or nested deeper than the parser recurses
            self.bad += 1
            return
        if not isinstance(doc, dict) or doc.get("type") not in KINDS or not isinstance(doc.get("stream"), str):
            self.bad += 1
            return
        self.lines += 1
        self._put(doc)

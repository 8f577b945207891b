"""A view sink off the processing path: the monitor's calls are queued, a worker thread logs them.

Encoding and sending a batch to Rerun costs milliseconds; done in the monitor's thread it delays
the frames behind it. :class:`BackgroundSink` takes each call (copying the arrays it is handed:
the processor's ring is reused), puts it on a bounded queue and returns; one worker thread makes
the calls on the wrapped sink in the same order. Nothing is dropped: when the queue is full (the
viewer far behind), the monitor waits for room, so memory stays bounded. :meth:`flush` waits (up
to a timeout) for the queue to empty, then flushes the wrapped sink; :meth:`close` ends it all in
bounded time.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Skeleton
from stream.live.events import LiveEvent

__all__ = ["DRAIN_TIMEOUT", "QUEUE_CALLS", "BackgroundSink"]

#: Calls the queue holds (about four per processed batch: tens of seconds of a 120 Hz stream).
QUEUE_CALLS = 20_000
#: How long :meth:`BackgroundSink.close` waits for the queued calls to be made (a full queue to a
#: file takes a few seconds).
DRAIN_TIMEOUT = 10.0


class BackgroundSink:
    """Wraps a view sink (a :class:`~stream.view.sink.RerunSink`) so its work runs on a worker thread,
    started with the first call. Opened by :class:`~stream.view.adapter.RerunConfig`, it also holds
    the recording it logs to (``recording``), and :meth:`close` ends both in bounded time (the queue
    within ``drain_timeout`` s, the recording within ``close_timeout`` s), said to ``warn`` when the
    viewer did not take what was left: an adapter like the others (``name``, ``address``: where the
    recording goes)."""

    name = "rerun"

    def __init__(
        self,
        sink: Any,
        size: int = QUEUE_CALLS,
        recording: Any = None,
        address: str = "",
        where: str = "",
        close_timeout: float = 1.0,
        warn: Callable[[str], None] | None = None,
        drain_timeout: float = DRAIN_TIMEOUT,
    ) -> None:
        self.sink = sink
        self.recording, self.address = recording, address
        self.where = where  # the line that said where the recording goes (RerunConfig.open)
        self.close_timeout, self.drain_timeout = close_timeout, drain_timeout
        self.warn = warn or (lambda line: None)
        self._queue: queue.Queue = queue.Queue(maxsize=size)
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._closed = False

    def _work(self) -> None:
        while True:
            call = self._queue.get()
            try:
                if call is None:
                    return
                name, args = call
                if self._error is None:
                    getattr(self.sink, name)(*args)
            except BaseException as e:  # kept, and raised in the caller's thread at the next flush
                self._error = e
            finally:
                self._queue.task_done()

    def _put(self, name: str, *args: Any) -> None:
        if self._closed or self.sink is None:
            return  # closed (its loop ended), or no viewer (said when it was opened): nothing is shown
        if self._thread is None:
            self._thread = threading.Thread(target=self._work, name="kfm-view", daemon=True)
            self._thread.start()
        self._queue.put((name, args))

    def _drained(self, timeout: float | None) -> bool:
        """Wait up to ``timeout`` s (None: as long as it takes) until every queued call is made."""
        q = self._queue
        with q.all_tasks_done:
            return q.all_tasks_done.wait_for(lambda: q.unfinished_tasks == 0, timeout)

    # -- the ViewSink port -------------------------------------------------------------------------

    def skeleton(self, stream: str, skeleton: Skeleton, fps: float, metres_per_unit: float) -> None:
        self._put("skeleton", stream, skeleton, fps, metres_per_unit)

    def frames(self, stream: str, seq: NDArray, positions: NDArray, y: NDArray, labels: NDArray, pca_dims: int) -> None:
        self._put("frames", stream, np.array(seq), np.array(positions), np.array(y), np.array(labels), pca_dims)

    def scores(self, stream: str, seq: NDArray, scores: NDArray) -> None:
        self._put("scores", stream, np.array(seq), np.array(scores))

    def refit(self, stream: str, seq: int, centres: NDArray) -> None:
        self._put("refit", stream, seq, np.array(centres))

    def timing(self, stream: str, seq: NDArray, latency_ms: NDArray, rate: float) -> None:
        self._put("timing", stream, np.array(seq), np.array(latency_ms), rate)

    def events(self, events: list[LiveEvent]) -> None:
        self._put("events", list(events))

    # -- the end -------------------------------------------------------------------------------------

    def flush(self, stream: str | None = None, timeout: float | None = None) -> bool:
        """Wait up to ``timeout`` s (None: until done) for every queued call to be made, then flush the
        wrapped sink (in this thread); False when the calls were not all made in time. A call that
        raised on the worker is raised here."""
        if self.sink is None:
            return True
        if not self._drained(timeout):
            return False
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        self.sink.flush(stream)
        return True

    def send_blueprint(self) -> None:
        if self.sink is not None:
            self._drained(None)
            self.sink.send_blueprint()

    def close(self) -> None:
        """Make what is queued (within ``drain_timeout`` s) and send the final layout, stop the worker
        and close the recording (within ``close_timeout`` s), whatever the viewer does: what did not
        make it is said to ``warn``. Twice is harmless."""
        if self._closed:
            return
        self._closed = True
        t = self.close_timeout
        try:
            done = self.flush(timeout=self.drain_timeout)
        except Exception as e:  # a call that failed on the worker: said, and the rest is closed all the same
            self.warn(f"rerun: the view stopped logging: {type(e).__name__}: {e}")
            done = True
        if done and self.sink is not None and hasattr(self.sink, "send_blueprint"):
            self.sink.send_blueprint()
        if self._thread is not None:
            try:
                self._queue.put(None, timeout=t)
            except queue.Full:  # the worker is stuck on a viewer: it is a daemon, left behind
                pass
            self._thread.join(t)
        if self.recording is not None:
            from stream.view.viewer import VIEWERS, close_recording

            if not done:
                VIEWERS.abandon(self.recording)  # its client may block at exit: the process must not wait
            if not done or not close_recording(self.recording, t):
                self.warn(f"rerun: the viewer did not take the recording within {t:g} s; not waiting for it")

"""A view sink off the processing path: the monitor's calls are queued, a worker thread logs them.

Encoding and sending a batch to Rerun costs milliseconds; done in the monitor's thread it delays
the frames behind it. :class:`BackgroundSink` takes each call (copying the arrays it is handed:
the processor's ring is reused), puts it on a bounded queue and returns; one worker thread makes
the calls on the wrapped sink in the same order. Nothing is dropped: when the queue is full (the
viewer far behind), the monitor waits for room, so memory stays bounded. :meth:`flush` waits for
the queue to empty, then flushes the wrapped sink.
"""

from __future__ import annotations

import queue
import threading
from typing import Any

import numpy as np
from numpy.typing import NDArray

from replay.skeleton import Skeleton
from stream.live.events import LiveEvent

__all__ = ["QUEUE_CALLS", "BackgroundSink"]

#: Calls the queue holds (about four per processed batch: tens of seconds of a 120 Hz stream).
QUEUE_CALLS = 20_000


class BackgroundSink:
    """Wraps a view sink (a :class:`~stream.view.sink.RerunSink`) so its work runs on a worker thread."""

    def __init__(self, sink: Any, size: int = QUEUE_CALLS) -> None:
        self.sink = sink
        self._queue: queue.Queue = queue.Queue(maxsize=size)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="kfm-view", daemon=True)
        self._thread.start()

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
        self._queue.put((name, args))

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

    # -- what the CLI calls at the end -----------------------------------------------------------------

    def flush(self, stream: str | None = None) -> None:
        """Wait until every queued call is made, then flush the wrapped sink (in this thread)."""
        self._queue.join()
        if self._error is not None:
            error, self._error = self._error, None
            raise error
        self.sink.flush(stream)

    def send_blueprint(self) -> None:
        self._queue.join()
        self.sink.send_blueprint()

    def close(self) -> None:
        """Make what is queued, then stop the worker."""
        self._queue.put(None)
        self._thread.join()

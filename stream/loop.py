"""The monitor's event loop: sources -> :class:`~stream.live.monitor.Monitor` (sans-IO) -> sinks.

:func:`serve` takes adapters already open (each made by its config: :mod:`stream.sources`,
:mod:`stream.sinks`) and a monitor, and runs them: whatever is waiting in a source is read,
decoded by the source, handed to :meth:`Monitor.handle <stream.live.monitor.Monitor.handle>` as
one batch, and what it returns is handed to each adapter by its role (:class:`stream.roles.Roles`:
the events to every event sink, frames to the taps, what the view draws to the view), so a
monitor that falls behind catches up with bigger, cheaper batches instead of dropping frames.
:func:`open_adapters` opens configs (closing what it opened if one fails); :class:`ServingThread`
does all of it on a thread of its own, for a monitor inside another program. Nothing opens a
socket it was not asked for.

Stopping (Ctrl-C, SIGTERM, ``stop``, ``until_end``, ``idle_exit``) winds down in bounded
time and loses nothing silently: what is already queued in every source is processed for up
to :data:`DRAIN_SECONDS`, every open stream is ended (its last keyframes published, its
recording finished), and what is still waiting then is read without processing and counted
(``unprocessed`` in the last line). A second Ctrl-C skips to the count.
"""

from __future__ import annotations

import gc
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from replay.wire import FrameMessage, FramesMessage
from stream.live.config import ProcessorConfig
from stream.live.events import LiveEvent
from stream.live.model import Fitter, ThreadFitter
from stream.live.monitor import Monitor
from stream.live.observations import Output
from stream.live.ports import AdapterConfig, EventSink, FrameTap, Source, ViewSink, Warn
from stream.roles import Roles

__all__ = [
    "COUNT_SECONDS",
    "DRAIN_SECONDS",
    "LoopConfig",
    "ServingThread",
    "bound",
    "open_adapters",
    "serve",
]

# What one turn of the loop takes from one source before it is handled (a stop is seen between
# turns): at most this many messages, and no more once it holds this many frames, since a batched
# message carries up to 1,024 (5,000 messages of 64 frames once made a turn of 8 s on a busy machine)
_DRAIN = 5_000
_DRAIN_FRAMES = 8_192
_WIND_DOWN_BATCH, _WIND_DOWN_FRAMES = 500, 1_024  # ... while winding down: small, so that its deadline is kept
_RECEIVE_STEP = 32  # messages a source is asked for at once while a turn gathers
#: At a stop: how long what is queued is still processed, and then how long what is left is read
#: (and counted) until the sources are quiet.
DRAIN_SECONDS = 1.0
COUNT_SECONDS = 2.0  # reading without processing is quick: 100,000 messages (the queue's bound) in about 0.3 s
_QUIET = 0.05  # seconds without a message that count as quiet


@dataclass(frozen=True)
class LoopConfig:
    """The loop's own settings: ``stats_every`` seconds between count lines (0: only at exit);
    stop once every stream seen has ended (``until_end``), or after ``idle_exit`` seconds without
    input (from the start, until input comes). ``end_at_stop``: a stop ends every open stream (its
    last keys published); False when another monitor goes on with them (:mod:`stream.cluster`)."""

    stats_every: float = 5.0
    until_end: bool = False
    idle_exit: float | None = None
    end_at_stop: bool = True


def open_adapters(
    sources: Sequence[AdapterConfig[Source]],
    sinks: Sequence[AdapterConfig[EventSink | FrameTap]],
    context: Any,
    warn: Warn,
) -> tuple[list[Source], list[EventSink | FrameTap]]:
    """Every config opened (the sinks first, then the sources, each in order), each with ``warn``;
    if one fails, those already open are closed and its error raised. Each takes its share of the
    monitor's output by its role (:meth:`Roles.of <stream.roles.Roles.of>`); :func:`serve` closes
    them all."""
    opened: list[Any] = []
    try:
        for config in [*sinks, *sources]:
            opened.append(config.open(context, warn))
    except BaseException:
        for adapter in opened:
            adapter.close()
        raise
    return opened[len(sinks) :], opened[: len(sinks)]


def bound(adapters: Sequence[Source | EventSink | FrameTap]) -> dict[str, object]:
    """Where each adapter bound or sends to, by its name (``{"zmq": "tcp://127.0.0.1:PORT", ...}``)."""
    return {a.name: a.address for a in adapters}


def serve(
    monitor: Monitor,
    sources: Sequence[Source],
    sinks: Sequence[EventSink | FrameTap] = (),
    loop: LoopConfig | None = None,
    stop: threading.Event | None = None,
    log: Callable[[str], None] | None = None,
    also: Callable[[list[LiveEvent]], None] | None = None,
    after: Callable[[], None] | None = None,
    roles: Roles | None = None,
    started: Callable[[], None] | None = None,
) -> Monitor:
    """Run ``sources`` into ``monitor`` and what it returns out to ``roles`` (default: the roles of
    ``sinks``, problems to ``log``) until ``stop`` is set (or the loop's exit condition), then wind
    down and close every adapter in ``sinks``: they are the loop's once given. Returns the monitor.
    ``log(line)`` gets the count lines; ``also(events)`` every batch of events after the sinks;
    ``after()`` is called after every turn of the loop (what was waiting handled), so that another
    thread can wait on the monitor's counts; ``started()`` once signals stop the loop (in the main
    thread) and the warm-up is done: a signal from whoever was told then is never lost, and is
    acted on at once."""
    import zmq

    from stream.live.processor import warm_up

    loop = loop or LoopConfig()
    stop = stop or threading.Event()
    hurry = threading.Event()  # a second Ctrl-C: stop processing what is queued, only count it
    log = log or (lambda line: print(line, file=sys.stderr, flush=True))
    poller = zmq.Poller()
    for source in sources:
        poller.register(source.pollable(), zmq.POLLIN)

    roles = Roles.of(sinks, log) if roles is None else roles
    monitor.watched = monitor.watched or roles.watching  # a view is given: its streams say what it shows
    turned = after or (lambda: None)

    def publish(out: Output) -> None:
        events = roles.deliver(out)
        if events and also is not None:
            also(events)

    running = False
    try:
        # a signal during the warm-up (imports, numba's compiles: a second or two) sets stop, which
        # the warm-up looks at between its steps, instead of raising inside an import or a compile;
        # started() comes once it is warm, so a signal sent on being told stops the loop at once
        with _stop_on_signals(stop, hurry):
            warm_up(stop)
            if started is not None:
                started()
            running = True
            _run(monitor, sources, poller, publish, loop, stop, log, turned)
            _wind_down(monitor, sources, poller, publish, hurry, roles.warn, loop.end_at_stop)
    finally:
        if running:
            log(f"kfm monitor: {monitor.summary()}")
        for source in sources:
            source.close()
        for sink in sinks:
            sink.close()
        turned()
    return monitor


def _run(monitor: Monitor, sources: Sequence[Source], poller, publish, loop: LoopConfig, stop, log, turned) -> None:
    """The loop: what is waiting in each source, decoded, into the monitor; its events out."""
    last_input = time.perf_counter()
    lines = _CountLines(monitor, sources, log, loop.stats_every)
    while not stop.is_set():
        waiting = dict(poller.poll(100))
        for source in _ready(sources, waiting):
            with _collector_paused():
                publish(monitor.handle(_gather(source, _DRAIN, _DRAIN_FRAMES)))
            last_input = time.perf_counter()
        now = time.perf_counter()
        for source in sources:  # time-based work: silent senders end
            publish(monitor.handle(source.tick(now)))
        lines.tick(now, last_input)
        turned()
        if loop.until_end and monitor.all_ended():
            break
        if loop.idle_exit is not None and now - last_input >= loop.idle_exit:
            break


@contextmanager
def _collector_paused():
    """The cyclic garbage collector held off for one turn, if it was on. A turn makes tens of
    thousands of small objects (its events' poses are a tuple per joint) that die when it ends, by
    reference counting; collected during the turn, they were visited once each for nothing (0.5 us
    a frame at --speed 0). The collector runs between turns, on what outlives them. It is one per
    process: another thread's garbage waits for the turn's end too (a turn is bounded, by
    _DRAIN_FRAMES)."""
    if not gc.isenabled():
        yield
        return
    gc.disable()
    try:
        yield
    finally:
        gc.enable()


class _CountLines:
    """A count line every ``every`` seconds (0: none), but never the same twice: an idle monitor
    says once that it waits."""

    def __init__(self, monitor: Monitor, sources: Sequence[Source], log, every: float) -> None:
        self.monitor, self.sources, self.log, self.every = monitor, sources, log, every
        self.last = time.perf_counter()
        self.said = monitor.counts.as_dict()
        self.waiting = False

    def tick(self, now: float, last_input: float) -> None:
        if not self.every or now - self.last < self.every:
            return
        self.last = now
        counts = self.monitor.counts.as_dict()
        if counts != self.said:
            self.log(f"kfm monitor: {self.monitor.summary()}")
            self.said, self.waiting = counts, False
        elif not self.waiting:
            self.waiting = True
            if any(counts.values()):
                self.log(f"kfm monitor: no input for {now - last_input:.0f} s; waiting (the counts as last said)")
            else:
                self.log(f"kfm monitor: waiting for input on {', '.join(str(s.address) for s in self.sources)}")


def _ready(sources: Sequence[Source], waiting: dict) -> list[Source]:
    """The sources the poller found something waiting on (a plain socket is reported by itself or
    by its file descriptor)."""
    out = []
    for source in sources:
        p = source.pollable()
        if p in waiting or (isinstance(p, socket.socket) and p.fileno() in waiting):
            out.append(source)
    return out


def _gather(source: Source, messages: int, frames: int) -> list:
    """What ``source`` has waiting, up to ``messages`` items, and no more once they hold ``frames``
    frames: the work of one turn, bounded in frames whatever the senders' batching."""
    items: list = []
    held = 0
    while len(items) < messages and held < frames:
        step = min(_RECEIVE_STEP, messages - len(items))
        got = source.receive(step)
        items += got
        held += sum(len(m.positions) if isinstance(m, FramesMessage) else isinstance(m, FrameMessage) for m, _ in got)
        if len(got) < step:  # it had no more waiting (or kept some back): asking again now costs a receive
            break
    return items


def _wind_down(
    monitor: Monitor, sources: Sequence[Source], poller, publish, hurry: threading.Event, warn: Warn, end: bool = True
) -> None:
    """Process what is queued for up to DRAIN_SECONDS, end every open stream, then read what is
    still waiting until the sources are quiet (up to COUNT_SECONDS: a sender that goes on sending
    is said to) and count its frames."""
    deadline = time.perf_counter() + DRAIN_SECONDS
    while not hurry.is_set() and time.perf_counter() < deadline:
        ready = _ready(sources, dict(poller.poll(int(_QUIET * 1000))))
        if not ready:
            break  # quiet: nothing queued, nothing arriving
        for source in ready:
            publish(monitor.handle(_gather(source, _WIND_DOWN_BATCH, _WIND_DOWN_FRAMES)))
    if end:
        publish(monitor.end_all())
    deadline = time.perf_counter() + COUNT_SECONDS
    while True:
        ready = _ready(sources, dict(poller.poll(int(_QUIET * 1000))))
        if not ready:
            return
        if time.perf_counter() >= deadline:
            warn(f"frames were still arriving {COUNT_SECONDS:g} s after the stop: those are not counted")
            return
        for source in ready:
            monitor.counts.unprocessed += source.leftover()


@contextmanager
def _stop_on_signals(stop: threading.Event, hurry: threading.Event):
    """In the main thread: SIGINT and SIGTERM set ``stop`` (the loop ends and winds down), a second
    one ``hurry``, instead of raising inside whatever the loop was doing. Elsewhere: nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handle(signum, frame) -> None:
        (hurry if stop.is_set() else stop).set()

    old = {sig: signal.signal(sig, handle) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


class ServingThread:
    """A monitor on sockets, on a daemon thread, for a monitor inside another program (the demo,
    tests, benchmarks): in its thread it opens the ``sources`` and ``sinks`` configs, makes the
    :class:`~stream.live.monitor.Monitor` (with ``config`` and ``fitter``, default a
    :class:`~stream.live.model.ThreadFitter` of its own, closed when it ends) and :func:`serve` s
    them with ``loop``, each adapter taking its role's share (``view``, if given, is the view, and
    ``log`` hears the problems).
    :meth:`start` returns where they bound once they are open (or raises what opening raised);
    :attr:`monitor` is the monitor from then on; :meth:`join` waits for it to end by itself
    (``until_end``, ``idle_exit``); :meth:`stop` ends it. Every wait is bounded."""

    def __init__(
        self,
        config: ProcessorConfig | None = None,
        sources: Sequence[AdapterConfig[Source]] = (),
        sinks: Sequence[AdapterConfig[EventSink | FrameTap]] = (),
        loop: LoopConfig | None = None,
        view: ViewSink | None = None,
        also: Callable[[list[LiveEvent]], None] | None = None,
        log: Callable[[str], None] | None = None,
        fitter: Fitter | None = None,
    ) -> None:
        self.config, self.sources, self.sinks, self.loop = config, tuple(sources), tuple(sinks), loop
        self.view, self.fitter = view, fitter
        self.bound: dict = {}
        self.error: BaseException | None = None
        self._monitor: Monitor | None = None
        self._roles: Roles | None = None
        self._stop = threading.Event()
        self._started = threading.Event()
        self._turned = threading.Condition()
        self._checks: list[Callable[[], None]] = []  # the waiters' conditions, checked between turns
        self._ended = False  # set, under the condition's lock, before the last check
        self._also = also
        self._log = log or (lambda line: None)
        self._thread = threading.Thread(target=self._run, name="kfm-monitor", daemon=True)

    @property
    def monitor(self) -> Monitor:
        """The monitor, once :meth:`start` has returned."""
        if self._monitor is None:
            raise RuntimeError("the monitor is made when the thread starts: call start() first")
        return self._monitor

    @property
    def roles(self) -> Roles:
        """The opened adapters by role (its taps, its view, its event sinks), once :meth:`start` has returned."""
        if self._roles is None:
            raise RuntimeError("the adapters are opened when the thread starts: call start() first")
        return self._roles

    def _run(self) -> None:
        import zmq

        from stream.live.processor import warm_up

        made = None  # the refit thread it made, if it was given no fitter: its own, closed when it ends
        try:
            warm_up()  # before it says it has started: its first frames do not wait for scikit-learn, numba
            sources, sinks = open_adapters(self.sources, self.sinks, zmq.Context.instance(), self._log)
            self._roles = roles = Roles.of(sinks, self._log, self.view)
            fitter = self.fitter or (made := ThreadFitter())
            self._monitor = Monitor(self.config, fitter=fitter)  # watched by serve when the roles hold a view
            self.bound.update(bound([*sources, *sinks]))
            self._started.set()
            serve(self._monitor, sources, sinks, self.loop, self._stop, self._log, self._also, self._turn, roles)
        except BaseException as e:  # handed to start() or join(), in the caller's thread
            self.error = e
        finally:
            if made is not None:
                made.close()
            self._started.set()
            self._turn(last=True)

    def _turn(self, last: bool = False) -> None:
        """After every turn of the loop, in its thread: the waiters' conditions are checked here,
        between turns, so that none sees a turn half done (counts raised, their lines not yet said)."""
        with self._turned:
            self._ended = self._ended or last
            for check in self._checks:
                check()
            self._turned.notify_all()

    def wait_until(self, condition: Callable[[Monitor], bool], timeout: float) -> bool:
        """Wait up to ``timeout`` s for ``condition(monitor)``, checked in the loop's thread after
        every turn (no polling, never in the middle of one); True once it holds, False if it did
        not in time or the loop ended first. An error the condition raised is raised here."""
        monitor = self.monitor
        held: list[bool] = []
        failed: list[BaseException] = []

        def check() -> None:
            if not held and not failed:
                try:
                    if condition(monitor):
                        held.append(True)
                except Exception as e:  # the caller's, raised in the caller's thread
                    failed.append(e)

        with self._turned:
            if self._ended:  # nothing turns any more: the state is final
                check()
            else:
                self._checks.append(check)
                try:
                    self._turned.wait_for(lambda: held or failed or self._ended, timeout)
                finally:
                    self._checks.remove(check)
        if failed:
            raise failed[0]
        return bool(held)

    def start(self, timeout: float = 60.0) -> dict:
        """Start serving; where the adapters bound (``tcp://127.0.0.1:0`` gets a free port)."""
        self._thread.start()
        if not self._started.wait(timeout):
            self.stop(1.0)
            raise TimeoutError(f"the monitor did not start within {timeout:g} s")
        if self.error is not None:
            raise self.error
        return self.bound

    @property
    def running(self) -> bool:
        """Serving now (started and not ended)."""
        return self._thread.is_alive()

    def join(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for it to end by itself, in short steps (a signal is handled at
        once); True if it ended. Raises what ``serve`` raised."""
        deadline = time.monotonic() + timeout
        while self._thread.is_alive() and time.monotonic() < deadline:
            self._thread.join(min(0.1, max(deadline - time.monotonic(), 0.0)))
        if self.error is not None:
            raise self.error
        return not self._thread.is_alive()

    def stop(self, timeout: float = 1.0) -> bool:
        """Ask it to end and wait up to ``timeout`` s; True if it ended."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()

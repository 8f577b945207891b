"""Rerun viewers and recordings: spawn a viewer, save a file, serve a web viewer, or connect to one,
and close a recording without ever waiting on a viewer that does not answer.

The sink that logs what the monitor sees is :mod:`stream.view.sink`.
"""

from __future__ import annotations

import time

from stream.view.layout import blueprint

__all__ = [
    "CLOSE_TIMEOUT",
    "RERUN_MODES",
    "RerunArgumentError",
    "VIEWERS",
    "Viewers",
    "ViewerUnavailable",
    "close_recording",
    "open_hint",
    "open_recording",
    "viewer_executable",
    "web_viewer_url",
]

RERUN_MODES = ("none", "spawn", "save", "serve", "connect")
#: Rerun's own defaults: the viewer's gRPC port and the web viewer's HTTP port.
VIEWER_PORT = 9876
WEB_VIEWER_PORT = 9090
#: How long a viewer gets to start listening, and to take what is left at exit.
START_TIMEOUT = 10.0
CLOSE_TIMEOUT = 1.0


class Viewers:
    """What this process's viewers leave behind, in one place: ``abandoned``, the recordings whose
    gRPC client was left blocked (a viewer that never answered: rerun's own exit handler would wait
    for them for ever, so a process that has any must end with :func:`os._exit`), and the rerun
    servers of ``serve`` mode, which :meth:`close` ends (registered at exit with the first one, and
    called by a caller that exits with :func:`os._exit`, which skips the exit handlers)."""

    def __init__(self) -> None:
        self.abandoned: list = []
        self.served: list = []

    def abandon(self, rec) -> None:
        self.abandoned.append(rec)

    def serving(self, server) -> None:
        """``server`` (a rerun process, leader of its group) is ended with this process."""
        import atexit

        self.served.append(server)
        if len(self.served) == 1:
            atexit.register(self.close)

    def close(self) -> None:
        """End the servers (the rerun script runs the viewer binary as a child: the whole process
        group, SIGTERM, not waited for)."""
        import os
        import signal

        while self.served:
            server = self.served.pop()
            if server.poll() is None:
                os.killpg(server.pid, signal.SIGTERM)


#: This process's viewers (:class:`Viewers`).
VIEWERS = Viewers()


class ViewerUnavailable(Exception):
    """The viewer could not be started or reached; ``str()`` is one line."""


class RerunArgumentError(ValueError):
    """A ``--rerun MODE [ARG]`` that cannot be: an unknown mode, a bad port or URL, a folder that
    cannot be written; ``str()`` is one line naming it."""


def viewer_executable() -> str:
    """The ``rerun`` CLI installed with the package (beside ``sys.executable``: a venv's
    ``bin`` need not be on PATH), else the one on PATH."""
    import shutil
    import sys
    from pathlib import Path

    found = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    if not found:
        raise ViewerUnavailable("no rerun executable beside this Python or on PATH (pip install rerun-sdk)")
    return found


def open_hint(path: str) -> str:
    """How to open a saved recording: the viewer command (as installed) and the browser variant."""
    import os

    try:
        exe = viewer_executable()
    except ViewerUnavailable:
        exe = "rerun"
    rel = os.path.relpath(exe)
    exe = rel if not rel.startswith("..") else exe
    return f"open it with `{exe} {path}`, or serve it to a browser with `{exe} --web-viewer --bind 127.0.0.1 {path}`"


def _listening(host: str, port: int, timeout: float = 0.5) -> bool:
    import socket

    try:
        with socket.create_connection((host, port), timeout=timeout):
            return True
    except OSError:
        return False


def _wait_listening(host: str, port: int, seconds: float, process=None) -> None:
    """Return once ``host:port`` accepts connections; ViewerUnavailable after ``seconds`` or when
    ``process`` exits first."""

    deadline = time.monotonic() + seconds
    while not _listening(host, port):
        if process is not None and process.poll() is not None:
            raise ViewerUnavailable(f"the viewer exited at start (status {process.returncode}){_last_words(process)}")
        if time.monotonic() >= deadline:
            raise ViewerUnavailable(f"nothing listens on {host}:{port} after {seconds:g} s")
        time.sleep(0.05)


def _start_viewer(args: list[str]):
    """The viewer process (its own session: it outlives us, as ``rr.spawn``'s does); its stderr goes to a
    temporary file, so that a viewer that fails at start can say why."""
    import subprocess
    import tempfile

    errors = tempfile.TemporaryFile()
    process = subprocess.Popen(
        [viewer_executable(), *args],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=errors,
        start_new_session=True,
    )
    process.errors = errors  # type: ignore[attr-defined]
    return process


def _last_words(process) -> str:
    """The last line the viewer wrote to stderr, as ``: line`` (empty if none)."""
    import re

    errors = getattr(process, "errors", None)
    if errors is None:
        return ""
    errors.seek(0)
    lines = [
        re.sub(r"\x1b\[[0-9;]*m", "", line).strip()
        for line in errors.read()[-4000:].decode(errors="replace").splitlines()
    ]
    lines = [line for line in lines if line]
    return f": {lines[-1][:200]}" if lines else ""


def _grpc_address(url: str | None) -> tuple[str, int, str]:
    """(host, port, url) of a ``rerun+http://HOST:PORT/proxy`` URL (default: the local viewer)."""
    from urllib.parse import urlparse

    url = url or f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy"
    u = urlparse(url)
    try:
        port = u.port or VIEWER_PORT
    except ValueError:
        raise RerunArgumentError(f"--rerun connect: bad URL {url!r}; expected rerun+http://HOST:PORT/proxy") from None
    if u.scheme not in ("rerun+http", "rerun+https", "rerun") or not u.hostname:
        raise RerunArgumentError(f"--rerun connect: bad URL {url!r}; expected rerun+http://HOST:PORT/proxy")
    return u.hostname, port, url


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _port(arg: str | None, mode: str) -> int:
    if not arg:
        return VIEWER_PORT
    try:
        port = int(arg)
    except ValueError:
        raise RerunArgumentError(f"--rerun {mode}: port {arg!r} is not a number") from None
    if not 0 < port < 65536:
        raise RerunArgumentError(f"--rerun {mode}: port {port} out of range")
    return port


def close_recording(rec, timeout: float = CLOSE_TIMEOUT) -> bool:
    """Flush and disconnect within about ``timeout`` seconds. False when that did not finish in time: the
    gRPC client of a viewer that went away waits 5 s for it, of one that never answers for ever (even at
    interpreter exit), so the work runs on a daemon thread and the caller should then end the process
    without waiting for it (:func:`os._exit`)."""
    if rec is None:
        return True
    import threading

    ok = []

    def close() -> None:
        try:
            rec.flush(timeout_sec=timeout)
        except RuntimeError:  # "Flush timed out - not all log messages were sent"
            return
        rec.disconnect()
        ok.append(True)

    worker = threading.Thread(target=close, name="rerun-close", daemon=True)
    worker.start()
    worker.join(timeout + 0.5)
    if not ok:
        VIEWERS.abandon(rec)
    return bool(ok)


def _connect(rec, url: str, bp) -> None:
    """``rec.connect_grpc(url)`` within :data:`START_TIMEOUT`. It is native code and, against a
    viewer that accepts the connection and never answers, it was once seen to block for good:
    then no signal handler runs either. It runs in a thread; ViewerUnavailable when it has not
    returned in time (the thread is left behind, a daemon)."""
    import threading

    done = threading.Event()
    failed: list[BaseException] = []

    def connect() -> None:
        try:
            rec.connect_grpc(url, default_blueprint=bp)
        except BaseException as e:  # reported in the caller's thread
            failed.append(e)
        finally:
            done.set()

    threading.Thread(target=connect, name="rerun-connect", daemon=True).start()
    if not done.wait(START_TIMEOUT):
        VIEWERS.abandon(rec)
        raise ViewerUnavailable(f"the viewer at {url} did not take the connection within {START_TIMEOUT:g} s")
    if failed:
        raise failed[0]


def open_recording(
    mode: str, arg: str | None = None, application_id: str = "kfm", blueprint_streams=None, selector: str = "error"
):
    """A ``RecordingStream`` for ``--rerun MODE [ARG]`` (None for ``none``), and a line saying where it goes.

    ``spawn [PORT]`` starts a native viewer (the ``rerun`` installed with the package) or uses one already
    listening on PORT (default 9876); ``save PATH`` writes an .rrd; ``serve [PORT[:WEB_PORT]]`` hosts a gRPC
    server and a web viewer (on 9090, or a free port when that is taken), both on 127.0.0.1; ``connect URL``
    streams to a running viewer (default: the local one). The first layout has a tab per
    ``blueprint_streams`` and the selection plot of ``selector`` (the sink's replaces it).
    :class:`RerunArgumentError` (a ValueError) for a bad argument; :class:`ViewerUnavailable` when a viewer
    cannot be started or reached (within :data:`START_TIMEOUT`): the caller decides whether to go on without it.
    """
    if mode == "none":
        return None, ""
    if mode not in RERUN_MODES:
        raise RerunArgumentError(f"--rerun: unknown mode {mode!r}; one of {', '.join(RERUN_MODES)}")
    import os
    from pathlib import Path

    import rerun as rr

    from stream.view.signals import SIGNALS

    bp = blueprint(blueprint_streams or [], signal=SIGNALS[selector])  # the sink sends its own at the first frames
    if mode == "save":
        if not arg:
            raise RerunArgumentError("--rerun save needs a PATH")
        folder = Path(arg).resolve().parent
        if not folder.is_dir() or not os.access(folder, os.W_OK):
            raise RerunArgumentError(f"cannot save {arg}: {folder} is not a writable folder")
        rec = rr.RecordingStream(application_id)
        rec.save(arg, default_blueprint=bp)
        return rec, f"rerun: saving to {arg} ({open_hint(arg)})"
    if mode == "connect":
        host, port, url = _grpc_address(arg)
        if not _listening(host, port, timeout=1.0):
            raise ViewerUnavailable(f"no Rerun viewer listening at {url}")
        said = f"rerun: connected to {url}"
    elif mode == "spawn":
        url = _spawned(arg)
        said = f"rerun: viewer at {url}"
    else:
        url, web = _served(arg)
        said = f"rerun: serving {url}; web viewer at {web_viewer_url(web, url)} (until this process ends)"
    rec = rr.RecordingStream(application_id)
    _connect(rec, url, bp)
    return rec, said


def _spawned(arg: str | None) -> str:
    """``--rerun spawn [PORT]``: the URL of a native viewer on PORT, started unless one listens there."""
    import os

    port = _port(arg, "spawn")
    if not _listening("127.0.0.1", port):
        if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ViewerUnavailable(
                "no display for a viewer window here (no DISPLAY or WAYLAND_DISPLAY): use --rerun save FILE.rrd "
                "and open it later, or --rerun serve to watch in a browser"
            )
        viewer = _start_viewer(
            ["--port", str(port), "--bind", "127.0.0.1", "--memory-limit", "75%", "--expect-data-soon"]
        )
        _wait_listening("127.0.0.1", port, START_TIMEOUT, viewer)
    return f"rerun+http://127.0.0.1:{port}/proxy"


def _served(arg: str | None) -> tuple[str, int]:
    """``--rerun serve [PORT[:WEB_PORT]]``: (the gRPC URL, the web viewer's port) of a server started
    for this process. rr.serve_web_viewer binds every interface; the rerun CLI takes --bind, so it
    hosts both the gRPC server and the web viewer on 127.0.0.1, and the recording streams to it."""
    grpc, _, web_arg = (arg or "").partition(":")
    port = _port(grpc, "serve")
    if web_arg:
        web = _port(web_arg, "serve")
    else:  # the web viewer on its usual port, or, if something holds that (a viewer of the user's), a free one
        web = WEB_VIEWER_PORT if not _listening("127.0.0.1", WEB_VIEWER_PORT) else _free_port()
    if web == port:
        raise RerunArgumentError(f"--rerun serve {arg}: the gRPC server and the web viewer need two ports")
    server = _start_viewer(["--serve-web", "--bind", "127.0.0.1", "--port", str(port), "--web-viewer-port", str(web)])
    VIEWERS.serving(server)
    _wait_listening("127.0.0.1", port, START_TIMEOUT, server)
    return f"rerun+http://127.0.0.1:{port}/proxy", web


def web_viewer_url(web_port: int, grpc_url: str) -> str:
    """The page to open for the web viewer on ``web_port`` showing ``grpc_url``: the URL quoted (a
    ``+`` in a query is a space) and the dark theme, which the view's colours are chosen for."""
    from urllib.parse import quote

    return f"http://127.0.0.1:{web_port}/?url={quote(grpc_url, safe=':/')}&theme=dark"

"""A headless Chromium driven over the DevTools protocol, for the web viewer's test and pictures.

The protocol runs over a pipe (``--remote-debugging-pipe``: Chromium reads commands on its fd 3 and
writes answers and events on fd 4, each a JSON text ended by a NUL byte), so it needs nothing but the
standard library and no port of its own. Debian's ``chromium`` package is the browser (CI installs it)::

    with Chromium() as browser:
        page = browser.open(url)
        page.wait_console("App started.", 120)
        page.screenshot(path)

The browser stays on this machine: every host name resolves to nothing and any other address goes
to a proxy that is not there (loopback, where the viewer is, is never proxied), so a page that
reaches for the internet (the web viewer's examples) fails at once without a packet leaving.
"""

from __future__ import annotations

import base64
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

#: The browser, where one is installed.
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")

FLAGS = (
    "--headless=new",
    "--no-sandbox",  # CI runs as root, where Chromium's sandbox cannot start
    "--use-angle=swiftshader",  # WebGL in software: no GPU here
    "--enable-unsafe-swiftshader",
    "--remote-debugging-pipe",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE 127.0.0.1",
    "--proxy-server=127.0.0.1:9",  # nothing listens on the discard port; loopback bypasses it
)


class BrowserError(RuntimeError):
    """The browser ended, did not answer in time, or a command or script failed."""


class Chromium:
    """One headless Chromium, its profile in a temporary folder, ended on exit."""

    def __init__(self, width: int = 1600, height: int = 900):
        if CHROMIUM is None:
            raise BrowserError("no chromium here (Debian: apt-get install chromium)")
        self.width, self.height = width, height
        self._profile = tempfile.TemporaryDirectory(prefix="kfm-chromium-")
        self.log = Path(self._profile.name) / "chromium.log"
        to_browser, self._out = os.pipe()
        self._in, from_browser = os.pipe()
        with open(self.log, "w") as log:  # bash puts the pipe ends on the fds Chromium expects
            self._process = subprocess.Popen(
                ["bash", "-c", f'exec "$0" "$@" 3<&{to_browser} 4>&{from_browser}', CHROMIUM, *FLAGS]
                + [f"--user-data-dir={self._profile.name}", f"--window-size={width},{height}", "about:blank"],
                pass_fds=(to_browser, from_browser),
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=log,
                start_new_session=True,  # its zygote, renderer and GPU processes: one group to end
            )
        os.close(to_browser)
        os.close(from_browser)
        self._buffer = b""
        self._id = 0
        self.events: list[dict] = []  # everything the browser said that was not an answer, in order

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Ask the browser to close, then end whatever of its process group is left, then remove the
        profile (its helper processes write to it until they have ended)."""
        if self._process.poll() is None:
            try:
                self.call("Browser.close", timeout=10)
                self._process.wait(10)
            except (BrowserError, OSError, subprocess.TimeoutExpired):
                pass
        try:
            os.killpg(self._process.pid, signal.SIGKILL)  # what is left of the group, if anything
        except ProcessLookupError:
            pass
        self._process.wait(30)
        os.close(self._out)
        os.close(self._in)
        self._profile.cleanup()

    def _read(self, timeout: float) -> dict | None:
        """The next message, or None when none came within ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while b"\0" not in self._buffer:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._in], [], [], left)[0]:
                return None
            chunk = os.read(self._in, 1 << 20)
            if not chunk:
                raise BrowserError(f"chromium ended (exit {self._process.wait(5)}): {self.log.read_text()[-800:]}")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def call(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 60):
        """Send one command and return its result, keeping the events that come before it."""
        self._id += 1
        message = {"id": self._id, "method": method, "params": params or {}}
        if session:
            message["sessionId"] = session
        os.write(self._out, json.dumps(message).encode() + b"\0")
        deadline = time.monotonic() + timeout
        while True:
            answer = self._read(deadline - time.monotonic())
            if answer is None:
                raise BrowserError(f"{method}: no answer within {timeout:g} s")
            if answer.get("id") == self._id:
                if "error" in answer:
                    raise BrowserError(f"{method}: {answer['error'].get('message')}")
                return answer.get("result", {})
            self.events.append(answer)

    def wait_event(self, match, timeout: float) -> dict:
        """The first event (already seen, or to come within ``timeout`` seconds) for which ``match`` is true."""
        seen = 0
        deadline = time.monotonic() + timeout
        while True:
            for event in self.events[seen:]:
                if match(event):
                    return event
            seen = len(self.events)
            message = self._read(max(0.0, deadline - time.monotonic()))
            if message is None:
                raise BrowserError(f"no such event within {timeout:g} s")
            self.events.append(message)

    def open(self, url: str) -> Page:
        """A new tab of this browser's size showing ``url``, its console and log reported."""
        target = self.call("Target.createTarget", {"url": "about:blank"})["targetId"]
        session = self.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        for domain in ("Runtime.enable", "Log.enable", "Page.enable"):
            self.call(domain, session=session)
        size = {"width": self.width, "height": self.height, "deviceScaleFactor": 1, "mobile": False}
        self.call("Emulation.setDeviceMetricsOverride", size, session=session)
        self.call("Page.navigate", {"url": url}, session=session)
        return Page(self, session)


class Page:
    """One tab: scripts, console messages and screenshots."""

    def __init__(self, browser: Chromium, session: str):
        self.browser, self.session = browser, session

    def evaluate(self, script: str, timeout: float = 60):
        """The value of a JavaScript expression (awaited when it is a promise)."""
        params = {"expression": script, "returnByValue": True, "awaitPromise": True}
        result = self.browser.call("Runtime.evaluate", params, self.session, timeout)
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise BrowserError(f"{script[:60]}: {details.get('exception', {}).get('description') or details['text']}")
        return result["result"].get("value")

    def console(self) -> list[str]:
        """Every console message of this tab so far, as text."""
        return [_console_text(e) for e in self.browser.events if self._console(e)]

    def wait_console(self, text: str, timeout: float) -> None:
        """Until a console message containing ``text`` has been printed (BrowserError after ``timeout`` s)."""
        try:
            self.browser.wait_event(lambda e: self._console(e) and text in _console_text(e), timeout)
        except BrowserError:
            said = self.console()[-5:]
            raise BrowserError(f"the page did not print {text!r} within {timeout:g} s; it said {said}") from None

    def screenshot(self, path: Path | str) -> Path:
        data = self.browser.call("Page.captureScreenshot", {"format": "png"}, self.session)["data"]
        Path(path).write_bytes(base64.b64decode(data))
        return Path(path)

    def _console(self, event: dict) -> bool:
        return event.get("sessionId") == self.session and event.get("method") == "Runtime.consoleAPICalled"


def _console_text(event: dict) -> str:
    return " ".join(str(a.get("value", a.get("description", ""))) for a in event["params"]["args"])

"""Headless Chromium driven over the DevTools protocol (``--remote-debugging-pipe``: no port, no network), to
check and time monocap's pages as a browser shows them: open a file, wait for what its script reports, read
values, take screenshots, collect every console message and uncaught error.

WebGL runs on SwiftShader (``--use-angle=swiftshader``), Chromium's CPU renderer, so pages that draw 3D work
on machines without a GPU. Used by the report's tests and `monocap bench view`.
"""

import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

from monocap.errors import MonocapError

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--use-gl=angle",
    "--use-angle=swiftshader",
    "--enable-unsafe-swiftshader",
    "--no-first-run",
    "--no-default-browser-check",
    "--disable-extensions",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--mute-audio",
)


def find_chromium() -> str:
    """The Chromium executable; raises :class:`MonocapError` saying how to install it when there is none."""
    found = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if found is None:
        raise MonocapError("headless Chromium is needed: `make tools` installs Debian's chromium package")
    return found


def _as_fds_3_and_4(read_end: int, write_end: int) -> None:
    """In the child before exec: the pipe's ends as fds 3 and 4 (moved out of the way first, as either may
    be 3 or 4 already)."""
    import fcntl

    high = [fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (read_end, write_end)]
    os.dup2(high[0], 3)
    os.dup2(high[1], 4)


class Browser:
    """One headless Chromium with one page. ``open(path)``, ``wait_for(js)``, ``evaluate(js)``,
    ``screenshot()``; ``console``: every console message and uncaught exception as text; ``requests``: every
    URL the page requested. Use as a context manager."""

    def __init__(self, width: int = 1280, height: int = 900) -> None:
        self._profile = tempfile.mkdtemp(prefix="monocap-chromium-")
        to_chrome_r, self._to_chrome = os.pipe()
        self._from_chrome, from_chrome_w = os.pipe()
        os.set_inheritable(to_chrome_r, True)
        os.set_inheritable(from_chrome_w, True)
        command = [find_chromium(), *FLAGS, "--remote-debugging-pipe", f"--user-data-dir={self._profile}",
                   f"--window-size={width},{height}", "about:blank"]  # fmt: skip
        # the pipe is fds 3 (commands in) and 4 (answers out) of the child
        self._process = subprocess.Popen(
            command,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            pass_fds=(3, 4),
            preexec_fn=lambda: _as_fds_3_and_4(to_chrome_r, from_chrome_w),
        )
        os.close(to_chrome_r)
        os.close(from_chrome_w)
        self._buffer, self._next_id = b"", 0
        self.console: list[str] = []
        self._events: list[dict] = []
        target = self._call("Target.createTarget", {"url": "about:blank"})["targetId"]
        self._session = self._call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
        self.requests: list[str] = []  # every URL the page asked for (Network.requestWillBeSent)
        for domain in ("Page", "Runtime", "Log", "Network"):
            self.call(f"{domain}.enable")
        self.call("Emulation.setDeviceMetricsOverride",
                  {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})  # fmt: skip

    def __enter__(self) -> "Browser":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._process.poll() is None:
            self._process.kill()
            self._process.wait(timeout=30)
        for fd in (self._to_chrome, self._from_chrome):
            try:
                os.close(fd)
            except OSError:
                pass
        shutil.rmtree(self._profile, ignore_errors=True)

    def _send(self, message: dict) -> None:
        os.write(self._to_chrome, json.dumps(message).encode() + b"\0")

    def _receive(self, timeout: float) -> dict:
        import select

        while b"\0" not in self._buffer:
            ready, _, _ = select.select([self._from_chrome], [], [], timeout)
            if not ready:
                raise MonocapError(f"Chromium did not answer within {timeout:.0f} s")
            chunk = os.read(self._from_chrome, 1 << 20)
            if not chunk:
                raise MonocapError("Chromium closed its DevTools pipe (it crashed or could not start)")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def _call(self, method: str, params: dict | None = None, session: str | None = None, timeout: float = 120):
        self._next_id += 1
        request = {"id": self._next_id, "method": method, "params": params or {}}
        if session:
            request["sessionId"] = session
        self._send(request)
        while True:
            message = self._receive(timeout)
            if message.get("id") == self._next_id:
                if "error" in message:
                    raise MonocapError(f"Chromium: {method}: {message['error'].get('message')}")
                return message.get("result", {})
            self._event(message)

    def _event(self, message: dict) -> None:
        method, params = message.get("method"), message.get("params", {})
        if method == "Runtime.consoleAPICalled":
            text = " ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", []))
            self.console.append(f"console.{params.get('type')}: {text}")
        elif method == "Runtime.exceptionThrown":
            details = params.get("exceptionDetails", {})
            self.console.append(f"uncaught: {details.get('exception', {}).get('description') or details.get('text')}")
        elif method == "Network.requestWillBeSent":
            self.requests.append(params.get("request", {}).get("url", ""))
        elif method == "Log.entryAdded":
            entry = params.get("entry", {})
            self.console.append(f"log.{entry.get('level')}: {entry.get('text')}")
        elif method:
            self._events.append(message)

    def call(self, method: str, params: dict | None = None, timeout: float = 120) -> dict:
        """One DevTools command to the page; returns its result."""
        return self._call(method, params, self._session, timeout)

    def open(self, path: Path, timeout: float = 120) -> float:
        """Load the file ``path`` and wait for its load event; returns the seconds it took."""
        self._events.clear()
        start = time.perf_counter()
        self.call("Page.navigate", {"url": Path(path).resolve().as_uri()})
        deadline = start + timeout
        while not any(e.get("method") == "Page.loadEventFired" for e in self._events):
            remaining = deadline - time.perf_counter()
            if remaining <= 0:
                raise MonocapError(f"{path}: not loaded within {timeout:.0f} s")
            self._event(self._receive(remaining))
        return time.perf_counter() - start

    def evaluate(self, expression: str, timeout: float = 120):
        """The value of a JavaScript expression in the page (promises awaited); raises on a thrown error."""
        result = self.call("Runtime.evaluate", {"expression": expression, "awaitPromise": True,
                                                "returnByValue": True}, timeout)  # fmt: skip
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            raise MonocapError(f"page script: {details.get('exception', {}).get('description') or details}")
        return result.get("result", {}).get("value")

    def wait_for(self, expression: str, timeout: float = 120, every: float = 0.1):
        """Wait until ``expression`` is truthy; returns its value and raises after ``timeout`` seconds."""
        deadline = time.perf_counter() + timeout
        while True:
            value = self.evaluate(expression)
            if value:
                return value
            if time.perf_counter() > deadline:
                raise MonocapError(f"the page never made `{expression}` true within {timeout:.0f} s; "
                                   f"console: {self.console[-5:]}")  # fmt: skip
            time.sleep(every)

    def screenshot(self, path: Path | None = None, clip: tuple[int, int, int, int] | None = None) -> bytes:
        """The page as PNG bytes (``clip``: x, y, width, height in CSS pixels of the document, not of the
        window, and inside the window: scroll there first); also written to ``path``."""
        params: dict = {"format": "png"}
        if clip is not None:
            x, y, w, h = clip
            params["clip"] = {"x": x, "y": y, "width": w, "height": h, "scale": 1}
        data = base64.b64decode(self.call("Page.captureScreenshot", params)["data"])
        if path is not None:
            Path(path).write_bytes(data)
        return data

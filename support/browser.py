"""Headless Chromium driven over the DevTools protocol: open a page, wait, take screenshots.

Debian's ``chromium`` package (installed by ``deploy/scripts/bootstrap.sh``), a new empty
profile each time, no GPU (the view's page draws on canvas 2D). The protocol is JSON over a
WebSocket (``websockets``): numbered calls, their replies, and events, of which the page's
console lines are kept (``console``).
"""

from __future__ import annotations

import base64
import contextlib
import json
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request
from typing import Any

from websockets.sync.client import ClientConnection, connect

from deploy.harness import free_port, wait_until

FLAGS = (
    "--headless",
    "--disable-gpu",
    "--no-sandbox",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)


class BrowserError(RuntimeError):
    pass


class Browser:
    """One headless Chromium with one page; ``close`` (or ``with``) ends it."""

    def __init__(self, width: int = 1600, height: int = 900) -> None:
        binary = shutil.which("chromium")
        if binary is None:
            raise BrowserError("no chromium on PATH (apt-get install chromium)")
        self.profile = tempfile.mkdtemp(prefix="aicub-chromium-")
        self.port = free_port()
        argv = [binary, *FLAGS, f"--user-data-dir={self.profile}"]
        argv += [f"--window-size={width},{height}", f"--remote-debugging-port={self.port}"]
        self.proc = subprocess.Popen(
            [*argv, "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )
        self.console: list[str] = []
        self._replies: dict[int, dict[str, Any]] = {}
        self._ready = threading.Condition()
        self._next_id = 0
        self._connection = contextlib.ExitStack()  # the DevTools socket, closed by close()
        try:
            page = wait_until("chromium's DevTools", self._page, 30.0, every=0.1)
            self._ws: ClientConnection = self._connection.enter_context(
                connect(page["webSocketDebuggerUrl"], max_size=None, open_timeout=30)
            )
        except BaseException:
            self.close()
            raise
        threading.Thread(target=self._read, name="devtools", daemon=True).start()
        self.call("Page.enable")
        self.call("Runtime.enable")

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _page(self) -> dict[str, Any] | None:
        if self.proc.poll() is not None:
            raise BrowserError(f"chromium exited with {self.proc.returncode}")
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json", timeout=2) as r:
                targets = json.load(r)
        except OSError:
            return None
        return next((t for t in targets if t["type"] == "page"), None)

    def _read(self) -> None:
        try:
            for raw in self._ws:
                message = json.loads(raw)
                if "id" in message:
                    with self._ready:
                        self._replies[message["id"]] = message
                        self._ready.notify_all()
                elif message.get("method") == "Runtime.consoleAPICalled":
                    args = message["params"]["args"]
                    self.console.append(" ".join(str(a.get("value", "")) for a in args))
        except Exception:  # the browser went away: calls time out with a clear error
            return

    def call(self, method: str, timeout: float = 60.0, **params: Any) -> dict[str, Any]:
        """One DevTools call; its result (BrowserError on an error or no reply in time)."""
        with self._ready:
            self._next_id += 1
            call_id = self._next_id
        self._ws.send(json.dumps({"id": call_id, "method": method, "params": params}))
        with self._ready:
            if not self._ready.wait_for(lambda: call_id in self._replies, timeout):
                raise BrowserError(f"{method}: no reply within {timeout:.0f} s")
            reply = self._replies.pop(call_id)
        if "error" in reply:
            raise BrowserError(f"{method}: {reply['error']}")
        return reply["result"]

    def open(self, url: str, timeout: float = 30.0) -> None:
        """Navigate to ``url`` and wait until the page has loaded."""
        self.call("Page.navigate", url=url)
        wait_until(f"{url} to load", self._loaded, timeout, every=0.1)

    def _loaded(self) -> bool:
        try:
            return self.evaluate("document.readyState") == "complete"
        except BrowserError:  # between the old page and the new one
            return False

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression on the page (JSON-able values)."""
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise BrowserError(f"{expression}: {result['exceptionDetails'].get('text')}")
        return result["result"].get("value")

    def screenshot(self, timeout: float = 60.0) -> bytes:
        """The page as PNG bytes."""
        return base64.b64decode(self.call("Page.captureScreenshot", timeout, format="png")["data"])

    def close(self) -> None:
        self._connection.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        shutil.rmtree(self.profile, ignore_errors=True)


def screenshot_when(
    browser: Browser, ready: Any, timeout: float, every: float = 3.0
) -> tuple[bytes, float]:
    """Screenshots every ``every`` s until ``ready(png)`` holds; (the png, seconds taken).
    BrowserError with the last console lines if it never does."""
    start = time.monotonic()
    while True:
        png = browser.screenshot()
        if ready(png):
            return png, time.monotonic() - start
        if time.monotonic() - start > timeout:
            tail = "\n".join(browser.console[-10:])
            raise BrowserError(f"the page was not ready within {timeout:.0f} s; console:\n{tail}")
        time.sleep(every)

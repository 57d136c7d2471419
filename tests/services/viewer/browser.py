"""Headless Chromium driven over the DevTools protocol (a page, JavaScript, screenshots).

Debian's ``chromium`` (``apt-get install -y chromium``; ``.ci/run`` installs it when
missing). The protocol is spoken with ``websockets`` (a dependency of MuJoCo Studio), one
page per :class:`Browser`.
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import shutil
import tempfile
import time
import urllib.request
from pathlib import Path
from typing import Any

from websockets.sync.client import connect

from tests.utils import Proc

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


class Browser:
    """``with Browser() as b: b.open(url); b.evaluate("1+1"); b.screenshot()``."""

    def __init__(self, width: int = 1200, height: int = 800) -> None:
        if CHROMIUM is None:
            raise RuntimeError("no chromium: apt-get install -y chromium")
        self._profile = tempfile.TemporaryDirectory(prefix="mm-chromium-")
        self.proc = Proc(
            [
                CHROMIUM,
                "--headless=new",
                "--no-sandbox",
                "--disable-gpu",
                "--no-first-run",
                "--no-default-browser-check",
                "--disable-extensions",
                "--disable-background-networking",
                "--remote-allow-origins=*",
                "--remote-debugging-address=127.0.0.1",
                "--remote-debugging-port=0",
                f"--user-data-dir={self._profile.name}",
                f"--window-size={width},{height}",
                "about:blank",
            ],
            name="chromium",
        )
        self._ids = itertools.count(1)
        self._ws: Any = None
        self._stack = contextlib.ExitStack()

    def __enter__(self) -> Browser:
        self.proc.start()
        try:
            self._connect()
        except BaseException:
            self.__exit__()  # never leave a browser behind
            raise
        return self

    def _connect(self) -> None:
        line = self.proc.wait_for_line("DevTools listening on", timeout=30)
        port = int(line.rsplit(":", 1)[1].split("/", 1)[0])
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=10) as r:
            pages = [t for t in json.load(r) if t.get("type") == "page"]
        self._ws = self._stack.enter_context(
            connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=10)
        )
        self.call("Page.enable")

    def __exit__(self, *exc: object) -> None:
        try:
            self._stack.close()
        finally:
            self.proc.stop()
            self._profile.cleanup()

    def call(self, method: str, timeout: float = 20.0, **params: Any) -> dict[str, Any]:
        """One DevTools command; its result (events in between are skipped)."""
        msg_id = next(self._ids)
        self._ws.send(json.dumps({"id": msg_id, "method": method, "params": params}))
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"chromium did not answer {method} within {timeout} s")
            reply = json.loads(self._ws.recv(timeout=remaining))
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})

    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def evaluate(self, expression: str) -> Any:
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def wait_for(self, expression: str, timeout: float, what: str = "") -> Any:
        """Poll ``expression`` until it is truthy (deadline-bounded); its value."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                value = self.evaluate(expression)
            except RuntimeError:
                value = None  # the page is not there yet
            if value:
                return value
            if time.monotonic() > deadline:
                raise AssertionError(
                    f"timed out after {timeout} s waiting for {what or expression}"
                )
            time.sleep(0.05)

    def screenshot(self, path: Path) -> Path:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path.write_bytes(base64.b64decode(data))
        return path

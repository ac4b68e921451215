"""A real headless browser for tests: Debian's chromium, driven over the DevTools protocol (a WebSocket, spoken with
aiohttp's client), so that a test can load a page once and read it as often as it likes."""

from __future__ import annotations

import asyncio
import base64
import json
import os
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Any

import aiohttp

__all__ = ["Browser", "chromium_path"]


def chromium_path() -> str | None:
    """The chromium binary: ``$CHROMIUM``, else the first of chromium, chromium-browser, google-chrome on PATH."""
    if os.environ.get("CHROMIUM"):
        return os.environ["CHROMIUM"]
    return next((p for p in map(shutil.which, ("chromium", "chromium-browser", "google-chrome")) if p), None)


class Browser:
    """One headless chromium with one page; :meth:`evaluate` runs JavaScript there and returns its value."""

    def __init__(self, window: tuple[int, int] = (1280, 800), timeout_s: float = 30.0):
        binary = chromium_path()
        if binary is None:
            raise RuntimeError("no chromium (apt-get install chromium)")
        self.profile = Path(tempfile.mkdtemp(prefix="uav-chromium-"))
        self.proc = subprocess.Popen(
            [binary, "--headless=new", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run",
             "--disable-extensions", "--disable-background-networking", f"--user-data-dir={self.profile}",
             "--remote-debugging-address=127.0.0.1", "--remote-debugging-port=0",
             f"--window-size={window[0]},{window[1]}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        self.loop = asyncio.new_event_loop()
        self._id = 0
        try:
            port = self._devtools_port(timeout_s)
            self.loop.run_until_complete(self._connect(port, timeout_s))
            # The page's viewport is the window's size (a headless window's own size takes some of it off).
            self.call("Emulation.setDeviceMetricsOverride", width=window[0], height=window[1], deviceScaleFactor=1,
                      mobile=False)
        except BaseException:
            self.close()
            raise

    def _devtools_port(self, timeout_s: float) -> int:
        active = self.profile / "DevToolsActivePort"  # chromium writes the port it took here
        deadline = time.monotonic() + timeout_s
        while True:
            if active.is_file():
                lines = active.read_text().split()
                if lines and lines[0].isdigit():
                    return int(lines[0])
            if self.proc.poll() is not None:
                raise RuntimeError(f"chromium exited ({self.proc.returncode}) before it listened")
            if time.monotonic() > deadline:
                raise RuntimeError("chromium did not open its DevTools port")
            time.sleep(0.1)

    async def _connect(self, port: int, timeout_s: float) -> None:
        self.session = aiohttp.ClientSession(timeout=aiohttp.ClientTimeout(total=timeout_s))
        deadline = time.monotonic() + timeout_s
        while True:
            async with self.session.get(f"http://127.0.0.1:{port}/json/list") as resp:
                pages = [t for t in await resp.json() if t.get("type") == "page"]
            if pages:
                break
            if time.monotonic() > deadline:
                raise RuntimeError("chromium has no page")
            await asyncio.sleep(0.1)
        self.ws = await self.session.ws_connect(pages[0]["webSocketDebuggerUrl"], max_msg_size=0)

    async def _call(self, method: str, params: dict[str, Any], timeout_s: float) -> dict[str, Any]:
        self._id += 1
        await self.ws.send_str(json.dumps({"id": self._id, "method": method, "params": params}))
        async with asyncio.timeout(timeout_s):
            while True:
                msg = json.loads((await self.ws.receive()).data)
                if msg.get("id") == self._id:  # everything else is an event: not asked for
                    if "error" in msg:
                        raise RuntimeError(f"{method}: {msg['error']}")
                    return msg.get("result", {})

    def call(self, method: str, timeout_s: float = 30.0, **params: Any) -> dict[str, Any]:
        return self.loop.run_until_complete(self._call(method, params, timeout_s))

    def goto(self, url: str, timeout_s: float = 30.0) -> None:
        """Open ``url`` and wait for its load event (scripts included)."""
        self.call("Page.navigate", url=url)
        deadline = time.monotonic() + timeout_s
        while self.evaluate("document.readyState + ' ' + location.href") != f"complete {url}":
            if time.monotonic() > deadline:
                raise RuntimeError(f"{url} did not load within {timeout_s:g} s")
            time.sleep(0.1)

    def evaluate(self, expression: str) -> Any:
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True, awaitPromise=True)
        if "exceptionDetails" in result:
            raise RuntimeError(f"{expression}: {result['exceptionDetails']}")
        return result["result"].get("value")

    def screenshot(self, path: str | Path) -> Path:
        data = self.call("Page.captureScreenshot", format="png")["data"]
        path = Path(path)
        path.write_bytes(base64.b64decode(data))
        return path

    def close(self) -> None:
        async def _close() -> None:
            for thing in (getattr(self, "ws", None), getattr(self, "session", None)):
                if thing is not None:
                    await thing.close()

        try:
            self.loop.run_until_complete(_close())
        finally:
            self.loop.close()
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
            shutil.rmtree(self.profile, ignore_errors=True)

    def __enter__(self) -> Browser:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

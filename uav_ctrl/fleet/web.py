"""The fleet's map in a browser: ``uav-fleet up --web [HOST:]PORT`` (live) and ``uav-fleet view RUN_DIR`` (replay).

An aiohttp server in a thread of its own, with its own asyncio loop (the launcher is a synchronous polling loop, and
stays one): it polls a :class:`~.mapfeed.RunFeed` of the run folder every ``POLL_S`` and pushes what is new to every
page by Server-Sent Events (``/events``; the browser's EventSource reconnects by itself and says, as
``Last-Event-ID``, how many frames it holds, so a reconnect resumes rather than restarts). The page
(``static/index.html``, ``map.js``) draws with plotly.js, served from the ``plotly`` Python package itself: no
CDN, no npm, no build step. The server only reads the run folder, so a live run and a finished one take one path.
"""

from __future__ import annotations

import asyncio
import json
import logging
import signal
import sys
import threading
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import web

from .mapfeed import RunFeed
from .options import DEFAULT_VIEW_PORT, OptionError
from .ports import check_web

__all__ = ["MapServer", "plotly_js", "view_main"]

log = logging.getLogger("uav-fleet")

POLL_S = 0.25            # wall s between reads of the run folder
KEEPALIVE_S = 15.0       # wall s between comments on an idle event stream (a closed page is noticed)
FRAMES_PER_EVENT = 100   # record frames per event (a replay's first burst is cut in pieces)
START_TIMEOUT_S = 10.0   # wall s for the server to listen
STATIC_FILES = {"index.html": "text/html", "map.js": "text/javascript", "map.css": "text/css"}


def plotly_js() -> Path:
    """plotly.js as the ``plotly`` Python package ships it (its offline bundle)."""
    return Path(str(resources.files("plotly") / "package_data" / "plotly.min.js"))


def _static(name: str) -> Path:
    return Path(str(resources.files("uav_ctrl.fleet") / "static" / name))


class _Cursor:
    """What one page has been sent so far."""

    def __init__(self, frames: int):
        self.frames = frames
        self.world = self.users = self.agents = -1
        self.end = False
        self.version = -1  # the feed's version when the news were last looked at


class MapServer:
    """Serve the map of ``feed``'s run folder on ``host:port`` from a thread; :meth:`start` returns the URL."""

    def __init__(self, feed: RunFeed, host: str = "127.0.0.1", port: int = 0):
        self.feed = feed
        self.host = host
        self.port = port
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._news: asyncio.Condition | None = None
        self._closing = False

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    def start(self) -> str:
        self._thread = threading.Thread(target=self._main, name="uav-fleet-web", daemon=True)
        self._thread.start()
        if not self._ready.wait(START_TIMEOUT_S):
            raise OSError(f"the map's server did not listen on {self.host}:{self.port} within {START_TIMEOUT_S:g} s")
        if self._error is not None:
            raise self._error
        return self.url

    def stop(self, timeout_s: float = 5.0) -> None:
        """A last read of the run folder (the pages see how it ended), then close every page's stream."""
        if self._thread is None or self._loop is None or not self._thread.is_alive():
            return
        self._loop.call_soon_threadsafe(self._stop.set)  # type: ignore[union-attr]
        self._thread.join(timeout_s)

    # -- the server's thread ---------------------------------------------------------------------------------
    def _main(self) -> None:
        self._loop = asyncio.new_event_loop()
        try:
            self._loop.run_until_complete(self._serve())
        except BaseException as exc:  # told to start() rather than lost in the thread
            self._error = exc
            self._ready.set()
        finally:
            self._loop.close()
            self.feed.close()

    async def _serve(self) -> None:
        self._stop, self._news = asyncio.Event(), asyncio.Condition()
        app = web.Application()
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._static_file)
        app.router.add_get("/plotly.min.js", self._plotly)
        app.router.add_get("/events", self._events)
        app.router.add_get("/status.json", self._status)
        runner = web.AppRunner(app, access_log=None, shutdown_timeout=2.0)
        await runner.setup()
        try:
            await web.TCPSite(runner, self.host, self.port).start()
        except OSError as exc:
            await runner.cleanup()
            self._error = OSError(f"cannot listen on {self.host}:{self.port}: {exc.strerror or exc}")
            self._ready.set()
            return
        self.port = runner.addresses[0][1]
        self._ready.set()
        try:
            while not self._stop.is_set():
                await self._poll()
                try:
                    await asyncio.wait_for(self._stop.wait(), POLL_S)
                except TimeoutError:
                    pass
            await self._poll()  # what the launcher wrote last (summary.json)
        finally:
            self._closing = True
            async with self._news:
                self._news.notify_all()
            await asyncio.sleep(0.2)  # the streams send their last news and end
            await runner.cleanup()

    async def _poll(self) -> None:
        try:
            changed = self.feed.poll()
        except Exception:  # a bug in reading must not stop the page: say it, try again next time
            log.exception("live map: reading the run folder failed")
            return
        if changed:
            async with self._news:
                self._news.notify_all()

    # -- handlers ----------------------------------------------------------------------------------------------
    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(_static("index.html"), headers={"Cache-Control": "no-cache"})

    async def _static_file(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        if name not in STATIC_FILES:
            raise web.HTTPNotFound()
        return web.FileResponse(_static(name), headers={"Cache-Control": "no-cache", "Content-Type":
                                                        STATIC_FILES[name]})

    async def _plotly(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(plotly_js(), headers={"Cache-Control": "max-age=86400",
                                                      "Content-Type": "text/javascript"})

    async def _status(self, request: web.Request) -> web.Response:
        f = self.feed
        return web.json_response({"world": f.world, "frames": len(f.frames), "agents": f.agents, "end": f.end})

    async def _events(self, request: web.Request) -> web.StreamResponse:
        resp = web.StreamResponse(headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache"})
        await resp.prepare(request)
        try:
            held = int(request.headers.get("Last-Event-ID", "0"))
        except ValueError:
            held = 0
        cursor = _Cursor(frames=max(0, min(held, len(self.feed.frames))))
        try:
            await resp.write(b"retry: 2000\n\n")
            await self._send(resp, "hello", {"live": self.feed.end is None, "frames_held": cursor.frames})
            while True:
                await self._send_news(resp, cursor)
                if self._closing:
                    break
                if not await self._wait_news(cursor):
                    await resp.write(b": idle\n\n")
        except (ConnectionResetError, ConnectionError):
            pass  # the page went away
        return resp

    async def _wait_news(self, cursor: _Cursor) -> bool:
        """Until the feed has changed since ``cursor`` looked (True) or ``KEEPALIVE_S`` passed (False)."""
        assert self._news is not None
        async with self._news:
            try:
                await asyncio.wait_for(self._news.wait_for(
                    lambda: self.feed.version != cursor.version or self._closing), KEEPALIVE_S)
            except TimeoutError:
                return False
        return True

    async def _send_news(self, resp: web.StreamResponse, cursor: _Cursor) -> None:
        f = self.feed
        cursor.version = f.version  # before any write: a change while writing is news for the next round
        if f.world is None:
            return
        if cursor.world != f.world_version:
            cursor.world = f.world_version
            await self._send(resp, "world", f.world)
        while cursor.frames < len(f.frames):
            chunk = f.frames[cursor.frames:cursor.frames + FRAMES_PER_EVENT]
            cursor.frames += len(chunk)
            await self._send(resp, "frames", chunk, event_id=cursor.frames)
        if cursor.users != f.users_version:
            cursor.users = f.users_version
            await self._send(resp, "users", {"mobile": f.mobile})
        if cursor.agents != f.agents_version:
            cursor.agents = f.agents_version
            await self._send(resp, "agents", {"agents": f.agents, "links": f.agent_links})
        if f.end is not None and not cursor.end:
            cursor.end = True
            await self._send(resp, "end", f.end)

    @staticmethod
    async def _send(resp: web.StreamResponse, event: str, data: Any, event_id: int | None = None) -> None:
        text = f"event: {event}\n" + (f"id: {event_id}\n" if event_id is not None else "")
        text += f"data: {json.dumps(data, separators=(',', ':'), allow_nan=False)}\n\n"
        await resp.write(text.encode())


# -- uav-fleet view ------------------------------------------------------------------------------------------------
def view_main(args: Any) -> int:
    """``uav-fleet view RUN_DIR [--web [HOST:]PORT]``: serve the run folder's map until Ctrl-C or SIGTERM."""
    run_dir: Path = args.run_dir
    try:
        if not run_dir.is_dir() or not any((run_dir / name).exists()
                                           for name in ("record.jsonl", "agents", "summary.json")):
            raise OptionError(f"RUN_DIR {run_dir}: not a run folder of uav-fleet up (it has no record.jsonl, agents/ "
                              "or summary.json)")
        if args.web_public and args.web is None:
            raise OptionError("--web-public allows a --web HOST that is not loopback: give --web [HOST:]PORT too")
        host, port = check_web(args.web or f"127.0.0.1:{DEFAULT_VIEW_PORT}", args.web_public)
    except OptionError as exc:
        print(f"uav-fleet view: error: {exc}", file=sys.stderr)
        return 2
    server = MapServer(RunFeed(run_dir), host, port)
    try:
        url = server.start()
    except OSError as exc:
        print(f"uav-fleet view: error: --web {host}:{port}: {exc}", file=sys.stderr)
        return 1
    done = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: done.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    print(f"uav-fleet view: {run_dir} on {url} (Ctrl-C stops)", flush=True)
    try:
        while not done.wait(0.5):
            pass
    finally:
        server.stop()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return 0

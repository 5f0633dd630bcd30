"""The live page of a run (``anytime-mcts run --view web``, ``anytime-mcts view FILE``).

The page is served by a process of its own (``python -m anytime_mcts.app.web``: Starlette
and uvicorn), so that neither its work nor Python's GIL reaches the plant's tick. The plant
loop hands it each telemetry line through a pipe (:meth:`WebView.publish`, a
:class:`~anytime_mcts.runtime.Telemetry` listener: one non-blocking write), and the server
sends every connection the lines it has not seen, over a WebSocket. A new connection (a
reload, a second tab) gets the whole run so far; a closed or dropped one costs the run
nothing. The page's controls come back through another pipe as commands the plant loop
takes between two steps (:meth:`WebView.commands`); each one it applies is a telemetry
event, so a run steered from the page replays from its telemetry file.

It binds 127.0.0.1 unless told otherwise; on any other host every request needs the
token the printed URL carries (as Jupyter does). The server exits when the plant's
process closes the pipe or dies.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import secrets
import select
import socket
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from .._errors import ConfigError

STATIC = Path(__file__).with_name("static")
IDLE_S = 0.25  # how often an idle connection looks whether the run ended
SEND_GAP_S = 0.01  # at most one message a connection per 10 ms: a fast run's lines batch
CONTROLS = ("push", "set")  # what the page may ask of the plant loop
LOCAL = ("127.0.0.1", "localhost", "::1")
BACKLOG_MAX = 64 << 20  # bytes kept for a server that stopped reading, then lines dropped


class WebView:
    """A page of one run at :attr:`url`, served by its own process until :meth:`close`.

    ``info`` (JSON-able) is what the page is told first: the plant's id, its period.
    ``controls`` are the ones the page offers, of :data:`CONTROLS` (none: to watch only;
    the server passes on no other). ``info["parameters"]`` are the sliders ``set`` has.
    ``lines`` are sent first (``anytime-mcts view`` replays a file).

    Raises:
        ConfigError: a bad port or host, the port taken, or the web extra missing.
    """

    def __init__(
        self,
        info: dict[str, Any],
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        controls: Sequence[str] = CONTROLS,
        lines: Iterable[str] = (),
    ) -> None:
        if not isinstance(port, int) or isinstance(port, bool) or not 0 <= port <= 65535:
            raise ConfigError(f"port is {port!r}; allowed: an integer from 0 (any free) to 65535")
        try:
            import starlette  # noqa: F401
            import uvicorn  # noqa: F401
        except ImportError:
            raise ConfigError(
                "the page needs the web extra: pip install 'anytime-mcts[web]'"
            ) from None
        self.token = None if host in LOCAL else secrets.token_urlsafe(16)
        self.info = info = {
            **info,
            "controls": [c for c in CONTROLS if c in controls],
            "parameters": info.get("parameters", {}) if "set" in controls else {},
        }
        down_r, self._down = os.pipe()  # lines, to the server
        self._up, up_w = os.pipe()  # the server's port, then commands, from it
        os.set_blocking(self._down, False)
        self._backlog = b""
        self._dropped = 0
        self._connections = 0
        self._closed = False
        argv = [sys.executable, "-m", "anytime_mcts.app.web", str(down_r), str(up_w), host,
                str(port), self.token or "", json.dumps(info)]  # fmt: skip
        self._proc = subprocess.Popen(argv, pass_fds=(down_r, up_w), stdin=subprocess.DEVNULL)
        os.close(down_r)
        os.close(up_w)
        first = self._readline(timeout=30.0)
        if not first.startswith(b"serving "):
            self.close()
            why = first.decode(errors="replace").strip() or "the server did not start"
            raise ConfigError(why)
        self.port = int(first.split()[1])
        os.set_blocking(self._up, False)
        self._pending = b""
        shown = f"[{host}]" if ":" in host else host
        self.url = f"http://{shown}:{self.port}/" + (f"?token={self.token}" if self.token else "")
        for line in lines:
            self.publish(line)

    def _readline(self, timeout: float) -> bytes:
        """One line from the server at start-up (blocking, up to ``timeout``)."""
        out = b""
        deadline = time.monotonic() + timeout
        while not out.endswith(b"\n"):
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([self._up], [], [], left)[0]:
                return out
            chunk = os.read(self._up, 1)
            if not chunk:
                return out
            out += chunk
        return out

    # -- the plant loop's side ------------------------------------------------------------

    def publish(self, line: str) -> None:
        """A telemetry line (JSON), stamped with the wall time, for every page now and
        later: one non-blocking write. A server that stopped reading has the lines kept
        (up to 64 MiB, then the oldest are dropped and counted in :attr:`dropped`)."""
        if self._closed:
            return
        data = self._backlog + f"{time.time() * 1e3:.1f} {line}\n".encode()
        try:
            written = os.write(self._down, data)
        except BlockingIOError:
            written = 0
        except OSError:  # the server is gone: the run goes on without a page
            self._closed = True
            return
        self._backlog = data[written:]
        if len(self._backlog) > BACKLOG_MAX:
            cut = self._backlog.index(b"\n", len(self._backlog) - BACKLOG_MAX) + 1
            self._dropped += self._backlog[:cut].count(b"\n")
            self._backlog = self._backlog[cut:]

    @property
    def dropped(self) -> int:
        """Lines the page never got (a server that stopped reading)."""
        return self._dropped

    def commands(self) -> list[dict[str, Any]]:
        """The page's commands since the last call, oldest first (non-blocking: one read
        of the pipe). The server's word on its connections is kept (:attr:`connections`)."""
        if self._closed:
            return []
        with contextlib.suppress(BlockingIOError, OSError):
            self._pending += os.read(self._up, 65536)
        *done, self._pending = self._pending.split(b"\n")
        out = []
        for message in map(json_or_none, done):
            if not isinstance(message, dict):
                continue
            if "connections" in message:
                self._connections = int(message["connections"])
            elif message.get("control") in CONTROLS:
                out.append(message)
        return out

    @property
    def connections(self) -> int:
        """Pages connected, as the server last said (read by :meth:`commands`)."""
        return self._connections

    def wait_connected(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for a page to connect; True once one is (the
        commands read meanwhile are dropped: call it before the run)."""
        deadline = time.monotonic() + timeout
        while not self.connections and time.monotonic() < deadline:
            self.commands()
            time.sleep(0.02)
        return bool(self.connections)

    def close(self) -> None:
        """Stop serving: open pages are told the run ended; the process and pipes go."""
        if not self._closed:
            with contextlib.suppress(OSError):
                os.set_blocking(self._down, True)
                if self._backlog:
                    os.write(self._down, self._backlog)
        self._closed = True
        with contextlib.suppress(OSError):
            os.close(self._down)
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        with contextlib.suppress(OSError):
            os.close(self._up)

    def __enter__(self) -> WebView:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def json_or_none(raw: bytes) -> Any:
    """A JSON value, or None for anything else."""
    try:
        return json.loads(raw)
    except ValueError:
        return None


# -- the server process ----------------------------------------------------------------------


class _Server:
    """The server's state: the run's lines so far and the connections waiting for more."""

    def __init__(self, up: int, info: dict[str, Any], token: str | None) -> None:
        self.up, self.info, self.token = up, info, token
        self.lines: list[str] = []  # '[stamp,line]' each, ready to join
        self.waiting: set[asyncio.Event] = set()
        self.ended = False
        self._partial = b""

    def say(self, message: dict[str, Any]) -> None:
        with contextlib.suppress(OSError):
            os.write(self.up, (json.dumps(message) + "\n").encode())

    def take(self, fd: int) -> None:
        """The plant's new lines (the pipe is readable); its end is the run's end."""
        try:
            chunk = os.read(fd, 1 << 20)
        except BlockingIOError:
            return
        if not chunk:
            self.ended = True
            asyncio.get_running_loop().remove_reader(fd)
        *done, self._partial = (self._partial + chunk).split(b"\n")
        for raw in done:
            stamp, _, line = raw.decode().partition(" ")
            self.lines.append(f"[{stamp},{line}]")
        for event in self.waiting:
            event.set()

    def allowed(self, params: Any) -> bool:
        return self.token is None or secrets.compare_digest(params.get("token", ""), self.token)

    def routes(self) -> list[Any]:
        from starlette.responses import FileResponse, PlainTextResponse
        from starlette.routing import Mount, Route, WebSocketRoute
        from starlette.staticfiles import StaticFiles

        async def index(request: Any) -> Any:
            if not self.allowed(request.query_params):
                return PlainTextResponse("a token is needed: open the URL the run printed", 403)
            return FileResponse(STATIC / "index.html")

        return [
            Route("/", index),
            WebSocketRoute("/ws", self.stream),
            Mount("/static", app=StaticFiles(directory=STATIC), name="static"),
        ]

    async def stream(self, ws: Any) -> None:
        if not self.allowed(ws.query_params):
            await ws.close(code=4403)
            return
        await ws.accept()
        await ws.send_text(json.dumps({"info": self.info}))
        receiver = asyncio.ensure_future(self.receive(ws))
        fresh = asyncio.Event()
        self.waiting.add(fresh)
        self.say({"connections": len(self.waiting)})
        sent = 0
        try:
            while not receiver.done():
                fresh.clear()
                n = len(self.lines)
                if n > sent:
                    await ws.send_text('{"lines":[' + ",".join(self.lines[sent:n]) + "]}")
                    sent = n
                    await asyncio.sleep(SEND_GAP_S)
                if self.ended and len(self.lines) == sent:  # the page keeps what it got
                    await ws.send_text('{"ended":true}')
                    break
                if len(self.lines) == n:
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(fresh.wait(), IDLE_S)
        except Exception:  # the page went away (a closed tab, a dropped connection)
            pass
        finally:
            self.waiting.discard(fresh)
            self.say({"connections": len(self.waiting)})
            receiver.cancel()
            with contextlib.suppress(Exception):
                await ws.close()

    async def receive(self, ws: Any) -> None:
        """The page's commands, one JSON object each, passed on when the page may steer."""
        while True:
            text = await ws.receive_text()
            command = json_or_none(text.encode())
            if isinstance(command, dict) and command.get("control") in self.info["controls"]:
                self.say(command)


def _bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host:port`` (0: any free port), or one line saying why not."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except OSError:
        raise ConfigError(f"host is {host!r}; allowed: a name or address of this machine") from None
    family, kind, proto, _, address = infos[0]
    sock = socket.socket(family, kind, proto)
    try:
        sock.bind(address)
    except OSError as err:
        sock.close()
        raise ConfigError(
            f"port {port} on {host}: {err.strerror}; allowed: a free port, or 0"
        ) from None
    sock.listen(64)
    return sock


def _main(argv: list[str]) -> int:
    import uvicorn
    from starlette.applications import Starlette

    from ..runtime import die_with_parent

    down, up, host, port, token = int(argv[0]), int(argv[1]), argv[2], int(argv[3]), argv[4]
    info = json.loads(argv[5])
    die_with_parent()
    try:
        sock = _bind(host, port)
    except ConfigError as err:
        os.write(up, f"{err}\n".encode())
        return 1
    server = _Server(up, info, token or None)
    os.set_blocking(down, False)
    app = Starlette(routes=server.routes())
    config = uvicorn.Config(app, log_level="warning", lifespan="off", ws="websockets-sansio")
    web = uvicorn.Server(config)

    async def serve() -> None:
        loop = asyncio.get_running_loop()
        loop.add_reader(down, server.take, down)
        os.write(up, f"serving {sock.getsockname()[1]}\n".encode())

        async def until_ended() -> None:  # every page was sent the run's end
            while not server.ended or server.waiting:
                await asyncio.sleep(0.05)
            web.should_exit = True

        watcher = asyncio.ensure_future(until_ended())
        await web.serve(sockets=[sock])
        watcher.cancel()

    asyncio.run(serve())
    return 0


if __name__ == "__main__":
    sys.exit(_main(sys.argv[1:]))

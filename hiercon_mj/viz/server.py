"""A meshcat server bound to 127.0.0.1 only, in a child process, and a zmq client with timeouts.

meshcat's own ``start_zmq_server_as_subprocess`` makes tornado listen on every interface (its
``app.listen(port)`` passes no address) and scans ports from 6000/7000 upwards. Here the bridge listens
on ``127.0.0.1`` with ports picked by the OS (port 0 / ``tcp://127.0.0.1:*``), so a viewer never exposes
the run to the network and two viewers never race for a port.

:class:`MeshcatServer` starts ``python -m hiercon_mj.viz.server`` and owns that process (``close()`` ends
it, by its own handle). :class:`ZmqWindow` is the client half that :class:`meshcat.Visualizer` talks
through (``meshcat.Visualizer(window=server.window())``); unlike meshcat's ``ViewerWindow`` it has send /
receive timeouts, so a dead server raises :class:`ViewerError` instead of hanging the caller, and it can
*batch* commands (:meth:`ZmqWindow.batch`): inside the block, commands are collected and sent as one zmq
request (``hiercon_batch``) that the server unpacks and applies in order — one round trip per draw
instead of one per object. Everything else is meshcat's own protocol.
"""

from __future__ import annotations

import contextlib
import os
import select
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from typing import Any

import umsgpack
import zmq

from hiercon_mj.errors import HierconError

#: Longest wait [s] for the server process to print its URLs.
START_TIMEOUT_S = 20.0
#: Default zmq send/receive timeout [ms] of :class:`ZmqWindow`.
DEFAULT_TIMEOUT_MS = 5000


class ViewerError(HierconError):
    """The meshcat server could not be started or stopped answering."""


class ZmqWindow:
    """The client side of a meshcat server: what :class:`meshcat.Visualizer` calls ``window``.

    Args:
        zmq_url: the server's zmq endpoint (``tcp://127.0.0.1:PORT``).
        web_url: the page to open in a browser.
        timeout_ms: send and receive timeout [ms]; a timed-out request raises :class:`ViewerError` and
            leaves the window unusable (a zmq REQ socket cannot recover from a lost reply).
    """

    def __init__(self, zmq_url: str, web_url: str, *, timeout_ms: int = DEFAULT_TIMEOUT_MS) -> None:
        if timeout_ms <= 0:
            raise ValueError(f"`timeout_ms` must be positive, got {timeout_ms!r}")
        self.zmq_url = zmq_url
        self.web_url = web_url
        self._ctx = zmq.Context.instance()
        self._socket = self._ctx.socket(zmq.REQ)
        self._socket.setsockopt(zmq.RCVTIMEO, int(timeout_ms))
        self._socket.setsockopt(zmq.SNDTIMEO, int(timeout_ms))
        self._socket.setsockopt(zmq.LINGER, 0)
        self._socket.connect(zmq_url)
        self.broken = False
        self.messages_sent = 0
        self.requests = 0
        self.bytes_sent = 0
        self._lock = threading.Lock()  # one request at a time on the REQ socket, whichever thread sends
        self._local = threading.local()  # the open batch, per thread

    def _request(self, frames: list[bytes]) -> bytes:
        with self._lock:
            if self.broken:
                raise ViewerError(f"the meshcat server at {self.zmq_url} stopped answering earlier")
            try:
                self._socket.send_multipart(frames)
                reply = self._socket.recv()
            except zmq.Again as exc:
                self.broken = True
                raise ViewerError(f"the meshcat server at {self.zmq_url} did not answer in time") from exc
            except zmq.ZMQError as exc:
                self.broken = True
                raise ViewerError(f"the connection to the meshcat server at {self.zmq_url} failed: {exc}") from exc
            self.requests += 1
            self.bytes_sent += sum(len(f) for f in frames)
            return reply

    def send(self, command: Any) -> None:
        """Send one meshcat command (``SetObject``, ``SetTransform``, ...) and wait for the server's ack.

        Inside :meth:`batch` the command is queued instead and sent when the block ends.
        """
        data = command.lower()
        frames = [data["type"].encode(), data["path"].encode(), umsgpack.packb(data)]
        self.messages_sent += 1
        batch = getattr(self._local, "batch", None)
        if batch is not None:
            batch.append(frames)
            return
        self._request(frames)

    @contextlib.contextmanager
    def batch(self) -> Iterator[ZmqWindow]:
        """Collect the commands this thread sends inside the block; send them as one request at its end (in order)."""
        if getattr(self._local, "batch", None) is not None:  # nested: the outer block sends
            yield self
            return
        self._local.batch = []
        try:
            yield self
        finally:
            items, self._local.batch = self._local.batch, None
        if items:
            self._request([b"hiercon_batch", b"", umsgpack.packb(items)])

    def get_scene(self) -> str:
        """The server's current scene as one self-contained HTML page (meshcat's ``static_html``)."""
        return self._request([b"get_scene"]).decode("utf-8")

    def wait(self) -> str:
        """Block until a browser is connected (no timeout beyond the socket's)."""
        return self._request([b"wait"]).decode("utf-8")

    def open(self) -> ZmqWindow:
        import webbrowser

        webbrowser.open(self.web_url, new=2)
        return self

    def close(self) -> None:
        with self._lock:
            self.broken = True
            self._socket.close(linger=0)


class MeshcatServer:
    """A meshcat zmq/websocket server in a child process, listening on 127.0.0.1 only.

    Attributes:
        zmq_url: ``tcp://127.0.0.1:PORT`` for :class:`ZmqWindow`.
        web_url: ``http://127.0.0.1:PORT/static/`` (the viewer page).
        start_s: wall time [s] the start took (process start + imports + bind).

    Raises:
        ViewerError: the process exited or printed no URLs within ``start_timeout_s``.

    Use as a context manager, or call :meth:`close` (idempotent).
    """

    def __init__(self, *, start_timeout_s: float = START_TIMEOUT_S) -> None:
        t0 = time.perf_counter()
        env = dict(os.environ)
        self._proc = subprocess.Popen(
            [sys.executable, "-u", "-m", "hiercon_mj.viz.server", "--parent", str(os.getpid())],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        urls: dict[str, str] = {}
        deadline = time.monotonic() + start_timeout_s
        stdout = self._proc.stdout
        if stdout is None:  # pragma: no cover - Popen with stdout=PIPE always has one
            raise ViewerError("the meshcat server process has no stdout pipe")
        buf = b""
        while len(urls) < 2:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or self._proc.poll() is not None:
                code = self._proc.poll()
                self.close()
                why = f"exited with status {code}" if code is not None else f"printed no URLs in {start_timeout_s} s"
                raise ViewerError(f"the meshcat server process {why}")
            ready, _, _ = select.select([stdout], [], [], min(remaining, 0.2))
            if not ready:
                continue
            chunk = os.read(stdout.fileno(), 4096)
            buf += chunk
            while b"\n" in buf:
                line, buf = buf.split(b"\n", 1)
                key, _, value = line.decode("utf-8", "replace").strip().partition("=")
                if key in ("zmq_url", "web_url"):
                    urls[key] = value
        stdout.close()
        self.zmq_url = urls["zmq_url"]
        self.web_url = urls["web_url"]
        self.start_s = time.perf_counter() - t0
        self._closed = False

    @property
    def pid(self) -> int:
        return self._proc.pid

    def running(self) -> bool:
        return self._proc.poll() is None

    def window(self, *, timeout_ms: int = DEFAULT_TIMEOUT_MS) -> ZmqWindow:
        """A new client connection to this server."""
        return ZmqWindow(self.zmq_url, self.web_url, timeout_ms=timeout_ms)

    def close(self) -> None:
        """Stop the server process (terminate, then kill after 2 s). Idempotent."""
        if getattr(self, "_closed", False):
            return
        self._closed = True
        if self._proc.poll() is None:
            self._proc.terminate()
            try:
                self._proc.wait(timeout=2.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        if self._proc.stdout is not None and not self._proc.stdout.closed:
            self._proc.stdout.close()

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        if hasattr(self, "_proc"):
            self.close()


def decode_static_html(html: str) -> list[dict[str, Any]]:
    """The meshcat commands embedded in a ``static_html`` page (its base64 msgpack blobs), in order.

    What a page will draw, as data: tests and tools read scenes back with it.
    """
    import base64
    import re

    blobs = re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", html)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in blobs]


def _exit_with_parent(parent: int) -> None:
    """Exit this process when ``parent`` is gone (it may die without closing us: kill -9, a crash)."""
    while True:
        time.sleep(1.0)
        if os.getppid() != parent:
            os._exit(0)


def _serve(parent: int | None = None) -> None:
    """The child process: a meshcat bridge on 127.0.0.1 with OS-chosen ports; prints its two URLs.

    With ``parent`` (the starting process's pid) the server exits when that process is gone.
    """
    import tornado.httpserver
    import tornado.netutil
    import tornado.web
    from meshcat.servers import zmqserver as mz

    class LocalApplication(tornado.web.Application):
        bound_port: int | None = None

        def listen(self, port: int, address: str | None = None, **kwargs: Any) -> tornado.httpserver.HTTPServer:
            sockets = tornado.netutil.bind_sockets(port, address="127.0.0.1")
            server = tornado.httpserver.HTTPServer(self, **kwargs)
            server.add_sockets(sockets)
            self.bound_port = int(sockets[0].getsockname()[1])
            return server

    class _NoReply:
        def send(self, *args: Any, **kwargs: Any) -> None:
            pass

    class LocalBridge(mz.ZMQWebSocketBridge):
        def handle_zmq(self, frames: list[bytes]) -> None:
            if frames and frames[0] == b"hiercon_batch":
                items = umsgpack.unpackb(frames[2])
                socket, self.zmq_socket = self.zmq_socket, _NoReply()  # one reply for the whole batch
                try:
                    for item in items:
                        super().handle_zmq(list(item))
                finally:
                    self.zmq_socket = socket
                socket.send(b"ok")
                return
            super().handle_zmq(frames)

        def make_app(self) -> LocalApplication:
            return LocalApplication([
                (r"/static/(.*)", mz.StaticFileHandlerNoCache,
                 {"path": mz.VIEWER_ROOT, "default_filename": mz.VIEWER_HTML}),
                (r"/", mz.WebSocketHandler, {"bridge": self}),
            ])

    bridge = LocalBridge(zmq_url="tcp://127.0.0.1:*", host="127.0.0.1", port=0)
    zmq_url = bridge.zmq_socket.getsockopt_string(zmq.LAST_ENDPOINT)
    bridge.zmq_url = zmq_url
    bridge.web_url = f"http://127.0.0.1:{bridge.app.bound_port}/static/"
    sys.stdout.write(f"zmq_url={zmq_url}\nweb_url={bridge.web_url}\n")
    sys.stdout.flush()
    # Nothing reads our stdout after the URLs: send later prints (meshcat's own) nowhere.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 1)
    sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - lives as long as the process
    if parent is not None:
        threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True).start()
    bridge.run()


if __name__ == "__main__":
    import argparse

    _parser = argparse.ArgumentParser(prog="python -m hiercon_mj.viz.server")
    _parser.add_argument("--parent", type=int, default=None, help="exit when this process id is gone")
    _serve(_parser.parse_args().parent)

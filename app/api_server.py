"""ApiServer: an ASGI app served by uvicorn in a thread, on a listening socket this module makes.

The socket is created with ``IPPROTO_TCP`` and ``TCP_NODELAY``: asyncio sets ``TCP_NODELAY`` on each accepted
connection only when the socket's protocol is ``IPPROTO_TCP``, and one made as ``socket(AF_INET, SOCK_STREAM)``
(protocol 0) never gets it, so every keep-alive response after the first waits for the client's delayed ACK
(Nagle, ~40 ms on Linux). ``bench/api_bench.py`` measures both.

    server = ApiServer(lambda port: create_app(trust=TrustPolicy(port=port)), "127.0.0.1", 0).start()
    print(server.url)          # http://127.0.0.1:40123/
    server.stop()
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Callable

import uvicorn


def listening_socket(host: str, port: int, nodelay: bool = True) -> socket.socket:
    """A bound TCP socket for uvicorn; ``nodelay=False`` makes the protocol-0 socket (the slow peer of the bench)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP if nodelay else 0)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    if nodelay:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # inherited by accepted sockets on Linux, too
    sock.bind((host, port))
    return sock


class ApiServer:
    """Args:
    make_app: the bound port → the ASGI app (the app's trust policy names the port the socket got).
    host / port: where to listen (port 0: a free one).
    nodelay: TCP_NODELAY on the connections (False only to measure the difference).
    http: uvicorn's HTTP implementation: "auto" (httptools, the C parser, when installed), "h11" or "httptools".
    """

    def __init__(self, make_app: Callable[[int], object], host: str = "127.0.0.1", port: int = 0,
                 nodelay: bool = True, http: str = "auto"):
        self.host, self.http = host, http
        self.sock = listening_socket(host, port, nodelay)
        self.port = self.sock.getsockname()[1]
        self.app = make_app(self.port)
        self._server: uvicorn.Server | None = None
        self._thread: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    @property
    def http_implementation(self) -> str | None:
        """The HTTP protocol class uvicorn chose (e.g. ``HttpToolsProtocol``), once started."""
        config = self._server.config if self._server is not None else None
        return config.http_protocol_class.__name__ if config is not None and config.loaded else None

    def start(self, timeout: float = 10.0) -> "ApiServer":
        config = uvicorn.Config(self.app, log_level="warning", lifespan="off", http=self.http)
        self._server = uvicorn.Server(config)
        self._thread = threading.Thread(target=self._server.run, kwargs={"sockets": [self.sock]}, name="uvicorn",
                                        daemon=True)
        self._thread.start()
        deadline = time.monotonic() + timeout
        while not self._server.started and self._thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.02)
        if not self._server.started:
            raise RuntimeError(f"the API server did not start on {self.host}:{self.port}")
        return self

    def stop(self) -> None:
        """Stop serving, then release what the app made for itself (``backend.api.close_app``: e.g. a rerun viewer
        a request started)."""
        from backend.api.app import close_app

        if self._server is not None:
            self._server.should_exit = True
            self._thread.join(10.0)
            self._server = None
        self.sock.close()
        close_app(self.app)

    def __enter__(self) -> "ApiServer":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


__all__ = ["ApiServer", "listening_socket"]

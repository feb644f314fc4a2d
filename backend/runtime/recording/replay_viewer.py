"""ReplayViewer: serve one ``.rrd`` file in the rerun web viewer bundled with the rerun-sdk wheel, on loopback only.

    replay = ReplayViewer()
    url = replay.start("data/recordings/x.rrd")   # stops the replay before; returns when the web page answers
    replay.stop()                                  # ends the viewer process (by its pid)

It runs ``<site-packages>/rerun_cli/rerun --serve-web --bind 127.0.0.1 --port P --web-viewer-port W file.rrd`` — the
binary itself, not the ``rerun`` wrapper script, so the pid is the server's — with a temporary ``XDG_CONFIG_HOME`` in
which analytics are disabled. (``rr.serve_grpc`` / ``rr.serve_web_viewer`` bind 0.0.0.0; they are not used.)
"""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import socket
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.request
import weakref
from pathlib import Path
from urllib.parse import quote

log = logging.getLogger(__name__)

_LIVE: "weakref.WeakSet[ReplayViewer]" = weakref.WeakSet()
_NO_PROXY = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # loopback checks never go via a proxy


def rerun_binary() -> Path:
    """The viewer executable shipped in the rerun-sdk wheel (``$RERUN_CLI_PATH`` overrides it, as for ``rerun``)."""
    if os.environ.get("RERUN_CLI_PATH"):
        return Path(os.environ["RERUN_CLI_PATH"])
    import rerun_cli

    return Path(rerun_cli.__file__).parent / "rerun"


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def viewer_url(host: str, web_port: int, grpc_port: int) -> str:
    """The web-viewer page that opens the server's gRPC proxy (rerun 0.46: ``?url=rerun+http://H:P/proxy``)."""
    return f"http://{host}:{web_port}/?url={quote(f'rerun+http://{host}:{grpc_port}/proxy', safe='')}"


class ReplayViewerError(RuntimeError):
    pass


class ReplayViewer:
    """One rerun web viewer at a time, serving one recording.

    Args:
        host: the interface both the web page and the gRPC proxy bind (loopback; keep it so).
        binary: the rerun executable (default: the wheel's ``rerun_cli/rerun``).
        memory_limit: the gRPC server's buffer limit (``--server-memory-limit``).
    """

    def __init__(self, host: str = "127.0.0.1", binary: str | Path | None = None, memory_limit: str = "1GiB"):
        self.host = host
        self.binary = Path(binary) if binary else rerun_binary()
        self.memory_limit = memory_limit
        self.path: Path | None = None
        self.url: str | None = None
        self.web_port: int | None = None
        self.grpc_port: int | None = None
        self._proc: subprocess.Popen | None = None
        self._home: str | None = None  # temporary XDG config/data dir (analytics disabled)
        self._log_file = None
        self._lock = threading.RLock()
        _LIVE.add(self)

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self, rrd_path: str | Path, timeout: float = 30.0, tries: int = 3) -> str:
        """Stop any replay, serve ``rrd_path`` and return the viewer URL once its page answers HTTP 200."""
        rrd_path = Path(rrd_path).resolve()
        if not rrd_path.is_file():
            raise FileNotFoundError(f"no recording at {rrd_path}")
        if not self.binary.is_file():
            raise ReplayViewerError(f"the rerun viewer binary is missing: {self.binary}")
        with self._lock:
            self.stop()
            for attempt in range(tries):  # a picked port can be taken before the viewer binds it
                try:
                    return self._start(rrd_path, timeout)
                except ReplayViewerError:
                    self.stop()
                    if attempt == tries - 1:
                        raise
                    log.warning("rerun viewer did not start (try %d/%d); retrying", attempt + 1, tries)
        raise AssertionError("unreachable")

    def _start(self, rrd_path: Path, timeout: float) -> str:
        env = self._environment()
        web_port, grpc_port = free_port(self.host), free_port(self.host)
        while grpc_port == web_port:
            grpc_port = free_port(self.host)
        cmd = [str(self.binary), "--serve-web", "--bind", self.host, "--port", str(grpc_port),
               "--web-viewer-port", str(web_port), "--server-memory-limit", self.memory_limit, str(rrd_path)]
        self._log_file = tempfile.TemporaryFile(prefix="icivla-rerun-")
        self._proc = subprocess.Popen(cmd, env=env, stdin=subprocess.DEVNULL, stdout=self._log_file,
                                      stderr=subprocess.STDOUT, cwd=self._home)
        self.path, self.web_port, self.grpc_port = rrd_path, web_port, grpc_port
        self.url = viewer_url(self.host, web_port, grpc_port)
        deadline = time.monotonic() + timeout
        page = f"http://{self.host}:{web_port}/"
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                raise ReplayViewerError(f"the rerun viewer exited with {self._proc.returncode}: {self._log_tail()}")
            if _answers_200(page) and _listening(self.host, grpc_port):
                # Another process may have taken a picked port (and answered): then ours exits soon after.
                time.sleep(0.2)
                if self._proc.poll() is not None:
                    raise ReplayViewerError(f"the rerun viewer exited with {self._proc.returncode}: "
                                            f"{self._log_tail()}")
                log.info("rerun viewer (pid %d) serves %s at %s", self._proc.pid, rrd_path.name, self.url)
                return self.url
            time.sleep(0.1)
        raise ReplayViewerError(f"the rerun viewer did not answer on {page} within {timeout:.0f} s: {self._log_tail()}")

    def stop(self, timeout: float = 5.0) -> None:
        """End the viewer process (SIGTERM, then SIGKILL), by its pid only."""
        with self._lock:
            proc, self._proc = self._proc, None
            if proc is not None and proc.poll() is None:
                proc.terminate()
                try:
                    proc.wait(timeout)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout)
            if self._log_file is not None:
                self._log_file.close()
                self._log_file = None
            self.path = self.url = self.web_port = self.grpc_port = None

    def close(self) -> None:
        """``stop()`` and remove the temporary config dir."""
        with self._lock:
            self.stop()
            if self._home is not None:
                shutil.rmtree(self._home, ignore_errors=True)
                self._home = None

    def _environment(self) -> dict:
        if self._home is None:
            self._home = tempfile.mkdtemp(prefix="icivla-rerun-home-")
            env = self._base_env()
            # The binary writes the analytics config itself (its JSON needs fields we should not guess).
            subprocess.run([str(self.binary), "analytics", "disable"], env=env, stdin=subprocess.DEVNULL,
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, timeout=30, check=False)
        return self._base_env()

    def _base_env(self) -> dict:
        env = dict(os.environ)
        env.update(XDG_CONFIG_HOME=self._home, XDG_DATA_HOME=self._home, XDG_CACHE_HOME=self._home)
        env.setdefault("RUST_LOG", "warn")
        return env

    def _log_tail(self, n: int = 2000) -> str:
        if self._log_file is None:
            return ""
        self._log_file.flush()
        self._log_file.seek(0)
        return self._log_file.read().decode("utf-8", "replace")[-n:].strip()

    def __enter__(self) -> "ReplayViewer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _answers_200(url: str) -> bool:
    try:
        with _NO_PROXY.open(url, timeout=1.0) as r:
            return r.status == 200
    except (urllib.error.URLError, OSError):
        return False


def _listening(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.5):
            return True
    except OSError:
        return False


@atexit.register
def _stop_all() -> None:
    for viewer in list(_LIVE):
        viewer.close()

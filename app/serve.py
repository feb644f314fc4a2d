"""The workbench process: FastAPI (uvicorn, in a thread) + the viser UI + a ``SessionOwner`` holding one
ExpertSession and one TeleopSession (one of them live at a time) + one library, shared.

    wb = Workbench(api_port=0, viser_port=0).start()   # 0: a free port
    print(wb.api_url, wb.viser_url)
    wb.stop()

``run()`` is what ``icivla serve`` calls: start, print both URLs, block until Ctrl-C, stop.
"""

from __future__ import annotations

import signal
import socket
import threading
import time

import uvicorn

from backend.api import create_app
from backend.library import LibraryProvider
from backend.runtime import ExpertSession, SessionOwner, TeleopSession
from backend.runtime.recording import ReplayViewer
from backend.runtime.retrieval import RetrievalService, default_checkpoint


class Workbench:
    """Args:
    host: the interface both servers bind (loopback by default).
    api_port / viser_port: 0 picks a free port.
    task / seed: what is loaded at start (None: the first registered task).
    env_config: a ``sim.EnvConfig`` for the sessions' envs; speed: × real time (None: unpaced).
    data_dir: the library's data dir for teleop Save (None: ``$ICIVLA_DATA_DIR`` or ``./data``).
    recordings_dir: where expert runs are recorded (None: ``$ICIVLA_DATA_DIR/recordings`` or ``./data/recordings``).
    retriever: a retriever checkpoint dir for the Retrieval panel, /api/retrieval and embed-on-insert (None: the
        newest ``<data dir>/retriever/full/cycle_N`` if there is one, else none: the panel says how to train one).
    """

    def __init__(self, host: str = "127.0.0.1", api_port: int = 0, viser_port: int = 0, task: str | None = None,
                 seed: int = 0, env_config=None, speed: float | None = 1.0, recordings_dir=None, data_dir=None,
                 retriever=None):
        from sim import list_tasks

        self.host, self._api_port, self._viser_port = host, api_port, viser_port
        self.tasks = list_tasks()
        self.task = task or self.tasks[0]
        self.seed = seed
        self.data_dir = data_dir
        self.library = LibraryProvider(data_dir=data_dir)  # one library for teleop Save, the API and the UI
        self.retriever_dir = retriever
        self.retrieval = RetrievalService(self.library)  # loaded at start (with a checkpoint, if any)
        self.session = ExpertSession(env_config, speed=speed, recordings_dir=recordings_dir)
        # Teleop drives its own env on its own thread; its recordings go next to the expert runs.
        self.teleop = TeleopSession(env_config, speed=speed, recordings_dir=self.session.recordings_dir,
                                    library=self.library)
        self.owner = SessionOwner(expert=self.session, teleop=self.teleop)  # one of them drives the robot
        self.replay = ReplayViewer()  # the rerun web viewer for recordings, on 127.0.0.1 (always loopback)
        self.viewer = None
        self._uvicorn: uvicorn.Server | None = None
        self._api_thread: threading.Thread | None = None
        self._sock: socket.socket | None = None

    @property
    def api_url(self) -> str:
        return f"http://{self.host}:{self._sock.getsockname()[1]}/"

    @property
    def viser_url(self) -> str:
        return self.viewer.url

    def start(self, load_timeout: float = 120.0) -> "Workbench":
        from app.viewer import Viewer
        from backend.library import default_data_dir
        from backend.library.build import ensure_stats

        # A fresh data dir gets the shipped statistics, so teleop Save can cut micro-demos before any data exists.
        data_dir = self.data_dir if self.data_dir is not None else default_data_dir()
        ensure_stats(data_dir)
        checkpoint = self.retriever_dir or default_checkpoint(data_dir)
        if checkpoint is not None:  # a failed load is reported in the Retrieval panel and /api/retrieval
            self.retrieval.load(checkpoint)
        self.owner.start()
        loading = self.session.load(self.task, self.seed)
        self.viewer = Viewer(self.owner, self.tasks, self.task, self.seed, host=self.host, port=self._viser_port,
                             replay=self.replay, library=self.library, retrieval=self.retrieval)
        self._start_api(create_app(viser_url=self.viewer.url, library=self.library, teleop=self.teleop,
                                   recordings_dir=self.session.recordings_dir, replay=self.replay,
                                   retrieval=self.retrieval))
        loading.result(timeout=load_timeout)
        self.viewer.refresh()
        self.viewer.start()
        return self

    def _start_api(self, app) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._sock.bind((self.host, self._api_port))
        config = uvicorn.Config(app, log_level="warning", lifespan="off")
        self._uvicorn = uvicorn.Server(config)
        self._api_thread = threading.Thread(
            target=self._uvicorn.run, kwargs={"sockets": [self._sock]}, name="uvicorn", daemon=True
        )
        self._api_thread.start()
        deadline = time.monotonic() + 10.0
        while not self._uvicorn.started and self._api_thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.02)
        if not self._uvicorn.started:
            raise RuntimeError(f"the API server did not start on {self.host}:{self._api_port}")

    def stop(self) -> None:
        """Stop the API server, the viewer, the rerun replay and the sessions (each only if started)."""
        if self._uvicorn is not None:
            self._uvicorn.should_exit = True
            self._api_thread.join(10.0)
            self._uvicorn = None
        if self._sock is not None:
            self._sock.close()
        if self.viewer is not None:
            self.viewer.stop()
            self.viewer = None
        self.replay.close()
        self.owner.stop()

    def __enter__(self) -> "Workbench":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def run(host: str = "127.0.0.1", api_port: int = 8000, viser_port: int = 8080, retriever=None) -> None:
    """Serve the workbench until Ctrl-C (or SIGTERM). ``retriever``: a checkpoint dir (see ``Workbench``)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
        signal.signal(signal.SIGINT, _raise_keyboard_interrupt)  # also when started with SIGINT ignored
    wb = Workbench(host=host, api_port=api_port, viser_port=viser_port, retriever=retriever)
    try:
        wb.start()
        print(f"API + landing page: {wb.api_url}")
        print(f"3D viewer (viser):  {wb.viser_url}")
        print(f"Retrieval:          {wb.retrieval.status()}")
        print("Ctrl-C to stop.", flush=True)
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("\nstopping…", flush=True)
    finally:
        wb.stop()


def _raise_keyboard_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt

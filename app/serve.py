"""The workbench process: FastAPI (uvicorn, in a thread) + the viser UI + a ``SessionOwner`` holding one
ExpertSession, one TeleopSession and one PolicyRolloutSession (one of them live at a time; the rollouts are the
``RunManager``'s, shared by the Instruct panel and /api/runs) + one library, shared.

    wb = Workbench(api_port=0, viser_port=0).start()   # 0: a free port
    print(wb.api_url, wb.viser_url)
    wb.stop()

``run()`` is what ``icivla serve`` calls: start, print both URLs, block until Ctrl-C, stop. Both servers share one
``TrustPolicy`` (``backend/api/trust.py``): loopback Host names and same-origin by default; bound beyond loopback,
a token (given, ``$ICIVLA_TOKEN``, or generated and printed) on every mutating API request and the viser websocket.
"""

from __future__ import annotations

import dataclasses
import os
import signal
import threading
import time

from app.api_server import ApiServer
from backend.api import create_app
from backend.api.trust import DEFAULT_MAX_BODY_BYTES, TOKEN_ENV, TOKEN_QUERY, TrustPolicy, is_loopback
from backend.library import LibraryProvider
from backend.runtime import ExpertSession, SessionOwner, TeleopSession
from backend.runtime.recording import ReplayViewer
from backend.runtime.retrieval import RetrievalService, default_checkpoint
from backend.runtime.rollout.session import PolicyRolloutSession
from backend.runtime.runs.manager import RunManager
from backend.runtime.runs.policies import load_policies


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
    token: the token of exposed mode (a non-loopback ``host``); None: ``$ICIVLA_TOKEN``, else a new one. Ignored on
        loopback unless given (then required there too).
    allow_hosts / allow_origins: Host names and Origins accepted besides loopback and same-origin.
    max_body_bytes: the request body limit of the API (413 above it).
    policy: a trained text-action policy checkpoint dir for the Instruct panel and /api/runs (None: nearest-neighbour
        replay of the library, which needs no training). Loaded in the background at start.
    context_retriever: the retriever the policy's contexts come from, when the operator names one (None: the one
        the policy was trained with, if on disk, else ``retriever``). A policy trained without context gets no
        context unless this names a retriever: ``retriever`` alone (the Retrieval panel's) does not give it one.
    rollout_config: the runs' base ``RolloutConfig`` (None: the default: N_e 3, refresh below 0.81).
    """

    def __init__(self, host: str = "127.0.0.1", api_port: int = 0, viser_port: int = 0, task: str | None = None,
                 seed: int = 0, env_config=None, speed: float | None = 1.0, recordings_dir=None, data_dir=None,
                 token: str | None = None, allow_hosts=(), allow_origins=(),
                 max_body_bytes: int = DEFAULT_MAX_BODY_BYTES, retriever=None, policy=None, rollout_config=None,
                 context_retriever=None):
        from sim import list_tasks, list_variants

        self.host, self._api_port, self._viser_port = host, api_port, viser_port
        if token is None and not is_loopback(host):
            token = os.environ.get(TOKEN_ENV) or None
        self.trust = TrustPolicy.for_bind(host, None, token=token,
                                          hosts=allow_hosts, origins=allow_origins, max_body_bytes=max_body_bytes)
        self.tasks = list_tasks() + list_variants()  # the variants too: a user teleoperates their demos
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
        self.policy_session = PolicyRolloutSession(env_config=env_config, speed=speed,
                                                   recordings_dir=self.session.recordings_dir)
        self.owner = SessionOwner(expert=self.session, teleop=self.teleop,  # one of them drives the robot
                                  policy=self.policy_session)
        self.policy_dir, self.context_retriever = policy, context_retriever
        self.runs = RunManager(self.policy_session, self._load_policies, library=self.library, config=rollout_config)
        self.replay = ReplayViewer()  # the rerun web viewer for recordings, on 127.0.0.1 (always loopback)
        self.viewer = None
        self.api: ApiServer | None = None

    def _load_policies(self):
        from backend.library import default_data_dir

        data_dir = self.data_dir if self.data_dir is not None else default_data_dir()
        return load_policies(data_dir, self.policy_dir, self.context_retriever, fallback_retriever=self.retriever_dir)

    @property
    def token(self) -> str | None:
        """The token exposed mode requires (None on loopback)."""
        return self.trust.token

    @property
    def api_url(self) -> str:
        return self.api.url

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
        self.runs.load_async()  # the Instruct panel says "loading" until the policy is ready
        loading = self.session.load(self.task, self.seed)
        self.viewer = Viewer(self.owner, self.tasks, self.task, self.seed, host=self.host, port=self._viser_port,
                             replay=self.replay, library=self.library, trust=self.trust,
                             retrieval=self.retrieval, runs=self.runs)
        self.api = ApiServer(lambda port: create_app(
            viser_url=self.viewer.url, library=self.library, teleop=self.teleop,
            recordings_dir=self.session.recordings_dir, replay=self.replay,
            retrieval=self.retrieval, runs=self.runs, trust=dataclasses.replace(self.trust, port=port)),
            self.host, self._api_port).start()
        loading.result(timeout=load_timeout)
        self.viewer.refresh()
        self.viewer.start()
        return self

    def stop(self) -> None:
        """Stop the API server, the viewer, the rerun replay and the sessions (each only if started)."""
        if self.api is not None:
            self.api.stop()
            self.api = None
        if self.viewer is not None:
            self.viewer.stop()
            self.viewer = None
        self.replay.close()
        self.owner.stop()

    def __enter__(self) -> "Workbench":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


def run(host: str = "127.0.0.1", api_port: int = 8000, viser_port: int = 8080, retriever=None, policy=None,
        tracker_checkpoint=None, default_library: bool = True, shipped_checkpoints: bool = True, **trust) -> None:
    """Serve the workbench until Ctrl-C (or SIGTERM); ``trust``: ``Workbench``'s token / allow_hosts /
    allow_origins / max_body_bytes;
    ``retriever`` / ``policy`` / ``tracker_checkpoint``: checkpoints (see ``Workbench``); a part not given uses the
    shipped ``checkpoints/`` file when there is one (``app/checkpoints.py``; ``shipped_checkpoints=False``: never).
    ``retriever`` given together with ``policy`` is the policy's context retriever too; otherwise the policy keeps
    its own (the one it was trained with, else the served one; none for a policy trained without context).
    ``default_library``: on a data dir without a library, build the default one first (``app/first_start.py``).
    Raises ``ShippedCheckpointError`` (a shipped checkpoint does not load) and ``DefaultLibraryError`` before
    anything starts."""
    from app.checkpoints import resolve
    from backend.library import default_data_dir

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _raise_keyboard_interrupt)
        signal.signal(signal.SIGINT, _raise_keyboard_interrupt)  # also when started with SIGINT ignored
    picked = resolve(retriever=retriever, policy=policy, tracker=tracker_checkpoint, use_shipped=shipped_checkpoints)
    for line in picked.lines():
        print(f"checkpoint {line}", flush=True)
    rollout_config = None
    if picked.tracker:
        from backend.runtime.rollout.config import RolloutConfig
        from backend.runtime.rollout.tracker import make_tracker

        rollout_config = RolloutConfig(tracker="visual", tracker_checkpoint=str(picked.tracker))
        make_tracker(rollout_config)  # a missing or corrupt detector stops the start with its message
    if default_library:  # after every check that can stop the start, so a bad flag never waits for a build
        from app.first_start import first_start

        first_start(default_data_dir(), picked)
    wb = Workbench(host=host, api_port=api_port, viser_port=viser_port, retriever=picked.retriever,
                   policy=picked.policy, rollout_config=rollout_config,
                   context_retriever=retriever if policy else None, **trust)
    picked.embedder = None  # the workbench loads its own
    try:
        wb.start()
        print(f"API + landing page: {wb.api_url}")
        if wb.token:
            print(f"3D viewer (viser):  {wb.viser_url}?{TOKEN_QUERY}={wb.token}")
            print(f"Exposed beyond loopback: mutating API requests need the header X-ICIVLA-Token: {wb.token}")
        else:
            print(f"3D viewer (viser):  {wb.viser_url}")
        print(f"Retrieval:          {wb.retrieval.status()}")
        wb.runs.load()  # the policy (what the Instruct panel and /api/runs serve)
        print(f"Instruct:           {wb.runs.status()['message']}")
        print("Ctrl-C to stop.", flush=True)
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print("\nstopping…", flush=True)
    finally:
        wb.stop()


def _raise_keyboard_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt

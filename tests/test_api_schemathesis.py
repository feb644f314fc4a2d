"""The API against its own OpenAPI document: a schemathesis run (every check, stateful links included) against a real
server — uvicorn on a real socket, a tiny library of real expert episodes, an engaged teleop session — that fails
on any 5xx, an undocumented status code, a response that breaks its schema, a malformed request that is accepted
or a well-formed one that is refused. Its own budget: ``--max-time`` seconds of generated requests.

Three operations take bodies whose constraints JSON Schema cannot state, so their 422 counts as accepting the data:
``add_episode`` (every per-frame array has the T of ``actions``, spans inside [0, T), a registered task, images
that decode), ``relabel_episode`` (a subtask index inside the episode, each index once) and ``create_run`` (free
text the planner maps to no task is refused; a scene must agree with the plan; a policy must be loaded). Every other
422 of a schema-valid request is a failure. Runs play on a real rollout session (nearest-neighbour replay over the
tiny library), capped at 60 control steps.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from app.api_server import ApiServer
from backend.api import create_app
from backend.api.routers.exports import ExportQuota
from backend.api.trust import TrustPolicy
from backend.library import Library, LibraryConfig
from library_fixtures import cache_dir, cached_episode, variant, write_builder_files
from sim import EnvConfig

BUDGET_S = 60  # seconds of generated requests
CONFIG = """
[[operations]]
include-operation-id = "add_episode"
checks.positive_data_acceptance.expected-statuses = ["2xx", "404", "409", "422"]

[[operations]]
include-operation-id = "relabel_episode"
checks.positive_data_acceptance.expected-statuses = ["2xx", "404", "409", "422"]

[[operations]]
include-operation-id = "create_run"
checks.positive_data_acceptance.expected-statuses = ["2xx", "409", "422"]
"""


@pytest.fixture(scope="module")
def server(pytestconfig, tmp_path_factory):
    from backend.runtime import TeleopSession
    from backend.runtime.rollout import PolicyRolloutSession, RolloutConfig
    from backend.runtime.runs import RunManager, load_policies

    ep = cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0)
    data = tmp_path_factory.mktemp("st-data")
    episodes = [variant(ep, f"st-{i}", frames=40) for i in range(4)]
    write_builder_files(data, episodes)
    lib = Library(LibraryConfig(data_dir=data))
    for e in episodes:
        lib.add_episode(e)
    small = {"overhead": (64, 48), "wrist_left": (48, 36), "wrist_right": (48, 36)}
    session = TeleopSession(EnvConfig(camera_sizes=small), speed=1.0, recordings_dir=data / "recordings",
                            library=lib, max_frames=200).start()
    session.engage("SingleArmGrasp", 0).result(timeout=120)
    rollouts = PolicyRolloutSession(env_config=EnvConfig(camera_sizes=small), speed=None,
                                    recordings_dir=data / "recordings").start()
    runs = RunManager(rollouts, lambda: load_policies(data), library=lib, config=RolloutConfig(max_steps=60)).load()
    api = ApiServer(lambda port: create_app(library=lib, teleop=session, recordings_dir=data / "recordings",
                                            trust=TrustPolicy(port=port), export_quota=ExportQuota(max_exports=3),
                                            runs=runs))
    api.start()
    yield api
    api.stop()
    rollouts.stop()
    session.stop()


def test_schemathesis_finds_no_5xx_and_no_spec_violation(server, tmp_path):
    config = tmp_path / "schemathesis.toml"
    config.write_text(CONFIG)
    cmd = [sys.executable, "-m", "schemathesis.cli", "--config-file", str(config), "run",
           f"{server.url}openapi.json", "--checks", "all", "--max-time", str(BUDGET_S), "--workers", "1",
           "--seed", "0", "--request-timeout", "60", "--no-color", "--report-dir", str(tmp_path / "report")]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=BUDGET_S + 240, cwd=tmp_path)
    log = out.stdout + out.stderr
    print(log[-3000:])  # the run's summary (phases, operations, test cases), shown with -s or on failure
    assert "API Operations:" in log and "Tested: " in log, log[-4000:]
    assert out.returncode == 0, log[-12000:]

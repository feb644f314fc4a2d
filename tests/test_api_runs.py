"""The runs API on a real rollout session: a free-text instruction is planned and run in the simulator by a real
policy over a tiny library of real expert episodes (nearest-neighbour replay, and an untrained baby text-action
policy whose low confidence triggers refreshes); unknown text is a 422 and nothing runs; state, stop, the rerun log,
the websocket; two clients see the same run."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from backend.api import create_app
from backend.runtime.recording import read_summary, read_texts
from backend.runtime.rollout import PolicyRolloutSession, record
from backend.runtime.runs import RunManager, load_policies
from library_fixtures import cache_dir
from rollout_fixtures import Spy
from runs_fixtures import SMALL_CAMERAS, baby_choice, tiny_run_library
from sim import EnvConfig

LIFT = "pick up the cube and lift it"


@pytest.fixture(scope="module")
def stack(pytestconfig, tmp_path_factory):
    data = tmp_path_factory.mktemp("runs-data")
    lib = tiny_run_library(cache_dir(pytestconfig, tmp_path_factory), data)
    session = PolicyRolloutSession(env_config=EnvConfig(camera_sizes=SMALL_CAMERAS), speed=None,
                                   recordings_dir=data / "recordings").start()
    manager = RunManager(session, lambda: load_policies(data) + [baby_choice(data)], library=lib).load()
    app = create_app(library=lib, runs=manager, recordings_dir=data / "recordings")
    with TestClient(app, base_url="http://127.0.0.1") as client:
        yield client, manager, session
    session.stop()


def wait_ended(client, run_id, timeout=300.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        s = client.get(f"/api/runs/{run_id}").json()
        if s["status"] in ("succeeded", "failed", "stopped"):
            return s
        assert time.monotonic() < deadline, f"run {run_id} still {s['status']}"
        time.sleep(0.05)


def test_unknown_instruction_is_a_422_with_the_planners_message_and_nothing_runs(stack):
    client, manager, session = stack
    before = len(client.get("/api/runs").json()["runs"])
    r = client.post("/api/runs", json={"instruction": "make me a sandwich"})
    assert r.status_code == 422, r.text
    body = r.json()
    assert "don't know how to do 'make me a sandwich'" in body["message"]
    assert body["detail"][0]["loc"] == ["body", "instruction"]
    assert len(client.get("/api/runs").json()["runs"]) == before
    assert session.snapshot().status != "running"


def test_bad_requests_are_refused_with_a_reason(stack):
    client, _, _ = stack
    r = client.post("/api/runs", json={"instruction": LIFT, "task": "DrawerPlace"})  # the plan disagrees
    assert r.status_code == 422 and "plans a SingleArmGrasp task" in r.json()["message"]
    assert client.post("/api/runs", json={"instruction": LIFT, "n_context": 6}).status_code == 422
    r = client.post("/api/runs", json={"instruction": LIFT, "policy": "gpt-9"})
    assert r.status_code == 422 and "not loaded" in r.json()["message"]
    for path in ("/api/runs/run-999", "/api/runs/run-999/rrd"):
        r = client.get(path)
        assert r.status_code == 404 and "run-999" in r.json()["message"], path
    assert client.post("/api/runs/run-999/stop").status_code == 404


def test_policies_say_what_serves(stack):
    client, _, _ = stack
    st = client.get("/api/runs/policies").json()
    assert st["ready"] and st["default"] == "nn-replay"
    assert [p["name"] for p in st["policies"]] == ["nn-replay", "baby"]
    assert not st["policies"][0]["learned"] and "no learning" in st["policies"][0]["description"]


def test_a_run_plays_to_its_end_with_plan_references_events_and_its_rerun_log(stack):
    """nn-replay on the library's own scene (seed 0): it replays its way through all three subtasks."""
    client, manager, _ = stack
    r = client.post("/api/runs", json={"instruction": LIFT, "seed": 0})
    assert r.status_code == 201, r.text
    run = r.json()
    assert run["status"] in ("queued", "running") and run["plan"]["task"] == "SingleArmGrasp"
    assert len(run["plan"]["subtasks"]) == 3 and run["policy"] == "nn-replay" and run["oracle_subtask"]
    early = client.get(f"/api/runs/{run['id']}/rrd")
    if client.get(f"/api/runs/{run['id']}").json()["status"] in ("queued", "running"):
        assert early.status_code == 409 and "when the run ends" in early.json()["message"]
    s = wait_ended(client, run["id"])
    assert s["status"] == "succeeded", s["message"]
    assert s["message"].startswith("success: all 3 subtasks done")
    assert s["seed"] == 0 and s["plan_matches_scene"] and s["subtask_index"] == s["subtasks_done"] == 3
    assert s["step"] > 50
    assert s["plan"]["subtasks"] == s["subtasks"]  # re-planned with what the scene fixes (the cube's colour)
    assert s["reference_kind"] == "replayed" and s["confidence"] is None and s["rrd_ready"]
    [ref] = s["references"]
    assert ref["rank"] == 1 and ref["distance"] is not None and ref["score"] is None
    assert ref["episode_id"].startswith("SingleArmGrasp-expert-") and ref["subtask_instruction"]
    assert ref["image_urls"]["overhead"] == f"/api/library/items/{ref['demo_id']}/images/overhead"
    assert client.get(ref["image_urls"]["overhead"]).status_code == 200  # the strip's thumbnail
    assert [e["reason"] for e in s["events"]] == ["start", "subtask-changed", "subtask-changed"]
    assert [e["subtask_index"] for e in s["events"]] == [0, 1, 2]
    assert len({e["demo_ids"][0] for e in s["events"]}) == 3
    listed = client.get("/api/runs").json()["runs"]
    assert listed[0]["id"] == run["id"] and listed[0] == s
    rrd = client.get(f"/api/runs/{run['id']}/rrd")
    assert rrd.status_code == 200 and rrd.headers["content-type"] == "application/x-rerun"
    path = manager.recording(run["id"])
    assert rrd.content == path.read_bytes() and s["recording"] == path.name
    summary = read_summary(path)
    assert summary.entities["cameras/overhead"] == s["step"] + 1
    plan = "\n".join(read_texts(path, record.PLAN))
    assert LIFT in plan and s["subtasks"][0] in plan
    assert any(t == "success" for t in read_texts(path, "episode/outcome"))


def test_low_confidence_refreshes_show_in_the_events_and_references_are_retrieved(stack):
    """The untrained baby policy's confidence is far below 0.65: each later chunk refreshes its context."""
    client, _, _ = stack
    r = client.post("/api/runs", json={"instruction": LIFT, "seed": 1, "policy": "baby", "n_context": 2,
                                       "max_steps": 40})
    assert r.status_code == 201, r.text
    s = wait_ended(client, r.json()["id"])
    assert s["status"] == "failed" and "time limit" in s["message"] and s["step"] == 40 == s["max_steps"]
    assert s["reference_kind"] == "retrieved" and s["context"] == "phase-nn" and s["n_context"] == 2
    assert len(s["references"]) == 2 and all(x["score"] is not None for x in s["references"])
    reasons = [e["reason"] for e in s["events"]]
    assert reasons[0] == "start" and "low-confidence" in reasons, reasons
    assert s["confidence"] is not None and s["confidence"] < 0.65 and s["refreshes"] >= 1
    low = next(e for e in s["events"] if e["reason"] == "low-confidence")
    assert low["step"] > 0 and len(low["demo_ids"]) == 2


def test_stop_ends_the_run_and_its_log_is_then_complete(stack):
    client, manager, session = stack
    session.speed = 0.5  # 25 steps/s: slow enough to stop mid-run
    try:
        run = client.post("/api/runs", json={"instruction": LIFT, "seed": 0}).json()
        deadline = time.monotonic() + 60
        while client.get(f"/api/runs/{run['id']}").json()["step"] < 3:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        a, b = client.get(f"/api/runs/{run['id']}").json(), client.get(f"/api/runs/{run['id']}").json()
        assert a["status"] == b["status"] == "running" and a["plan"] == b["plan"]  # two clients, one run
        s = client.post(f"/api/runs/{run['id']}/stop").json()
        assert s["status"] == "stopped" and 0 < s["step"] < 150 and s["message"].startswith("stopped after")
        assert client.post(f"/api/runs/{run['id']}/stop").json() == s  # stopping again changes nothing
        assert client.get(f"/api/runs/{run['id']}/rrd").status_code == 200
        assert any("stopped" in t for t in read_texts(manager.recording(run["id"]), "episode/outcome"))
    finally:
        session.speed = None


def test_a_new_run_stops_the_one_in_progress(stack):
    client, _, session = stack
    session.speed = 0.5
    try:
        first = client.post("/api/runs", json={"instruction": LIFT, "seed": 0}).json()
        second = client.post("/api/runs", json={"instruction": LIFT, "seed": 1, "max_steps": 10}).json()
        assert wait_ended(client, first["id"])["status"] == "stopped"
        assert wait_ended(client, second["id"])["step"] == 10
    finally:
        session.speed = None


def test_the_websocket_streams_the_run_until_it_ends(stack):
    client, _, _ = stack
    run = client.post("/api/runs", json={"instruction": LIFT, "seed": 1, "max_steps": 30}).json()
    states = []
    with client.websocket_connect(f"ws://127.0.0.1/api/runs/{run['id']}/ws") as ws:
        while True:
            msg = ws.receive()
            if msg["type"] == "websocket.close":  # the server closes after the final state
                break
            assert "text" in msg, msg
            states.append(json.loads(msg["text"]))
    assert states and all(s["id"] == run["id"] for s in states)
    assert states[-1]["status"] in ("succeeded", "failed") and states[-1]["ended"] is not None
    assert states[-1] == client.get(f"/api/runs/{run['id']}").json()


def test_a_run_with_the_visual_planner_is_not_marked_oracle(stack, tmp_path):
    """With a completion detector in the runs' config, the subtask comes from the learned tracker: states and
    snapshots say oracle_subtask false (an untrained baby detector: the wiring, not its accuracy)."""
    from backend.runtime.rollout.config import RolloutConfig
    from models.planner.checkpoint import save_detector
    from models.planner.configuration_detector import DetectorConfig
    from models.planner.detector import CompletionDetector

    _, manager, session = stack
    det = save_detector(CompletionDetector.create(DetectorConfig.baby(), np.zeros(14, np.float32),
                                                  np.ones(14, np.float32)), tmp_path / "det.safetensors")
    visual = RunManager(session, manager._choices, library=manager._library,
                        config=RolloutConfig(tracker="visual", tracker_checkpoint=str(det)))
    run = visual.start(LIFT, seed=0, max_steps=120)
    assert run.oracle_subtask is False
    end = visual.wait(run.id, timeout=300)
    assert end.status in ("succeeded", "failed") and end.oracle_subtask is False
    snap = session.snapshot()
    assert snap.oracle_subtask is False
    # The current subtask shown is the tracker's (what the policy was told), the outcome the simulator's: nn-replay
    # of its own scene gets the reach done by step 120, the untrained detector never sees it.
    assert (snap.tracker_index, snap.subtask_index) == (0, 1)
    assert (end.subtask_index, end.subtasks_done) == (0, 1) and "1/3 subtasks done" in end.message


def test_a_policy_without_context_shows_the_retrievers_picks_for_audit_never_in_its_prompt(stack):
    """A choice with an audit source (what ``learned_choice`` gives a no-context policy when a retriever is served):
    the run's references are "audited" — retrieved at the start and at each subtask change — and switch with the
    phase, while the policy's prompt never holds a demo."""
    from dataclasses import replace

    from backend.runtime.rollout.context import PhaseNNContext

    _, manager, session = stack
    nn = next(c for c in manager._choices if c.name == "nn-replay")
    spy = Spy(nn.policy, uses_context=False)
    choice = replace(nn, name="audited", policy=spy, audit=PhaseNNContext(nn.pool))
    audited = RunManager(session, lambda: [choice], library=manager._library).load()
    end = audited.wait(audited.start(LIFT, seed=0).id, timeout=300)
    assert end.status == "succeeded", end.message
    assert end.reference_kind == "audited" and len(end.references) == 3 and end.context is None
    assert all(r.score is not None and r.distance is None for r in end.references)
    assert [e.reason for e in end.events] == ["start", "subtask-changed", "subtask-changed"]
    assert [e.subtask_index for e in end.events] == [0, 1, 2]
    assert end.references[0].demo_id == end.events[-1].demo_ids[0]
    assert {r.subtask_index for r in end.references} == {2}  # the phase-nn picks of the last subtask
    assert spy.demos and all(d == [] for d in spy.demos)  # never in the prompt
    logged = read_texts(audited.recording(end.id), record.RETRIEVAL_LOG)  # the run's .rrd keeps them, marked
    assert len(logged) == 3 and all(t.startswith("audit, not in the prompt") for t in logged), logged
    assert end.events[1].demo_ids[0] in logged[1]


def test_the_default_learned_policy_gives_way_on_a_task_it_never_saw(stack):
    """A learned default policy whose vocabulary lacks words of the plan (the baby knows only the SingleArmGrasp
    library's instructions) hands a drawer task to nearest-neighbour replay; its own task it runs itself; a run that
    names the policy gets it whatever the task."""
    _, manager, session = stack
    baby, replay = (next(c for c in manager._choices if c.name == n) for n in ("baby", "nn-replay"))
    drawer = "open the drawer, put the red cube inside and close it"
    d, lift = manager.plan(drawer), manager.plan(LIFT)
    assert "drawer" in baby.unknown_words(d.subtasks, d.slots.values())
    assert baby.unknown_words(lift.subtasks) == ["red"] and baby.unknown_words(lift.subtasks, lift.slots.values()) == []
    assert replay.unknown_words(d.subtasks) == []
    learned_first = RunManager(session, [baby, replay], library=manager._library)
    for text, policy, expect in ((drawer, None, "nn-replay"), (LIFT, None, "baby"), (drawer, "baby", "baby")):
        run = learned_first.start(text, seed=0, max_steps=5, policy=policy)
        assert run.policy == expect, (text, policy, run.policy)
        assert learned_first.wait(run.id, timeout=300).status in ("succeeded", "failed")


def test_a_no_context_checkpoint_is_served_without_retrieved_demos(stack, tmp_path):
    """A checkpoint trained as no-context (its provenance says so) is served with no context source, so the runs
    never put demos into a prompt it was not trained on; one trained with context keeps a context source."""
    from dataclasses import replace

    from backend.runtime.rollout.pool import library_pool
    from backend.runtime.runs.policies import learned_choice
    from models.normalization import NormStats
    from models.policy.configuration_policy import PolicyConfig
    from models.policy.train import TrainConfig, train

    _, manager, _ = stack
    data = manager._library.data_dir
    cfg = PolicyConfig.baby()
    pool = library_pool(data, cfg)
    stats = NormStats.from_json(pool.meta["norm_stats"])
    for variant in ("no-context", "full"):
        tc = replace(TrainConfig.baby(variant), steps=2, ckpt_every=2, eval_every=2)
        train(tc, cfg, pool, pool if variant == "full" else None, None, stats, tmp_path / variant, progress=False)
    nc, full = (learned_choice(data, tmp_path / v / "checkpoint") for v in ("no-context", "full"))
    assert nc.context is None and "trained without context" in nc.description
    assert full.context is not None and full.context.name == "phase-nn"  # trained without a retriever, none given
    # A retriever that is merely served (the shipped one, for the Retrieval panel) gives the no-context policy no
    # demos — it did, once a retriever was shipped, and the shipped policy then failed its easiest scene; it does
    # become the context of a policy that takes one, and a retriever the operator names is used as asked.
    import numpy as np

    from backend.library import LibraryConfig
    from models.retriever.checkpoint import save_checkpoint
    from models.retriever.configuration_retriever import RetrieverConfig
    from models.retriever.embedder import Embedder

    emb = Embedder.create(RetrieverConfig.baby(dim=LibraryConfig().vector_dim), np.zeros(14), np.ones(14))
    served = save_checkpoint(emb, tmp_path / "retriever", {"command": "tests/test_api_runs.py"})
    nc = learned_choice(data, tmp_path / "no-context" / "checkpoint", fallback_retriever=served)
    assert nc.context is None and "trained without context" in nc.description
    assert nc.audit is not None and "for audit" in nc.description  # shown to the operator only
    full = learned_choice(data, tmp_path / "full" / "checkpoint", fallback_retriever=served)
    assert full.context is not None and full.context.name != "phase-nn" and str(served) in full.description
    asked = learned_choice(data, tmp_path / "no-context" / "checkpoint", retriever_dir=served)
    assert asked.context is not None and str(served) in asked.description

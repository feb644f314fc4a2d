"""The closed loop on the real simulator: a baby text-action policy runs end to end, sees only images, proprio and
instructions, and its rollout is recorded; the confidence trigger and subtask changes re-retrieve the context; the
oracle tracker advances; nearest-neighbour replay solves the episode it copies; the rollout runs and stops as a
session on the worker."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from backend.runtime.recording import list_recordings, read_summary, read_texts
from backend.runtime.rollout import (
    POLICY_OBSERVATION_KEYS, ContextQuery, OracleTracker, PhaseNNContext, PolicyRolloutSession, Rollout,
    RolloutConfig, expand_chunk, run_rollout,
)
from backend.runtime.rollout import record
from library_fixtures import builder, cache_dir as _cache_dir, fitted_stats
from models.policy.data import WindowCache
from models.policy.nn_replay import NNReplayConfig, NNReplayPolicy
from policy_fixtures import episodes
from rollout_fixtures import Spy, SpyContext, Untouchable, baby_policy_and_pool, first_subtask_tracker
from sim import EnvConfig, make_env
from sim.constants import CAMERA_KEYS, JOINT_DIMS

torch.set_num_threads(1)
TASK = "SingleArmGrasp"
EVAL_SEED = 400_000  # the evaluation partition's first seed


@pytest.fixture(scope="module")
def eps(pytestconfig, tmp_path_factory):
    return episodes(_cache_dir(pytestconfig, tmp_path_factory))  # real expert episodes, seeds 0 and 1


@pytest.fixture(scope="module")
def baby(eps):
    """An untrained baby policy and its pool: the library windows of both episodes at its image sizes."""
    return baby_policy_and_pool(eps)


@pytest.fixture(scope="module")
def nn(eps):
    cfg = NNReplayConfig()
    stats, _ = fitted_stats(eps)
    b = builder(eps)
    pool = WindowCache.from_demos([d for e in eps for d in b.from_episode(e)], cfg.window_config())
    return NNReplayPolicy(pool, stats, cfg)


@pytest.fixture(scope="module")
def env():
    e = make_env(TASK, EnvConfig())
    yield e
    e.close()


# ------------------------------------------------------------------------------------------------ execution
def test_expand_chunk_interpolates_between_labels_and_holds_the_last():
    chunk = np.array([[0.0, 1.0], [1.0, 1.0], [3.0, 0.0]])
    out = expand_chunk(chunk, 2, "interpolate")
    np.testing.assert_allclose(out[:, 0], [0.0, 0.5, 1.0, 2.0, 3.0, 3.0])
    np.testing.assert_allclose(out[:, 1], [1.0, 1.0, 1.0, 0.5, 0.0, 0.0])
    np.testing.assert_allclose(expand_chunk(chunk, 2, "hold")[:, 0], [0, 0, 1, 1, 3, 3])
    with pytest.raises(ValueError, match="mode"):
        expand_chunk(chunk, 2, "spline")
    with pytest.raises(ValueError, match="rate"):
        expand_chunk(chunk, 0)


def test_interpolated_labels_reproduce_the_recorded_50hz_actions_closer_than_holding(eps):
    """A label is the 50 Hz action at every r-th frame: interpolating between labels rebuilds the expert's stream."""
    ep = eps[0]
    codec = builder(eps).codec
    k, r = codec.config.chunk_len, codec.config.chunk_rate
    err = {"interpolate": [], "hold": []}
    for s in range(0, ep.length - k * r, k * r):
        chunk, true = codec.chunk(ep.actions, s), ep.actions[s: s + (k - 1) * r + 1]
        for mode in err:
            err[mode].append(np.abs(expand_chunk(chunk, r, mode)[: len(true)] - true).mean())
    interp, hold = np.mean(err["interpolate"]), np.mean(err["hold"])
    assert interp < 0.5 * hold, (interp, hold)  # measured: 0.0021 vs 0.0101 [rad / opening] on seed 0
    assert interp < 5e-3, interp


# ------------------------------------------------------------------------------------------------ closed loop
def test_baby_rollout_runs_end_to_end_records_and_sees_only_what_a_robot_has(baby, env, tmp_path, monkeypatch):
    policy, pool = baby
    spy, ctx = Spy(policy), SpyContext(PhaseNNContext(pool))
    real_observe, real_step, sent = env.observe, env.step, []
    monkeypatch.setattr(env, "observe", lambda: dataclasses.replace(real_observe(), objects=Untouchable()))
    monkeypatch.setattr(env, "step", lambda a: (sent.append(np.array(a)), real_step(a))[1])
    k_steps = policy.cfg.text.chunk_len * policy.cfg.text.chunk_rate  # 10 control steps a chunk
    res = run_rollout(env, EVAL_SEED, Rollout(spy, ctx, OracleTracker(), RolloutConfig(max_steps=4 * k_steps)),
                      recordings_dir=tmp_path)
    assert res.steps == 4 * k_steps and res.chunks == 4 and not res.success and res.failure_kind == "time limit"
    assert res.oracle_subtask and res.retrievals >= 1
    assert len(spy.observations) == res.chunks + res.refreshes
    for obs, demos in zip(spy.observations, spy.demos):
        assert set(obs) == POLICY_OBSERVATION_KEYS
        assert set(obs["images"]) == set(CAMERA_KEYS) and obs["proprio"].shape == (14,)
        assert obs["instruction"] == env.instruction
        assert obs["subtask_instruction"] in [t.instruction for t in env.episode.subtasks]
        assert len(demos) == 3
    # the policy reads the action last sent (none before the first chunk): the last step of the previous chunk
    planned = list({id(o): o for o in spy.observations}.values())  # a refresh hands the same observation again
    assert len(planned) == res.chunks and planned[0]["last_action"] is None
    for c, obs in enumerate(planned[1:], start=1):
        np.testing.assert_allclose(obs["last_action"], sent[c * k_steps - 1])
    assert {f.name for f in dataclasses.fields(ContextQuery)} == {
        "images", "proprio", "instruction", "subtask_instruction", "subtask_index", "steps_in_subtask", "step"}
    pool_ids = set(pool.demo_id)
    assert all(set(r["ids"]) <= pool_ids for r in res.retrieval_log)  # demos come from the library, not this episode
    # the recording: cameras at every step, one entry per chunk, the retrieved demo ids and the oracle flag
    assert Path(res.recording).parent == tmp_path
    s = read_summary(res.recording)
    assert s.entities["cameras/overhead"] == res.steps + 1
    for e in (record.CHUNK_LOG, record.CHUNK_ACTIONS, record.CONFIDENCE):
        assert s.entities[e] == res.chunks, e
    texts = read_texts(res.recording, record.RETRIEVAL_LOG)
    assert len(texts) == res.retrievals and res.retrieval_log[0]["ids"][0] in texts[0]
    assert any("oracle_subtask:** True" in t for t in read_texts(res.recording, record.POLICY_INFO))
    assert any("time limit" in t for t in read_texts(res.recording, "episode/outcome"))


def test_low_confidence_refreshes_a_stale_context_and_regenerates_the_chunk(baby, env):
    policy, pool = baby
    ctx = SpyContext(PhaseNNContext(pool))
    # infer calls: chunk 0 (0.3: but its context is fresh → kept), chunk 1 (0.9), chunk 2 (0.3, context from step 0
    # → refreshed, regenerated: 0.9), chunk 3 (0.9)
    spy = Spy(policy, confidences=[0.3, 0.9, 0.3, 0.9, 0.9])
    ro = Rollout(spy, ctx, first_subtask_tracker(), RolloutConfig(max_steps=40))
    res = run_rollout(env, EVAL_SEED, ro)
    assert [r["reason"] for r in res.retrieval_log] == ["start", "low-confidence"]
    assert [c["refreshed"] for c in res.chunk_log] == [False, False, True, False]
    assert res.retrieval_log[1]["step"] == res.chunk_log[2]["step"] == 20
    assert ctx.queries[1].step == 20 and ctx.queries[1].steps_in_subtask == 20
    assert res.retrieval_log[1]["ids"] != res.retrieval_log[0]["ids"]
    seen = [[w.proprio.tolist() for w in d] for d in spy.demos]
    assert seen[3] != seen[2] and seen[2] == seen[0]  # the regenerated chunk saw the refreshed demos
    assert res.refreshes == 1 and len(spy.observations) == 5
    spy = Spy(policy, confidences=[0.3] * 10)  # threshold 0: never refreshed
    res = run_rollout(env, EVAL_SEED, Rollout(spy, ctx, first_subtask_tracker(),
                                              RolloutConfig(max_steps=40, confidence_threshold=0)))
    assert [r["reason"] for r in res.retrieval_log] == ["start"] and res.refreshes == 0


def test_retrieve_every_chunk_gives_each_chunk_demos_for_its_own_observation(baby, env):
    """``retrieve="chunk"`` (and a policy that declares ``retrieves_every_chunk``, as one writing residuals to its
    nearest demo does): a retrieval per chunk, each for that chunk's observation; the default keeps the subtask's."""
    policy, pool = baby
    for cfg, spy in ((RolloutConfig(max_steps=40, retrieve="chunk", confidence_threshold=0), Spy(policy)),
                     (RolloutConfig(max_steps=40, confidence_threshold=0), Spy(policy))):
        if cfg.retrieve == "subtask":
            spy.retrieves_every_chunk = True  # what TextActionPolicy says with action_reference="demo"
        ctx = SpyContext(PhaseNNContext(pool))
        res = run_rollout(env, EVAL_SEED, Rollout(spy, ctx, first_subtask_tracker(), cfg))
        assert [r["reason"] for r in res.retrieval_log] == ["start"] + ["next-chunk"] * (len(res.chunk_log) - 1)
        assert [q.step for q in ctx.queries] == [c["step"] for c in res.chunk_log] and len(res.chunk_log) == 4
        seen = [[w.proprio.tolist() for w in d] for d in spy.demos]
        assert seen[1] != seen[0]  # later in the subtask, other (phase-nearer) demos
    res = run_rollout(env, EVAL_SEED, Rollout(Spy(policy), PhaseNNContext(pool), first_subtask_tracker(),
                                              RolloutConfig(max_steps=40, confidence_threshold=0)))
    assert [r["reason"] for r in res.retrieval_log] == ["start"]
    with pytest.raises(ValueError, match="retrieve"):
        RolloutConfig(retrieve="always")


def test_execute_steps_replans_before_the_chunk_ends_and_sends_the_chunks_first_steps(baby, env):
    """``execute_steps`` (``policy eval --execute-steps``): a new chunk every N control steps, from a fresh
    observation, and the robot gets the first N of each chunk's 50 Hz steps; the policy sees as last action the one
    really sent, not the chunk's last label."""
    policy, pool = baby
    whole = run_rollout(env, EVAL_SEED, Rollout(policy, PhaseNNContext(pool), first_subtask_tracker(),
                                                RolloutConfig(max_steps=30, confidence_threshold=0)))
    per_chunk = policy.cfg.text.chunk_len * policy.cfg.text.chunk_rate
    assert [c["step"] for c in whole.chunk_log] == list(range(0, 30, per_chunk))
    spy = Spy(policy)
    cfg = RolloutConfig(max_steps=30, execute_steps=4, confidence_threshold=0)
    ro = Rollout(spy, PhaseNNContext(pool), first_subtask_tracker(), cfg)
    sent = []
    act = ro.act
    ro.act = lambda *a, **k: sent.append(np.array(act(*a, **k))) or sent[-1]
    res = run_rollout(env, EVAL_SEED, ro)
    assert [c["step"] for c in res.chunk_log] == list(range(0, 30, 4)) and len(spy.observations) == 8
    for i, obs in enumerate(spy.observations):
        expanded = expand_chunk(np.asarray(policy.infer(obs, spy.demos[i])["actions"]), policy.cfg.text.chunk_rate)
        np.testing.assert_allclose(np.stack(sent[4 * i: 4 * i + 4]), expanded[: len(sent[4 * i: 4 * i + 4])])
        if i:
            np.testing.assert_array_equal(obs["last_action"], sent[4 * i - 1])
    with pytest.raises(ValueError, match="execute_steps"):
        RolloutConfig(execute_steps=0)


def test_oracle_tracker_follows_the_simulators_subtasks():
    t = OracleTracker()
    t.reset("pick up the cube", ["reach", "grasp", "lift"])
    states = [t.update({}, {"subtask_index": i}) for i in (0, 0, 0, 1, 1, 2)]
    assert [s.index for s in states] == [0, 0, 0, 1, 1, 2]
    assert [s.changed for s in states] == [True, False, False, True, False, True]
    assert [s.steps_in_subtask for s in states] == [0, 1, 2, 0, 1, 0]
    assert states[3].instruction == "grasp" and t.oracle
    assert t.update({}, {"subtask_index": 3}).instruction == ""


def test_nn_replay_copies_its_nearest_window_and_solves_the_episode_it_copies(nn, env, tmp_path):
    """Replay of the library's own seed: the nearest window at each chunk is that episode's, the oracle advances
    through every subtask, and a context-using wrapper re-retrieves at each subtask change."""
    pool = nn.pool
    i = 5
    obs = {"images": {c: pool.images[c][i] for c in pool.images}, "proprio": pool.proprio[i],
           "instruction": pool.global_instruction[i], "subtask_instruction": pool.subtask_instruction[i]}
    out = nn.infer(obs)
    assert out["demo_id"] == pool.demo_id[i] and out["distance"] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_array_equal(out["actions"], pool.actions[i])
    spy = Spy(nn, uses_context=True)  # lets the rollout retrieve for it, to watch the subtask trigger
    ctx = PhaseNNContext(pool)
    res = run_rollout(env, 0, Rollout(spy, ctx, OracleTracker(), RolloutConfig(confidence_threshold=0)),
                      recordings_dir=tmp_path)
    assert res.success and res.failure_kind is None and res.subtasks_done == res.n_subtasks == 3, res
    subtasks = [c["subtask_index"] for c in res.chunk_log]
    assert subtasks == sorted(subtasks) and set(subtasks) == {0, 1, 2}
    assert [r["reason"] for r in res.retrieval_log] == ["start", "subtask-changed", "subtask-changed"]
    assert [r["subtask_index"] for r in res.retrieval_log] == [0, 1, 2]
    plain = run_rollout(env, 0, Rollout(nn, ctx, None, RolloutConfig()))  # nn-replay itself: never retrieves
    assert plain.success and plain.retrievals == 0


def test_nn_replay_carries_the_neighbours_motion_over_in_the_relative_and_gripper_frames(nn):
    """The same nearest window, asked from joints 0.05 rad away: "absolute" replays its targets, "relative" its
    joint motion from the query's joints, "ee" its gripper motion from the query's gripper (by IK)."""
    from dataclasses import replace

    from models.policy.action_frame import to_model

    pool, i = nn.pool, 5
    q = np.asarray(pool.proprio[i], np.float64) + np.where(np.isin(np.arange(14), JOINT_DIMS), 0.05, 0.0)
    obs = {"images": {c: pool.images[c][i] for c in pool.images}, "proprio": q,
           "instruction": pool.global_instruction[i], "subtask_instruction": pool.subtask_instruction[i]}
    demo, origin = np.asarray(pool.actions[i], np.float64), np.asarray(pool.proprio[i], np.float64)
    outs = {}
    for frame in ("absolute", "relative", "ee"):
        p = NNReplayPolicy(pool, nn.stats, replace(nn.cfg, frame=frame))
        outs[frame] = p.infer(obs)
        assert outs[frame]["demo_id"] == pool.demo_id[i]
    np.testing.assert_array_equal(outs["absolute"]["actions"], pool.actions[i])
    np.testing.assert_allclose(outs["relative"]["actions"] - q * np.isin(np.arange(14), JOINT_DIMS),
                               to_model(demo, origin, "relative"), atol=1e-5)
    np.testing.assert_allclose(to_model(outs["ee"]["actions"], q, "ee"), to_model(demo, origin, "ee"), atol=4e-3)
    assert np.abs(outs["ee"]["actions"] - outs["absolute"]["actions"]).max() > 0.02
    with pytest.raises(ValueError, match="frame must be one of"):
        replace(nn.cfg, frame="sideways")


def test_lazy_frames_render_only_what_is_read_and_change_nothing_the_policy_sees(nn, env):
    """An env that does not render every step (what the evaluation runs): the cameras are rendered at planning
    steps and on the frame grid only, and the rollout is step-for-step the one of the rendering env."""
    full = run_rollout(env, 0, Rollout(nn, None, OracleTracker(), RolloutConfig()))
    lazy_env = make_env(TASK, EnvConfig(render=False))
    renders = []
    real_render = lazy_env.render
    lazy_env.render = lambda: renders.append(lazy_env.step_count) or real_render()
    try:
        lazy = run_rollout(lazy_env, 0, Rollout(nn, None, OracleTracker(), RolloutConfig(frame_every=5)))
    finally:
        lazy_env.close()
    assert lazy.success == full.success and lazy.steps == full.steps
    assert [(c["step"], c["demo_ids"]) for c in lazy.chunk_log] == [(c["step"], c["demo_ids"]) for c in full.chunk_log]
    plan_steps = {c["step"] for c in lazy.chunk_log}
    assert plan_steps <= set(renders)  # every chunk was planned from a fresh frame
    assert all(s % 5 == 0 or s in plan_steps for s in renders)
    assert len(renders) <= lazy.steps // 5 + len(plan_steps) + 1


def test_nn_replay_rejects_a_pool_cut_at_other_image_sizes(nn, baby):
    _, baby_pool = baby
    with pytest.raises(ValueError, match="window_config"):
        NNReplayPolicy(baby_pool, nn.stats, NNReplayConfig())


# ------------------------------------------------------------------------------------------------ session
def wait_for(pred, timeout=60.0, what="condition"):
    deadline = time.monotonic() + timeout
    while not pred():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.01)


def test_policy_rollout_session_runs_records_and_stops_on_the_worker(nn, tmp_path):
    s = PolicyRolloutSession(nn, env_config=EnvConfig(), speed=None, recordings_dir=tmp_path).start()
    try:
        done = s.run(TASK, seed=0).result(timeout=180)
        assert done.session == "policy" and done.status == "done" and done.success
        assert done.oracle_subtask and done.chunk_index >= 2 and done.confidence is None
        [rec] = list_recordings(tmp_path)
        assert "_policy_SingleArmGrasp_seed0" in rec.name
        assert read_summary(rec.path).entities[record.CHUNK_LOG] == done.chunk_index + 1
        assert any(t == "success" for t in read_texts(rec.path, "episode/outcome"))
        s.speed = 0.5  # 25 steps/s: slow enough to stop mid-run
        run = s.run(TASK, seed=1)
        wait_for(lambda: s.snapshot().status == "running" and s.snapshot().step > 2, what="the run to start")
        s.stop_run()
        stopped = run.result(timeout=30)
        assert stopped.status == "stopped" and 0 < stopped.step < 100
    finally:
        s.stop()
    assert not s.running

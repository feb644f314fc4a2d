"""The RD-Encoder as the policy's context: training-time providers (other episodes, same subtask, ranked by the
retriever from observable inputs only) and ``RetrieverContext`` in the closed loop (recorded ids and scores, the
confidence trigger re-retrieves), with a tiny retriever trained here by one mining cycle."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from backend.runtime.recording import read_texts
from backend.runtime.rollout import OracleTracker, RetrieverContext, Rollout, RolloutConfig, run_rollout
from backend.runtime.rollout import record
from library_fixtures import cache_dir as _cache_dir, fitted_stats, write_builder_files
from models.policy.configuration_policy import PolicyConfig
from models.policy.contexts import make_provider
from models.policy.data import WindowCache, with_last_actions
from models.policy.policy import TextActionPolicy
from models.policy.retriever_contexts import embed_windows, load_retriever, register_retriever, resolve_checkpoint
from models.retriever.checkpoint import save_checkpoint
from models.retriever.configuration_retriever import MiningConfig, RetrieverConfig
from models.retriever.data import DemoSet
from models.retriever.embedder import Embedder
from models.retriever.train import train_retriever
from policy_fixtures import episodes
from retriever_fixtures import synthetic_episode, toy_builder, toy_demos
from rollout_fixtures import Spy, SpyContext, baby_policy_and_pool, first_subtask_tracker
from sim import EnvConfig, make_env

torch.set_num_threads(1)
TASK, EVAL_SEED = "SingleArmGrasp", 400_000
MINING = MiningConfig(top_k=32, n_negatives=7, batch_size=32, epochs_per_cycle=3, max_cycles=1, lr=3e-3, threads=1,
                      epsilon=0.0)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A baby RD-Encoder trained by one mining cycle on toy episodes; run dir with cycle_0 and cycle_1."""
    train = toy_demos(range(0, 8), "retriever_train")
    emb = Embedder.create(RetrieverConfig.baby(), np.zeros(14), np.ones(14))
    run = tmp_path_factory.mktemp("retriever") / "full"
    state = train_retriever(run, emb, DemoSet(train), emb.table(train), MINING, provenance={"mining": MINING.to_dict()},
                            log=lambda s: None)
    assert state["completed"] == 1 and state["cycles"][0]["loss_last_epoch"] < state["cycles"][0]["loss_first_epoch"]
    return run


@pytest.fixture(scope="module")
def toy_windows():
    cfg, b = PolicyConfig.baby(), toy_builder()
    meta = {"norm_stats": b.codec.stats.to_json()}
    def demos(seeds, part):  # as `policy train --episodes` cuts them: each window knows the action sent before it
        eps = [synthetic_episode(s, part) for s in seeds]
        return [d for ep in eps for d in with_last_actions(ep, b.from_episode(ep))]

    return (WindowCache.from_demos(demos(range(100, 106), "library"), cfg, meta),
            WindowCache.from_demos(demos(range(200, 203), "validation"), cfg, meta))


def _nan_actions(cache: WindowCache) -> WindowCache:
    return dataclasses.replace(cache, actions=np.full_like(np.asarray(cache.actions), np.nan))


def test_providers_return_other_episode_same_subtask_windows_ranked_from_observations_only(run_dir, toy_windows):
    pool, queries = toy_windows
    info = register_retriever("retriever", run_dir)
    assert info["checkpoint"] == str(run_dir / "cycle_1") and info["mining_variant"] == "full"
    assert resolve_checkpoint(run_dir / "cycle_0") == run_dir / "cycle_0"
    for q in (queries, pool):  # validation queries, and the pool itself (other episodes must then be enforced)
        prov = make_provider("retriever", pool, q)
        blind = make_provider("retriever", _nan_actions(pool), _nan_actions(q))  # actions never read
        gains = []
        for qi in range(len(q)):
            idx = prov(qi, 3)
            assert idx == blind(qi, 3) and len(idx) == 3
            for i in idx:
                assert pool.episode_id[i] != q.episode_id[qi]
                assert (pool.task[i], pool.subtask_name[i]) == (q.task[qi], q.subtask_name[qi])
            s = prov.scores(qi, np.asarray(idx))
            assert (np.diff(s) >= -1e-6).all()  # farthest first: the best sits last, right before the query
            cand = prov.candidates(qi)
            assert s[-1] == pytest.approx(prov.scores(qi, cand).max(), abs=1e-6)
            gains.append(np.abs(pool.phase[cand] - q.phase[qi]).mean() - abs(pool.phase[idx[-1]] - q.phase[qi]))
        assert np.mean(gains) > 0.1, np.mean(gains)  # the retriever's best is far closer in phase than a random pick
        rng_pick = prov(0, 2, rng=np.random.default_rng(0))
        assert len(rng_pick) == 2 and set(rng_pick) <= set(prov.candidates(0))
    assert make_provider("retriever", pool, queries)(0, 0) == []


def test_ablation_contexts_need_the_retriever_trained_with_that_flag(run_dir, toy_windows, tmp_path):
    with pytest.raises(ValueError, match="no_dtw"):
        register_retriever("retriever-no-dtw", run_dir)
    emb, _ = load_retriever(run_dir)
    ablated = MiningConfig(no_dtw=True)
    save_checkpoint(emb, tmp_path / "no_dtw", {"mining": ablated.to_dict()})
    info = register_retriever("retriever-no-dtw", tmp_path / "no_dtw")
    assert info["mining_variant"] == "no_dtw"
    pool, queries = toy_windows
    assert len(make_provider("retriever-no-dtw", pool, queries)(1, 3)) == 3
    with pytest.raises(Exception, match="neither a retriever checkpoint"):
        load_retriever(tmp_path)


# ------------------------------------------------------------------------------------------------ closed loop
@pytest.fixture(scope="module")
def eps(pytestconfig, tmp_path_factory):
    return episodes(_cache_dir(pytestconfig, tmp_path_factory))


@pytest.fixture(scope="module")
def baby(eps):
    return baby_policy_and_pool(eps)


@pytest.fixture(scope="module")
def env():
    e = make_env(TASK, EnvConfig())
    yield e
    e.close()


def test_rollout_with_the_retriever_records_its_ids_and_scores(run_dir, baby, env, tmp_path):
    policy, pool = baby
    ctx = SpyContext(RetrieverContext.from_checkpoint(pool, run_dir, cache_dir=tmp_path / "cache"))
    k_steps = policy.cfg.text.chunk_len * policy.cfg.text.chunk_rate
    res = run_rollout(env, EVAL_SEED, Rollout(policy, ctx, OracleTracker(), RolloutConfig(max_steps=3 * k_steps)),
                      recordings_dir=tmp_path)
    assert res.chunks == 3 and res.retrievals >= 1
    emb = ctx.source.embedder
    for r, query in zip(res.retrieval_log, ctx.queries):
        assert len(r["ids"]) == 3 and set(r["ids"]) <= set(pool.demo_id)
        rows = [pool.demo_id.index(i) for i in r["ids"]]
        # the query's subtask, from the instructions (a cube colour the library lacks is matched by the other words)
        assert set(rows) <= set(ctx.source.index.candidates(query.instruction, query.subtask_instruction).tolist())
        assert len({pool.subtask_name[i] for i in rows}) == 1
        q = emb.embed_query(query.instruction, query.subtask_instruction, query.images, query.proprio)
        np.testing.assert_allclose(r["scores"], ctx.source.vectors[rows] @ q, atol=1e-5)
        assert r["scores"] == sorted(r["scores"])  # farthest first
    texts = read_texts(res.recording, record.RETRIEVAL_LOG)
    assert len(texts) == res.retrievals
    assert all(i in texts[0] for i in res.retrieval_log[0]["ids"]) and f"({res.retrieval_log[0]['scores'][0]:.3f})" \
        in texts[0]
    # the pool's vectors were cached, and a second source reads them back instead of embedding again
    (cached,) = (tmp_path / "cache").glob("retriever-vectors-*.npy")
    again = RetrieverContext.from_checkpoint(pool, run_dir, cache_dir=tmp_path / "cache")
    np.testing.assert_array_equal(again.vectors, np.load(cached))
    np.testing.assert_allclose(again.vectors, embed_windows(emb, pool), atol=1e-6)


def test_low_confidence_re_retrieves_with_the_retriever(run_dir, baby, env):
    policy, pool = baby
    ctx = SpyContext(RetrieverContext.from_checkpoint(pool, run_dir))
    spy = Spy(policy, confidences=[0.3, 0.9, 0.3, 0.9, 0.9])
    res = run_rollout(env, EVAL_SEED, Rollout(spy, ctx, first_subtask_tracker(), RolloutConfig(max_steps=40)))
    assert [r["reason"] for r in res.retrieval_log] == ["start", "low-confidence"]
    assert [c["refreshed"] for c in res.chunk_log] == [False, False, True, False]
    assert ctx.queries[1].step == 20 and res.refreshes == 1
    assert res.retrieval_log[1]["scores"] != res.retrieval_log[0]["scores"]  # ranked for the new observation


# ------------------------------------------------------------------------------------------------ CLI
def test_policy_eval_uses_the_retriever_given_on_the_cli(run_dir, eps, tmp_path, capsys):
    from app.cli import main
    from backend.library import Library, LibraryConfig
    from backend.runtime.rollout.pool import library_pool

    data = tmp_path / "data"
    write_builder_files(data, eps)
    lib = Library(LibraryConfig(data_dir=data))
    for e in eps:
        lib.add_episode(e)
    pool = library_pool(data, PolicyConfig.baby())
    stats, _ = fitted_stats(eps)
    ck = tmp_path / "ck"
    TextActionPolicy.create(PolicyConfig.baby(), stats, pool.instructions()).save(ck)
    out = tmp_path / "e.json"
    base = ["policy", "eval", "--checkpoint", str(ck), "--task", TASK, "--episodes", "1", "--workers", "1",
            "--max-steps", "20", "--no-record", "--data-dir", str(data), "--out", str(out)]
    assert main([*base, "--variant", "no-dtw"]) == 2
    assert "--retriever" in capsys.readouterr().err
    assert main([*base, "--variant", "no-dtw", "--retriever", str(run_dir)]) == 2  # trained without the ablation
    assert "no_dtw" in capsys.readouterr().err and not out.exists()
    assert main([*base, "--variant", "full", "--retriever", str(run_dir)]) == 0
    full = json.loads(out.read_text())["variants"]["full"]
    assert full["retriever"] == str(run_dir) and full["rerank_top_k"] == 0  # as trained: no re-ranking
    ep = full["episodes"][TASK][0]
    assert ep["retrievals"] >= 1 and ep["chunks"] == 2


def _train_cli_args(toy_windows, tmp_path, steps: int) -> list[str]:
    """`policy train` arguments over the toy windows saved as caches (queries = the validation windows)."""
    pool, queries = toy_windows
    pool.save(tmp_path / "pool")
    queries.save(tmp_path / "train")
    return ["--config", "baby", "--train-cache", str(tmp_path / "train"), "--pool-cache", str(tmp_path / "pool"),
            "--steps", str(steps), "--json"]


def test_policy_train_cli_takes_its_contexts_from_the_retriever(run_dir, toy_windows, tmp_path, capsys):
    from models.policy import checkpoint as ckpt
    from models.policy.train_cli import main
    from models.retriever.checkpoint import read_provenance

    base = _train_cli_args(toy_windows, tmp_path, steps=3)
    assert main([*base, "--variant", "no-semantic", "--out", str(tmp_path / "ns")]) == 2
    assert "needs --retriever" in capsys.readouterr().err
    assert main([*base, "--variant", "full", "--retriever", str(run_dir), "--out", str(tmp_path / "full")]) == 0
    prov = ckpt.read_provenance(tmp_path / "full" / "checkpoint")
    info = prov["data"]["retriever"]
    assert info["context"] == "retriever" and info["checkpoint"] == str(run_dir / "cycle_1")
    assert info["sha256"] == json.loads((run_dir / "cycle_1" / "config.json").read_text())["sha256"]
    assert prov["metrics"]["train_config"]["context"] == "retriever"
    assert read_provenance(run_dir / "cycle_1")["mining"]["no_dtw"] is False


def test_near_tied_scores_rank_in_candidate_order_whatever_the_float_noise():
    from backend.runtime.rollout.retriever_context import SCORE_TIE, rank_scores

    s = np.array([0.5, 0.9999988, 0.2, 0.9999988, 0.9999988, 0.7])
    rng = np.random.default_rng(0)
    for _ in range(20):  # noise of the size two processes' embeddings differ by
        noisy = s + rng.normal(0, 1e-7, s.shape)
        assert rank_scores(noisy, 4).tolist() == [1, 3, 4, 5]
    assert np.argsort(-(s + np.array([0, 0, 0, 2e-7, 0, 0])), kind="stable")[:3].tolist() == [3, 1, 4]  # raw: noise
    assert rank_scores(np.array([0.3, 0.3 + 3 * SCORE_TIE, 0.1]), 2).tolist() == [1, 0]  # real gaps still count
    assert rank_scores(np.array([0.3]), 3).tolist() == [0]


# ----------------------------------------------------------------------------- re-ranking by observation distance
SMALL = {"overhead": (16, 12), "wrist_left": (8, 6), "wrist_right": (8, 6)}  # below the baby windows' sizes


def _distance(pool, **kw):
    from models.normalization import NormStats
    from models.policy.observation_distance import ObservationDistance, ObservationDistanceConfig

    return ObservationDistance(pool, NormStats.from_json(pool.meta["norm_stats"]).proprio,
                               ObservationDistanceConfig(image_sizes=SMALL, **kw))


def test_observation_distance_is_zero_at_the_window_itself_and_grows_with_pixels_and_proprio(toy_windows):
    pool, queries = toy_windows
    dist = _distance(pool)
    every = np.arange(len(pool))
    for i in (0, 7, len(pool) - 1):
        w = pool.window(i)
        d = dist(w.images, w.proprio, every)
        assert d[i] == pytest.approx(0.0, abs=1e-9) and (d >= 0).all() and d.argmin() == i
        assert dist.between(pool, i, every) == pytest.approx(d)
    qw = queries.window(2)
    assert dist.between(queries, 2, every) == pytest.approx(dist(qw.images, qw.proprio, every), rel=1e-5)
    proprio_only = _distance(pool, w_overhead=0.0, w_wrist=0.0)(qw.images, qw.proprio, every)
    stats = dist.bounds
    want = np.mean((stats.normalize(np.asarray(pool.proprio, np.float64)) - stats.normalize(qw.proprio)) ** 2, 1)
    assert proprio_only == pytest.approx(want, rel=1e-5)
    moved = dict(qw.images, overhead=np.roll(qw.images["overhead"], 6, axis=1))  # the scene seen shifted
    assert (dist(moved, qw.proprio, every) != dist(qw.images, qw.proprio, every)).any()
    with pytest.raises(ValueError, match="wrist_right"):
        dist({"overhead": qw.images["overhead"], "wrist_left": qw.images["wrist_left"]}, qw.proprio, every)


def test_re_ranked_contexts_are_the_observation_nearest_of_the_cosine_top_k(run_dir, toy_windows):
    from models.policy.retriever_contexts import RetrieverNeighbours

    pool, queries = toy_windows
    emb, _ = load_retriever(run_dir)
    plain = RetrieverNeighbours(pool, queries, emb)
    k = 6
    near = RetrieverNeighbours(pool, queries, emb, plain.pool_vectors, plain.query_vectors, rerank_top_k=k)
    dist, moved = near.distance, 0
    for qi in range(len(queries)):
        c = plain.candidates(qi)
        top = c[np.argsort(-plain.scores(qi, c), kind="stable")][:k]
        idx = near(qi, 3)
        assert set(idx) <= set(top.tolist())
        d = dist.between(queries, qi, np.asarray(idx))
        assert (np.diff(d) <= 1e-12).all()  # farthest first: the nearest observation sits right before the query
        assert d[-1] == pytest.approx(dist.between(queries, qi, top).min())
        moved += idx != plain(qi, 3)
    assert moved > 0  # re-ranking changed some prompts
    assert RetrieverNeighbours(pool, queries, emb, plain.pool_vectors, plain.query_vectors, rerank_top_k=1)(0, 1) \
        == plain(0, 1)  # K = 1: the cosine's best
    best = RetrieverNeighbours(pool, queries, emb, plain.pool_vectors, plain.query_vectors, rerank_top_k=k, draw=1)
    rng = np.random.default_rng(0)
    assert all(best(qi, 2, rng=rng) == near(qi, 2) for qi in range(len(queries)))  # draw 1: always the best n
    drawn = [tuple(near(qi, 2, rng=rng)) for qi in range(len(queries)) for _ in range(3)]
    assert len(set(drawn)) > len(queries)  # draw 2 (default): some variety from the best 4
    with pytest.raises(ValueError, match="draw"):
        RetrieverNeighbours(pool, queries, emb, plain.pool_vectors, plain.query_vectors, draw=0)


def test_an_episode_share_draws_contexts_from_fewer_episodes_as_a_smaller_library_would(run_dir, toy_windows):
    """``episode_share`` (``--context-episodes``): with an rng, a query's candidates are the windows of a random
    share of the pool's episodes, so the best context is sometimes farther than the whole pool's best; without an
    rng (evaluation, diagnostics) nothing changes."""
    from models.policy.retriever_contexts import RetrieverNeighbours

    pool, queries = toy_windows
    emb, _ = load_retriever(run_dir)
    full = RetrieverNeighbours(pool, queries, emb, rerank_top_k=6, draw=1)
    few = RetrieverNeighbours(pool, queries, emb, full.pool_vectors, full.query_vectors, rerank_top_k=6, draw=1,
                              episode_share=0.2)
    assert all(few(qi, 2) == full(qi, 2) for qi in range(len(queries)))
    rng = np.random.default_rng(0)
    c = full.candidates(0)
    subsets = [few.episode_subset(c, rng) for _ in range(200)]
    sizes = {len(set(np.asarray(pool.episode_id)[s])) for s in subsets}
    assert min(sizes) == 1 and max(sizes) == len(set(np.asarray(pool.episode_id)[c]))  # 1 .. all episodes
    assert all(set(s.tolist()) <= set(c.tolist()) for s in subsets)
    d = full.distance
    best = d.between(queries, 0, np.asarray(full(0, 1)))[0]
    drawn = [d.between(queries, 0, np.asarray(few(0, 1, rng=rng)))[0] for _ in range(40)]
    assert min(drawn) == pytest.approx(best) and max(drawn) > best  # sometimes the best, sometimes farther
    with pytest.raises(ValueError, match="episode_share"):
        RetrieverNeighbours(pool, queries, emb, full.pool_vectors, full.query_vectors, episode_share=0.0)
    from models.policy.train import TrainConfig

    with pytest.raises(ValueError, match="context_episodes"):
        TrainConfig(context_episodes=1.5)


def test_closed_loop_re_ranks_like_training_and_reports_the_distances(run_dir, toy_windows):
    from backend.runtime.rollout.context import ContextQuery

    pool, queries = toy_windows
    plain = RetrieverContext.from_checkpoint(pool, run_dir)
    near = RetrieverContext.from_checkpoint(pool, run_dir, rerank_top_k=5)
    for qi in (0, 4, 9):
        w = queries.window(qi)
        q = ContextQuery(w.images, w.proprio, queries.global_instruction[qi], queries.subtask_instruction[qi], 0, 0, 0)
        got, base = near.retrieve(q, 3), plain.retrieve(q, 3)
        assert "distances" not in base.info and len(got.info["distances"]) == 3
        assert (np.diff(got.info["distances"]) <= 1e-12).all()
        c = near.index.candidates(q.instruction, q.subtask_instruction)
        top5 = {near.pool.demo_id[int(i)] for i in c[np.argsort(-(near.vectors[c] @ near.embedder.embed_query(
            q.instruction, q.subtask_instruction, q.images, q.proprio)), kind="stable")[:5]]}
        assert set(got.ids) <= top5


def test_policy_train_records_rerank_and_context_pool_and_eval_reads_them(run_dir, toy_windows, tmp_path, capsys):
    from backend.runtime.rollout.evaluate import trained_rerank
    from models.policy import checkpoint as ckpt
    from models.policy.train import TrainConfig, _fingerprint
    from models.policy.train_cli import main

    base = _train_cli_args(toy_windows, tmp_path, steps=2)
    assert main([*base, "--variant", "no-context", "--rerank-top-k", "8", "--out", str(tmp_path / "nc")]) == 2
    assert "re-ranks" in capsys.readouterr().err
    out = tmp_path / "near"
    assert main([*base, "--variant", "full", "--retriever", str(run_dir), "--rerank-top-k", "8",
                 "--context-pool", "policy_train", "--context-draw", "1", "--out", str(out)]) == 0
    prov = ckpt.read_provenance(out / "checkpoint")
    assert prov["metrics"]["train_config"]["rerank_top_k"] == 8 and prov["data"]["retriever"]["rerank_top_k"] == 8
    assert prov["data"]["context_pool"] == "policy_train" and prov["data"]["retriever"]["draw"] == 1
    assert trained_rerank(out / "checkpoint") == 8 and trained_rerank(tmp_path / "absent") == 0
    fp = _fingerprint(TrainConfig(), PolicyConfig.baby(), {})["train_config"]  # a run that predates the fields
    assert "rerank_top_k" not in fp and "context_pool" not in fp
    assert _fingerprint(TrainConfig(rerank_top_k=8), PolicyConfig.baby(), {})["train_config"]["rerank_top_k"] == 8
    with pytest.raises(ValueError, match="context_pool"):
        TrainConfig(context_pool="validation")
    with pytest.raises(ValueError, match="context_draw"):
        TrainConfig(context_draw=0)


def test_training_contexts_keep_the_windows_vectors_and_reuse_them(run_dir, toy_windows, tmp_path, monkeypatch):
    import models.policy.retriever_contexts as rc

    pool, queries = toy_windows
    register_retriever("retriever", run_dir, cache_dir=tmp_path)
    first = make_provider("retriever", pool, queries)
    files = sorted(tmp_path.glob("retriever-vectors-*.npy"))
    assert len(files) == 2  # the pool's and the queries' (the same windows as the pool share one)
    np.testing.assert_allclose(first.pool_vectors, embed_windows(first.embedder, pool), atol=1e-6)

    def refuse(*a, **k):
        raise AssertionError("embedded again although the vectors are on disk")

    monkeypatch.setattr(rc, "embed_windows", refuse)
    again = make_provider("retriever", pool, queries)  # a rerun: read back, not embedded
    np.testing.assert_array_equal(again.pool_vectors, first.pool_vectors)
    assert [again(qi, 3) for qi in range(len(queries))] == [first(qi, 3) for qi in range(len(queries))]
    own = make_provider("retriever", pool, pool)
    assert own.query_vectors is own.pool_vectors
    # another retriever (other weights) gets vectors of its own, not these
    other = dict(rc.load_retriever(run_dir / "cycle_0")[1])
    assert rc.vectors_key(pool, other) != rc.vectors_key(pool, rc.load_retriever(run_dir)[1])

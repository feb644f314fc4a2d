"""``action_reference="demo"``: the query's chunk written as its residual to the nearest (last) demo's chunk —
the bounds, the prompt's target tokens, a baby policy that learns in that frame and decodes back to absolute
targets, and a warm start that switches it on."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from library_fixtures import cache_dir as _cache_dir
from models.normalization import Bounds, NormStats
from models.policy.action_reference import (check_reference, fit_residual_bounds, residual_bounds,
                                            residual_levels, residual_values)
from models.policy.configuration_policy import PolicyConfig
from models.policy.contexts import make_provider
from models.policy.policy import TextActionPolicy
from models.policy.train import TrainConfig, train
from policy_fixtures import loss_fell, observation, window_caches

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def caches(pytestconfig, tmp_path_factory):
    (c0, c1), stats = window_caches(_cache_dir(pytestconfig, tmp_path_factory))
    return c0, c1, stats


def _stats(dims=3):
    b = Bounds(np.zeros(dims), np.ones(dims))
    return NormStats(b, b, {})


def test_bounds_span_the_central_residuals_and_levels_round_trip():
    rng = np.random.default_rng(0)
    r = rng.normal(0.0, [0.01, 0.1, 1.0], size=(4000, 2, 3))
    r[0, 0] = [50.0, -50.0, 50.0]  # one far neighbour must not stretch the bins
    s = fit_residual_bounds(_stats(), r)
    box = residual_bounds(s)
    lo, hi = box.low, box.high
    assert np.all(hi < 5 * np.array([0.01, 0.1, 1.0])) and np.all(lo > -5 * np.array([0.01, 0.1, 1.0]))
    assert np.all(hi > 2 * np.array([0.01, 0.1, 1.0]))  # ~2.6 sigma at the 99.5th percentile, widened
    x = rng.uniform(lo, hi, size=(8, 3))
    lv = residual_levels(x, box, 256)
    assert lv.min() >= 0 and lv.max() <= 255
    assert np.all(np.abs(residual_values(lv, box, 256) - x) <= 0.5 * (hi - lo) / 255 + 1e-12)
    assert np.all(residual_levels(np.full(3, 1e3), box, 256) == 255)  # clipped, not wrapped
    with pytest.raises(ValueError, match="residual_bounds"):
        residual_bounds(_stats())
    with pytest.raises(ValueError, match="action_reference"):
        check_reference("nearest")
    with pytest.raises(ValueError, match="action_reference"):
        PolicyConfig(action_reference="nearest")


@pytest.fixture(scope="module")
def residual_run(caches, tmp_path_factory):
    """A baby full policy writing residuals to its nearest demo, trained on 4 windows of episode 0 with contexts
    from episode 1."""
    c0, c1, stats = caches
    q = c0.subset(np.linspace(0, len(c0) - 1, 4).round().astype(int))
    cfg = replace(PolicyConfig.baby(), action_reference="demo")
    out = tmp_path_factory.mktemp("residual")
    run = train(replace(TrainConfig.baby("full"), steps=240, eval_every=240), cfg, q, c1, c0, stats, out,
                progress=False)
    return run, q, c1, out


def test_targets_are_residuals_to_the_last_demo_and_plain_without_demos(residual_run):
    _, q, pool, out = residual_run
    pol = TextActionPolicy.from_checkpoint(out / "checkpoint")
    b, k, bins = pol.builder, pol.cfg.text.chunk_len, pol.cfg.text.bins
    lo, hi = b.residual_bounds.low, b.residual_bounds.high
    demos = [pool.window(j) for j in (0, 5)]
    w = q.window(1)
    p = b.build(q.global_instruction[1], w, demos, with_target=True)
    levels = (p.ids[p.target_start:] - pol.vocab.number_offset).reshape(k, -1)
    back = demos[-1].actions[:k] + residual_values(levels, b.residual_bounds, bins)
    inside = np.all((w.actions[:k] - demos[-1].actions[:k] >= lo) & (w.actions[:k] - demos[-1].actions[:k] <= hi),
                    axis=0)
    assert np.all(np.abs(back - w.actions[:k])[:, inside] <= 0.5 * (hi - lo)[inside] / (bins - 1) + 1e-6)
    # another last demo changes the targets; the demos before it do not
    other = b.build(q.global_instruction[1], w, [demos[1], demos[0]], with_target=True)
    assert not np.array_equal(other.ids[other.target_start:], p.ids[p.target_start:])
    same = b.build(q.global_instruction[1], w, [pool.window(2), demos[1]], with_target=True)
    np.testing.assert_array_equal(same.ids[same.target_start:], p.ids[p.target_start:])
    # no demos: the chunk in the action frame, as a policy without a reference writes it
    bare = b.build(q.global_instruction[1], w, [], with_target=True)
    assert list(bare.ids[bare.target_start:]) == b.action_ids(w.actions, w.proprio)


def test_a_residual_policy_learns_and_executes_demo_plus_residual(residual_run):
    run, q, pool, out = residual_run
    loss_fell(run)
    pol = TextActionPolicy.from_checkpoint(out / "checkpoint")
    assert pol.stats.meta["residual_bounds"]["n_residual_rows"] > 0
    prov = make_provider("phase-nn", pool, q)
    exact = []
    for i in range(len(q)):
        demos = [pool.window(j) for j in prov(i, 2)]
        res = pol.infer(observation(q, i), demos)
        assert res["action_frame"] == "demo"
        levels = np.array(res["text"].split(), int)
        k = pol.cfg.text.chunk_len
        expect = demos[-1].actions[:k] + residual_values(levels.reshape(k, -1), pol.builder.residual_bounds,
                                                         pol.cfg.text.bins)
        np.testing.assert_allclose(res["actions"], expect, atol=1e-5)
        p = pol.builder.build(q.global_instruction[i], q.window(i), demos, with_target=True)
        exact.append(np.mean(levels == p.ids[p.target_start:] - pol.vocab.number_offset))
    # memorised: it writes the recorded chunk's residual to the demo it is shown (training drew the demos among
    # the best 2n, so a few levels may still be off)
    assert np.mean(exact) >= 0.8, exact
    bare = pol.infer(observation(q, 0), [])
    assert bare["action_frame"] == pol.cfg.action_frame


def test_warm_start_switches_the_reference_on_and_fits_its_bounds(caches, tmp_path):
    c0, c1, stats = caches
    q = c0.subset(np.arange(0, len(c0), 7))
    cfg = PolicyConfig.baby()
    train(replace(TrainConfig.baby("no-context"), steps=4, eval_every=4), cfg, q, c1, None, stats,
          tmp_path / "nc", progress=False)  # c1: its words go into the vocabulary, as the pipeline's do
    run = train(replace(TrainConfig.baby("full"), steps=4, eval_every=4, init_from=str(tmp_path / "nc/checkpoint")),
                replace(cfg, action_reference="demo"), q, c1, None, stats, tmp_path / "full", progress=False)
    assert run.train_loss
    pol = TextActionPolicy.from_checkpoint(tmp_path / "full/checkpoint")
    assert pol.cfg.action_reference == "demo" and "residual_bounds" in pol.stats.meta
    assert pol.retrieves_every_chunk  # its nearest demo must be retrieved for each chunk (RolloutConfig.retrieve)
    assert not TextActionPolicy.from_checkpoint(tmp_path / "nc/checkpoint").retrieves_every_chunk
    with pytest.raises(ValueError, match="retrieved context"):
        train(replace(TrainConfig.baby("no-context"), steps=2), replace(cfg, action_reference="demo"), q, None,
              None, stats, tmp_path / "bad", progress=False)

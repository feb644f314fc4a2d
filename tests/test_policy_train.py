"""Training the baby policy on windows of real expert episodes: it learns, it memorises, checkpoints round-trip,
bad checkpoints fail clearly, and a run killed with SIGKILL resumes from its last checkpoint."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from library_fixtures import cache_dir as _cache_dir
from models.policy import checkpoint as ckpt
from models.policy.configuration_policy import PolicyConfig
from models.policy.contexts import make_provider
from models.policy.policy import TextActionPolicy
from models.policy.train import TrainConfig, lr_at, train
from policy_fixtures import loss_fell, observation, window_caches

torch.set_num_threads(1)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def caches(pytestconfig, tmp_path_factory):
    (c0, c1), stats = window_caches(_cache_dir(pytestconfig, tmp_path_factory))
    return c0, c1, stats


@pytest.fixture(scope="module")
def memorised(caches, tmp_path_factory):
    """Baby policy trained on 4 windows of episode 0 with contexts from episode 1."""
    c0, c1, stats = caches
    q = c0.subset(_spread(c0, 4))
    cfg = replace(PolicyConfig.baby(), proprio_noise=0.0)
    out = tmp_path_factory.mktemp("mem")
    run = train(replace(TrainConfig.baby("full"), steps=240, eval_every=240), cfg, q, c1, c0, stats, out,
                progress=False)
    return run, q, c1, out


def _spread(cache, n):
    """``n`` window indices spread over the whole episode (its length follows the expert)."""
    return np.linspace(0, len(cache) - 1, n).round().astype(int)


def test_lr_schedule_warms_up_then_decays():
    tc = TrainConfig(steps=100, warmup=10, lr=1e-3, min_lr_ratio=0.1)
    lrs = [lr_at(s, tc) for s in range(100)]
    assert lrs[0] < lrs[5] < lrs[9] == pytest.approx(1e-3)
    assert all(a >= b for a, b in zip(lrs[10:], lrs[11:]))
    assert lrs[-1] == pytest.approx(1e-4, rel=0.05)


def test_variants():
    assert TrainConfig(variant="no-context").context_sizes == (0,)
    assert not TrainConfig(variant="naive-icl").mask and TrainConfig(variant="full").mask
    with pytest.raises(ValueError, match="variant"):
        TrainConfig(variant="bogus")


def test_baby_learns_and_reproduces_a_memorised_window(memorised):
    run, q, pool, out = memorised
    loss_fell(run)
    pol = TextActionPolicy.from_checkpoint(out / "checkpoint")
    prov = make_provider("phase-nn", pool, q)
    exact = []
    for i in range(len(q)):
        out_ = pol.infer(observation(q, i), [pool.window(j) for j in prov(i, 2)])
        pred = np.array(out_["text"].split(), int)
        true = np.array(pol.builder.action_ids(q.actions[i], q.proprio[i])) - pol.vocab.number_offset
        exact.append((pred == true).mean())
        assert np.abs(pred - true).max() <= 1
    assert np.mean(exact) >= 0.95, exact
    prov_json = json.loads((out / "checkpoint" / "provenance.json").read_text())
    assert {"command", "commit", "data", "seeds", "metrics"} <= set(prov_json)
    assert prov_json["metrics"]["step"] == 240 and prov_json["seeds"]["seed"] == 0


def test_save_load_gives_identical_outputs(memorised, tmp_path):
    _, q, pool, out = memorised
    a = TextActionPolicy.from_checkpoint(out / "checkpoint")
    a.save(tmp_path / "copy")
    b = TextActionPolicy.from_checkpoint(tmp_path / "copy")
    demos = [pool.window(j) for j in (0, 3)]
    ra, rb = a.infer(observation(q, 1), demos), b.infer(observation(q, 1), demos)
    assert ra["text"] == rb["text"] and ra["confidence"] == rb["confidence"]
    np.testing.assert_array_equal(ra["actions"], rb["actions"])
    for (ka, va), (kb, vb) in zip(a.model.state_dict().items(), b.model.state_dict().items()):
        assert ka == kb and torch.equal(va, vb)


def test_corrupt_or_mismatched_checkpoint_gives_a_clear_error(memorised, tmp_path):
    import shutil

    _, _, _, out = memorised
    src = out / "checkpoint"

    def copy(name):
        d = tmp_path / name
        shutil.copytree(src, d)
        return d

    d = copy("flipped")
    w = d / "model.safetensors"
    data = bytearray(w.read_bytes())
    data[len(data) // 2] ^= 0xFF
    w.write_bytes(bytes(data))
    with pytest.raises(ckpt.CheckpointError, match="corrupt"):
        TextActionPolicy.from_checkpoint(d)

    d = copy("torn-json")
    (d / "config.json").write_text((d / "config.json").read_text()[:50])
    with pytest.raises(ckpt.CheckpointError, match="corrupt JSON"):
        TextActionPolicy.from_checkpoint(d)

    d = copy("wider")
    meta = json.loads((d / "config.json").read_text())
    meta["policy_config"]["n_embd"] = 64
    (d / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointError, match="does not match"):
        TextActionPolicy.from_checkpoint(d)

    d = copy("words")
    meta = json.loads((d / "config.json").read_text())
    assert "cube" in meta["vocab_words"]
    meta["vocab_words"] = [w for w in meta["vocab_words"] if w != "cube"]
    (d / "config.json").write_text(json.dumps(meta))
    with pytest.raises(ckpt.CheckpointError, match="vocabulary"):
        TextActionPolicy.from_checkpoint(d)

    with pytest.raises(ckpt.CheckpointError, match="no checkpoint"):
        TextActionPolicy.from_checkpoint(tmp_path / "nothing")
    d = copy("no-weights")
    (d / "model.safetensors").unlink()
    with pytest.raises(ckpt.CheckpointError, match="missing"):
        TextActionPolicy.from_checkpoint(d)


def test_training_resumes_after_sigkill(caches, tmp_path):
    c0, c1, _ = caches
    c0.save(tmp_path / "train")
    c1.save(tmp_path / "pool")
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "models.policy.train_cli", "--config", "baby", "--variant", "full",
           "--train-cache", str(tmp_path / "train"), "--pool-cache", str(tmp_path / "pool"), "--out", str(out),
           "--steps", "120", "--ckpt-every", "10", "--json"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    state = out / "checkpoint" / "train_state.pt"
    deadline = time.time() + 120
    while not state.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert state.exists(), proc.stderr.read().decode()[-2000:] if proc.poll() is not None else "no checkpoint"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    saved = ckpt.load_train_state(out / "checkpoint")["step"]
    assert 10 <= saved < 120
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    res = json.loads(done.stdout.strip().splitlines()[-1])
    assert res["resumed_from"] >= saved and res["steps"] == 120
    final = ckpt.load_train_state(out / "checkpoint")
    assert final["step"] == 120
    steps = [s for s, _ in final["train_loss"]]
    assert steps == list(range(1, 121))  # the killed run's losses are kept, nothing repeats or is skipped
    again = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert json.loads(again.stdout.strip().splitlines()[-1])["resumed_from"] == 120  # finished: nothing to do
    other = subprocess.run([*cmd[:-3], "--steps", "121", "--json"], cwd=ROOT, env=env, capture_output=True,
                           text=True, timeout=120)
    assert other.returncode == 2 and "other settings" in other.stderr


def test_goal_tokens_are_written_before_the_chunk_and_learned(tmp_path_factory, caches):
    """A policy with goal tokens writes both grippers' subtask-end positions (6 numbers) before its chunk; the
    goals come from the episodes' own gripper positions; it still learns and returns the goal with the chunk."""
    c0, c1, stats = caches
    cfg = replace(PolicyConfig.baby(), goal_tokens=True, proprio_noise=0.0)
    assert c0.goal is not None and np.all(np.isfinite(c0.goal))
    q = c0.subset(_spread(c0, 4))
    out = tmp_path_factory.mktemp("goal")
    run = train(replace(TrainConfig.baby("no-context"), steps=200, eval_every=200), cfg, q, None, c0, stats, out,
                progress=False)
    loss_fell(run, 0.3)
    pol = TextActionPolicy.from_checkpoint(out / "checkpoint")
    assert pol.n_goal == 6 and pol.n_numbers == 6 + pol.cfg.text.numbers_per_chunk
    p = pol.builder.build(q.global_instruction[0], q.window(0), [], with_target=True)
    assert p.n_targets == pol.n_numbers
    lo, hi = (np.asarray(pol.stats.meta["goal_bounds"][k]) for k in ("low", "high"))
    errs = []
    for i in range(len(q)):
        r = pol.infer(observation(q, i))
        assert r["actions"].shape == (pol.cfg.text.chunk_len, 14) and r["goal"].shape == (2, 3)
        assert np.all(r["goal"] >= lo - 1e-9) and np.all(r["goal"] <= hi + 1e-9)
        errs.append(np.abs(r["goal"] - q.goal[i]).max())
    assert max(errs) < 0.02, errs  # memorised windows: goals within 2 cm (bins over the fitted range)


def test_policy_run_pretrains_its_tower_and_records_it(caches, tmp_path):
    """--vision-pretrain-steps: the tower is pretrained before step 0, the report lands in the provenance, and a
    resumed run keeps it without pretraining again."""
    c0, c1, stats = caches
    tc = replace(TrainConfig.baby("no-context"), steps=12, eval_every=6, ckpt_every=6, vision_pretrain_steps=8)
    cfg = replace(PolicyConfig.baby(), proprio_noise=0.0)
    run = train(tc, cfg, c0, None, c1, stats, tmp_path, progress=False, stop_after=6)
    assert run.vision_pretrain["steps"] == 8 and "val_goal_error_cm" in run.vision_pretrain
    prov = json.loads((tmp_path / "checkpoint" / "provenance.json").read_text())
    assert prov["metrics"]["vision_pretrain"]["steps"] == 8
    again = train(tc, cfg, c0, None, c1, stats, tmp_path, progress=False)
    assert again.resumed_from == 6 and again.steps == 12 and again.vision_pretrain == run.vision_pretrain
    # killed right after the pretraining (before step 1's checkpoint): the tower is kept, a rerun starts at step 0
    # with it instead of pretraining again
    early = tmp_path / "early"
    first = train(tc, cfg, c0, None, c1, stats, early, progress=False, stop_after=0)
    tower = {k: v for k, v in TextActionPolicy.from_checkpoint(early / "checkpoint").model.state_dict().items()
             if k.startswith("tower.")}
    assert first.steps == 0 and ckpt.load_train_state(early / "checkpoint")["step"] == 0
    resumed = train(tc, cfg, c0, None, c1, stats, early, progress=False, stop_after=0)
    assert resumed.resumed_from == 0 and resumed.vision_pretrain == first.vision_pretrain
    after = TextActionPolicy.from_checkpoint(early / "checkpoint").model.state_dict()
    assert all(torch.equal(v, after[k]) for k, v in tower.items())


def test_tower_lr_scale_zero_freezes_the_tower_and_trains_the_rest(caches, tmp_path):
    """tower_lr_scale=0: the image tower's weights are bit-identical after training, the transformer's moved; a
    scale of 0.5 gives the tower's parameter groups half the step's learning rate."""
    from models.policy.train import make_optimizer

    c0, c1, stats = caches
    tc = replace(TrainConfig.baby("no-context"), steps=6, eval_every=6, ckpt_every=6, tower_lr_scale=0.0)
    cfg = replace(PolicyConfig.baby(), proprio_noise=0.0)
    torch.manual_seed(0)
    before = TextActionPolicy.create(cfg, stats, c0.instructions(), seed=tc.seed).model.state_dict()
    train(tc, cfg, c0, None, c1, stats, tmp_path, progress=False)
    after = TextActionPolicy.from_checkpoint(tmp_path / "checkpoint").model.state_dict()
    tower = [k for k in after if k.startswith("tower.")]
    rest = [k for k in after if not k.startswith("tower.") and after[k].is_floating_point()]
    assert tower and all(torch.equal(before[k], after[k]) for k in tower)
    assert any(not torch.equal(before[k], after[k]) for k in rest)
    model = TextActionPolicy.create(cfg, stats, c0.instructions(), seed=0).model
    opt = make_optimizer(model, replace(tc, tower_lr_scale=0.5))
    scales = sorted({g["lr_scale"] for g in opt.param_groups})
    assert scales == [0.5, 1.0] and sum(len(g["params"]) for g in opt.param_groups) == len(list(model.parameters()))
    with pytest.raises(ValueError, match="tower_lr_scale"):
        replace(tc, tower_lr_scale=-1.0)


def test_init_from_starts_at_the_checkpoints_weights(memorised, caches, tmp_path):
    """init_from (warm start): the run's first loss is the source checkpoint's level, far below a fresh start's; the
    source's weights hash lands in the provenance; the run resumes; another config or a missing word is refused."""
    from models.policy.warm_start import warm_start

    run0, q, pool, out = memorised
    c0, c1, stats = caches
    src = out / "checkpoint"
    cfg = replace(PolicyConfig.baby(), proprio_noise=0.0)
    tc = replace(TrainConfig.baby("no-context"), steps=4, eval_every=4, ckpt_every=2, lr=1e-5, warmup=0,
                 init_from=str(src))
    run = train(tc, cfg, q, None, c0, stats, tmp_path, progress=False, stop_after=2)
    assert run.train_loss[0][1] < 0.3 * run0.train_loss[0][1], (run.train_loss[0], run0.train_loss[0])
    prov = json.loads((tmp_path / "checkpoint" / "provenance.json").read_text())
    assert prov["data"]["init_from"]["weights_sha256"] == ckpt.read_config(src)["weights_sha256"]
    assert prov["data"]["init_from"]["checkpoint"] == str(src.resolve())
    assert prov["data"]["init_from"]["added_words"] == [], "the same instructions: nothing to add"
    again = train(tc, cfg, q, None, c0, stats, tmp_path, progress=False)
    assert again.resumed_from == 2 and again.steps == 4
    icl = tmp_path / "icl"  # the source masked (full); naive ICL does not, and its checkpoint says so
    train(replace(tc, variant="naive-icl"), cfg, q, c1, c0, stats, icl, progress=False, stop_after=2)
    assert not TextActionPolicy.from_checkpoint(icl / "checkpoint").cfg.mask_targets
    with pytest.raises(ValueError, match="n_layer"):
        train(tc, replace(cfg, n_layer=1), q, None, c0, stats, tmp_path / "other", progress=False)
    # a word the checkpoint never read grows its vocabulary: every old token keeps its row (the action grammar's
    # ids included), the new one reads as itself, not <unk>, and the source's outputs are unchanged
    grown = warm_start(src, cfg, ["pick up the zebra"])
    had = TextActionPolicy.from_checkpoint(src)
    assert grown.added_words == ["zebra"] and grown.vocab.word_list == sorted([*had.vocab.word_list, "zebra"])
    assert grown.vocab.word_ids("the zebra")[1] != grown.vocab.unk_id
    w_new = grown.model.transformer.wte.weight
    w_old = had.model.transformer.wte.weight
    for tok, i in had.vocab.ids.items():
        assert torch.equal(w_new[grown.vocab.ids[tok]], w_old[i]), tok
    assert grown.model.transformer.lm_head.weight is grown.model.transformer.wte.weight, "still tied"
    assert grown.vocab.number_offset == had.vocab.number_offset and grown.vocab.img_id == had.vocab.img_id
    assert warm_start(src, cfg, ["pick up the cube"]).added_words == []
    # with vision pretraining the source's tower goes on learning on this run's windows before step 0 (here frozen
    # afterwards, so what changed it is the pretraining alone)
    vp = train(replace(tc, vision_pretrain_steps=4, tower_lr_scale=0.0), cfg, q, None, c0, stats, tmp_path / "vp",
               progress=False, stop_after=2)
    assert vp.vision_pretrain["steps"] == 4
    before = TextActionPolicy.from_checkpoint(src).model.state_dict()
    after = TextActionPolicy.from_checkpoint(tmp_path / "vp" / "checkpoint").model.state_dict()
    assert any(not torch.equal(before[k], after[k]) for k in after if k.startswith("tower."))

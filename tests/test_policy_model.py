"""The policy's parts on a tiny config: prompt layout, Target Action Masking, KV cache, constrained decoding."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from models.policy.action_frame import to_robot
from models.policy.configuration_policy import PolicyConfig
from models.policy.masking import IGNORE, mask_targets
from models.policy.modeling_transformer import Transformer
from models.policy.policy import TextActionPolicy
from models.policy.prompt import PromptVocab, Window
from models.normalization import NormStats
from models.text_actions import TextActionConfig
from sim.constants import JOINT_DIMS

torch.set_num_threads(1)
CFG = PolicyConfig.baby()


def _stats(seed=0):
    rng = np.random.default_rng(seed)
    return NormStats.fit([rng.uniform(-1, 1, (64, 14))], [rng.uniform(-1, 1, (64, 14))])


def _window(rng, cfg=CFG, actions=True, sub="grasp the red cube with the right gripper"):
    imgs = {c: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for c, (w, h) in cfg.image_sizes.items()}
    return Window(sub, rng.uniform(-1, 1, 14), imgs, rng.uniform(-1, 1, (8, 14)) if actions else None)


def _policy(seed=0, cfg=CFG):
    return TextActionPolicy.create(cfg, _stats(), ["pick up the red cube", "grasp the red cube with the right gripper"],
                                   seed=seed)


def test_config_rejects_bad_combinations():
    with pytest.raises(ValueError, match="divisible"):
        PolicyConfig(n_embd=130, n_head=4)
    with pytest.raises(ValueError, match="image_sizes"):
        PolicyConfig(cameras=("overhead", "side"))
    with pytest.raises(ValueError, match="mask_ratio_max"):
        PolicyConfig(mask_ratio_max=1.5)
    with pytest.raises(ValueError, match="block_size"):
        PolicyConfig(block_size=100)
    assert PolicyConfig.from_dict(PolicyConfig.baby().to_dict()) == PolicyConfig.baby()


def test_prompt_layout_places_images_and_targets():
    pol = _policy()
    rng = np.random.default_rng(0)
    demos = [_window(rng) for _ in range(3)]
    q = _window(rng)
    p = pol.builder.build("pick up the red cube", q, demos, with_target=True)
    v = pol.vocab
    ids = p.ids
    assert ids[0] == v.bos_id
    assert (ids == v.demo_id).sum() == 3 and (ids == v.query_id).sum() == 1
    assert (ids == v.img_id).sum() == 4 * CFG.visual_tokens_per_window
    n = CFG.text.numbers_per_chunk
    assert p.n_targets == n and p.target_start + n == len(ids)
    assert ids[p.target_start - 1] == v.act_id
    # the target is the query's chunk in the codec's bins, one token per number, arm joints relative to its proprio
    assert CFG.action_frame == "relative"
    rel = q.actions[: CFG.text.chunk_len] - np.where(np.isin(np.arange(14), JOINT_DIMS), q.proprio, 0.0)
    np.testing.assert_array_equal(v.levels(ids[p.target_start:]), pol.codec.to_bins(rel).ravel())
    # a demo's chunk is written relative to its own proprio
    d0 = ids.tolist().index(v.act_id) + 1
    rel0 = demos[0].actions[: CFG.text.chunk_len] - np.where(np.isin(np.arange(14), JOINT_DIMS), demos[0].proprio, 0)
    np.testing.assert_array_equal(v.levels(ids[d0: d0 + n]), pol.codec.to_bins(rel0).ravel())
    assert v.unk_id not in ids.tolist()  # every instruction word is in the vocabulary
    with pytest.raises(ValueError, match="at most"):
        pol.builder.build("x", q, [_window(rng) for _ in range(CFG.max_context + 1)], with_target=False)


def test_vocab_rebuilds_from_its_word_list():
    v = PromptVocab.from_instructions(CFG.text, ["Open the drawer!", "put the cube inside"])
    again = PromptVocab(CFG.text, v.word_list)
    assert again.tokens == v.tokens
    assert v.word_ids("open the DRAWER") == [v.ids["open"], v.ids["the"], v.ids["drawer"]]
    assert v.word_ids("open the fridge")[-1] == v.unk_id


def test_masking_touches_only_target_positions_and_loss_ignores_them():
    pol = _policy()
    rng = np.random.default_rng(1)
    prompts = [pol.builder.build("pick up the red cube", _window(rng), [_window(rng) for _ in range(2)], True)
               for _ in range(6)]
    from models.policy.batching import collate

    ids, images = collate(prompts, pol.vocab.pad_id, CFG.cameras)
    ts, nt = [p.target_start for p in prompts], [p.n_targets for p in prompts]
    mrng = np.random.default_rng(0)
    n_masked = 0
    for trial in range(20):
        inputs, targets, masked = mask_targets(ids, ts, nt, pol.vocab.mask_id, mrng, ratio_max=0.4, p_unmasked=0.1)
        for b in range(len(prompts)):
            tpos = np.arange(ts[b], ts[b] + nt[b])
            outside = np.setdiff1d(np.arange(ids.shape[1]), tpos)
            assert not masked[b, outside].any()  # nothing outside the query's target is masked
            assert torch.equal(inputs[b, outside], ids[b, outside])
            m = torch.nonzero(masked[b]).ravel()
            assert torch.all(inputs[b, m] == pol.vocab.mask_id)
            assert len(m) <= round(0.4 * nt[b])
            n_masked += len(m)
            # loss only on unmasked targets: target[t] = ids[t+1] exactly for unmasked target positions t+1
            has = torch.nonzero(targets[b] != IGNORE).ravel() + 1
            np.testing.assert_array_equal(has.numpy(), np.setdiff1d(tpos, m.numpy()))
            assert torch.equal(targets[b, has - 1], ids[b, has])
    assert n_masked > 0
    # the loss does not depend on what the model predicts at masked positions
    inputs, targets, masked = mask_targets(ids, ts, nt, pol.vocab.mask_id, np.random.default_rng(3), 0.4, 0.0)
    logits, loss = pol.model(inputs, images, targets, lengths=[a + b for a, b in zip(ts, nt)])
    shifted = torch.zeros_like(masked)
    shifted[:, :-1] = masked[:, 1:]  # logits at t predict position t + 1
    logits2 = logits.detach().clone()
    logits2[shifted] = torch.randn_like(logits2[shifted]) * 50
    l2 = torch.nn.functional.cross_entropy(logits2.view(-1, logits2.size(-1)), targets.view(-1), ignore_index=IGNORE)
    assert torch.allclose(loss.detach(), l2)
    none_in, none_t, none_m = mask_targets(ids, ts, nt, pol.vocab.mask_id, None)
    assert not none_m.any() and torch.equal(none_in, ids)


def test_kv_cache_matches_full_forward():
    torch.manual_seed(0)
    net = Transformer(vocab_size=50, block_size=64, n_layer=2, n_head=2, n_embd=16).eval()
    idx = torch.randint(0, 50, (1, 20))
    with torch.no_grad():
        full, _ = net(idx)
        cache = net.new_cache(1)
        pre, _ = net(idx[:, :12], cache=cache)
        steps = [net(idx[:, t:t + 1], cache=cache)[0] for t in range(12, 20)]
    torch.testing.assert_close(pre, full[:, :12], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(torch.cat(steps, 1), full[:, 12:], atol=1e-5, rtol=1e-4)
    with pytest.raises(ValueError, match="block_size"):
        net(torch.zeros(1, 65, dtype=torch.long))
    # anchored positions: the offset set by the prefill carries over to the decode steps
    off = torch.tensor([64 - 20])
    with torch.no_grad():
        full_o, _ = net(idx, pos_offset=off)
        cache = net.new_cache(1)
        pre, _ = net(idx[:, :12], cache=cache, pos_offset=off)
        steps = [net(idx[:, t:t + 1], cache=cache)[0] for t in range(12, 20)]
    assert not torch.allclose(full_o, full, atol=1e-3)  # the offset changes the positions
    torch.testing.assert_close(torch.cat([pre, *steps], 1), full_o, atol=1e-5, rtol=1e-4)


def test_anchored_positions_give_the_query_the_same_positions_whatever_the_demos():
    pol = _policy()
    assert pol.cfg.anchor_positions
    rng = np.random.default_rng(0)
    q, demos = _window(rng), [_window(rng) for _ in range(3)]
    n = CFG.text.numbers_per_chunk
    seen = []
    for k in (0, 1, 3):
        p = pol.builder.build("pick up the red cube", q, demos[:k], with_target=True)
        off = int(pol.model.position_offsets([len(p.ids)])[0])
        seen.append((p.target_start + off, len(p.ids) - 1 + off))
    assert seen == [(CFG.block_size - n, CFG.block_size - 1)] * 3  # the chunk always ends the block
    with pytest.raises(ValueError, match="lengths"):
        pol.model(torch.from_numpy(p.ids)[None], {c: torch.zeros(1, 4, 3, h, w, dtype=torch.uint8)
                                                   for c, (w, h) in CFG.image_sizes.items()})


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_constrained_decoding_always_parses_with_random_weights(seed):
    pol = _policy(seed)
    rng = np.random.default_rng(seed)
    obs = {"images": {c: rng.integers(0, 256, (120, 160, 3), dtype=np.uint8) for c in CFG.cameras},
           "proprio": rng.uniform(-1, 1, 14), "instruction": "pick up the red cube",
           "subtask_instruction": "grasp the red cube with the right gripper"}
    for n in range(CFG.max_context + 1):  # 0..max_context demos, images of any size are resized
        out = pol.infer(obs, [_window(rng) for _ in range(n)])
        res = pol.codec.decode_actions(out["text"])
        assert res.exact, res
        assert out["actions"].shape == (CFG.text.chunk_len, 14)
        np.testing.assert_allclose(out["actions"], to_robot(res.actions, obs["proprio"], "relative"), rtol=1e-6)
        assert out["action_frame"] == "relative"
        assert 0 < out["confidence_min"] <= out["confidence"] <= out["confidence_near"] <= 1
        assert out["n_context"] == n


def test_infer_rejects_bad_observations():
    pol = _policy()
    rng = np.random.default_rng(0)
    obs = {"images": {c: rng.integers(0, 256, (24, 32, 3), dtype=np.uint8) for c in CFG.cameras},
           "proprio": np.zeros(14), "instruction": "a", "subtask_instruction": "b"}
    with pytest.raises(ValueError, match="proprio"):
        pol.infer({**obs, "proprio": np.zeros(7)})
    with pytest.raises(ValueError, match="lack cameras"):
        pol.infer({**obs, "images": {"overhead": obs["images"]["overhead"]}})
    with pytest.raises(ValueError, match="lacks"):
        pol.infer({"images": obs["images"]})
    with pytest.raises(ValueError, match="uint8"):
        pol.infer({**obs, "images": {c: np.zeros((24, 32, 3), np.float32) for c in CFG.cameras}})


def test_default_config_sizes():
    cfg = PolicyConfig()
    assert cfg.text == TextActionConfig()  # the library's k=8, r=5, 256 bins
    pol = TextActionPolicy.create(cfg, _stats(), ["pick up the red cube"])
    assert 0.5e6 < pol.model.num_params() < 3e6
    rng = np.random.default_rng(0)
    p = pol.builder.build("pick up the red cube", _window(rng, cfg), [_window(rng, cfg) for _ in range(5)], False)
    assert len(p.ids) + cfg.text.numbers_per_chunk <= cfg.block_size


def test_relative_chunks_are_anchored_at_the_true_or_the_input_proprio():
    rng = np.random.default_rng(4)
    w = _window(rng)
    noisy = Window(w.subtask_instruction, w.proprio + 0.05, w.images, w.actions, origin=w.proprio)
    k = CFG.text.chunk_len
    for relative_to, origin in (("true", w.proprio), ("input", noisy.proprio)):
        pol = _policy(cfg=replace(CFG, relative_to=relative_to))
        p = pol.builder.build("pick up the red cube", noisy, [], with_target=True)
        rel = w.actions[:k] - np.where(np.isin(np.arange(14), JOINT_DIMS), origin, 0.0)
        np.testing.assert_array_equal(pol.vocab.levels(p.ids[p.target_start:]), pol.codec.to_bins(rel).ravel())
    with pytest.raises(ValueError, match="relative_to"):
        replace(CFG, relative_to="bogus")


def test_fourier_number_embeddings_know_their_order():
    pol = _policy(cfg=replace(CFG, number_init="fourier"))
    v, bins = pol.vocab, CFG.text.bins
    e = pol.model.transformer.wte.weight[v.number_offset: v.number_offset + bins].detach()
    e = e / e.norm(dim=1, keepdim=True)
    sim = e @ e.T
    mid = bins // 2
    assert sim[mid, mid + 1] > sim[mid, mid + 4] > sim[mid, bins - 1]  # nearer levels are more alike
    plain = _policy(cfg=CFG).model.transformer.wte.weight[v.number_offset: v.number_offset + bins].detach()
    plain = plain / plain.norm(dim=1, keepdim=True)
    assert abs(float((plain @ plain.T)[mid, mid + 1])) < 0.5  # random init carries no order


def test_config_overrides_from_the_command_line():
    from models.policy.variants import config_with_overrides

    cfg = config_with_overrides(PolicyConfig.baby(), ["proprio_noise=0.02", "relative_to=input", "n_layer=3"])
    assert (cfg.proprio_noise, cfg.relative_to, cfg.n_layer) == (0.02, "input", 3)
    with pytest.raises(ValueError, match="KEY=VALUE"):
        config_with_overrides(PolicyConfig.baby(), ["no_such_field=1"])
    with pytest.raises(ValueError, match="relative_to"):
        config_with_overrides(PolicyConfig.baby(), ["relative_to=sideways"])


def test_the_query_reads_its_last_sent_action_in_the_chunks_frame():
    pol = _policy()
    assert pol.cfg.use_last_action
    rng = np.random.default_rng(5)
    q, demos = _window(rng, actions=False), [_window(rng) for _ in range(2)]
    q.last_action = q.proprio + 0.03
    v = pol.vocab
    p = pol.builder.build("pick up the red cube", q, demos, with_target=False)
    ids = p.ids.tolist()
    assert ids.count(v.last_id) == 1 and ids.index(v.last_id) > ids.index(v.query_id)  # the query's only
    at = ids.index(v.last_id) + 1
    lag = np.where(np.isin(np.arange(14), JOINT_DIMS), 0.03, q.last_action)  # joints relative, grippers absolute
    np.testing.assert_array_equal(v.levels(ids[at: at + 14]), pol.codec.to_bins(lag))
    q.last_action = None  # nothing sent yet: the rest command (hold the joints, grippers open)
    p0 = pol.builder.build("pick up the red cube", q, demos, with_target=False).ids.tolist()
    rest = np.where(np.isin(np.arange(14), JOINT_DIMS), 0.0, 1.0)
    np.testing.assert_array_equal(v.levels(p0[at: at + 14]), pol.codec.to_bins(rest))
    with pytest.raises(ValueError, match="last_action"):
        pol.infer({"images": q.images, "proprio": q.proprio, "instruction": "pick up the red cube",
                   "subtask_instruction": q.subtask_instruction, "last_action": np.full(14, np.nan)})


def test_shift_augmentation_moves_images_within_their_padding_and_keeps_their_shape():
    from models.policy.batching import shift_images

    img = torch.zeros(2, 3, 3, 12, 16, dtype=torch.uint8)
    img[..., 6, 8] = 255  # one bright pixel per image
    out = shift_images({"overhead": img}, 2, np.random.default_rng(0))["overhead"]
    assert out.shape == img.shape and out.dtype == torch.uint8
    moved = 0
    for b in range(2):
        for w in range(3):
            ys, xs = torch.nonzero(out[b, w, 0] == 255, as_tuple=True)
            assert len(ys) == 1 and abs(int(ys[0]) - 6) <= 2 and abs(int(xs[0]) - 8) <= 2
            moved += (int(ys[0]), int(xs[0])) != (6, 8)
    assert moved > 0
    assert shift_images({"overhead": img}, 0, np.random.default_rng(0))["overhead"] is img


def test_confidence_threshold_check_separates_bad_chunks_when_confidence_tracks_error():
    from models.policy.diagnostics import threshold_check

    rng = np.random.default_rng(0)
    err = {c: [np.full(14, e) for e in rng.uniform(0, 1, 40)] for c in ("reference", "wrong-phase")}
    tracks = {c: [1.0 - float(e[0]) for e in v] for c, v in err.items()}  # confidence falls as the error grows
    noise = {c: list(rng.uniform(0, 1, 40)) for c in err}
    good = threshold_check(err, tracks)
    bad = threshold_check(err, noise)
    assert good["auroc_low_confidence_for_bad"] > 0.95 and good["best_youden_j"] > 0.8
    assert 0.3 < bad["auroc_low_confidence_for_bad"] < 0.7
    assert 0 <= good["bad_below_paper"] <= 1 and "unavailable" in threshold_check({}, {})


def test_value_aware_number_embeddings_stay_in_the_tied_head_and_round_trip(tmp_path):
    """number_embedding='value': numbers' embeddings (input and tied output) are free vectors plus a learned map of
    their value's features; the head is still the tied vocabulary head; a checkpoint reloads to the same outputs."""
    cfg = replace(CFG, number_embedding="value")
    pol = _policy(cfg=cfg)
    net, v, bins = pol.model.transformer, pol.vocab, cfg.text.bins
    table = net.embedding_matrix()
    assert table.shape == net.wte.weight.shape
    num = slice(v.number_offset, v.number_offset + bins)
    assert not torch.allclose(table[num], net.wte.weight[num])  # numbers carry their value's map
    torch.testing.assert_close(table[: v.number_offset], net.wte.weight[: v.number_offset])  # words do not
    with torch.no_grad():  # the map gets gradients through the output head too
        net.number_proj.weight.mul_(50.0)
    e = net.embedding_matrix()[num].detach()
    e = e / e.norm(dim=1, keepdim=True)
    mid = bins // 2
    assert (e @ e.T)[mid, mid + 1] > (e @ e.T)[mid, bins - 1]
    rng = np.random.default_rng(0)
    w = _window(rng, cfg, actions=False)
    obs = {"images": w.images, "proprio": w.proprio, "instruction": "pick up the red cube",
           "subtask_instruction": w.subtask_instruction}
    a = pol.infer(obs)
    pol.save(tmp_path / "ck")
    b = TextActionPolicy.from_checkpoint(tmp_path / "ck").infer(obs)
    np.testing.assert_array_equal(a["actions"], b["actions"])
    with pytest.raises(ValueError, match="number_embedding"):
        replace(CFG, number_embedding="digits")

"""The Qwen3-VL backend on a tiny random ``Qwen3VLForConditionalGeneration`` built from a config (no download):
the offline tokenizer and prompt expansion, save → load gives identical logits, one Target-Action-Masking step
(loss only on unmasked targets, checked against transformers' own loss), constrained generation that parses (and
equals ``model.generate`` with a numbers-only logits processor), learning, a base checkpoint gaining our tokens, and
clear errors for missing or corrupt checkpoints."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

pytest.importorskip("transformers")

from models.policy import checkpoint as ckpt  # noqa: E402
from models.policy.configuration_policy import PolicyConfig  # noqa: E402
from models.policy.configuration_qwen import QwenBackendConfig  # noqa: E402
from models.policy.masking import IGNORE  # noqa: E402
from models.policy.prompt import Window  # noqa: E402
from models.policy.qwen_backend import META, QwenTextActionPolicy  # noqa: E402
from models.policy.qwen_decoding import generate_numbers_hf_generate  # noqa: E402
from models.policy.qwen_tokens import tiny_config  # noqa: E402
from models.normalization import NormStats  # noqa: E402

torch.set_num_threads(1)
CFG = PolicyConfig.baby()
INSTR = ["pick up the red cube", "grasp the red cube with the right gripper"]


def _stats():
    rng = np.random.default_rng(0)
    return NormStats.fit([rng.uniform(-1, 1, (64, 14))], [rng.uniform(-1, 1, (64, 14))])


def _window(rng, actions=True):
    imgs = {c: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for c, (w, h) in CFG.image_sizes.items()}
    return Window(INSTR[1], rng.uniform(-1, 1, 14), imgs, rng.uniform(-1, 1, (8, 14)) if actions else None)


def _obs(rng):
    return {"images": {c: rng.integers(0, 256, (120, 160, 3), dtype=np.uint8) for c in CFG.cameras},
            "proprio": rng.uniform(-1, 1, 14), "instruction": INSTR[0], "subtask_instruction": INSTR[1]}


def _batch(pol, seed=1, n=3, n_demos=2):
    rng = np.random.default_rng(seed)
    prompts = [pol.builder.build(INSTR[0], _window(rng), [_window(rng) for _ in range(n_demos)], True)
               for _ in range(n)]
    return pol.encode_prompts(prompts), prompts


@pytest.fixture(scope="module")
def policy():
    return QwenTextActionPolicy.create(CFG, _stats(), INSTR, seed=0)


@pytest.fixture(scope="module")
def saved(policy, tmp_path_factory):
    return policy.save(tmp_path_factory.mktemp("qwen") / "checkpoint")


def test_backend_config_rejects_bad_values():
    with pytest.raises(ValueError, match="dtype"):
        QwenBackendConfig(dtype="fp8")
    with pytest.raises(ValueError, match="device"):
        QwenBackendConfig(device="tpu")
    with pytest.raises(ValueError, match="local directory"):
        QwenBackendConfig(path="https://huggingface.co/Qwen/Qwen3-VL-4B-Instruct")
    with pytest.raises(ValueError, match="flash_attention_2"):
        QwenBackendConfig(attn_implementation="flash_attention_2")


def test_tokenizer_and_prompt_expansion(policy):
    pol, v = policy, policy.vocab
    assert pol.tokenizer.convert_tokens_to_ids(v.tokens) == list(range(len(v)))  # WordLevel over our ids
    text = "grasp the red cube"
    assert pol.tokenizer(text, add_special_tokens=False)["input_ids"] == v.word_ids(text)
    hc = pol.model.config
    assert hc.text_config.num_hidden_layers == 2 and hc.text_config.hidden_size == 64
    batch, prompts = _batch(pol)
    n_img = {c: pol.image_tokens[c] for c in CFG.cameras}
    assert n_img == {"overhead": 4, "wrist_left": 1, "wrist_right": 1}  # 32x32 and 16x16 px, patch 8, merge 2
    for b, p in enumerate(prompts):
        ids, mm = batch.input_ids[b], batch.mm_token_type_ids[b]
        W = p.n_windows
        assert int((ids == hc.vision_start_token_id).sum()) == W * len(CFG.cameras)
        assert int((ids == hc.image_token_id).sum()) == W * sum(n_img.values())
        assert torch.equal(mm.bool(), ids == hc.image_token_id)
        s, n = batch.target_start[b], batch.n_targets[b]
        assert s + n == int(batch.attention_mask[b].sum())
        np.testing.assert_array_equal(ids[s: s + n].numpy(), p.ids[p.target_start:])  # identity map of numbers
    assert batch.image_grid_thw.shape == (3 * 3 * len(CFG.cameras), 3)
    assert batch.pixel_values.shape[0] == int(batch.image_grid_thw.prod(-1).sum())
    # a training batch of the shared pipeline (batching.collate / make_batch) encodes to the same inputs
    from models.policy.batching import Batch, collate

    ids, images = collate(prompts, v.pad_id, CFG.cameras)
    again = pol.encode_batch(Batch(ids, images, [p.target_start for p in prompts], [p.n_targets for p in prompts],
                                   [0, 1, 2], [[], [], []]))
    for f in ("input_ids", "attention_mask", "mm_token_type_ids", "pixel_values", "image_grid_thw"):
        assert torch.equal(getattr(again, f), getattr(batch, f)), f
    assert again.target_start == batch.target_start


def test_save_load_gives_identical_logits_and_chunks(policy, saved):
    assert (saved / META).is_file() and (saved / "tokenizer.json").is_file()
    assert (saved / "preprocessor_config.json").is_file()
    again = QwenTextActionPolicy.from_checkpoint(QwenBackendConfig(path=str(saved)))
    batch, _ = _batch(policy)
    with torch.no_grad():
        a, _ = policy.forward(batch)
        b, _ = again.forward(batch)
    assert torch.equal(a, b)
    rng = np.random.default_rng(5)
    obs, demos = _obs(rng), [_window(rng) for _ in range(2)]
    assert policy.infer(obs, demos)["text"] == again.infer(obs, demos)["text"]


def test_target_action_masking_step(tmp_path):
    pol = QwenTextActionPolicy.create(CFG, _stats(), INSTR, seed=1)
    batch, _ = _batch(pol, seed=2, n=4)
    inputs, targets, masked = pol.mask(batch, np.random.default_rng(0))
    assert masked.any()
    T = batch.input_ids.shape[1]
    for b in range(4):
        tpos = np.arange(batch.target_start[b], batch.target_start[b] + batch.n_targets[b])
        outside = np.setdiff1d(np.arange(T), tpos)
        assert not masked[b, outside].any()
        assert torch.equal(inputs[b, outside], batch.input_ids[b, outside])
        assert torch.all(inputs[b, masked[b]] == pol.mask_id)
        has = torch.nonzero(targets[b] != IGNORE).ravel().numpy() + 1
        np.testing.assert_array_equal(has, np.setdiff1d(tpos, torch.nonzero(masked[b]).ravel().numpy()))
    # our loss == transformers' own causal-LM loss with labels -100 at masked and non-target positions
    labels = torch.full_like(batch.input_ids, -100)
    for b in range(4):
        s, n = batch.target_start[b], batch.n_targets[b]
        labels[b, s: s + n] = batch.input_ids[b, s: s + n]
    labels[masked] = -100
    with torch.no_grad():
        logits, loss = pol.forward(batch, inputs, targets)
        hf_loss = pol.model(**batch.model_inputs(inputs), labels=labels, use_cache=False).loss
    torch.testing.assert_close(loss, hf_loss.float(), rtol=1e-5, atol=1e-6)
    # what the model predicts for a masked position takes no part in the loss
    shifted = torch.zeros_like(masked)
    shifted[:, :-1] = masked[:, 1:]
    noisy = logits.clone()
    noisy[shifted] = torch.randn_like(noisy[shifted]) * 50
    l2 = torch.nn.functional.cross_entropy(noisy.reshape(-1, noisy.size(-1)), targets.reshape(-1), ignore_index=IGNORE)
    torch.testing.assert_close(loss, l2)
    # one optimisation step runs, its loss is finite and the weights move
    before = [p.detach().clone() for p in pol.model.parameters()]
    opt = torch.optim.AdamW(pol.model.parameters(), lr=1e-3)
    out = pol.training_step(batch, opt, np.random.default_rng(0))
    assert np.isfinite(out["loss"]) and out["n_masked"] == int(masked.sum()) and out["n_loss"] > 0
    assert out["loss"] == pytest.approx(float(loss), rel=1e-5)  # the head-on-targets-only path: the same loss
    assert any(not torch.equal(a, b) for a, b in zip(before, pol.model.parameters()))


def test_constrained_generation_parses_and_matches_generate(policy):
    rng = np.random.default_rng(3)
    for n in range(CFG.max_context + 1):
        obs = _obs(rng)
        demos = [_window(rng) for _ in range(n)]
        out = policy.infer(obs, demos)
        res = policy.codec.decode_actions(out["text"])
        assert res.exact, res
        assert out["actions"].shape == (CFG.text.chunk_len, 14) and out["actions"].dtype == np.float32
        np.testing.assert_allclose(out["actions"], res.actions)
        assert 0 < out["confidence_min"] <= out["confidence"] <= out["confidence_near"] <= 1
        assert out["n_context"] == n
    inputs = policy.prompt_inputs(obs, demos).model_inputs()
    inputs.pop("attention_mask")
    levels = generate_numbers_hf_generate(policy.model, inputs, policy.n_numbers, policy.number_ids, policy.pad_id)
    assert " ".join(map(str, levels)) == out["text"]  # our KV-cache loop == transformers' generate
    with pytest.raises(ValueError, match="proprio"):
        policy.infer({**obs, "proprio": np.zeros(7)})
    with pytest.raises(ValueError, match="at most"):
        policy.infer(obs, [_window(rng) for _ in range(CFG.max_context + 1)])


def test_tiny_qwen_learns_a_chunk():
    """Memorise one prompt's chunk: the loss falls well below its start and the decoder reproduces the chunk."""
    pol = QwenTextActionPolicy.create(CFG, _stats(), INSTR, seed=0)
    rng = np.random.default_rng(7)
    q, demos = _window(rng), [_window(rng)]
    batch = pol.encode_prompts([pol.builder.build(INSTR[0], q, demos, True)])
    opt = torch.optim.AdamW(pol.model.parameters(), lr=1e-2)
    losses = [pol.training_step(batch, opt, None)["loss"] for _ in range(40)]
    assert losses[-1] < 0.2 * losses[0], losses[::8]
    obs = {"images": q.images, "proprio": q.proprio, "instruction": INSTR[0], "subtask_instruction": INSTR[1]}
    pred = np.array(pol.infer(obs, demos)["text"].split(), int).reshape(CFG.text.chunk_len, 14)
    np.testing.assert_array_equal(pred, pol.codec.to_bins(q.actions[: CFG.text.chunk_len]))


def test_from_base_adds_the_policy_tokens(tmp_path):
    """A base checkpoint with a byte-level BPE tokenizer of its own (like Qwen's): our numbers and markers become
    new single tokens, words stay the tokenizer's pieces, and the fine-tuning checkpoint round-trips."""
    from tokenizers import ByteLevelBPETokenizer
    from transformers import PreTrainedTokenizerFast, Qwen3VLForConditionalGeneration

    from models.policy.qwen_tokens import QWEN_SPECIALS

    bpe = ByteLevelBPETokenizer()
    bpe.train_from_iterator(["grasp the cube and lift it", "open the drawer", "the red cube"] * 20, vocab_size=300,
                            min_frequency=1, special_tokens=["<|endoftext|>", *QWEN_SPECIALS], show_progress=False)
    tok = PreTrainedTokenizerFast(tokenizer_object=bpe._tokenizer, pad_token="<|endoftext|>")
    base = tmp_path / "base"
    torch.manual_seed(0)
    Qwen3VLForConditionalGeneration(tiny_config(tok)).save_pretrained(base)
    tok.save_pretrained(base)
    n_base = len(tok)
    pol = QwenTextActionPolicy.from_base(QwenBackendConfig(path=str(base)), CFG, _stats(), INSTR)
    assert len(pol.tokenizer) > n_base and pol.model.config.text_config.vocab_size == len(pol.tokenizer)
    assert all(len(pol.map[pol.vocab.number_offset + lvl]) == 1 for lvl in range(CFG.text.bins))
    assert pol.map[pol.vocab.ids["grasp"]] == tok(" grasp", add_special_tokens=False)["input_ids"]
    emb = pol.model.get_input_embeddings().weight
    torch.testing.assert_close(emb[n_base:], emb[:n_base].mean(0).expand(len(emb) - n_base, -1))
    rng = np.random.default_rng(0)
    obs, demos = _obs(rng), [_window(rng)]
    out = pol.infer(obs, demos)
    assert pol.codec.decode_actions(out["text"]).exact
    again = QwenTextActionPolicy.from_checkpoint(str(pol.save(tmp_path / "ck")))
    assert again.infer(obs, demos)["text"] == out["text"]
    with pytest.raises(ckpt.CheckpointError, match="from_base"):
        QwenTextActionPolicy.from_checkpoint(str(base))  # a base model is not a saved policy


def test_missing_or_corrupt_checkpoints_raise_clear_errors(saved, tmp_path):
    load = QwenTextActionPolicy.from_checkpoint
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint directory"):
        load(str(tmp_path / "nowhere"))
    with pytest.raises(ckpt.CheckpointError, match="path is None"):
        load(QwenBackendConfig())

    def copy(name):
        d = tmp_path / name
        shutil.copytree(saved, d)
        return d

    d = copy("no_config")
    (d / "config.json").unlink()
    with pytest.raises(ckpt.CheckpointError, match="config.json: missing"):
        load(str(d))
    d = copy("bad_meta")
    (d / META).write_text("{not json")
    with pytest.raises(ckpt.CheckpointError, match="corrupt JSON"):
        load(str(d))
    d = copy("bad_config")
    (d / "config.json").write_text(json.dumps({"model_type": "gpt2"}))
    with pytest.raises(ckpt.CheckpointError, match="expected 'qwen3_vl'"):
        load(str(d))
    d = copy("flipped")
    w = d / "model.safetensors"
    raw = bytearray(w.read_bytes())
    raw[-100] ^= 0xFF  # one flipped byte inside a tensor: loads fine, so only the hash can tell
    w.write_bytes(bytes(raw))
    with pytest.raises(ckpt.CheckpointError, match="corrupt"):
        load(str(d))
    d = copy("truncated")
    w = d / "model.safetensors"
    w.write_bytes(w.read_bytes()[: 1000])
    with pytest.raises(ckpt.CheckpointError, match="cannot load the weights"):
        load(QwenBackendConfig(path=str(d), verify_weights=False))
    d = copy("no_weights")
    (d / "model.safetensors").unlink()
    with pytest.raises(ckpt.CheckpointError, match="no \\*.safetensors"):
        load(str(d))

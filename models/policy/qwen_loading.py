"""Reading a local Qwen3-VL model directory for ``qwen_backend``: its config, its weights (checked against the SHA-256s
our metadata lists), the base checkpoint's image normalisation, and rows for the tokens we add. Nothing is downloaded:
every path is local, every failure a ``CheckpointError`` that names the file.

    config = read_hf_config(path)                         # model_type must be qwen3_vl
    verify_weights(path, meta["weights_sha256"], META)    # before loading a checkpoint of ours
    model = load_model(path, backend, config)
"""

from __future__ import annotations

import json
from pathlib import Path

import torch

from models.policy import checkpoint as ckpt
from models.policy.configuration_qwen import QwenBackendConfig
from models.policy.qwen_tokens import require_transformers


def torch_dtype(name: str) -> torch.dtype:
    return {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}[name]


def local_dir(backend: QwenBackendConfig) -> Path:
    if backend.path is None:
        raise ckpt.CheckpointError("QwenBackendConfig.path is None: give the local checkpoint directory")
    path = Path(backend.path)
    if not path.is_dir():
        raise ckpt.CheckpointError(f"{path}: no checkpoint directory (a local path; nothing is downloaded)")
    return path


def read_hf_config(path: Path):
    hf = require_transformers()
    f = path / "config.json"
    if not f.is_file():
        raise ckpt.CheckpointError(f"{f}: missing (not a Hugging Face model directory)")
    try:
        config = hf.AutoConfig.from_pretrained(path, local_files_only=True)
    except Exception as e:  # noqa: BLE001 - JSON errors, unknown model types, strict-dataclass errors
        raise ckpt.CheckpointError(f"{f}: unreadable model config ({type(e).__name__}: {e})") from None
    if getattr(config, "model_type", None) != "qwen3_vl":
        raise ckpt.CheckpointError(f"{f}: model_type {getattr(config, 'model_type', None)!r}, expected 'qwen3_vl'")
    return config


@torch.no_grad()
def init_new_rows(model, n_old: int, n_new: int) -> None:
    """Rows n_old..n_new of the input and output embeddings ← the mean of rows 0..n_old."""
    if n_new <= n_old:
        return
    for emb in {id(m.weight): m for m in (model.get_input_embeddings(), model.get_output_embeddings())}.values():
        emb.weight[n_old:n_new] = emb.weight[:n_old].float().mean(0).to(emb.weight.dtype)


def base_normalisation(path: Path) -> tuple | None:
    """(image_mean, image_std) of a base checkpoint's preprocessor_config.json, if it has one."""
    try:
        d = json.loads((path / "preprocessor_config.json").read_text())
        return tuple(d["image_mean"]), tuple(d["image_std"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def verify_weights(path: Path, expected: dict, listed_in: str) -> None:
    files = sorted(f.name for f in path.glob("*.safetensors"))
    if not files:
        raise ckpt.CheckpointError(f"{path}: no *.safetensors weights")
    if sorted(expected) != files:
        raise ckpt.CheckpointError(f"{path}: weight files {files} are not the ones {listed_in} lists {sorted(expected)}")
    for name in files:
        digest = ckpt._sha256(path / name)
        if digest != expected[name]:
            raise ckpt.CheckpointError(f"{path / name}: corrupt (sha256 {digest[:12]}… but {listed_in} says "
                                       f"{expected[name][:12]}…)")


def load_model(path: Path, backend: QwenBackendConfig, config):
    hf = require_transformers()
    if not list(path.glob("*.safetensors")):
        raise ckpt.CheckpointError(f"{path}: no *.safetensors weights")
    try:
        model, info = hf.Qwen3VLForConditionalGeneration.from_pretrained(
            path, config=config, dtype=torch_dtype(backend.dtype), attn_implementation=backend.attn_implementation,
            local_files_only=True, output_loading_info=True)
    except Exception as e:  # noqa: BLE001 - safetensors, OSError, size mismatches...
        raise ckpt.CheckpointError(f"{path}: cannot load the weights ({type(e).__name__}: {e})") from None
    bad = {k: v for k, v in info.items() if k in ("missing_keys", "unexpected_keys", "mismatched_keys") and v}
    if bad:
        raise ckpt.CheckpointError(f"{path}: weights do not match config.json: "
                                   + "; ".join(f"{k} {sorted(map(str, v))[:5]}" for k, v in bad.items()))
    return model


__all__ = ["base_normalisation", "init_new_rows", "load_model", "local_dir", "read_hf_config", "torch_dtype",
           "verify_weights"]

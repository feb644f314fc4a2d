"""Retriever checkpoints: a folder with the weights (safetensors), the config (JSON) and the provenance (JSON).

    save_checkpoint(embedder, "data/retriever/full/cycle_3", provenance={"command": ..., "metrics": ...})
    emb = load_checkpoint("data/retriever/full/cycle_3")     # CheckpointError if missing, corrupt or mismatched

    <dir>/model.safetensors   trainable weights + the proprio statistics (buffers); MiniLM is not in it (frozen,
                              loaded from its pinned wheel)
    <dir>/config.json         {"format", "retriever": RetrieverConfig, "sha256": of model.safetensors, "tensors": shapes}
    <dir>/provenance.json     command, git commit, data, seeds, metrics — whatever the trainer passes

Written into a temporary sibling folder and renamed into place, so a killed save leaves the previous checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np

from models.retriever.configuration_retriever import PROPRIO_DIM, RetrieverConfig
from models.retriever.embedder import Embedder
from models.retriever.errors import CheckpointError

FORMAT = "icivla-retriever/1"
WEIGHTS, CONFIG, PROVENANCE = "model.safetensors", "config.json", "provenance.json"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def save_checkpoint(embedder: Embedder, path: str | Path, provenance: dict | None = None) -> Path:
    from safetensors.torch import save_file

    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    state = {k: v.detach().contiguous() for k, v in embedder.model.state_dict().items()}
    save_file(state, str(tmp / WEIGHTS))
    meta = {"format": FORMAT, "retriever": embedder.config.to_dict(), "sha256": _sha256(tmp / WEIGHTS),
            "tensors": {k: list(v.shape) for k, v in state.items()}}
    (tmp / CONFIG).write_text(json.dumps(meta, indent=1) + "\n")
    (tmp / PROVENANCE).write_text(json.dumps(provenance or {}, indent=1, default=str) + "\n")
    if path.exists():
        old = path.with_name(f".{path.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        path.rename(old)
        tmp.rename(path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.rename(path)
    return path


def latest_checkpoint(run_dir: str | Path) -> Path | None:
    """The highest ``cycle_N`` checkpoint in a training run dir (None: none there)."""
    run = Path(run_dir)
    found = []
    for p in run.glob("cycle_*") if run.is_dir() else []:
        n = p.name.removeprefix("cycle_")
        if n.isdigit() and (p / WEIGHTS).is_file() and (p / CONFIG).is_file():
            found.append((int(n), p))
    return max(found)[1] if found else None


def read_provenance(path: str | Path) -> dict:
    p = Path(path) / PROVENANCE
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise CheckpointError(f"{p}: unreadable provenance ({e})") from e


def load_checkpoint(path: str | Path, minilm=None, expect_dim: int | None = None) -> Embedder:
    """The ``Embedder`` saved at ``path``. ``expect_dim``: the vector width the caller needs (e.g. the library's)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    path = Path(path)
    for name in (WEIGHTS, CONFIG):
        if not (path / name).is_file():
            raise CheckpointError(f"{path} is not a retriever checkpoint: {name} missing")
    try:
        meta = json.loads((path / CONFIG).read_text())
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path / CONFIG}: not valid JSON ({e})") from e
    if meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: format {meta.get('format')!r}, this code reads {FORMAT!r}")
    try:
        config = RetrieverConfig.from_dict(meta["retriever"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path / CONFIG}: bad retriever config ({e})") from e
    if expect_dim is not None and config.dim != expect_dim:
        raise CheckpointError(f"{path}: embeddings are {config.dim}-d, the library's vector column is {expect_dim}-d")
    if (got := _sha256(path / WEIGHTS)) != meta.get("sha256"):
        raise CheckpointError(f"{path / WEIGHTS}: SHA-256 {got[:12]}… does not match config.json "
                              f"({str(meta.get('sha256'))[:12]}…): the weights are corrupt or from another save")
    try:
        state = load_file(str(path / WEIGHTS))
    except (SafetensorError, OSError, ValueError) as e:
        raise CheckpointError(f"{path / WEIGHTS}: unreadable safetensors ({e})") from e
    emb = Embedder.create(config, np.zeros(PROPRIO_DIM), np.ones(PROPRIO_DIM), minilm=minilm)
    want = emb.model.state_dict()
    missing, unexpected = sorted(set(want) - set(state)), sorted(set(state) - set(want))
    wrong = sorted(k for k in set(want) & set(state) if tuple(want[k].shape) != tuple(state[k].shape))
    if missing or unexpected or wrong:
        raise CheckpointError(f"{path}: weights do not fit the model its config builds (missing {missing[:3]}, "
                              f"unexpected {unexpected[:3]}, wrong shape {wrong[:3]})")
    emb.model.load_state_dict(state)
    emb.model.eval()
    return emb


__all__ = ["CONFIG", "FORMAT", "PROVENANCE", "WEIGHTS", "latest_checkpoint", "load_checkpoint", "read_provenance",
           "save_checkpoint"]

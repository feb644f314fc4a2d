"""Completion-detector checkpoints: one safetensors file holding the weights, the proprio statistics and, in its
metadata, the config and the provenance (command, commit, data, seeds, metrics).

    save_detector(det, "data/planner/detector.safetensors", provenance={...})
    det = load_detector("data/planner/detector.safetensors")   # DetectorCheckpointError if missing or corrupt
    read_detector_provenance(path)

Written to a temporary sibling and renamed into place, so a killed save leaves the previous file.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import torch

from models.planner.configuration_detector import DetectorConfig
from models.planner.detector import CompletionDetector
from models.planner.errors import DetectorCheckpointError
from models.planner.modeling_detector import CompletionNet

FORMAT = "icivla-completion-detector/1"
MEAN, STD = "stats.proprio_mean", "stats.proprio_std"


def save_detector(det: CompletionDetector, path: str | Path, provenance: dict | None = None) -> Path:
    from safetensors.torch import save_file

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {f"net.{k}": v.detach().contiguous() for k, v in det.net.state_dict().items()}
    state[MEAN] = torch.from_numpy(det.proprio_mean.copy())
    state[STD] = torch.from_numpy(det.proprio_std.copy())
    meta = {"format": FORMAT, "config": json.dumps(det.config.to_dict()),
            "provenance": json.dumps(provenance or {}, default=str)}
    tmp = path.with_name(f".{path.name}.tmp")
    save_file(state, str(tmp), metadata=meta)
    os.chmod(tmp, 0o644)
    os.replace(tmp, path)
    return path


def _read(path: Path):
    from safetensors import SafetensorError, safe_open

    if not path.is_file():
        raise DetectorCheckpointError(f"no completion-detector checkpoint at {path} (train one with "
                                      f"`icivla planner train`)")
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        raise DetectorCheckpointError(f"{path}: not a readable safetensors file ({e})") from e
    if meta.get("format") != FORMAT:
        raise DetectorCheckpointError(f"{path}: format {meta.get('format')!r}, this code reads {FORMAT!r}")
    return meta, tensors


def load_detector(path: str | Path) -> CompletionDetector:
    path = Path(path)
    meta, tensors = _read(path)
    try:
        config = DetectorConfig.from_dict(json.loads(meta["config"]))
        net = CompletionNet(config)
        net.load_state_dict({k.removeprefix("net."): v for k, v in tensors.items() if k.startswith("net.")})
        det = CompletionDetector(net, tensors[MEAN].numpy(), tensors[STD].numpy())
    except (KeyError, ValueError, TypeError, RuntimeError, json.JSONDecodeError) as e:
        raise DetectorCheckpointError(f"{path}: its config or weights do not match this code ({e})") from e
    net.eval()
    return det


def read_detector_provenance(path: str | Path) -> dict:
    meta, _ = _read(Path(path))
    try:
        return json.loads(meta.get("provenance") or "{}")
    except json.JSONDecodeError as e:
        raise DetectorCheckpointError(f"{path}: unreadable provenance ({e})") from e


__all__ = ["FORMAT", "load_detector", "read_detector_provenance", "save_detector"]

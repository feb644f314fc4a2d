"""Training the completion detector: AdamW on binary cross-entropy over ``CompletionData`` samples, with image shifts
and proprio noise, a validation pass every ``eval_every`` steps, the best validation loss's weights kept.

    history = train_detector(det, train, val, DetectorTrainConfig(), progress=bar.update)
"""

from __future__ import annotations

import copy
import math
import time

import numpy as np
import torch

from models.planner.configuration_detector import DetectorTrainConfig
from models.planner.data import CompletionData
from models.planner.detector import CompletionDetector


def _inputs(det: CompletionDetector, data: CompletionData, idx, rng=None, cfg: DetectorTrainConfig | None = None):
    imgs, prop, instr, y = data.batch(idx, rng, cfg.shift_px if (cfg and rng is not None) else 0)
    p = det.proprio_tensor(prop)
    if rng is not None and cfg is not None and cfg.proprio_noise > 0:
        p = p + torch.from_numpy(rng.normal(0.0, cfg.proprio_noise, p.shape).astype(np.float32))
    vec, ids = det.text_tensors(instr)
    return det.image_tensors(imgs), p, vec, ids, torch.from_numpy(y)


@torch.no_grad()
def validate(det: CompletionDetector, data: CompletionData, batch_size: int = 256) -> dict:
    """Mean BCE and accuracy at p = 0.5 over every sample of ``data``."""
    det.net.eval()
    loss, correct = 0.0, 0
    for s in range(0, len(data), batch_size):
        idx = np.arange(s, min(s + batch_size, len(data)))
        logits, l = det.net(*_inputs(det, data, idx))
        loss += float(l) * len(idx)
        correct += int(((logits > 0).float().numpy() == data.labels[idx]).sum())
    return {"loss": loss / len(data), "accuracy": correct / len(data)}


def train_detector(det: CompletionDetector, train: CompletionData, val: CompletionData | None,
                   cfg: DetectorTrainConfig, progress=None, log=None) -> dict:
    """Train ``det`` in place (ending with the best-validation weights when ``val`` is given); the history."""
    torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    opt = torch.optim.AdamW(det.net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay, foreach=True)
    warm = max(1, cfg.steps // 20)  # linear warm-up, then cosine decay to 0
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda i: min(1.0, (i + 1) / warm) * 0.5 * (
        1.0 + math.cos(math.pi * min(i, cfg.steps) / cfg.steps)))
    hist = {"train_loss": [], "val": [], "best": None, "steps": 0, "stopped": "steps"}
    best_state, best_loss, t0, running = None, float("inf"), time.perf_counter(), []
    for step in range(1, cfg.steps + 1):
        det.net.train()
        idx = rng.integers(0, len(train), cfg.batch_size)
        _, loss = det.net(*_inputs(det, train, idx, rng, cfg))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running.append(float(loss.detach()))
        hist["steps"] = step
        if progress:
            progress(1, running[-1])
        over = (time.perf_counter() - t0) / 60 > cfg.max_minutes
        if step % cfg.eval_every == 0 or step == cfg.steps or over:
            hist["train_loss"].append({"step": step, "loss": float(np.mean(running))})
            running = []
            if val is not None:
                v = {"step": step, **validate(det, val)}
                hist["val"].append(v)
                if v["loss"] < best_loss:
                    best_loss, best_state, hist["best"] = v["loss"], copy.deepcopy(det.net.state_dict()), v
                if log:
                    log(f"step {step}: train {hist['train_loss'][-1]['loss']:.4f} val {v['loss']:.4f} "
                        f"acc {v['accuracy']:.3f}")
        if over:
            hist["stopped"] = f"max_minutes ({cfg.max_minutes})"
            break
    if best_state is not None:
        det.net.load_state_dict(best_state)
    det.net.eval()
    hist["train_s"] = round(time.perf_counter() - t0, 1)
    return hist


__all__ = ["train_detector", "validate"]

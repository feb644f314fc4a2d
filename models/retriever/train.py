"""Training by iterative mining: mine with f^(m) → InfoNCE → f^(m+1), until the positives stabilise.

    log = train_retriever(run_dir, embedder, train_set, train_table, MiningConfig(), val=val)
    # run_dir/cycle_0 (the base encoder), cycle_1, ... checkpoints; run_dir/state.json the per-cycle log

Per cycle the log holds: the mining's share of changed positives, the InfoNCE loss (first and last epoch), Recall@K
on validation after the cycle, and wall times. Resumable: after every cycle the checkpoint and ``state.json`` are
written; a rerun with the same settings loads the last checkpoint and continues (settings that differ → MiningError).
Cycle m seeds its sampling with ``seed + m``, so a resumed run draws what an uninterrupted one would.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from models.retriever.checkpoint import load_checkpoint, save_checkpoint
from models.retriever.configuration_retriever import MiningConfig
from models.retriever.data import DemoSet
from models.retriever.dtw import dtw_pairs
from models.retriever.embedder import Embedder
from models.retriever.errors import MiningError
from models.retriever.evaluate import RecallBench, cosine_rank
from models.retriever.features import FeatureTable
from models.retriever.mining import Mined, fraction_changed, mine, should_stop
from models.retriever.modeling_retriever import ContrastiveTargets

STATE = "state.json"


@dataclass
class Validation:
    """Validation queries and the library they are ranked against (Recall@K after each cycle)."""

    bench: RecallBench
    q_table: FeatureTable
    lib_table: FeatureTable

    def recall(self, embedder: Embedder) -> dict:
        q = embedder.embed_table(self.q_table)
        lib = embedder.embed_table(self.lib_table)
        return self.bench.score(cosine_rank(q, lib, self.bench.max_k))


def in_batch_mask(ds: DemoSet, anchors: np.ndarray, positives: np.ndarray, positive_cost: np.ndarray | None,
                  gap: float) -> torch.Tensor:
    """(B, B): may anchor i use anchor j's positive as a negative? Never its own (the diagonal) nor the item that
    is its own positive. With DTW costs (``positive_cost``: each anchor's DTW to its positive): only items whose DTW
    to anchor i exceeds that of i's positive — anything at least as close would be as good a match, a false
    negative. Same-subtask items of a similar phase from other episodes stay in as negatives when they are
    farther: they are what teaches the encoder fine geometry (where the cube is), not just the phase.
    Without DTW (the no_dtw ablation must not use it): items of i's subtask within ``gap`` of its phase are left out."""
    b = len(anchors)
    if positive_cost is not None:
        ia, ib = np.repeat(anchors, b), np.tile(positives, b)
        cost = dtw_pairs(ds.waypoints, ds.waypoints, ia, ib).reshape(b, b)
        ok = cost > positive_cost[:, None]
    else:
        pa, pp = anchors[:, None], positives[None, :]
        ok = ~((ds.subtask[pa] == ds.subtask[pp]) & (np.abs(ds.phase[pa] - ds.phase[pp]) < gap))
    ok &= positives[:, None] != positives[None, :]
    np.fill_diagonal(ok, False)
    return torch.from_numpy(ok)


def train_cycle(embedder: Embedder, table: FeatureTable, ds: DemoSet, mined: Mined, cfg: MiningConfig,
                rng: np.random.Generator, progress=None) -> list[float]:
    """``epochs_per_cycle`` passes of InfoNCE over the usable anchors. Returns the mean loss of each epoch."""
    model = embedder.model
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=cfg.lr,
                            weight_decay=cfg.weight_decay)
    anchors = np.nonzero(mined.usable)[0]
    if not len(anchors):
        raise MiningError("no anchor has both a positive and a negative: too little data for mining")
    losses = []
    for _ in range(cfg.epochs_per_cycle):
        bank = torch.from_numpy(embedder.embed_table(table)) if cfg.negatives_from_bank else None
        model.train()
        order = rng.permutation(anchors)
        total, steps = 0.0, 0
        for s in range(0, len(order), cfg.batch_size):
            a = order[s:s + cfg.batch_size]
            if len(a) < 2:
                continue
            p, neg = mined.positive[a], mined.negatives[a]
            mask = torch.from_numpy(neg >= 0)
            safe = np.where(neg >= 0, neg, 0)
            negs = bank[safe] if bank is not None else table.inputs(safe.reshape(-1))
            targets = ContrastiveTargets(
                positives=table.inputs(p), negatives=negs, negatives_mask=mask, tau=cfg.tau,
                in_batch_mask=in_batch_mask(ds, a, p, None if cfg.no_dtw else mined.positive_cost[a], cfg.phase_gap)
                if cfg.in_batch_negatives else None)
            _, loss = model(table.inputs(a), targets)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            total += float(loss.detach())
            steps += 1
            if progress:
                progress(len(a))
        losses.append(total / max(steps, 1))
    model.eval()
    return losses


def _settings(embedder: Embedder, cfg: MiningConfig, ds: DemoSet) -> dict:
    """What a resumed run must share with the run it continues (a run may be extended to more cycles)."""
    c = cfg.to_dict()
    for k in ("threads", "max_cycles", "epsilon", "recall_ks"):  # these only decide when to stop / what to log
        c.pop(k)
    return {"retriever": embedder.config.to_dict(), "mining": c, "anchors": len(ds),
            "anchor_ids_head": ds.ids[:3], "anchor_ids_tail": ds.ids[-3:]}


def train_retriever(run_dir: str | Path, embedder: Embedder, ds: DemoSet, table: FeatureTable, cfg: MiningConfig,
                    val: Validation | None = None, provenance: dict | None = None, overwrite: bool = False,
                    progress=None, log=print) -> dict:
    """Run (or continue) mining cycles into ``run_dir``. Returns the state: {"cycles": [...], "stopped": reason}.

    ``progress(event, **info)`` is called with "mine", "train" (anchors done) and "cycle" events."""
    torch.set_num_threads(cfg.threads)
    run = Path(run_dir)
    settings = _settings(embedder, cfg, ds)
    state_path = run / STATE
    if state_path.exists() and not overwrite:
        state = json.loads(state_path.read_text())
        if state["settings"] != settings:
            raise MiningError(f"{run} holds a run with other settings; pass a new run dir or overwrite=True")
        done = state["completed"]
        if done:
            embedder = load_checkpoint(run / f"cycle_{done}", minilm=embedder.text.model)
        log(f"resuming {run} after cycle {done}")
    else:
        run.mkdir(parents=True, exist_ok=True)
        state = {"settings": settings, "completed": 0, "cycles": [], "stopped": None}
        base = {"cycle": 0, "recall": val.recall(embedder) if val else None}
        state["base"] = base
        save_checkpoint(embedder, run / "cycle_0", {**(provenance or {}), "cycle": 0, "metrics": base})
        state_path.write_text(json.dumps(state, indent=1) + "\n")
    prev = np.load(run / f"positives_{state['completed'] - 1}.npy") if state["completed"] else None
    state["stopped"] = None
    while True:
        m = state["completed"]
        t0 = time.perf_counter()
        if cfg.freeze_cnn_after is not None and m >= cfg.freeze_cnn_after and table.image_features is None:
            embedder.model.freeze_cnns()  # cycles m+1.. train the heads over the CNN outputs of cycle m's encoder
            table = embedder.with_image_features(table)
            log(f"CNNs frozen after cycle {m}: their outputs cached ({time.perf_counter() - t0:.1f} s)")
        emb = embedder.embed_table(table)
        embed_s = time.perf_counter() - t0
        mined = mine(emb, ds, cfg, np.random.default_rng(cfg.seed + m))
        np.save(run / f"positives_{m}.npy", mined.positive)
        changed = fraction_changed(prev, mined.positive) if prev is not None else None
        if progress:
            progress("mine", cycle=m, changed=changed)
        reason = should_stop(changed, m, cfg)
        if state["cycles"]:
            state["cycles"][-1]["changed_next"] = changed  # what the mining after that cycle found
        if reason:
            state["stopped"] = reason
            state_path.write_text(json.dumps(state, indent=1) + "\n")
            log(f"stop after cycle {m}: {reason}")
            return state
        losses = train_cycle(embedder, table, ds, mined, cfg, np.random.default_rng(cfg.seed + 1000 + m),
                             progress=(lambda n: progress("train", cycle=m + 1, n=n)) if progress else None)
        recall = val.recall(embedder) if val else None
        entry = {"cycle": m + 1, "changed": changed, "loss_first_epoch": losses[0], "loss_last_epoch": losses[-1],
                 "losses": losses, "recall": recall, "usable_anchors": int(mined.usable.sum()),
                 "mean_positive_dtw": float(np.nanmean(np.where(mined.positive >= 0, mined.positive_cost, np.nan)))
                 if not cfg.no_dtw else None,
                 "wall_s": round(time.perf_counter() - t0, 2), "embed_s": round(embed_s, 2),
                 "cnns_frozen": embedder.model.cnns_frozen,
                 "mine_timings_s": {k: round(v, 3) for k, v in mined.timings.items()}, **(
                     {"mine_info": mined.info} if mined.info else {})}
        save_checkpoint(embedder, run / f"cycle_{m + 1}", {**(provenance or {}), "cycle": m + 1, "metrics": entry})
        state["cycles"].append(entry)
        state["completed"] = m + 1
        state_path.write_text(json.dumps(state, indent=1) + "\n")
        r1 = f", R@1 {recall['recall@1']:.1f}" if recall else ""
        log(f"cycle {m + 1}: loss {losses[0]:.3f} → {losses[-1]:.3f}, changed "
            f"{'-' if changed is None else f'{changed:.1%}'}{r1}, {entry['wall_s']:.0f} s")
        if progress:
            progress("cycle", cycle=m + 1, entry=entry)
        prev = mined.positive


__all__ = ["STATE", "Validation", "in_batch_mask", "train_cycle", "train_retriever"]

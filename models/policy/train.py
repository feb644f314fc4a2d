"""Train the text-action policy (its command line, ``icivla policy train --variant V``, is ``train_cli.py``).

    run = train(TrainConfig.default("full"), PolicyConfig(), train_cache, pool_cache, val_cache, out_dir)

Variants (same backbone, data, partitions and optimisation; only context and masking differ):

    full          context from the provider + Target Action Masking
    naive-icl     context, no masking (the paper's "VLA-0 w/ Naive ICL")
    no-context    no demos (VLA-0 style; VLA-0 itself masks its targets, so masking stays on)
    no-dtw        full with the retriever's "without DTW" contexts       (needs the RD-Encoder)
    no-semantic   full with the retriever's "without semantic filter"    (needs the RD-Encoder)

``--retriever DIR`` (a retriever checkpoint or run dir) gives ``full`` and ``naive-icl`` the RD-Encoder's contexts
(``retriever``, ``retriever_contexts.py``) and is required by ``no-dtw`` / ``no-semantic``; without it ``full`` and
``naive-icl`` fall back to ``phase-nn`` (same-subtask nearest neighbours by phase from other episodes,
``contexts.py``). ``--context`` picks another provider. The retriever's checkpoint and SHA-256 go into the run's
provenance and fingerprint.

Optimisation: AdamW (weight decay 0.01 on matrices, none on biases, norms and embeddings of positions), linear
warm-up, cosine decay to ``min_lr_ratio``. Batches are drawn from an RNG seeded by (seed, step), so a run killed
at any point and started again with the same arguments continues from its last checkpoint on the same data stream
(``<out>/checkpoint``, written atomically every ``ckpt_every`` steps with the optimizer state).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from models.policy import checkpoint as ckpt
from models.policy.action_frame import fit_frame_stats
from models.policy.action_reference import fit_residual_bounds
from models.policy.batching import make_batch
from models.policy.configuration_policy import PolicyConfig
from models.policy.contexts import make_provider
from models.policy.data import WindowCache
from models.policy.masking import mask_targets
from models.policy.policy import TextActionPolicy, fit_goal_bounds
from models.policy.prompt import PromptVocab
from models.policy.variants import VARIANTS, add_arguments
from models.policy.vision_pretrain import VisionPretrainConfig, pretrain_tower
from models.policy.warm_start import warm_start
from models.normalization import NormStats

CONTEXT_POOLS = ("library", "policy_train")
# TrainConfig fields that resumable runs may predate, with their defaults (left out of the fingerprint there)
LATER_FIELDS = {"rerank_top_k": 0, "context_pool": "library", "context_draw": 2, "context_episodes": 1.0}


@dataclass
class TrainConfig:
    """Args:
    variant: one of VARIANTS.
    context: context provider name (None: the variant's default).
    context_sizes: N_e is drawn per batch from these (uniformly). Mostly 3 (the paper's default), with 0..5 mixed
        in so the fixed policy accepts any 0..max_context demos at inference. no-context forces (0,).
    steps, batch_size: optimisation length; one step = one batch of query windows.
    lr, min_lr_ratio, warmup: peak learning rate, the cosine floor (× lr), linear warm-up steps.
    weight_decay: AdamW decay of weight matrices (the paper: 0.01).
    grad_clip: global gradient-norm clip (0: off).
    seed: parameters, data stream and masks all derive from it.
    ckpt_every, eval_every, eval_batches: checkpoint / validation cadence [steps] and validation size [batches].
    threads: torch intra-op threads (NOTES: under load from other processes 2 threads slowed 3-10x).
    vision_pretrain_steps: before step 0, pretrain the image tower this many steps on the windows' hindsight goals
        (``vision_pretrain.py``; 0: off). Needs a training cache with goals. With ``init_from`` the checkpoint's
        tower goes on pretraining (a fresh head) on this run's windows, e.g. on more scenes than it first saw.
    vision_start_weight: the pretraining's draw weight of episode-start windows (``VisionPretrainConfig.start_weight``).
    tower_lr_scale: the image tower's learning rate is ``lr`` × this during policy training (0: the tower is frozen,
        e.g. to keep what vision pretraining taught it; its backward pass is then skipped too).
    init_from: a policy checkpoint dir to start from instead of a fresh initialisation (``warm_start``): its weights,
        vocabulary and statistics, a fresh optimizer and schedule. What a pretrained VLM is to the paper's
        fine-tuning: e.g. the full variant fine-tuned from a no-context run, against the no-context run trained on
        for the same steps. Its path and weights' SHA-256 enter the run's fingerprint and provenance.
    rerank_top_k: with an RD-Encoder context, its K best candidates by cosine are re-ranked by observation distance
        (small images + proprio, ``ObservationDistance``); 0: by cosine alone. The closed loop re-ranks the same
        way (``trained_rerank`` reads it from the provenance).
    context_pool: where the training contexts come from: "library" (the library partition's windows) or
        "policy_train" (the training windows themselves, other episodes only: 40x more scenes than a 60-episode
        library, so the nearest demo is often nearly the query's own scene and copying it pays).
    context_draw: RD-Encoder contexts: each query's n demos are drawn from its best ``context_draw`` × n
        (2: some variety; 1: always the best n, the nearest one right before the query).
    context_episodes: RD-Encoder contexts: each query's candidates come from a random share of the pool's
        episodes, log-uniform in [context_episodes, 1] (1: all of them). With contexts from a 2,400-episode
        policy_train pool, 0.025 also shows the neighbours of a 60-episode library (``RetrieverNeighbours``).
    """

    variant: str = "full"
    context: str | None = None
    context_sizes: tuple[int, ...] = (0, 1, 2, 3, 3, 3, 3, 4, 5)
    steps: int = 2400
    batch_size: int = 16
    lr: float = 1e-3
    min_lr_ratio: float = 0.1
    warmup: int = 100
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    seed: int = 0
    ckpt_every: int = 100
    eval_every: int = 200
    eval_batches: int = 4
    threads: int = 2
    vision_pretrain_steps: int = 0
    vision_start_weight: float = 1.0
    tower_lr_scale: float = 1.0
    init_from: str | None = None
    rerank_top_k: int = 0
    context_pool: str = "library"
    context_draw: int = 2
    context_episodes: float = 1.0

    def __post_init__(self):
        if self.context_draw < 1:
            raise ValueError(f"context_draw must be >= 1, got {self.context_draw}")
        if not 0.0 < self.context_episodes <= 1.0:
            raise ValueError(f"context_episodes must be in (0, 1], got {self.context_episodes}")
        if self.rerank_top_k < 0 or self.context_pool not in CONTEXT_POOLS:
            raise ValueError(f"rerank_top_k must be >= 0 and context_pool one of {CONTEXT_POOLS}, got "
                             f"{self.rerank_top_k}, {self.context_pool!r}")
        if self.variant not in VARIANTS:
            raise ValueError(f"variant must be one of {sorted(VARIANTS)}, got {self.variant!r}")
        self.context_sizes = tuple(int(n) for n in self.context_sizes)
        if VARIANTS[self.variant]["context"] is None:
            self.context_sizes = (0,)
        if not self.context_sizes or min(self.context_sizes) < 0:
            raise ValueError(f"context_sizes must be non-empty and >= 0, got {self.context_sizes}")
        if self.steps < 1 or self.batch_size < 1:
            raise ValueError("steps and batch_size must be >= 1")
        if not 0 < self.lr < 1 or not 0 <= self.min_lr_ratio <= 1 or self.warmup < 0:
            raise ValueError("need 0 < lr < 1, 0 <= min_lr_ratio <= 1, warmup >= 0")
        if self.ckpt_every < 1 or self.eval_every < 1 or self.eval_batches < 0 or self.threads < 1:
            raise ValueError("ckpt_every, eval_every, threads must be >= 1 and eval_batches >= 0")
        if self.vision_start_weight <= 0 or self.tower_lr_scale < 0:
            raise ValueError("vision_start_weight must be > 0 and tower_lr_scale >= 0")
        if self.init_from is not None:
            self.init_from = str(self.init_from)

    @property
    def context_name(self) -> str | None:
        return self.context if self.context is not None else VARIANTS[self.variant]["context"]

    @property
    def mask(self) -> bool:
        return VARIANTS[self.variant]["mask"]

    @classmethod
    def baby(cls, variant: str = "full") -> "TrainConfig":
        return cls(variant=variant, context_sizes=(0, 1, 2, 2, 3), steps=300, batch_size=8, lr=3e-3, warmup=20,
                   ckpt_every=50, eval_every=100, eval_batches=2, threads=1)

    @classmethod
    def default(cls, variant: str = "full") -> "TrainConfig":
        return cls(variant=variant)

    @classmethod
    def named(cls, name: str, variant: str) -> "TrainConfig":
        makers = {"baby": cls.baby, "default": cls.default}
        if name not in makers:
            raise ValueError(f"train config must be one of {sorted(makers)}, got {name!r}")
        return makers[name](variant)


def lr_at(step: int, tc: TrainConfig) -> float:
    if step < tc.warmup:
        return tc.lr * (step + 1) / tc.warmup
    t = (step - tc.warmup) / max(1, tc.steps - tc.warmup)
    return tc.lr * (tc.min_lr_ratio + (1 - tc.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(t, 1.0))))


def make_optimizer(model: torch.nn.Module, tc: TrainConfig) -> torch.optim.AdamW:
    """AdamW over weight matrices (decayed) and the rest; the image tower's groups carry ``lr_scale`` =
    ``tc.tower_lr_scale`` (a frozen tower, scale 0, is left out and stops requiring gradients)."""
    groups = {}  # (decay?, tower?) -> params
    for name, p in model.named_parameters():
        tower = name.startswith("tower.")
        if tower and tc.tower_lr_scale == 0:
            p.requires_grad_(False)
            continue
        groups.setdefault((p.dim() >= 2 and "wpe" not in name, tower and tc.tower_lr_scale != 1), []).append(p)
    return torch.optim.AdamW([{"params": ps, "weight_decay": tc.weight_decay if decay else 0.0,
                               "lr_scale": tc.tower_lr_scale if tower else 1.0}
                              for (decay, tower), ps in sorted(groups.items(), reverse=True)],
                             lr=tc.lr, betas=(0.9, 0.95))


@dataclass
class Run:
    """What a finished (or resumed-and-finished) run reports."""

    out_dir: Path
    steps: int
    resumed_from: int
    train_loss: list[tuple[int, float]] = field(default_factory=list)
    val: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    vision_pretrain: dict | None = None


def _fingerprint(tc: TrainConfig, cfg: PolicyConfig, data: dict) -> dict:
    t = asdict(tc) | {"threads": None}
    for k, v in LATER_FIELDS.items():  # added after runs were trained: at their default they leave it as it was
        if t[k] == v:
            del t[k]
    return {"train_config": t, "policy_config": cfg.to_dict(), "data": data}


@torch.no_grad()
def evaluate(policy: TextActionPolicy, queries: WindowCache, pool: WindowCache | None, provider, tc: TrainConfig,
             n_context: int) -> dict:
    """Teacher-forced validation: loss on the target tokens (no masking), and the mean |error| of the argmax
    level at each target position in joint units (a cheap proxy for the decoded chunk's error)."""
    model, cfg = policy.model, policy.cfg
    model.eval()
    losses, errs = [], []
    rng = np.random.default_rng([tc.seed, 99])
    off, bins = policy.vocab.number_offset, cfg.text.bins
    for _ in range(tc.eval_batches):
        idx = rng.choice(len(queries), size=min(tc.batch_size, len(queries)), replace=False)
        b = make_batch(queries, pool, provider, idx, n_context if provider is not None else 0, policy.builder, cfg)
        inputs, targets, _ = mask_targets(b.ids, b.target_start, b.n_targets, policy.vocab.mask_id, None)
        logits, loss = model(inputs, b.images, targets, lengths=b.lengths)
        losses.append(float(loss))
        for j in range(len(idx)):
            s, n = b.target_start[j] + policy.n_goal, b.n_targets[j] - policy.n_goal  # the chunk after any goal
            pred = logits[j, s - 1: s - 1 + n, off: off + bins].argmax(-1).numpy().reshape(cfg.text.chunk_len, -1)
            true = b.ids[j, s: s + n].numpy().reshape(cfg.text.chunk_len, -1) - off
            errs.append(np.abs(policy.codec.from_bins(pred) - policy.codec.from_bins(true)).mean(0))
    model.train()
    e = np.mean(errs, 0) if errs else np.zeros(cfg.text.dims)
    return {"val_loss": float(np.mean(losses)) if losses else float("nan"), "tf_action_mae": float(e.mean()),
            "tf_action_mae_per_dim": e.tolist()}


def _pretrain(policy: TextActionPolicy, tc: TrainConfig, train_cache: WindowCache, val_cache: WindowCache | None,
              progress: bool) -> dict:
    vp_val = val_cache if val_cache is not None and val_cache.goal is not None else None
    return pretrain_tower(policy.model.tower, train_cache, vp_val, VisionPretrainConfig(
        steps=tc.vision_pretrain_steps, seed=tc.seed, start_weight=tc.vision_start_weight), progress)


def _fit_residuals(stats: NormStats, provider, train_cache: WindowCache, pool: WindowCache | None,
                   cfg: PolicyConfig, seed: int, n: int = 2048) -> NormStats:
    """``stats`` with the bounds of ``action_reference="demo"`` residuals: up to ``n`` training windows' chunks
    minus their nearest context's (the provider's best one, the demo a prompt puts last)."""
    if provider is None or pool is None:
        raise ValueError('action_reference="demo" needs a variant with retrieved context (and its pool)')
    k = cfg.text.chunk_len
    rng = np.random.default_rng([seed, 7])
    idx = rng.choice(len(train_cache), size=min(n, len(train_cache)), replace=False)
    res = [np.asarray(train_cache.actions[qi, :k], np.float64) - np.asarray(pool.actions[provider(qi, 1, None)[-1], :k])
           for qi in idx]
    return fit_residual_bounds(stats, np.stack(res))


def train(tc: TrainConfig, cfg: PolicyConfig, train_cache: WindowCache, pool: WindowCache | None,
          val_cache: WindowCache | None, stats: NormStats, out_dir, data_meta: dict | None = None,
          progress: bool = True, stop_after: int | None = None) -> Run:
    """Train (or resume) into ``out_dir``. ``pool``: the context windows (None for no-context).
    ``stop_after``: return after this many steps of this call (tests)."""
    from tqdm import tqdm

    torch.set_num_threads(tc.threads)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    train_cache.check_fits(cfg)
    cfg = replace(cfg, mask_targets=tc.mask)
    ctx_name = tc.context_name
    if ctx_name is not None and pool is None:
        raise ValueError(f"variant {tc.variant!r} needs a context pool")
    if max(tc.context_sizes) > cfg.max_context:
        raise ValueError(f"context_sizes {tc.context_sizes} exceed the policy's max_context {cfg.max_context}")
    provider = make_provider(ctx_name, pool, train_cache) if ctx_name else None
    val_provider = make_provider(ctx_name, pool, val_cache) if ctx_name and val_cache is not None else None
    data_meta = dict(data_meta or {}) | {"n_train_windows": len(train_cache),
                                         "n_pool_windows": len(pool) if pool is not None else 0,
                                         "n_val_windows": len(val_cache) if val_cache is not None else 0}
    instructions = train_cache.instructions() + (pool.instructions() if pool is not None else [])
    if tc.init_from:
        src = ckpt.read_config(tc.init_from)
        had = PromptVocab(cfg.text, src.get("vocab_words") or ())  # the words warm_start will find missing
        data_meta["init_from"] = {"checkpoint": str(Path(tc.init_from).resolve()),
                                  "weights_sha256": src.get("weights_sha256"),
                                  "added_words": had.unknown_words(instructions)}
    fp = _fingerprint(tc, cfg, data_meta)
    ck_dir = out_dir / "checkpoint"
    start = 0
    run = Run(out_dir, tc.steps, 0)
    if (ck_dir / ckpt.TRAIN_STATE).is_file():
        policy = TextActionPolicy.from_checkpoint(ck_dir)
        state = ckpt.load_train_state(ck_dir)
        if state.get("fingerprint") != json.loads(json.dumps(fp)):
            raise ckpt.CheckpointError(f"{ck_dir}: was trained with other settings or data; use another --out "
                                       "(or delete it) to start afresh")
        start = int(state["step"])
        run.train_loss, run.val = state.get("train_loss", []), state.get("val", [])
        run.vision_pretrain = state.get("vision_pretrain")
    elif tc.init_from:
        policy, state = warm_start(tc.init_from, cfg, instructions, seed=tc.seed), None
        if cfg.action_reference == "demo" and not policy.stats.meta.get("residual_bounds"):
            policy = TextActionPolicy(policy.model, cfg, policy.vocab,
                                      _fit_residuals(policy.stats, provider, train_cache, pool, cfg, tc.seed))
        if tc.vision_pretrain_steps:  # the checkpoint's tower goes on pretraining on this run's (new) windows
            run.vision_pretrain = _pretrain(policy, tc, train_cache, val_cache, progress)
    else:
        k = cfg.text.chunk_len
        stats = fit_frame_stats(stats, np.asarray(train_cache.actions[:, :k]), np.asarray(train_cache.proprio),
                                cfg.action_frame)
        if cfg.goal_tokens:
            if train_cache.goal is None:
                raise ValueError("goal_tokens needs a training cache with goals (built from episodes)")
            stats = fit_goal_bounds(stats, np.asarray(train_cache.goal), proprio=np.asarray(train_cache.proprio)
                                    if cfg.goal_frame == "gripper" else None)
        if cfg.action_reference == "demo":
            stats = _fit_residuals(stats, provider, train_cache, pool, cfg, tc.seed)
        policy = TextActionPolicy.create(cfg, stats, instructions, seed=tc.seed)
        state = None
        if tc.vision_pretrain_steps:
            run.vision_pretrain = _pretrain(policy, tc, train_cache, val_cache, progress)
    policy.model.train()
    opt = make_optimizer(policy.model, tc)
    if state is not None:
        opt.load_state_dict(state["optimizer"])
    run.resumed_from = start
    vocab, model = policy.vocab, policy.model
    t0 = time.perf_counter()
    bar = tqdm(total=tc.steps, initial=start, desc=f"policy train {tc.variant}", unit="step", disable=not progress)
    end = tc.steps if stop_after is None else min(tc.steps, start + stop_after)

    def save(step: int):
        st = {"step": step, "optimizer": opt.state_dict(), "fingerprint": json.loads(json.dumps(fp)),
              "train_loss": run.train_loss, "val": run.val, "vision_pretrain": run.vision_pretrain}
        metrics = {"step": step, "train_loss": run.train_loss[-1][1] if run.train_loss else None,
                   **(run.val[-1] if run.val else {})}
        if run.vision_pretrain:
            metrics["vision_pretrain"] = {k: v for k, v in run.vision_pretrain.items() if k != "history"}
        prov = ckpt.provenance(data=data_meta, seeds={"seed": tc.seed},
                               metrics=metrics | {"train_config": asdict(tc)})
        policy.save(ck_dir, prov, st)

    if run.vision_pretrain is not None and start == 0 and not (ck_dir / ckpt.TRAIN_STATE).is_file():
        save(0)  # a run killed before its first checkpoint keeps the pretrained tower (minutes of work)
    for step in range(start, end):
        rng = np.random.default_rng([tc.seed, step])
        torch.manual_seed(tc.seed * 1_000_003 + step)
        for g in opt.param_groups:
            g["lr"] = lr_at(step, tc) * g["lr_scale"]
        n_ctx = int(rng.choice(tc.context_sizes)) if provider is not None else 0
        idx = rng.choice(len(train_cache), size=tc.batch_size, replace=len(train_cache) < tc.batch_size)
        b = make_batch(train_cache, pool, provider, idx, n_ctx, policy.builder, cfg, rng, cfg.proprio_noise,
                       augment_shift=cfg.augment_shift)
        inputs, targets, _ = mask_targets(b.ids, b.target_start, b.n_targets, vocab.mask_id,
                                          rng if cfg.mask_targets else None, cfg.mask_ratio_max, cfg.p_unmasked)
        _, loss = model(inputs, b.images, targets, lengths=b.lengths)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        if tc.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), tc.grad_clip)
        opt.step()
        run.train_loss.append((step + 1, loss.item()))
        bar.update(1)
        bar.set_postfix(loss=f"{run.train_loss[-1][1]:.3f}", lr=f"{lr_at(step, tc):.1e}", ctx=n_ctx)
        done = step + 1
        if val_cache is not None and tc.eval_batches and (done % tc.eval_every == 0 or done == tc.steps):
            ev = evaluate(policy, val_cache, pool, val_provider, tc, 3 if provider is not None else 0)
            run.val.append({"step": done, **{k: v for k, v in ev.items() if k != "tf_action_mae_per_dim"}})
            bar.write(f"step {done}: val_loss {ev['val_loss']:.3f}  tf_action_mae {ev['tf_action_mae']:.4f}")
        if done % tc.ckpt_every == 0 or done == tc.steps:
            save(done)
    bar.close()
    run.wall_s = time.perf_counter() - t0
    run.steps = end
    (out_dir / "log.json").write_text(json.dumps({"resumed_from": start, "steps": end, "wall_s": run.wall_s,
                                                  "train_loss": run.train_loss, "val": run.val,
                                                  "vision_pretrain": run.vision_pretrain}) + "\n")
    return run


__all__ = ["Run", "TrainConfig", "VARIANTS", "add_arguments", "evaluate", "lr_at", "make_optimizer", "train"]

"""The command line of policy training: ``icivla policy train`` (or ``python -m models.policy.train_cli``).

    run_cli(args)        # parsed ``variants.add_arguments`` flags -> exit code; trains with ``train.train``

Turns flags into a ``PolicyConfig`` (``--config``, ``--set``) and a ``TrainConfig``, picks the context provider
(``--retriever DIR`` switches full / naive-icl from phase-nn to the RD-Encoder), loads the window caches and prints
what the run did. Errors a user can fix (a bad flag, missing data, an unloadable checkpoint) print one line and
return 2.
"""

from __future__ import annotations

import json
import os
import sys
from dataclasses import replace
from pathlib import Path

from models.policy import checkpoint as ckpt
from models.policy.configuration_policy import PolicyConfig
from models.policy.train import TrainConfig, train
from models.policy.train_data import load_caches
from models.policy.variants import add_arguments, config_with_overrides


def _retriever_context(tc: TrainConfig, args) -> tuple[TrainConfig, dict | None]:
    """With ``--retriever DIR``: full / naive-icl switch from phase-nn to the RD-Encoder, and the retriever contexts
    are registered with that checkpoint. Returns (config, the retriever's info or None)."""
    path = getattr(args, "retriever", None)
    name = tc.context_name
    if path and name == "phase-nn" and args.context is None:
        tc = replace(tc, context="retriever")
        name = "retriever"
    if name is None or not name.startswith("retriever"):
        if path:
            raise ValueError(f"--retriever given, but the context is {name!r}, which does not use it")
        if tc.rerank_top_k:
            raise ValueError(f"--rerank-top-k re-ranks the RD-Encoder's candidates; the context {name!r} has none")
        return tc, None
    if not path:
        raise ValueError(f"variant {tc.variant!r} (context {name!r}) needs --retriever DIR: a retriever checkpoint "
                         "or run dir (`icivla retriever train" + {"retriever-no-dtw": " --no-dtw",
                                                                  "retriever-no-semantic": " --no-semantic-filter"}
                         .get(name, "") + "`)")
    from models.policy.retriever_contexts import register_retriever

    data_dir = Path(args.data_dir or os.environ.get("ICIVLA_DATA_DIR") or "data")
    return tc, register_retriever(name, path, rerank_top_k=tc.rerank_top_k, draw=tc.context_draw,
                                  cache_dir=data_dir / "cache" / "policy",  # the windows' vectors, reused by reruns
                                  episode_share=tc.context_episodes)


def run_cli(args) -> int:
    from models.retriever.errors import RetrieverError

    try:
        cfg = config_with_overrides(PolicyConfig.named(args.config), getattr(args, "set", None) or [])
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    tc = TrainConfig.named(args.config, args.variant)
    over = {k: getattr(args, k) for k in ("steps", "batch_size", "lr", "seed", "threads", "ckpt_every", "context",
                                                "vision_pretrain_steps", "vision_start_weight", "tower_lr_scale",
                                                "init_from", "rerank_top_k", "context_pool", "context_draw",
                                                "context_episodes")
            if getattr(args, k, None) is not None}
    try:
        tc = replace(tc, **over)
        data_dir = Path(args.data_dir or os.environ.get("ICIVLA_DATA_DIR") or "data")
        out = Path(args.out) if args.out else data_dir / "runs" / f"policy-{args.variant}"
        tc, retriever_info = _retriever_context(tc, args)
        own_pool = bool(tc.context_name) and tc.context_pool == "policy_train"  # contexts from the train windows
        train_c, pool_c, val_c, stats, meta = load_caches(args, cfg, data_dir,
                                                          need_pool=bool(tc.context_name) and not own_pool)
        if own_pool:
            pool_c, meta = train_c, meta | {"context_pool": "policy_train"}
        if retriever_info:
            meta = meta | {"retriever": retriever_info}
        run = train(tc, cfg, train_c, pool_c if tc.context_name else None, val_c, stats, out, meta,
                    progress=not args.json)
    except (ValueError, FileNotFoundError, NotImplementedError, ckpt.CheckpointError, RetrieverError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    res = {"out": str(out), "checkpoint": str(out / "checkpoint"), "variant": tc.variant, "steps": run.steps,
           "resumed_from": run.resumed_from, "wall_s": run.wall_s,
           "train_loss_first": run.train_loss[0][1] if run.train_loss else None,
           "train_loss_last": run.train_loss[-1][1] if run.train_loss else None, "val": run.val[-1:] or None}
    if args.json:
        print(json.dumps(res))
    else:
        print(f"trained {tc.variant} to step {run.steps} (resumed from {run.resumed_from}) in {run.wall_s:.0f} s; "
              f"checkpoint {res['checkpoint']}")
    return 0


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m models.policy.train_cli", description=__doc__.split("\n")[0])
    add_arguments(p)
    return run_cli(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())


__all__ = ["main", "run_cli"]

"""The training variants and the ``icivla policy train`` arguments, torch-free so the CLI starts without torch.

``full`` and ``naive-icl`` default to the ``phase-nn`` stand-in; given ``--retriever DIR`` they take the RD-Encoder's
contexts (``retriever``), as the reported numbers must. ``no-dtw`` / ``no-semantic`` always need ``--retriever``.
"""

from __future__ import annotations

import json

from models.policy.configuration_policy import PolicyConfig

VARIANTS = {
    "full": {"mask": True, "context": "phase-nn"},
    "naive-icl": {"mask": False, "context": "phase-nn"},
    "no-context": {"mask": True, "context": None},
    "no-dtw": {"mask": True, "context": "retriever-no-dtw"},
    "no-semantic": {"mask": True, "context": "retriever-no-semantic"},
}


def add_arguments(p) -> None:
    p.add_argument("--variant", default="full", choices=sorted(VARIANTS))
    p.add_argument("--config", default="default", choices=["baby", "default"], help="model + schedule preset")
    p.add_argument("--train-cache", help="a saved WindowCache of query windows (skips reading the data)")
    p.add_argument("--pool-cache", help="a saved WindowCache of context windows")
    p.add_argument("--val-cache", help="a saved WindowCache of validation windows")
    p.add_argument("--episodes", help="a generated dir (`icivla data generate`): policy_train / validation windows")
    p.add_argument("--data-dir", help="library data dir (default: $ICIVLA_DATA_DIR or ./data)")
    p.add_argument("--out", help="run directory (default: <data dir>/runs/policy-<variant>)")
    p.add_argument("--context", help="context provider (default: the variant's; with --retriever, full and naive-icl "
                                     "use 'retriever')")
    p.add_argument("--retriever", metavar="DIR",
                   help="RD-Encoder checkpoint dir, or a retriever run dir (its last cycle), for the retriever contexts: "
                        "full/naive-icl → a retriever trained plainly, no-dtw → with --no-dtw, no-semantic → with "
                        "--no-semantic-filter (`icivla retriever train`, default run dirs <data dir>/retriever/"
                        "{full,no_dtw,no_semantic_filter})")
    p.add_argument("--window-stride", type=int, help="frames between training windows inside a subtask (default: "
                                                       "the library's 10; 5 = every camera frame, twice the windows)")
    p.add_argument("--cache-workers", type=int, default=2,
                   help="processes that decode the episodes into a missing window cache (same cache as one; default 2)")
    p.add_argument("--steps", type=int)
    p.add_argument("--batch-size", type=int)
    p.add_argument("--lr", type=float)
    p.add_argument("--seed", type=int)
    p.add_argument("--threads", type=int)
    p.add_argument("--ckpt-every", type=int)
    p.add_argument("--vision-pretrain-steps", type=int,
                   help="pretrain the image tower this many steps on the windows' hindsight goals before training "
                        "(models/policy/vision_pretrain.py; 0 = off; with --init-from the checkpoint's tower goes on "
                        "pretraining on this run's windows)")
    p.add_argument("--vision-start-weight", type=float,
                   help="draw episode-start windows this many times as often in vision pretraining (default 1)")
    p.add_argument("--tower-lr-scale", type=float,
                   help="the image tower's learning rate x this in policy training (0 = frozen; default 1)")
    p.add_argument("--init-from", metavar="CKPT",
                   help="start from this policy checkpoint's weights (same --set config; fresh optimizer and "
                        "schedule), e.g. fine-tune the full variant from a no-context run")
    p.add_argument("--rerank-top-k", type=int, metavar="K",
                   help="RD-Encoder contexts: re-rank its K best candidates by observation distance (small images + "
                        "proprio); the closed loop then does the same (default 0: by cosine alone)")
    p.add_argument("--context-pool", choices=["library", "policy_train"],
                   help="training contexts from the library's windows (default) or from the other episodes' "
                        "training windows")
    p.add_argument("--context-draw", type=int, metavar="D",
                   help="RD-Encoder training contexts: n demos drawn from the best D x n (default 2; 1: the best n)")
    p.add_argument("--context-episodes", type=float, metavar="F",
                   help="RD-Encoder training contexts: per query from a random share of the pool's episodes, "
                        "log-uniform in [F, 1] (default 1: all; 0.025 also shows a 60-of-2,400-episode library's)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a PolicyConfig field of the preset (repeatable; VALUE is JSON or a string), e.g. "
                        "--set proprio_noise=0.0 --set relative_to=true")
    p.add_argument("--json", action="store_true")


def config_with_overrides(cfg: PolicyConfig, pairs) -> PolicyConfig:
    """``cfg`` with ``KEY=VALUE`` overrides (VALUE parsed as JSON, else taken as a string); unknown keys raise."""
    d = cfg.to_dict()
    for pair in pairs:
        key, sep, raw = pair.partition("=")
        if not sep or key not in d:
            raise ValueError(f"--set {pair!r}: expected KEY=VALUE with KEY one of {sorted(d)}")
        try:
            d[key] = json.loads(raw)
        except json.JSONDecodeError:
            d[key] = raw
    return PolicyConfig.from_dict(d)


__all__ = ["VARIANTS", "add_arguments", "config_with_overrides"]

"""`icivla policy train --variant V`: train the text-action policy (torch is imported only when the verb runs)."""

from __future__ import annotations


def register(groups) -> None:
    p = groups.add_parser("policy", help="the text-action policy (in-context demos + Target Action Masking)")
    verbs = p.add_subparsers(dest="verb", required=True)
    t = verbs.add_parser("train", help="train a variant: full / naive-icl / no-context / no-dtw / no-semantic; "
                                       "resumes from <out>/checkpoint when rerun")
    from models.policy.variants import add_arguments  # torch-free: the CLI starts without torch

    add_arguments(t)
    t.set_defaults(func=cmd_train)


def cmd_train(args) -> int:
    from models.policy.train import run_cli

    return run_cli(args)

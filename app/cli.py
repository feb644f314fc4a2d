"""`icivla <group> <verb>`: the user's entry point for every job. Verbs that report figures take --json and print one
JSON object last."""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("MUJOCO_GL", "egl")  # headless rendering; must precede any mujoco import

from app.commands import data as data_cmd
from app.commands import eval as eval_cmd
from app.commands import library as library_cmd
from app.commands import pipeline as pipeline_cmd
from app.commands import planner as planner_cmd
from app.commands import policy as policy_cmd
from app.commands import retriever as retriever_cmd
from app.commands import serve as serve_cmd
from app.commands import sim as sim_cmd


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="icivla", description=__doc__)
    groups = parser.add_subparsers(dest="group", required=True)
    sim_cmd.register(groups)
    data_cmd.register(groups)
    library_cmd.register(groups)
    policy_cmd.register(groups)
    planner_cmd.register(groups)
    retriever_cmd.register(groups)
    eval_cmd.register(groups)
    pipeline_cmd.register(groups)
    serve_cmd.register(groups)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":
    sys.exit(main())

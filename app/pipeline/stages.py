"""The five stages of ``icivla pipeline run``, each composed from what already runs on its own and resumes by itself:

    data       ``backend.library.generate.generate`` in-process (the preset's partition counts are no named
               ``data generate`` config); resumes per recorded seed
    library    ``icivla library build``; adds only the episodes not yet in the library
    retriever  ``icivla retriever train`` (resumes per mining cycle), then ``icivla retriever index`` of its last cycle
    planner    ``icivla planner train``: the visual completion detector the table's rollouts advance subtasks with
    policy     ``icivla policy train`` per variant (resumes from its checkpoint); a finished variant is not rerun;
               with ``finetune_from`` that variant first, the others ``--init-from`` its checkpoint
    eval       the main table's cells through ``backend.runtime.rollout.suites.run_suite`` (a finished cell is kept),
               plus the chance row: a policy that holds its start pose on the same seeds

The commands run as child processes of the pipeline (their own bars, threads and memory); a child gets SIGTERM when
the pipeline dies, so a killed pipeline leaves nothing running.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import app
from app.pipeline.config import PipelineConfig
from app.pipeline.errors import PipelineError, StageFailedError
from backend.library.worker_process import die_with_parent

ROOT = Path(app.__file__).resolve().parents[1]  # the checkout the children import (the one running now)


@dataclass
class Paths:
    """Where the stages read and write: the standard places under the data dir (so ``icivla serve`` and
    ``icivla eval`` find the library, the retriever and the policies), and the table under the results dir."""

    data_dir: Path
    results_dir: Path
    name: str

    @property
    def episodes(self) -> Path:
        from backend.library.config import EPISODES_DIR

        return self.data_dir / EPISODES_DIR / f"pipeline-{self.name}"

    @property
    def library(self) -> Path:
        from backend.library.config import library_root

        return library_root(self.data_dir)

    @property
    def cache(self) -> Path:
        return self.data_dir / "cache" / "policy"  # window caches keyed by the library's version: go with it

    @property
    def retriever(self) -> Path:
        return self.data_dir / "retriever" / "full"

    @property
    def planner(self) -> Path:
        return self.data_dir / "planner" / "detector.safetensors"

    def policy(self, variant: str) -> Path:
        return self.data_dir / "runs" / f"policy-{variant}"

    @property
    def eval_dir(self) -> Path:
        return self.results_dir / f"pipeline_{self.name}"

    @property
    def results(self) -> Path:
        return self.results_dir / f"pipeline_{self.name}.json"

    def outputs(self, stage: str, config: PipelineConfig) -> dict[str, Path]:
        return {"data": {"episodes": self.episodes},
                "library": {"library": self.library, "cache": self.cache},
                "retriever": {"run_dir": self.retriever},
                "planner": {"detector": self.planner, "cache": self.planner.parent / "cache"},
                "policy": {v: self.policy(v) for v in config.variants},
                "eval": self.eval_outputs}[stage]

    @property
    def eval_outputs(self) -> dict[str, Path]:
        """The main table's own files. Not the whole ``eval_dir``: the other tables (``icivla eval …``,
        ``scripts/pipeline_tables.sh``) are written beside them, and ``--restart`` of eval must leave those."""
        from backend.runtime.rollout.suites import MAIN_SUITE

        d = self.eval_dir
        return {"table": d / f"{MAIN_SUITE}.json", "markdown": d / f"{MAIN_SUITE}.md",
                "figure": d / f"{MAIN_SUITE}.png", "cells": d / MAIN_SUITE, "chance": d / "chance.json"}


def remove_outputs(outputs: dict) -> list[str]:
    """Delete a stage's recorded outputs (``--restart``); returns what was removed."""
    gone = []
    for p in map(Path, outputs.values()):
        if p.is_dir():
            shutil.rmtree(p)
            gone.append(str(p))
        elif p.exists():
            p.unlink()
            gone.append(str(p))
    return gone


# ---------------------------------------------------------------------------------------------- child commands
def icivla(argv: list[str]) -> None:
    """Run ``icivla ARGV`` (this checkout's CLI) as a child; its output goes to ours. Raises StageFailedError."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
    cmd = [sys.executable, "-m", "app.cli", *argv]
    proc = subprocess.Popen(cmd, env=env, preexec_fn=die_with_parent if sys.platform == "linux" else None)
    try:
        rc = proc.wait()
    except BaseException:  # Ctrl-C, SIGTERM (the runner turns it into KeyboardInterrupt): stop the child too
        proc.terminate()
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        raise
    if rc != 0:
        raise StageFailedError(f"`icivla {' '.join(argv)}` exited with {rc} (its message is above)")


# ---------------------------------------------------------------------------------------------- the stages
def run_data(config: PipelineConfig, paths: Paths, restart: bool = False) -> dict:
    from tqdm import tqdm

    from backend.library.generate import MANIFEST, generate, read_manifest
    from backend.library.generate_work import ConfigMismatchError, RunLockedError

    gen = config.generate_config()
    out = paths.episodes
    if (out / MANIFEST).is_file():  # finished before the state said so (killed between the two): adopt it
        manifest = read_manifest(out)
        if manifest["config"] != json.loads(json.dumps(gen.to_dict())):
            raise PipelineError(f"{out} holds episodes of another config; remove it or give another --data-dir")
    else:
        bar = tqdm(desc=f"data generate {gen.name}", unit="seed", total=0)

        def progress(p: dict) -> None:
            bar.total, bar.n = p["total"], p["done"]
            bar.set_postfix(kept=p["kept"], refresh=False)
            bar.refresh()

        try:
            manifest = generate(gen, out, workers=config.workers, restart=restart, progress=progress)
        except (ConfigMismatchError, RunLockedError) as e:
            raise PipelineError(str(e)) from e
        finally:
            bar.close()
    parts = manifest["partitions"]
    shortfall = {p: v["shortfall"] for p, v in parts.items() if v["shortfall"]}
    if shortfall:
        raise PipelineError(f"the expert failed too often: {shortfall} episodes short in {out}")
    return {"episodes": {p: v["counts"] for p, v in parts.items()},
            "figures": {k: manifest.get("figures", {}).get(k) for k in ("episodes_kept", "wall_s", "cpu_s_per_episode")}}


def check_library_is_ours(paths: Paths) -> None:
    """Before the library stage first runs: the library must be empty (the pipeline owns what it builds)."""
    from backend.library import Library, LibraryConfig

    if not paths.library.exists():
        return
    n, _ = Library(LibraryConfig(data_dir=paths.data_dir)).counts()
    if n:
        raise PipelineError(f"the library in {paths.library} already holds {n} micro-demos that this pipeline did "
                            "not build; give an empty --data-dir")


def run_library(config: PipelineConfig, paths: Paths) -> dict:
    icivla(["library", "build", "--episodes", str(paths.episodes), "--data-dir", str(paths.data_dir)])
    from backend.library import Library, LibraryConfig

    demos, episodes = Library(LibraryConfig(data_dir=paths.data_dir)).counts()
    return {"micro_demos": demos, "episodes": episodes}


def run_retriever(config: PipelineConfig, paths: Paths) -> dict:
    from models.retriever.train import STATE

    run = paths.retriever
    icivla(["retriever", "train", "--episodes", str(paths.episodes), "--data-dir", str(paths.data_dir),
            "--run-dir", str(run), "--config", config.retriever_config, "--max-cycles", str(config.retriever_cycles),
            "--epochs", str(config.retriever_epochs), "--seed", str(config.seed), "--threads", str(config.threads)])
    state = json.loads((run / STATE).read_text())
    checkpoint = run / f"cycle_{state['completed']}"
    if config.index_library:
        icivla(["retriever", "index", "--checkpoint", str(checkpoint), "--data-dir", str(paths.data_dir)])
    last = state["cycles"][-1].get("recall") if state["cycles"] else None
    return {"cycles": state["completed"], "stopped": state["stopped"], "checkpoint": str(checkpoint),
            "indexed": config.index_library,
            "validation_recall": {k: last[k] for k in ("recall@1", "recall@5") if k in last} if last else None}


def planner_argv(config: PipelineConfig, paths: Paths) -> list[str]:
    """``icivla planner train``: trained on retriever_train; the best step and the gate picked on policy_train (its
    first ``config.planner_select_episodes`` episodes)."""
    from backend.library.partitions import POLICY_TRAIN, RETRIEVER_TRAIN

    out = paths.planner
    return (["planner", "train", "--episodes", str(paths.episodes), "--cache", str(out.parent / "cache"),
             "--out", str(out), "--config", config.planner_config, "--train-partition", RETRIEVER_TRAIN,
             "--select-partition", POLICY_TRAIN, "--steps", str(config.planner_steps), "--seed", str(config.seed),
             "--threads", str(config.threads)]
            + ([] if config.planner_select_episodes is None else ["--select-episodes",
                                                                   str(config.planner_select_episodes)]))


def run_planner(config: PipelineConfig, paths: Paths) -> dict:
    paths.planner.parent.mkdir(parents=True, exist_ok=True)
    icivla(planner_argv(config, paths))
    return {"detector": str(paths.planner)}


def policy_argv(config: PipelineConfig, paths: Paths, variant: str) -> list[str]:
    """``icivla policy train`` for ``variant``: the preset, the recipe's overrides and, for a variant fine-tuned
    from ``config.finetune_from``, that run's checkpoint with the fine-tuning length (no vision pretraining: its
    tower arrives pretrained)."""
    from models.policy.variants import VARIANTS

    argv = ["policy", "train", "--variant", variant, "--config", config.policy_config, "--episodes",
            str(paths.episodes), "--data-dir", str(paths.data_dir), "--out", str(paths.policy(variant)),
            "--threads", str(config.threads), "--seed", str(config.seed)]
    for o in config.policy_overrides:
        argv += ["--set", o]
    argv += ["--tower-lr-scale", str(config.tower_lr_scale)]
    if config.finetune_from is not None and variant != config.finetune_from:
        argv += ["--init-from", str(paths.policy(config.finetune_from) / "checkpoint"),
                 "--steps", str(config.finetune_steps)]
        if config.finetune_lr is not None:
            argv += ["--lr", str(config.finetune_lr)]
    else:
        if config.policy_steps is not None:
            argv += ["--steps", str(config.policy_steps)]
        if config.vision_pretrain_steps:
            argv += ["--vision-pretrain-steps", str(config.vision_pretrain_steps), "--vision-start-weight",
                     str(config.vision_start_weight)]
    if VARIANTS[variant]["context"] is not None:  # full / naive-icl: the RD-Encoder's contexts, not phase-nn
        argv += ["--retriever", str(paths.retriever)]
    return argv


def run_policy(config: PipelineConfig, paths: Paths, entry: dict, save) -> dict:
    """Train each variant (``finetune_from`` first); ``entry["info"]["variants"]`` records each one's status and
    time as it goes (``save()`` writes the state), so a variant trained before an interrupt is not started again."""
    import time

    info = entry.setdefault("info", {})
    done = info.setdefault("variants", {})
    order = sorted(config.variants, key=lambda v: v != config.finetune_from)  # stable: the rest keep their order
    for v in order:
        if done.get(v, {}).get("status") == "done":
            print(f"  policy {v}: already trained ({done[v]['wall_s']:.0f} s), kept", file=sys.stderr)
            continue
        out = paths.policy(v)
        argv = policy_argv(config, paths, v)
        t0 = time.perf_counter()
        rec = done.setdefault(v, {"wall_s": 0.0})
        rec["status"] = "running"
        try:
            icivla(argv)
        finally:
            rec["wall_s"] = round(rec["wall_s"] + time.perf_counter() - t0, 2)
            save()
        log = json.loads((out / "log.json").read_text())
        rec.update(status="done", steps=log["steps"], checkpoint=str(out / "checkpoint"),
                   train_loss_last=log["train_loss"][-1][1] if log["train_loss"] else None,
                   val_last=log["val"][-1] if log["val"] else None)
        save()
    return info


class HoldPolicy:
    """Chance: a policy that does nothing — every chunk holds the joints and grippers where they are."""

    name = "hold"
    chunk_rate = 5
    uses_context = False

    def reset(self) -> None:
        pass

    def infer(self, observation, demos=()) -> dict:
        return {"actions": np.tile(np.asarray(observation["proprio"], np.float64), (2, 1)), "confidence": None}


def run_chance(config: PipelineConfig, out_dir: Path) -> dict:
    """``HoldPolicy`` on the table's evaluation seeds (per task: successes, n)."""
    from tqdm import tqdm

    from backend.library.partitions import EVALUATION, partition_seeds
    from backend.runtime.rollout.config import RolloutConfig
    from backend.runtime.rollout.rollout import Rollout, run_rollout
    from backend.runtime.rollout.wilson import wilson_interval
    from sim import EnvConfig, make_env

    seeds = partition_seeds(EVALUATION, config.eval_episodes)
    rollout = Rollout(HoldPolicy(), None, None, RolloutConfig(n_context=0))
    tasks = {}
    bar = tqdm(total=len(seeds) * len(config.tasks), desc="chance (hold pose)", unit="ep")
    for task in config.tasks:
        env = make_env(task, EnvConfig(render=False))
        try:
            k = 0
            for s in seeds:
                k += run_rollout(env, s, rollout).success
                bar.update(1)
        finally:
            env.close()
        tasks[task] = {"successes": int(k), "n": len(seeds), "success_rate": k / len(seeds),
                       "wilson95": list(wilson_interval(k, len(seeds)))}
    bar.close()
    doc = {"policy": "hold the start pose (does nothing)", "tasks": tasks, "seeds": "evaluation partition, 0..n-1"}
    (out_dir / "chance.json").write_text(json.dumps(doc, indent=2) + "\n")
    return doc


def run_eval(config: PipelineConfig, paths: Paths, provenance: dict) -> dict:
    from backend.runtime.rollout.suites import main_suite, run_suite

    rows = set(config.variants) | set(config.baselines)
    tracker = {"tracker": config.eval_tracker}
    if config.eval_tracker == "visual":
        tracker["tracker_checkpoint"] = str(paths.planner)
    suite = main_suite(list(config.tasks), episodes=config.eval_episodes, data_dir=str(paths.data_dir),
                       workers=config.workers, rollout=tracker)
    suite.cells = [c for c in suite.cells if c.variant in rows]
    for c in suite.cells:
        if c.variant != "nn-replay":
            c.checkpoint = str(paths.policy(c.variant) / "checkpoint")
    out = paths.eval_dir
    out.mkdir(parents=True, exist_ok=True)
    doc = run_suite(suite, out, recordings_dir=None, progress=True, provenance=provenance)
    missing = [c["name"] for c in doc["cells"] if "missing" in c]
    if missing:
        raise PipelineError(f"table cells not run: {missing} ({[c['missing'] for c in doc['cells'] if 'missing' in c]})")
    cells = [{"name": c["name"], "variant": c["cell"]["variant"], **c["average"],
              "tasks": c["tasks"], "wall_s": c["wall_s"]} for c in doc["cells"]]
    chance = run_chance(config, out) if config.chance else None
    return {"table": str(out / f"{suite.name}.md"), "cells": cells,
            "oracle_subtask": config.eval_tracker == "oracle", "tracker": tracker, "chance": chance}


__all__ = ["HoldPolicy", "Paths", "check_library_is_ours", "icivla", "policy_argv", "remove_outputs", "run_chance",
           "planner_argv", "run_data", "run_eval", "run_library", "run_planner", "run_policy", "run_retriever"]

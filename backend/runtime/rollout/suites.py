"""Evaluation suites: the paper's tables as sets of closed-loop cells, run cell by cell and resumable.

    suite = main_suite(tasks, episodes=50, data_dir="data")          # no context / naive ICL / full ICI-VLA
    suite = ablation_suite(...)                                      # full, w/o masking, w/o DTW, w/o semantic filter
    suite = context_size_suite(...)                                  # N_e ∈ {0..5} with the full policy
    suite = cycles_suite(..., retriever_run="data/retriever/full")   # the retriever of mining cycle m ∈ {0,1,3,5,7}
    doc = run_suite(suite, out_dir="results/eval")                   # → results/eval/<suite>.{json,md,png}

A cell is one ``EvalSpec`` (variant, checkpoint, retriever, N_e, …) over the suite's tasks and evaluation seeds. Each
finished cell is written to ``<out_dir>/<suite>/<cell>.json`` at once; a rerun with the same cell settings skips it
(a killed run resumes at the next cell), a changed setting re-runs it. A cell whose checkpoint or retriever does not
exist is reported as missing with the command that makes it, not silently dropped.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.evaluate import EvalSpec, evaluate, summarize

log = logging.getLogger(__name__)


@dataclass
class Cell:
    """Args:
    name: the row label ("full", "N_e=3", "cycle 5").
    variant: the trained variant (``models.policy.variants.VARIANTS``) or "nn-replay".
    checkpoint: the policy checkpoint (None: ``<data dir>/runs/policy-<variant>/checkpoint``).
    retriever: the RD-Encoder checkpoint or run dir (None: the one the policy was trained with).
    n_context: N_e at inference.
    """

    name: str
    variant: str
    checkpoint: str | None = None
    retriever: str | None = None
    n_context: int = 3


@dataclass
class Suite:
    """Args:
    name: the table's name (file stem under the output dir).
    title, what: the table's heading and one paragraph saying what it compares.
    cells: the rows.
    tasks, episodes: evaluation tasks and rollouts per task and cell (evaluation seeds 0..episodes-1 of the range).
    data_dir: the library's data dir.
    workers, threads: processes per cell, torch threads per process.
    spec: further ``EvalSpec`` fields shared by every cell (e.g. the subtask tracker).
    rollout: ``RolloutConfig`` fields shared by every cell (N_e comes from the cell).
    """

    name: str
    title: str
    what: str
    cells: list[Cell]
    tasks: list[str]
    episodes: int = 50
    data_dir: str = "data"
    workers: int = 2
    threads: int = 1
    spec: dict = field(default_factory=dict)
    rollout: dict = field(default_factory=dict)

    def __post_init__(self):
        names = [c.name for c in self.cells]
        if len(set(names)) != len(names):
            raise ValueError(f"suite {self.name!r}: cell names repeat: {names}")
        if not self.cells or not self.tasks or self.episodes < 1:
            raise ValueError(f"suite {self.name!r} needs cells, tasks and episodes >= 1")

    def eval_spec(self, cell: Cell, recordings_dir: str | None = None) -> EvalSpec:
        rollout = RolloutConfig(**{**self.rollout, "n_context": cell.n_context})
        return EvalSpec(variant=cell.variant, tasks=list(self.tasks), episodes=self.episodes, workers=self.workers,
                        checkpoint=cell.checkpoint, data_dir=self.data_dir, rollout=rollout,
                        recordings_dir=recordings_dir, threads=self.threads, retriever=cell.retriever,
                        **self.spec)


def _fingerprint(spec: EvalSpec) -> str:
    d = asdict(spec)
    d.pop("workers"), d.pop("recordings_dir")  # how it runs, not what it measures
    if d["partition"] == "evaluation":  # fields added later, at their defaults: earlier cells keep their prints
        d.pop("partition")
    if d.get("rerank_top_k") is None:
        d.pop("rerank_top_k", None)
    if d["rollout"].get("gate") is None:
        d["rollout"].pop("gate", None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def missing_reason(cell: Cell, spec: EvalSpec) -> str | None:
    """Why ``cell`` cannot run (its checkpoint or retriever is absent), with the command that makes it."""
    ck = spec.checkpoint_dir
    if ck is not None and not (ck / "config.json").is_file():
        return f"no policy checkpoint at {ck} (`icivla policy train --variant {cell.variant}`)"
    if cell.retriever and not Path(cell.retriever).exists():
        return f"no retriever at {cell.retriever} (`icivla retriever train`)"
    return None


def run_suite(suite: Suite, out_dir: str | Path = "results/eval", recordings_dir: str | None = None,
              progress: bool = True, provenance: dict | None = None) -> dict:
    """Run every cell not yet on disk, then write ``<out_dir>/<suite>.{json,md,png}``; returns the JSON doc."""
    from backend.runtime.rollout.suite_report import write_report

    cell_dir = Path(out_dir) / suite.name
    cell_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for cell in suite.cells:
        spec = suite.eval_spec(cell, recordings_dir)
        path = cell_dir / f"{_slug(cell.name)}.json"
        fp = _fingerprint(spec)
        why = missing_reason(cell, spec)
        if why is not None:
            rows.append({"cell": asdict(cell), "missing": why})
            log.warning("suite %s: cell %s skipped: %s", suite.name, cell.name, why)
            continue
        if path.is_file():
            done = json.loads(path.read_text())
            if done.get("fingerprint") == fp:
                rows.append(done)
                continue
        t0 = time.perf_counter()
        results = evaluate(spec, progress=progress)
        row = {"cell": asdict(cell), "fingerprint": fp, "spec": asdict(spec), "summary": summarize(results),
               "episodes": results, "wall_s": time.perf_counter() - t0,
               "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(row, default=float) + "\n")
        tmp.replace(path)
        rows.append(row)
    return write_report(suite, rows, Path(out_dir), provenance or {})


def _slug(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in name)


# ------------------------------------------------------------------------------------------------ the paper's tables
MAIN_SUITE = "main"  # the main table's name: <out dir>/main.{json,md,png} and main/ (its cells)


def main_suite(tasks, **kw) -> Suite:
    return Suite(MAIN_SUITE, "Main table: does retrieved context help a fixed policy?",
                 "No context (VLA-0 style), naive in-context learning (context, no masking in training) and full "
                 "ICI-VLA (RD-Encoder context + Target Action Masking), with the nearest-neighbour replay of the "
                 "library (no learning) as the floor.",
                 [Cell("no context", "no-context"), Cell("naive ICL", "naive-icl"), Cell("full ICI-VLA", "full"),
                  Cell("nn-replay", "nn-replay")], list(tasks), **kw)


def ablation_suite(tasks, **kw) -> Suite:
    return Suite("ablations", "Ablations of the full method",
                 "Full ICI-VLA against the same policy recipe without Target Action Masking (naive ICL), with a "
                 "retriever trained without DTW positives, and one trained without the semantic hard filter.",
                 [Cell("full", "full"), Cell("w/o masking", "naive-icl"), Cell("w/o DTW", "no-dtw"),
                  Cell("w/o semantic filter", "no-semantic")], list(tasks), **kw)


def context_size_suite(tasks, sizes=(0, 1, 2, 3, 4, 5), **kw) -> Suite:
    return Suite("context_size", "Sensitivity to the number of retrieved demonstrations N_e",
                 "The full policy (trained with N_e drawn from 0..5) evaluated with N_e demonstrations per chunk.",
                 [Cell(f"N_e={n}", "full", n_context=n) for n in sizes], list(tasks), **kw)


def cycles_suite(tasks, retriever_run: str, cycles=(0, 1, 3, 5, 7), **kw) -> Suite:
    run = Path(retriever_run)
    return Suite("mining_cycles", "Sensitivity to the retriever's mining cycles",
                 "The full policy retrieving with the RD-Encoder of mining cycle m (the policy itself is not "
                 "retrained per cycle: only its context changes).",
                 [Cell(f"cycle {m}", "full", retriever=str(run / f"cycle_{m}")) for m in cycles], list(tasks), **kw)


SUITES = {"main": main_suite, "ablations": ablation_suite, "context-size": context_size_suite,
          "cycles": cycles_suite}

__all__ = ["MAIN_SUITE", "Cell", "SUITES", "Suite", "ablation_suite", "context_size_suite", "cycles_suite", "main_suite",
           "missing_reason", "run_suite"]

"""``icivla eval adapt``: test-time adaptation. Task variants the policy never saw (``sim/tasks/variants.py``) get at
most 5 demonstrations — in the library only, nothing is trained — and the fixed policy is evaluated on the same
evaluation seeds without and with them.

    spec = AdaptSpec(variants=["SortCubesSwapped", "SortThenDrawer"], demos=5, episodes=50, data_dir="data")
    doc = run_adapt(spec, out_dir="results/eval")          # → results/eval/adapt.{json,md,png}

Per variant: (1) *without*: rollouts on evaluation seeds with the library as found (it holds no episode of the
variant); (2) the demos go in through the library's own add path — the scripted expert's episodes on
library-partition seeds (``Library.add_episode``, what ``POST /api/library/episodes`` calls: micro-demos cut,
embedded on insert when the library's items carry vectors), and for the ``teleop`` variants the first demos through
the Teleoperate panel's session driven by a scripted operator (segmenter, Save); (3) *with*: the same seeds; (4) the
demos are deleted again. ``adapt_demos.DemoJournal`` makes (2)–(4) recoverable: a killed run's demos are deleted
by the next run before anything else. The SHA-256 of every learned part's weights file (policy, retriever, completion
detector) is taken before and after each variant; a change is an ``AdaptationError``. Each finished cell is kept in
``<out_dir>/adapt/<variant>-<cell>.json`` and skipped by a rerun with the same settings. The retrieval-pool caches
the cells build (``<data dir>/cache/policy/``, keyed by library versions no later reader sees) are deleted at the end.
"""

from __future__ import annotations

import hashlib
import json
import logging
import shutil
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

from backend.runtime.rollout.adapt_demos import (AdaptationError, DemoJournal, demo_seeds, episode_ids,
                                                 record_expert_demo)
from backend.runtime.rollout.adapt_weights import check_unchanged, weights_files, weights_hashes
from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.evaluate import EvalSpec, summarize, trained_retriever

log = logging.getLogger(__name__)
MAX_DEMOS = 5  # the budget per variant
WITHOUT, WITH = CELLS = ("without", "with")
PLANS = ("planner", "scene")


@dataclass
class AdaptSpec:
    """Args:
    variants: adaptation variants (``sim.tasks.list_variants()``).
    demos: demonstrations per variant put into the library (1..5).
    teleop: variants whose first ``teleop_demos`` demos are recorded through the teleop session (None: the first
        variant; [] none).
    episodes: evaluation rollouts per variant and cell (the same evaluation seeds in both cells).
    policy_variant / checkpoint / retriever: the fixed policy (``EvalSpec``; None: ``<data dir>/runs/...`` and the
        retriever it was trained with).
    camera_sizes: cameras of the recorded demos (None: the simulator's defaults, what the workbench records).
    teleop_speed: the teleop session's ticks per second / 50 (None: as fast as the machine allows).
    plan: what each rollout is told to do. "planner" (the product's path): the instruction planner's plan with the
        cell's library — without the demos a known family's subtasks or none ("unplanned": the workbench would
        refuse the instruction), with them the nearest demo's. "scene": the scene's own subtasks in both cells, so
        the gap is the retrieved demos' effect on the policy alone.
    replay_frame / share_subtasks: as ``EvalSpec``'s (how nn-replay carries a window over; whether a subtask's
        windows come from every task that recorded its instruction).
    """

    variants: list[str]
    demos: int = MAX_DEMOS
    teleop: list[str] | None = None
    teleop_demos: int = 1
    episodes: int = 50
    policy_variant: str = "full"
    checkpoint: str | None = None
    retriever: str | None = None
    data_dir: str = "data"
    workers: int = 2
    threads: int = 1
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    recordings_dir: str | None = None
    camera_sizes: dict | None = None
    teleop_speed: float | None = 1.0
    plan: str = "planner"
    replay_frame: str = "absolute"
    share_subtasks: bool = True

    def __post_init__(self):
        from sim.tasks import REGISTRY, list_tasks, list_variants

        if isinstance(self.rollout, dict):
            self.rollout = RolloutConfig(**self.rollout)
        bad = [v for v in self.variants if v not in REGISTRY or v in list_tasks()]
        if not self.variants or bad:
            raise ValueError(f"variants must be adaptation variants {list_variants()}, got {bad or self.variants}")
        if not 1 <= self.demos <= MAX_DEMOS:
            raise ValueError(f"demos must be in 1..{MAX_DEMOS} (the budget per variant), got {self.demos}")
        if self.plan not in PLANS:
            raise ValueError(f"plan must be one of {PLANS}, got {self.plan!r}")
        if self.teleop is None:
            self.teleop = list(self.variants[:1])
        if not set(self.teleop) <= set(self.variants) or not 0 <= self.teleop_demos <= self.demos:
            raise ValueError(f"teleop variants {self.teleop} must be among {self.variants} and teleop_demos in "
                             f"0..{self.demos}")

    def eval_spec(self, variant: str) -> EvalSpec:
        return EvalSpec(variant=self.policy_variant, tasks=[variant], episodes=self.episodes, workers=self.workers,
                        checkpoint=self.checkpoint, data_dir=self.data_dir, rollout=self.rollout,
                        recordings_dir=self.recordings_dir, threads=self.threads, retriever=self.retriever,
                        replay_frame=self.replay_frame, share_subtasks=self.share_subtasks)

    def env_config(self):
        from sim import EnvConfig

        return EnvConfig(camera_sizes=dict(self.camera_sizes)) if self.camera_sizes else EnvConfig()


# ---------------------------------------------------------------------------------------------- demos
def add_demos(spec: AdaptSpec, variant: str, lib, progress: bool = True) -> list[dict]:
    """Record ``spec.demos`` demonstrations of ``variant`` and add them to ``lib``; one dict per demo."""
    from tqdm import tqdm

    seeds = demo_seeds(variant, spec.demos)
    n_teleop = spec.teleop_demos if variant in spec.teleop else 0
    out = []
    for i, seed in enumerate(tqdm(seeds, desc=f"demos {variant}", unit="demo", disable=not progress)):
        d = {"seed": seed, "via": "expert", "teleop_failure": None}
        if i < n_teleop:
            demo = _teleop_demo(spec, variant, seed, lib)
            if demo.episode_id is not None:
                out.append(d | {"via": "teleop", "episode_id": demo.episode_id, "n_demos": demo.n_demos,
                                "frames": demo.frames, "spans": demo.spans, "wall_s": demo.wall_s})
                continue
            d["teleop_failure"] = demo.failure or "not saved"
            log.warning("adapt: teleop demo of %s seed %d failed (%s); recorded by the expert instead", variant,
                        seed, d["teleop_failure"])
        ep = record_expert_demo(variant, seed, spec.env_config())
        res = lib.add_episode(ep)
        out.append(d | {"episode_id": res.episode_id, "n_demos": res.n_demos, "frames": ep.length,
                        "n_vectors": res.n_vectors,
                        "spans": [{"name": s.name, "instruction": s.instruction, "start": s.start, "end": s.end}
                                  for s in ep.subtasks]})
    return out


def _teleop_demo(spec: AdaptSpec, variant: str, seed: int, lib):
    from backend.runtime.teleop import TeleopSession
    from backend.runtime.teleop.scripted import ScriptedOperator

    session = TeleopSession(spec.env_config(), speed=spec.teleop_speed, recordings_dir=spec.recordings_dir,
                            record_rrd=spec.recordings_dir is not None, library=lib).start()
    try:
        return ScriptedOperator(session).record(variant, seed)
    finally:
        session.stop()


def install_embedder(spec: AdaptSpec, lib) -> str | None:
    """Embed on insert (as the workbench does with a loaded retriever) when the library's items carry vectors:
    the policy's retriever. Returns its checkpoint (None: no vectors, or no retriever)."""
    if not lib.stats().get("n_vectors"):
        return None
    ck = spec.eval_spec(spec.variants[0]).checkpoint_dir
    path = spec.retriever or (trained_retriever(ck) if ck is not None else None)
    if not path:
        return None
    from models.policy.retriever_contexts import resolve_checkpoint
    from models.retriever.checkpoint import load_checkpoint

    ck = resolve_checkpoint(path)
    lib.set_embedder(load_checkpoint(ck, expect_dim=lib.config.vector_dim).embed_demos)
    return str(ck)


# ---------------------------------------------------------------------------------------------- the experiment
def run_adapt(spec: AdaptSpec, out_dir: str | Path = "results/eval", progress: bool = True,
              provenance: dict | None = None) -> dict:
    """Run every cell not yet on disk, leave the library as found, write ``<out_dir>/adapt.{json,md,png}``."""
    from backend.library import Library, LibraryConfig
    from backend.runtime.rollout.adapt_report import write_adapt_report

    lib = Library(LibraryConfig(data_dir=spec.data_dir))
    journal = DemoJournal(spec.data_dir)
    cell_dir = Path(out_dir) / "adapt"
    cell_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    caches = _pool_caches(spec.data_dir)
    with journal.lock(), _drop_new(caches):
        recovered = journal.recover(lib, spec.variants)
        found = episode_ids(lib)
        held = {v: episode_ids(lib, v) for v in spec.variants}
        if any(held.values()):
            raise AdaptationError(f"the library already holds episodes of {[v for v in held if held[v]]} "
                                  f"({sum(map(len, held.values()))}): the 'without' cell must be without them — "
                                  "delete them (Library panel, DELETE /api/library/episodes/ID) or use another "
                                  "data dir")
        embedded_with = install_embedder(spec, lib)
        for variant in spec.variants:
            files = weights_files(spec.eval_spec(variant))
            before = weights_hashes(files)
            row = {"variant": variant, "weights": files, "sha256_before": before}
            row[WITHOUT] = _cell(spec, variant, WITHOUT, lib, found, cell_dir, progress)
            row[WITH] = _cell(spec, variant, WITH, lib, found, cell_dir, progress, journal)
            row["sha256_after"] = check_unchanged(before, files, f"while adapting to {variant}")
            rows.append(row)
        after = episode_ids(lib)
        if after != found:
            raise AdaptationError(f"the library was not left as found: {len(found)} episodes before, {len(after)} "
                                  f"after (added {sorted(set(after) - set(found))[:5]}, lost "
                                  f"{sorted(set(found) - set(after))[:5]})")
    lib_info = {"episodes_before": len(found), "episodes_after": len(after), "same_episode_set": True,
                "episode_set_sha256": _ids_hash(found), "recovered_from_a_killed_run": recovered,
                "embedded_on_insert_with": embedded_with}
    return write_adapt_report(spec, rows, lib_info, Path(out_dir), provenance or {})


def _pool_caches(data_dir) -> Path:
    return Path(data_dir) / "cache" / "policy"


@contextmanager
def _drop_new(cache_dir: Path):
    """Delete the retrieval-pool caches (and their retriever vectors) made while inside: each is keyed by a library
    version that the demos' add or delete has already moved past, so nothing would ever read them again."""
    before = set(cache_dir.iterdir()) if cache_dir.is_dir() else set()
    try:
        yield
    finally:
        for p in (set(cache_dir.iterdir()) if cache_dir.is_dir() else set()) - before:
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)


def _ids_hash(ids) -> str:
    return hashlib.sha256("\n".join(sorted(ids)).encode()).hexdigest()


def _fingerprint(spec: AdaptSpec, variant: str, cell: str, found) -> str:
    d = asdict(spec.eval_spec(variant))
    d.pop("workers"), d.pop("recordings_dir")  # how it runs, not what it measures
    d |= {"cell": cell, "library": _ids_hash(found), "plan": spec.plan}
    if cell == WITH:
        d |= {"demo_seeds": demo_seeds(variant, spec.demos),
              "teleop_demos": spec.teleop_demos if variant in spec.teleop else 0}
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _cell(spec, variant, cell, lib, found, cell_dir: Path, progress, journal: DemoJournal | None = None) -> dict:
    from backend.runtime.rollout.adapt_eval import evaluate_planned, plan_seeds

    path = cell_dir / f"{variant}-{cell}.json"
    fp = _fingerprint(spec, variant, cell, found)
    if path.is_file():
        done = json.loads(path.read_text())
        if done.get("fingerprint") == fp:
            return done
    espec = spec.eval_spec(variant)
    t0 = time.perf_counter()
    demos = []
    if journal is not None:
        journal.begin(variant, {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
    try:
        if journal is not None:
            demos = add_demos(spec, variant, lib, progress)
        plans = plan_seeds(variant, espec.seeds(), lib, scene=spec.plan == "scene")
        results = evaluate_planned(espec, plans, progress, desc=f"adapt {variant} {cell}")
    finally:
        if journal is not None:
            removed = journal.remove(lib, variant)
            journal.end()
            log.info("adapt: %d demos of %s removed again", len(removed), variant)
    row = {"variant": variant, "cell": cell, "fingerprint": fp, "summary": summarize(results)["tasks"][variant],
           "demos": demos, "seeds": espec.seeds(), "episodes": results, "spec": asdict(espec),
           "wall_s": time.perf_counter() - t0, "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(row, default=float) + "\n")
    tmp.replace(path)
    return row


__all__ = ["AdaptSpec", "CELLS", "MAX_DEMOS", "PLANS", "add_demos", "run_adapt"]

"""``icivla policy eval``: closed-loop rollouts of one variant on evaluation seeds, in several processes, summarised
as success rates with 95% Wilson intervals, failure reasons and mean steps.

    spec = EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=20, workers=2, data_dir="data")
    results = evaluate(spec)                     # one RolloutResult dict per episode
    summary = summarize(results)                 # per task + the average over tasks
    write_results(summary, results, spec, "results/policy_eval.json")     # + .md; other variants' rows are kept

Seeds come from the evaluation partition only (``backend.library.partitions``): no evaluation initial state is ever
recorded into the library the policy retrieves from. The subtask advances by the tracker ``spec.rollout.tracker``
names: the simulator's predicates ("oracle", ``oracle_subtask: true``) or the learned completion detector
("visual", ``VisualTracker``, ``oracle_subtask: false``).
"""

from __future__ import annotations

import json
import logging
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from backend.runtime.rollout.config import RolloutConfig
from backend.runtime.rollout.wilson import wilson_interval

log = logging.getLogger(__name__)
NN_REPLAY = "nn-replay"


@dataclass
class EvalSpec:
    """Args:
    variant: a trained variant (full, naive-icl, no-context, no-dtw, no-semantic) or "nn-replay" (no checkpoint).
    tasks: task names.
    episodes: episodes per task (seeds ``seed_offset`` .. of ``partition``).
    workers: processes (each loads the policy and the library pool once).
    checkpoint: the policy checkpoint dir (None: ``<data dir>/runs/policy-<variant>/checkpoint``).
    data_dir: the library's data dir.
    rollout: ``RolloutConfig`` (N_e, confidence threshold, execution, max_steps).
    recordings_dir: each rollout's .rrd goes here (None: not recorded).
    threads: torch threads per worker.
    retriever: RD-Encoder checkpoint or run dir for the context (``RetrieverContext``): full / naive-icl retrieve
        with it instead of the phase-nn stand-in; no-dtw / no-semantic need one trained with that ablation. None:
        the retriever the policy was trained with (its provenance), if any.
    rerank_top_k: the RD-Encoder's K best re-ranked by observation distance (``RetrieverContext``); None: as the
        policy was trained (its provenance; 0 when unrecorded).
    replay_frame: nn-replay only: how a neighbour's chunk is carried over (``NNReplayConfig.frame``); "goal" warps
        it to the goal that ``goal_localizer`` (a ``GoalLocalizer`` checkpoint) or else the policy at ``checkpoint``
        (one with goal tokens) estimates from the cameras.
    goal_localizer: the goal estimator of replay_frame "goal" (``icivla policy localizer``); None: the goal tokens
        of the policy at ``checkpoint``.
    warp_min_shift: replay_frame "goal": [m] an arm whose correction is smaller is replayed as recorded
        (``NNReplayConfig.min_shift``).
    distance: the observation distance's weights (``ObservationDistanceConfig`` fields: w_overhead, w_wrist,
        w_proprio) for nn-replay's "nearest" and the re-ranking of ``rerank_top_k``; None: the defaults.
    replay_neighbours: nn-replay only: windows averaged, weighted by softmax(-distance / 0.01) (VINN;
        ``NNReplayConfig.neighbours``).
    share_subtasks: nn-replay and the retriever's context draw a subtask's windows from every task that recorded
        its exact instruction (``InstructionIndex``), not only the query's task (the default since the thirteenth
        session: on the seven tasks it changes no seed's outcome, and it is what lets five demos of a variant
        teach only its new subtask, results/adapt_shared/).
    partition: whose seeds: "evaluation" (every reported table) or "validation" (choosing settings such as the
        planner's gate, ``icivla policy eval --partition validation --gate …``, without looking at the evaluation
        seeds).
    """

    variant: str
    tasks: list[str]
    episodes: int
    workers: int = 2
    checkpoint: str | None = None
    data_dir: str = "data"
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    recordings_dir: str | None = None
    seed_offset: int = 0
    threads: int = 1
    retriever: str | None = None
    rerank_top_k: int | None = None
    replay_frame: str = "absolute"
    partition: str = "evaluation"
    distance: dict | None = None
    replay_neighbours: int = 1
    share_subtasks: bool = True
    goal_localizer: str | None = None
    warp_min_shift: float = 0.0

    def __post_init__(self):
        from models.policy.frame_names import REPLAY_FRAMES
        from models.policy.variants import VARIANTS

        if self.replay_frame not in REPLAY_FRAMES:
            raise ValueError(f"replay_frame must be one of {REPLAY_FRAMES}, got {self.replay_frame!r}")
        goal_replay = self.variant == NN_REPLAY and self.replay_frame == "goal"
        if goal_replay and not (self.checkpoint or self.goal_localizer):
            raise ValueError('nn-replay with replay_frame "goal" needs --goal-localizer (a goal localiser checkpoint) '
                             "or --checkpoint (a policy with goal tokens): the goal the replayed chunk is warped to")
        if self.goal_localizer and not goal_replay:
            raise ValueError('--goal-localizer is the goal estimator of nn-replay with --replay-frame goal; '
                             f"variant {self.variant!r} with frame {self.replay_frame!r} does not use it")
        if self.warp_min_shift and not goal_replay:
            raise ValueError("--warp-min-shift sets goal-warped replay (nn-replay --replay-frame goal) only")
        if self.goal_localizer:
            from models.policy.checkpoint import CheckpointError, read_config
            from models.policy.goal_localizer import FORMAT

            try:  # a wrong path fails here, not in every worker
                read_config(self.goal_localizer, fmt=FORMAT)
            except CheckpointError as e:
                raise ValueError(f"--goal-localizer: {e}") from None
        self.distance_config()  # bad weights fail here, not in a worker
        if self.partition not in ("evaluation", "validation"):
            raise ValueError(f"partition must be evaluation or validation, got {self.partition!r}")

        known = sorted(VARIANTS) + [NN_REPLAY]
        if self.variant not in known:
            raise ValueError(f"variant must be one of {known}, got {self.variant!r}")
        if self.rerank_top_k is not None and self.rerank_top_k < 0:
            raise ValueError(f"rerank_top_k must be >= 0, got {self.rerank_top_k}")
        if self.episodes < 1 or self.workers < 1 or self.threads < 1 or self.replay_neighbours < 1:
            raise ValueError("episodes, workers, threads and replay_neighbours must be >= 1")
        if not self.tasks:
            raise ValueError("no tasks to evaluate")
        if isinstance(self.rollout, dict):
            self.rollout = RolloutConfig(**self.rollout)

    @property
    def checkpoint_dir(self) -> Path | None:
        if self.variant == NN_REPLAY:
            return Path(self.checkpoint) if self.checkpoint and self.replay_frame == "goal" and \
                not self.goal_localizer else None
        return Path(self.checkpoint) if self.checkpoint else Path(self.data_dir) / "runs" / f"policy-{self.variant}" \
            / "checkpoint"

    def distance_config(self):
        """The ``ObservationDistanceConfig`` of ``distance`` (its defaults where a weight is not given)."""
        from dataclasses import fields

        from models.policy.observation_distance import ObservationDistanceConfig

        allowed = {f.name for f in fields(ObservationDistanceConfig) if f.name.startswith("w_")}
        bad = sorted(set(self.distance or {}) - allowed)
        if bad:
            raise ValueError(f"distance: unknown weights {bad} (known: {sorted(allowed)})")
        return ObservationDistanceConfig(**{k: float(v) for k, v in (self.distance or {}).items()})

    def seeds(self) -> list[int]:
        from backend.library.partitions import partition_seeds

        return partition_seeds(self.partition, self.episodes, self.seed_offset)


def load_policy(spec: EvalSpec):
    """(policy, context source or None) for ``spec`` — the library pool is read (and cached) here."""
    from backend.library import NORM_STATS_FILE, library_root
    from backend.runtime.rollout.context import PhaseNNContext
    from backend.runtime.rollout.pool import library_pool
    from models.normalization import NormStats

    if spec.variant == NN_REPLAY:
        from models.policy.nn_replay import NNReplayConfig, NNReplayPolicy

        cfg = NNReplayConfig(frame=spec.replay_frame, distance=spec.distance_config(),
                             neighbours=spec.replay_neighbours, share_subtasks=spec.share_subtasks,
                             min_shift=spec.warp_min_shift)
        stats = NormStats.load(library_root(spec.data_dir) / NORM_STATS_FILE)
        estimator = None
        if cfg.frame == "goal" and spec.goal_localizer:
            from dataclasses import replace

            from models.policy.goal_localizer import GoalLocalizer

            localizer = GoalLocalizer.from_checkpoint(spec.goal_localizer)
            estimator, cfg = localizer.estimate, replace(cfg, goal_kind=localizer.goal_kind)
        elif cfg.frame == "goal":
            from models.policy.policy import TextActionPolicy

            estimator = TextActionPolicy.from_checkpoint(spec.checkpoint_dir).estimate_goal
        return NNReplayPolicy(library_pool(spec.data_dir, cfg.window_config()), stats, cfg, estimator), None
    from models.policy.policy import TextActionPolicy
    from models.policy.variants import VARIANTS

    ck = spec.checkpoint_dir
    if not (ck / "config.json").is_file():
        raise FileNotFoundError(f"no policy checkpoint at {ck}: train it with `icivla policy train --variant "
                                f"{spec.variant}` or pass --checkpoint")
    policy = TextActionPolicy.from_checkpoint(ck)
    ctx = VARIANTS[spec.variant]["context"]
    if ctx is None or spec.rollout.n_context == 0:
        return policy, None
    if spec.retriever is None:
        spec.retriever = trained_retriever(ck)
    pool = library_pool(spec.data_dir, policy.cfg)
    if spec.retriever:
        from backend.runtime.rollout.retriever_context import RetrieverContext

        name = ctx if ctx.startswith("retriever") else "retriever"
        if spec.rerank_top_k is None:
            spec.rerank_top_k = trained_rerank(ck)
        return policy, RetrieverContext.from_checkpoint(pool, spec.retriever, name,
                                                        cache_dir=Path(spec.data_dir) / "cache" / "policy",
                                                        rerank_top_k=spec.rerank_top_k,
                                                        distance=spec.distance_config(),
                                                        share_subtasks=spec.share_subtasks)
    if ctx != "phase-nn":
        flag = {"retriever-no-dtw": " --no-dtw", "retriever-no-semantic": " --no-semantic-filter"}.get(ctx, "")
        raise FileNotFoundError(f"variant {spec.variant!r} retrieves with {ctx!r}: pass --retriever DIR, a retriever "
                                f"trained with `icivla retriever train{flag}`")
    return policy, PhaseNNContext(pool)


def _provenance(policy_checkpoint) -> dict:
    """A policy checkpoint's provenance, {} when it has none readable."""
    from models.policy.checkpoint import CheckpointError, read_provenance

    try:
        return read_provenance(policy_checkpoint) or {}
    except CheckpointError:
        return {}


def trained_retriever(policy_checkpoint) -> str | None:
    """The retriever checkpoint a policy was trained with (its provenance), if it is still on disk."""
    path = ((_provenance(policy_checkpoint).get("data") or {}).get("retriever") or {}).get("checkpoint")
    return path if path and Path(path).is_dir() else None


def trained_rerank(policy_checkpoint) -> int:
    """The K a policy's training contexts were re-ranked with (``TrainConfig.rerank_top_k``; 0: none or unrecorded)."""
    tc = (_provenance(policy_checkpoint).get("metrics") or {}).get("train_config") or {}
    return int(tc.get("rerank_top_k") or 0) if isinstance(tc, dict) else 0


def trained_variant(policy_checkpoint) -> str | None:
    """The variant a policy was trained as ("full", "no-context", ...; its provenance), None when unrecorded."""
    tc = (_provenance(policy_checkpoint).get("metrics") or {}).get("train_config") or {}
    return tc.get("variant") if isinstance(tc, dict) else None


# ---------------------------------------------------------------------------------------------- worker processes
_W: dict = {}


def _init_pool_worker(spec_dict: dict) -> None:
    """A pool worker: ends with its parent (a killed eval leaves no rollouts running), then ``_init_worker``."""
    from backend.library.worker_process import die_with_parent

    die_with_parent()
    _init_worker(spec_dict)


def _init_worker(spec_dict: dict) -> None:
    import torch

    spec = EvalSpec(**spec_dict)
    torch.set_num_threads(spec.threads)
    from backend.runtime.rollout.rollout import Rollout
    from backend.runtime.rollout.tracker import make_tracker

    policy, context = load_policy(spec)
    _W.update(spec=spec, rollout=Rollout(policy, context, make_tracker(spec.rollout), spec.rollout), envs={})


def _run_one(task: str, seed: int) -> dict:
    from backend.runtime.rollout.rollout import run_rollout
    from sim import EnvConfig, make_env

    spec, envs = _W["spec"], _W["envs"]
    if task not in envs:
        for e in envs.values():
            e.close()
        envs.clear()
        envs[task] = make_env(task, EnvConfig(max_steps=spec.rollout.max_steps, render=False))  # lazy frames
    res = run_rollout(envs[task], seed, _W["rollout"], spec.recordings_dir)
    return res.to_dict() | {"variant": spec.variant}


def evaluate(spec: EvalSpec, progress: bool = True) -> list[dict]:
    """Every (task, evaluation seed) rollout of ``spec``, in ``spec.workers`` processes."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    import multiprocessing as mp

    from tqdm import tqdm

    from backend.runtime.rollout.tracker import make_tracker

    load_policy(spec)  # fail fast, and build the pool cache once before the workers read it
    make_tracker(spec.rollout)  # fail fast on a missing or corrupt completion detector
    jobs = [(t, s) for t in spec.tasks for s in spec.seeds()]
    spec_dict = asdict(spec)
    out: list[dict] = []
    bar = tqdm(total=len(jobs), desc=f"policy eval {spec.variant}", unit="ep", disable=not progress)
    done_ok = 0

    def tick(r):
        nonlocal done_ok
        out.append(r)
        done_ok += r["success"]
        bar.update(1)
        bar.set_postfix(success=f"{done_ok}/{len(out)}", last=f"{r['task']}:{r['seed']}")

    if spec.workers == 1:
        _init_worker(spec_dict)
        for t, s in jobs:
            tick(_run_one(t, s))
    else:
        with ProcessPoolExecutor(spec.workers, mp_context=mp.get_context("spawn"), initializer=_init_pool_worker,
                                 initargs=(spec_dict,)) as ex:
            futs = [ex.submit(_run_one, t, s) for t, s in jobs]
            for f in as_completed(futs):
                tick(f.result())
    bar.close()
    return sorted(out, key=lambda r: (spec.tasks.index(r["task"]), r["seed"]))


# ---------------------------------------------------------------------------------------------- summary + files
def summarize(results: list[dict]) -> dict:
    """Per task: n, successes, success rate, 95% Wilson interval, failure reasons, mean steps; and the average."""
    tasks: dict[str, dict] = {}
    for task in dict.fromkeys(r["task"] for r in results):
        rs = [r for r in results if r["task"] == task]
        k, n = sum(r["success"] for r in rs), len(rs)
        lo, hi = wilson_interval(k, n)
        confs = [r["mean_confidence"] for r in rs if r["mean_confidence"] is not None]
        tasks[task] = {
            "n": n, "successes": k, "success_rate": k / n, "wilson95": [lo, hi],
            "failure_reasons": dict(Counter(r["failure_kind"] for r in rs if not r["success"])),
            "mean_steps": float(np.mean([r["steps"] for r in rs])),
            "mean_steps_success": float(np.mean([r["steps"] for r in rs if r["success"]])) if k else None,
            "mean_subtasks_done": float(np.mean([r["subtasks_done"] for r in rs])),
            "mean_chunks": float(np.mean([r["chunks"] for r in rs])),
            "refreshes": int(sum(r["refreshes"] for r in rs)),
            "mean_confidence": float(np.mean(confs)) if confs else None,
            "policy_s_per_chunk": float(sum(r["policy_s"] for r in rs) / max(1, sum(r["chunks"] for r in rs))),
        }
    rates = [t["success_rate"] for t in tasks.values()]
    return {"tasks": tasks, "average_success_rate": float(np.mean(rates)) if rates else None,
            "oracle_subtask": all(r["oracle_subtask"] for r in results)}


def write_results(summary: dict, results: list[dict], spec: EvalSpec, path: str | Path,
                  provenance: dict | None = None) -> tuple[Path, Path]:
    """Merge this variant's rows into ``path`` (JSON; other variants' entries are kept) and rewrite the ``.md``."""
    path = Path(path)
    doc = json.loads(path.read_text()) if path.is_file() else {}
    variants = doc.get("variants", {})
    entry = variants.get(spec.variant, {"tasks": {}, "episodes": {}})
    entry["tasks"].update(summary["tasks"])
    entry["episodes"].update({t: [r for r in results if r["task"] == t] for t in summary["tasks"]})
    rates = [v["success_rate"] for v in entry["tasks"].values()]
    entry.update(average_success_rate=float(np.mean(rates)), oracle_subtask=summary["oracle_subtask"],
                 tracker=spec.rollout.tracker, tracker_checkpoint=spec.rollout.tracker_checkpoint,
                 checkpoint=str(spec.checkpoint_dir) if spec.checkpoint_dir else None, retriever=spec.retriever,
                 rerank_top_k=spec.rerank_top_k, rollout_config=spec.rollout.to_dict(), data_dir=str(spec.data_dir),
                 replay={"frame": spec.replay_frame, "goal_localizer": spec.goal_localizer,
                         "warp_min_shift": spec.warp_min_shift,
                         "neighbours": spec.replay_neighbours, "share_subtasks": spec.share_subtasks,
                         "distance": spec.distance} if spec.variant == NN_REPLAY else None,
                 seeds={"partition": spec.partition, "offset": spec.seed_offset, "per_task": spec.episodes},
                 provenance=provenance or {}, date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
    variants[spec.variant] = entry
    doc = {"what": "closed-loop success per task and variant (icivla policy eval); each variant says what advanced "
                   "the subtask: the simulator's predicates (oracle_subtask: true) or the visual tracker (false)",
           "oracle_subtask": all(v.get("oracle_subtask", True) for v in variants.values()), "variants": variants}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=float) + "\n")
    tmp.replace(path)
    md = path.with_suffix(".md")
    md.write_text(render_markdown(doc))
    return path, md


def render_markdown(doc: dict) -> str:
    lines = ["# Closed-loop policy evaluation", "",
             "Success rate on evaluation seeds with the 95% Wilson interval. *subtask*: what advanced the current "
             "subtask — **oracle subtask** (the simulator's own subtask predicates) or **visual** (the learned "
             "completion detector on images + proprio, `--tracker visual`).", "",
             "| variant | task | success | rate | 95% CI | mean steps | failures | subtask |",
             "|---|---|---|---|---|---|---|---|"]
    for v, e in doc["variants"].items():
        how = "oracle" if e.get("oracle_subtask", True) else "visual"
        for t, s in e["tasks"].items():
            fails = ", ".join(f"{k}: {n}" for k, n in s["failure_reasons"].items()) or "-"
            lines.append(f"| {v} | {t} | {s['successes']}/{s['n']} | {s['success_rate']:.0%} | "
                         f"[{s['wilson95'][0]:.2f}, {s['wilson95'][1]:.2f}] | {s['mean_steps']:.0f} | {fails} | "
                         f"{how} |")
        lines.append(f"| {v} | *average over {len(e['tasks'])} tasks* | | {e['average_success_rate']:.0%} | | | | "
                     f"{how} |")
    return "\n".join(lines) + "\n"


__all__ = ["EvalSpec", "NN_REPLAY", "evaluate", "load_policy", "render_markdown", "summarize", "trained_rerank",
           "trained_retriever", "write_results"]

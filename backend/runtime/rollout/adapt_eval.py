"""One cell of the adaptation experiment: closed-loop rollouts of a task on evaluation seeds, each told what the
instruction planner makes of its instruction with the library as it is *now*.

    plans = plan_seeds("SortCubesSwapped", spec.seeds(), library)   # seed → the planner's answer
    results = evaluate_planned(spec, plans)                          # one RolloutResult dict per seed

Before the variant's demos are in the library the planner maps its instruction to a known family (whose subtasks
are not the variant's) or to nothing; once they are in, the nearest library episode's subtask sequence, fitted to
the scene's layout (``models.planner``). A seed the planner cannot plan is a failure ("unplanned") with no rollout.
The rollouts themselves are ``run_rollout`` with the plan's subtasks, in ``spec.workers`` processes; success is the
scene's own (the simulator's predicates), whatever the plan said.
"""

from __future__ import annotations

from dataclasses import asdict

from backend.runtime.rollout.evaluate import EvalSpec, load_policy

UNPLANNED = "unplanned"


def plan_seeds(task: str, seeds: list[int], library, scene: bool = False) -> dict[int, dict]:
    """seed → {subtasks (None: unplanned), source, matched, score, mirrored, matches_scene, error}: the planner on
    the scene's global instruction with the layout hints its overhead view gives (``slot_hints``) and every
    library-partition episode of ``library`` as a candidate. ``scene``: the scene's own subtasks instead (source
    "scene"; no planner)."""
    from models.planner.families import slot_hints
    from models.planner.instruction import UnknownInstructionError, plan_instruction
    from models.planner.library_sources import library_sources
    from sim import EnvConfig, make_env

    sources = [] if scene else library_sources(library)
    env = make_env(task, EnvConfig(render=False))
    out: dict[int, dict] = {}
    try:
        for seed in seeds:
            env.reset(seed=seed)
            own = [s.instruction for s in env.episode.subtasks]
            if scene:
                out[seed] = {"subtasks": own, "source": "scene", "matched": None, "score": None, "mirrored": False,
                             "matches_scene": True, "error": None}
                continue
            try:
                p = plan_instruction(env.instruction, sources, hints=slot_hints(task, env.episode.params))
            except UnknownInstructionError as e:
                out[seed] = {"subtasks": None, "source": None, "matched": None, "score": None, "mirrored": False,
                             "matches_scene": False, "error": str(e)}
                continue
            out[seed] = {"subtasks": list(p.subtasks), "source": p.source, "matched": p.matched,
                         "score": float(p.score), "mirrored": bool(p.mirrored),
                         "matches_scene": list(p.subtasks) == own, "error": None}
    finally:
        env.close()
    return out


# ---------------------------------------------------------------------------------------------- worker processes
_W: dict = {}


def _init_pool_worker(spec_dict: dict) -> None:
    """A pool worker: ends with its parent (a killed eval leaves no rollouts running), then ``_init_worker``."""
    from backend.library.worker_process import die_with_parent

    die_with_parent()
    _init_worker(spec_dict)


def _init_worker(spec_dict: dict) -> None:
    import torch

    from backend.runtime.rollout.rollout import Rollout
    from backend.runtime.rollout.tracker import make_tracker

    spec = EvalSpec(**spec_dict)
    torch.set_num_threads(spec.threads)
    policy, context = load_policy(spec)
    _W.update(spec=spec, rollout=Rollout(policy, context, make_tracker(spec.rollout), spec.rollout), env=None)


def _run_planned(task: str, seed: int, subtasks: list[str]) -> dict:
    from backend.runtime.rollout.rollout import run_rollout
    from sim import EnvConfig, make_env

    spec = _W["spec"]
    if _W["env"] is None or _W["env"].task.name != task:
        if _W["env"] is not None:
            _W["env"].close()
        _W["env"] = make_env(task, EnvConfig(max_steps=spec.rollout.max_steps, render=False))
    res = run_rollout(_W["env"], seed, _W["rollout"], spec.recordings_dir, subtasks=subtasks)
    return res.to_dict() | {"variant": spec.variant}


def unplanned_result(task: str, seed: int, why: str, spec: EvalSpec) -> dict:
    """The result of a seed the planner could not plan (no rollout ran), shaped like a ``RolloutResult`` dict."""
    return {"task": task, "seed": int(seed), "success": False, "failure_kind": UNPLANNED, "failure": why,
            "steps": 0, "subtasks_done": 0, "n_subtasks": None, "oracle_subtask": spec.rollout.tracker == "oracle",
            "chunks": 0, "retrievals": 0, "refreshes": 0, "mean_confidence": None, "min_confidence": None,
            "policy_s": 0.0, "wall_s": 0.0, "recording": None, "variant": spec.variant}


def evaluate_planned(spec: EvalSpec, plans: dict[int, dict], progress: bool = True, desc: str = "") -> list[dict]:
    """Every evaluation seed of ``spec`` (one task) run with its plan; sorted by seed. Each dict also holds its
    ``plan``."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    import multiprocessing as mp

    from tqdm import tqdm

    from backend.runtime.rollout.tracker import make_tracker

    (task,) = spec.tasks
    seeds = spec.seeds()
    missing = [s for s in seeds if s not in plans]
    if missing:
        raise ValueError(f"no plan for seeds {missing[:5]}")
    load_policy(spec)  # fail fast, and build the pool cache once before the workers read it
    make_tracker(spec.rollout)
    out = [unplanned_result(task, s, plans[s]["error"], spec) for s in seeds if plans[s]["subtasks"] is None]
    jobs = [(task, s, plans[s]["subtasks"]) for s in seeds if plans[s]["subtasks"] is not None]
    bar = tqdm(total=len(seeds), initial=len(out), desc=desc or f"adapt {task}", unit="ep", disable=not progress)

    def tick(r):
        out.append(r)
        bar.update(1)
        bar.set_postfix(success=f"{sum(x['success'] for x in out)}/{len(out)}")

    spec_dict = asdict(spec)
    if jobs and spec.workers == 1:
        _init_worker(spec_dict)
        for j in jobs:
            tick(_run_planned(*j))
    elif jobs:
        with ProcessPoolExecutor(min(spec.workers, len(jobs)), mp_context=mp.get_context("spawn"),
                                 initializer=_init_pool_worker, initargs=(spec_dict,)) as ex:
            for f in as_completed([ex.submit(_run_planned, *j) for j in jobs]):
                tick(f.result())
    bar.close()
    if _W.get("env") is not None:
        _W["env"].close()
        _W["env"] = None
    return sorted((r | {"plan": plans[r["seed"]]} for r in out), key=lambda r: r["seed"])


__all__ = ["UNPLANNED", "evaluate_planned", "plan_seeds", "unplanned_result"]

"""Offline diagnostics on validation windows (``icivla policy diagnose`` → ``results/policy_offline.json``).

    report = diagnose(policy, val, pool, n_context=3, max_windows=200)
    report["conditions"]["reference"]["mae"]                       # mean |predicted − recorded| chunk, joint units
    report["conditions"]["swapped-images"]["change_vs_reference"]   # does the policy look at its cameras?

Each sampled validation window is predicted under five conditions (same policy, same proprio and instructions):
    reference        N_e demos from ``phase-nn`` (same subtask, nearest phase, other episodes)
    wrong-phase      the same subtask's demos farthest in phase
    wrong-task       demos of another task at a similar phase
    no-context       no demos
    swapped-images   reference demos, but the query's camera images come from another validation episode's window
                     of the same task and subtask at the nearest phase (the scene differs, the motion stage matches)
For each: the action error (mean over the chunk's k steps of |predicted − recorded|, per dimension; joints in rad,
grippers in opening 0..1), the fraction of well-formed outputs (the text parses as exactly k × 14 in-range numbers),
and the mean change of the prediction against the reference. A policy that ignores its cameras barely changes under
``swapped-images`` (NOTES: a model that did reached 2/20 in closed loop); one that copies its context changes a lot
under ``wrong-phase``. For ``reference`` and ``no-context`` the report also says whether the chunks steer the
gripper where the recorded ones do (``steering.py``: per-axis slope and correlation in task space).

For a policy with goal tokens the report has a ``goal`` section (no-context prompts): the generated goal's error
against the window's hindsight goal, and steering with the goal tokens *forced* to that true goal — over every
sampled window and over the episode-start windows (first subtask, phase < ``START_PHASE``); for windows of several
tasks also per task (``per_task``: goal error and the generated chunk's end error). Forced steering near 1
with generated steering near 0 says the chunk follows its goal and the goal is what is wrong (results/
policy_experiments.md, row 11: from the start view the goal was 7.7 cm off).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from models.policy.contexts import make_provider
from models.policy.steering import steering
from sim.constants import GRIPPER_DIMS, JOINT_DIMS

CONDITIONS = ("reference", "wrong-phase", "wrong-task", "no-context", "swapped-images")
STEERING_CONDITIONS = ("reference", "no-context")
START_PHASE = 0.05  # phase within the first subtask below which a window counts as an episode start


def goal_check(policy, val, idx) -> dict:
    """The ``goal`` section of the report (module docstring); {} for a policy without goal tokens."""
    if not getattr(policy, "n_goal", 0) or val.goal is None:
        return {}
    from sim.kinematics import GripperFK

    fk = GripperFK()
    rows = {"all": [], "start": []}
    per_task = {}
    for i in idx:
        i = int(i)
        w = val.window(i)
        if w.goal is None:
            continue
        obs, true = _obs(val, i), np.asarray(val.actions[i], np.float64)
        gen = policy.infer(obs, [])
        forced = policy.infer(obs, [], goal=w.goal)
        k = len(forced["actions"])
        row = (np.asarray(val.proprio[i], np.float64), gen["actions"][-1], forced["actions"][-1], true[k - 1],
               float(np.linalg.norm(gen["goal"] - w.goal, axis=-1).max()))
        rows["all"].append(row)
        per_task.setdefault(str(val.task[i]), []).append(row)
        if int(val.subtask_index[i]) == 0 and float(val.phase[i]) < START_PHASE:
            rows["start"].append(row)
    out = {}
    for name, rs in rows.items():
        if not rs:
            out[name] = {"n": 0}
            continue
        p, gen, forced, rec, err = (np.stack(c) if j < 4 else np.asarray(c) for j, c in enumerate(zip(*rs)))
        out[name] = {"n": len(rs), "goal_error_cm_median": float(np.median(err) * 100),
                     "steering_generated": steering(p, gen, rec, fk),
                     "steering_forced_goal": steering(p, forced, rec, fk)}
    if len(per_task) > 1:  # a multi-task policy: where is it worse?
        out["per_task"] = {}
        for task, rs in sorted(per_task.items()):
            p, gen, rec, err = np.stack([r[0] for r in rs]), np.stack([r[1] for r in rs]), \
                np.stack([r[3] for r in rs]), np.asarray([r[4] for r in rs])
            st = steering(p, gen, rec, fk)
            out["per_task"][task] = {"n": len(rs), "goal_error_cm_median": float(np.median(err) * 100),
                                     "chunk_end_error_cm": st["mean_abs_error_cm"]}
    return out


def _obs(cache, i: int, images_from: int | None = None) -> dict:
    j = i if images_from is None else images_from
    w = cache.window(i)
    return {"images": {c: cache.images[c][j] for c in cache.images}, "proprio": np.asarray(cache.proprio[i]),
            "last_action": w.last_action, "instruction": cache.global_instruction[i],
            "subtask_instruction": cache.subtask_instruction[i]}


def swap_partner(val, i: int) -> int | None:
    """A window of another validation episode, same task and subtask, nearest in phase (None if there is none)."""
    same = [j for j in range(len(val)) if val.task[j] == val.task[i] and val.subtask_name[j] == val.subtask_name[i]
            and val.episode_id[j] != val.episode_id[i]]
    if not same:
        return None
    return min(same, key=lambda j: (abs(float(val.phase[j]) - float(val.phase[i])), j))


def _well_formed(policy, out: dict) -> bool | None:
    codec = getattr(policy, "codec", None)
    if codec is None or not out.get("text"):
        return None  # not a text policy (nn-replay): nothing to parse
    return bool(codec.decode_actions(out["text"]).exact)


def diagnose(policy, val, pool, n_context: int = 3, max_windows: int = 200, seed: int = 0,
             progress: bool = True) -> dict:
    """The report (a dict) over up to ``max_windows`` validation windows drawn with ``seed``. ``pool``: the library's
    windows the contexts come from; None (a library without micro-demos) measures the no-context condition only and
    marks the others unavailable."""
    from tqdm import tqdm

    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(len(val), size=min(max_windows, len(val)), replace=False))
    providers, unavailable = {}, {}
    for name, prov in (("reference", "phase-nn"), ("wrong-phase", "wrong-phase"), ("wrong-task", "wrong-task")):
        if pool is not None:
            providers[name] = make_provider(prov, pool, val)
    k = getattr(getattr(policy, "cfg", None), "text", None)
    k = k.chunk_len if k is not None else None
    errs = {c: [] for c in CONDITIONS}
    changes = {c: [] for c in CONDITIONS}
    formed = {c: [] for c in CONDITIONS}
    confs = {c: [] for c in CONDITIONS}
    ends = {c: [] for c in STEERING_CONDITIONS}  # (proprio, decoded last target, recorded last target)
    for i in tqdm(idx, desc="policy diagnose", unit="window", disable=not progress):
        i = int(i)
        partner = swap_partner(val, i)
        ref = None
        for cond in CONDITIONS:
            try:
                if cond == "no-context":
                    demos = []
                elif pool is None:
                    raise ValueError("no library pool: the library holds no micro-demos")
                else:
                    demos = [pool.window(j) for j in providers["reference" if cond == "swapped-images"
                                                               else cond](i, n_context)]
            except ValueError as e:  # e.g. wrong-task with a one-task pool
                unavailable[cond] = str(e)
                continue
            if cond == "swapped-images" and partner is None:
                unavailable[cond] = "no other validation episode with this task and subtask"
                continue
            try:
                out = policy.infer(_obs(val, i, partner if cond == "swapped-images" else None), demos)
            except RuntimeError:  # a text policy that could not hand out an exact chunk
                formed[cond].append(False)
                continue
            pred = np.asarray(out["actions"], np.float64)
            true = np.asarray(val.actions[i][: len(pred)], np.float64)
            errs[cond].append(np.abs(pred - true).mean(0))
            if cond in ends:
                ends[cond].append((np.asarray(val.proprio[i], np.float64), pred[-1], true[-1]))
            formed[cond].append(_well_formed(policy, out))
            if out.get("confidence") is not None:
                confs[cond].append(float(out["confidence"]))
            if cond == "reference":
                ref = pred
            elif ref is not None:
                changes[cond].append(float(np.abs(pred - ref).mean()))
    conditions = {}
    for cond in CONDITIONS:
        if not errs[cond]:
            conditions[cond] = {"unavailable": unavailable.get(cond, "no window could be predicted")}
            continue
        e = np.mean(errs[cond], 0)
        wf = [f for f in formed[cond] if f is not None]
        conditions[cond] = {
            "n": len(errs[cond]), "mae": float(e.mean()), "mae_joints": float(e[list(JOINT_DIMS)].mean()),
            "mae_grippers": float(e[list(GRIPPER_DIMS)].mean()), "mae_per_dim": e.tolist(),
            "well_formed": float(np.mean(wf)) if wf else None,
            "change_vs_reference": float(np.mean(changes[cond])) if changes[cond] else 0.0,
        }
        if ends.get(cond):
            conditions[cond]["steering"] = steering(*(np.stack(col) for col in zip(*ends[cond])))
        if confs[cond]:
            conditions[cond]["confidence_mean"] = float(np.mean(confs[cond]))
            conditions[cond]["confidence_below_0.65"] = float(np.mean(np.asarray(confs[cond]) < 0.65))
    ref_mae = conditions["reference"].get("mae")
    for cond, c in conditions.items():
        if "mae" in c and ref_mae is not None:
            c["mae_minus_reference"] = c["mae"] - ref_mae
    goal = goal_check(policy, val, idx)
    return {"n_windows": int(len(idx)), "n_context": n_context, "chunk_len": k, "conditions": conditions,
            **({"goal": goal} if goal else {}), "confidence_threshold": threshold_check(errs, confs),
            "units": "joint dims [rad], gripper dims [opening 0..1]", "wall_s": time.perf_counter() - t0}


def threshold_check(errs: dict, confs: dict, paper: float = 0.65) -> dict:
    """Is chunk confidence a usable trigger for re-retrieval? Over every predicted chunk of the conditions that
    hold a context (reference, wrong-phase, wrong-task, swapped-images) a chunk is *bad* when its joint error is
    above the median of the reference chunks. Reports the AUROC of (1 - confidence) for bad chunks, the share of
    bad and good chunks below the paper's 0.65, and the threshold with the best Youden J (TPR - FPR)."""
    ref = [float(np.mean(e[list(JOINT_DIMS)])) for e in errs.get("reference", [])]
    pairs = [(float(np.mean(e[list(JOINT_DIMS)])), c) for cond in ("reference", "wrong-phase", "wrong-task",
                                                                  "swapped-images")
             if len(errs.get(cond, [])) == len(confs.get(cond, []))
             for e, c in zip(errs.get(cond, []), confs.get(cond, []))]
    if not ref or len(pairs) < 4:
        return {"unavailable": "too few chunks with a confidence"}
    cut = float(np.median(ref))
    err, conf = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
    bad = err > cut
    if bad.all() or not bad.any():
        return {"unavailable": "every chunk on one side of the error cut", "error_cut": cut}
    # AUROC of low confidence for bad chunks (Mann-Whitney U)
    ranks = np.argsort(np.argsort(-conf)) + 1.0
    auroc = float((ranks[bad].sum() - bad.sum() * (bad.sum() + 1) / 2) / (bad.sum() * (~bad).sum()))
    grid = np.unique(np.round(conf, 3))
    j = [(np.mean(conf[bad] < t) - np.mean(conf[~bad] < t), float(t)) for t in grid]
    best_j, best_t = max(j)
    return {"n_chunks": int(len(pairs)), "error_cut_rad": cut, "auroc_low_confidence_for_bad": auroc,
            "paper_threshold": paper, "bad_below_paper": float(np.mean(conf[bad] < paper)),
            "good_below_paper": float(np.mean(conf[~bad] < paper)), "best_threshold": best_t,
            "best_youden_j": float(best_j), "confidence_quartiles": np.quantile(conf, [0.25, 0.5, 0.75]).tolist()}


def load_validation(cfg, data_dir, episodes=None, val_cache=None):
    """Validation windows at ``cfg``'s image sizes: a saved cache, or cut from a generated dir's validation
    partition with the library's statistics (cached under ``<data dir>/cache/policy``)."""
    from models.policy.data import WindowCache, cache_key, cached, demos_from_episodes
    from models.normalization import NormStats
    from backend.library import NORM_STATS_FILE, library_root

    if val_cache:
        c = WindowCache.load(val_cache)
        c.check_fits(cfg)
        return c
    if not episodes:
        raise ValueError("give --episodes (a generated dir) or --val-cache")
    stats = NormStats.load(library_root(data_dir) / NORM_STATS_FILE)
    sizes = {c: cfg.image_sizes[c] for c in cfg.cameras}
    key = cache_key(str(Path(episodes).resolve()), "validation", sizes, stats.to_json(), "last_action+goal")
    return cached(Path(data_dir) / "cache" / "policy" / f"validation-{key}", lambda: WindowCache.from_demos(
        demos_from_episodes(episodes, "validation", data_dir), cfg,
        {"norm_stats": stats.to_json(), "source": f"{episodes}:validation"}))


def write_diagnostics(report: dict, path, variant: str, provenance: dict | None = None) -> Path:
    """Merge ``report`` under ``variants[variant]`` of the JSON at ``path`` (other variants are kept)."""
    path = Path(path)
    doc = json.loads(path.read_text()) if path.is_file() else {}
    doc["what"] = ("offline diagnostics on validation windows (icivla policy diagnose): action error, well-formed "
                   "outputs, and the error under wrong contexts and swapped query images")
    doc.setdefault("variants", {})[variant] = report | {"provenance": provenance or {}}
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=float) + "\n")
    tmp.replace(path)
    return path


__all__ = ["CONDITIONS", "diagnose", "load_validation", "swap_partner", "write_diagnostics"]

"""How well the detector + gate advance on recorded, segmented episodes: for every boundary between two subtasks,
the control step the tracker advanced at minus the step the subtask really completed (negative: too early).

    probs = episode_probabilities(det, data)            # per episode (frames, (R, n_subtasks) p)
    report = boundary_report(data, probs, GateConfig())  # {"overall": {...}, "per_task": {...}, "boundaries": [...]}
    gate = tune_gate(data, probs)                        # the best (threshold, consecutive) on *this* data

The replay is sequential, like the live tracker: it starts on subtask 0 and asks about its own current subtask, so
an early advance is followed by questions about the next subtask. Only boundaries *between* subtasks are scored:
after the last one the env ends the episode on success, and recorded episodes stop there. Frames are the cached
ones (every 5 control steps, the cameras' recorded rate), so a perfect detector is 0–4 steps late.
"""

from __future__ import annotations

import itertools

import numpy as np

from models.planner.configuration_detector import GateConfig
from models.planner.data import CompletionData
from models.planner.detector import CompletionDetector
from models.planner.gate import replay

WITHIN = (5, 10)


def episode_probabilities(det: CompletionDetector, data: CompletionData) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per episode of ``data``: (frames (R,), p (R, n_subtasks)), p[r, j] = p(subtask j complete at row r)."""
    out = []
    for e in data.episodes:
        a, b = e["rows"]
        instr = [s["instruction"] for s in e["subtasks"]]
        rows = np.arange(a, b)
        n, m = len(rows), len(instr)
        imgs = {c: np.repeat(v[a:b], m, axis=0) for c, v in data.images.items()}
        p = det.probabilities(imgs, np.repeat(data.proprio[a:b], m, axis=0),
                              [s for _ in range(n) for s in instr]) if n and m else np.zeros(0)
        out.append((data.row_frame[a:b].copy(), np.asarray(p).reshape(n, m)))
    return out


def _stats(x: list[float]) -> dict:
    if not x:
        return {"n": 0, "mean": None, "median": None, "p90": None}
    a = np.abs(np.asarray(x, np.float64))
    return {"n": len(a), "mean": float(a.mean()), "median": float(np.median(a)), "p90": float(np.percentile(a, 90))}


def summarise(bounds: list[dict]) -> dict:
    n = len(bounds)
    errs = [b["error"] for b in bounds if b["error"] is not None]
    early = [e for e in errs if e < 0]
    late = [e for e in errs if e > 0]
    out = {"boundaries": n, "detected": len(errs), "missed": n - len(errs),
           "too_early": {**_stats(early), "share": len(early) / n if n else None},
           "too_late": {**_stats(late), "share": len(late) / n if n else None},
           "exact": sum(e == 0 for e in errs), "abs_error": _stats(errs)}
    for w in WITHIN:
        out[f"within_{w}"] = sum(abs(e) <= w for e in errs) / n if n else None
    return out


def boundary_report(data: CompletionData, probs: list, gate: GateConfig) -> dict:
    bounds = []
    for e, (frames, p) in zip(data.episodes, probs):
        spacing = int(frames[1] - frames[0]) if len(frames) > 1 else gate.every
        if gate.every % spacing:
            raise ValueError(f"gate.every {gate.every} is not a multiple of the rows' spacing {spacing}")
        step = gate.every // spacing
        adv = replay(frames[::step], p[::step], gate)
        for j, s in enumerate(e["subtasks"][:-1]):
            pred = adv[j] if j < len(adv) else None
            bounds.append({"episode_id": e["episode_id"], "task": e["task"], "subtask": j,
                           "instruction": s["instruction"], "true": int(s["end"]), "advanced": pred,
                           "error": None if pred is None else int(pred - s["end"])})
    tasks = sorted({b["task"] for b in bounds})
    return {"gate": gate.to_dict(), "overall": summarise(bounds),
            "per_task": {t: summarise([b for b in bounds if b["task"] == t]) for t in tasks}, "boundaries": bounds}


def tune_gate(data: CompletionData, probs: list, every: int = 5, min_dwell: int = 10,
              thresholds=(0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9), consecutive=(1, 2, 3, 4)) -> tuple[GateConfig, list]:
    """The gate with the most boundaries within ±5 steps (then ±10, then the smallest mean |error|) on ``data``:
    choose it on a partition the report is not made on."""
    scored = []
    for th, k in itertools.product(thresholds, consecutive):
        g = GateConfig(threshold=th, consecutive=k, min_dwell=min_dwell, every=every)
        o = boundary_report(data, probs, g)["overall"]
        mean = o["abs_error"]["mean"] if o["abs_error"]["mean"] is not None else float("inf")
        scored.append(((o["within_5"] or 0.0, o["within_10"] or 0.0, -mean), g, o))
    scored.sort(key=lambda s: s[0], reverse=True)
    table = [{"threshold": g.threshold, "consecutive": g.consecutive, "within_5": o["within_5"],
              "within_10": o["within_10"], "mean_abs": o["abs_error"]["mean"], "missed": o["missed"]}
             for _, g, o in scored]
    return scored[0][1], table


__all__ = ["WITHIN", "boundary_report", "episode_probabilities", "summarise", "tune_gate"]

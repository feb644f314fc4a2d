"""What a rollout adds to its run's ``.rrd`` besides the cameras, joints and subtasks every run records
(``RunRecorder.log_env_step``): the generated chunks, their confidence and the retrieved demos. Entity paths are
spelled once here; readers and tests use them too."""

from __future__ import annotations

import json

import numpy as np
import rerun as rr

PLAN = "policy/plan"  # static rr.TextDocument: the operator's instruction and the planner's subtasks (a run's)
POLICY_INFO = "policy/info"  # static rr.TextDocument: policy, context source, tracker (oracle_subtask), config
CHUNK_LOG = "policy/chunk"  # rr.TextLog per chunk: index, subtask, context size, confidence, latency, text
CHUNK_ACTIONS = "policy/chunk_actions"  # rr.Tensor (k, 14) per chunk, joint units
CONFIDENCE = "policy/confidence"  # rr.Scalars per chunk: the thresholded confidence
CONFIDENCE_MIN = "policy/confidence_min"  # rr.Scalars per chunk (when the policy gives it)
RETRIEVAL_LOG = "retrieval/demos"  # rr.TextLog per retrieval: reason, demo ids and scores
RETRIEVAL_SCORES = "retrieval/scores"  # rr.BarChart per retrieval: the scores, farthest demo first


def log_info(rec, info: dict) -> None:
    lines = [f"**{k}:** {v if not isinstance(v, dict) else json.dumps(v)}  " for k, v in info.items()]
    rec.log(POLICY_INFO, rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)


def log_plan(rec, plan: dict) -> None:
    """The run's plan: the operator's text, the instruction given to the policy, the subtasks (numbered)."""
    lines = []
    for k, v in plan.items():
        if isinstance(v, (list, tuple)):
            lines.append(f"**{k}:**  ")
            lines += [f"{i + 1}. {x}  " for i, x in enumerate(v)]
        else:
            lines.append(f"**{k}:** {v}  ")
    rec.log(PLAN, rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN), static=True)


def log_retrieval(rec, reason: str, ids: list[str], scores: list[float]) -> None:
    text = f"{reason}: " + ", ".join(f"{i} ({s:.3f})" for i, s in zip(ids, scores)) if ids else f"{reason}: none"
    rec.log(RETRIEVAL_LOG, rr.TextLog(text, level=rr.TextLogLevel.INFO))
    if scores:
        rec.log(RETRIEVAL_SCORES, rr.BarChart(np.asarray(scores, np.float64)))


def log_chunk(rec, index: int, subtask_index: int, out: dict, confidence: float | None, n_context: int,
              latency_s: float, refreshed: bool) -> None:
    conf = "n/a" if confidence is None else f"{confidence:.3f}"
    text = (f"chunk {index}: subtask {subtask_index + 1}, {n_context} demos, confidence {conf}"
            f"{' (after a refresh)' if refreshed else ''}, {latency_s * 1e3:.0f} ms")
    if out.get("text"):
        text += f"\n{out['text']}"
    rec.log(CHUNK_LOG, rr.TextLog(text, level=rr.TextLogLevel.INFO))
    rec.log(CHUNK_ACTIONS, rr.Tensor(np.asarray(out["actions"], np.float32), dim_names=["step", "dim"]))
    if confidence is not None:
        rec.log(CONFIDENCE, rr.Scalars(float(confidence)))
    if out.get("confidence_min") is not None:
        rec.log(CONFIDENCE_MIN, rr.Scalars(float(out["confidence_min"])))


__all__ = ["CHUNK_ACTIONS", "CHUNK_LOG", "CONFIDENCE", "CONFIDENCE_MIN", "PLAN", "POLICY_INFO", "RETRIEVAL_LOG",
           "RETRIEVAL_SCORES", "log_chunk", "log_info", "log_plan", "log_retrieval"]

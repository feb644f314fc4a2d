"""What the "Instruct" GUI folder draws, as plain functions of a ``RunState``: the status lines, the plan with the
current subtask, the references table and thumbnail strip, and the timeline of reference switches."""

from __future__ import annotations

import html

import numpy as np

from app.viewer.retrieval_view import camera_strip

REASON_MARK = {"start": "●", "subtask-changed": "▲", "low-confidence": "✕", "next-chunk": "·"}
REASON_TEXT = {"start": "start", "subtask-changed": "subtask changed", "low-confidence": "low confidence → refresh",
               "next-chunk": "next chunk"}
MAX_TIMELINE = 14  # events listed (the newest)
STRIP_H = 56  # [px] height of each camera thumbnail in the references strip
ORACLE_NOTE = "*oracle subtask*: the subtask advances by the simulator's own predicates, not a learned tracker"


def _e(text) -> str:
    return html.escape(str(text))


def status_markdown(s, threshold: float) -> str:
    """Run id, status, the outcome / progress line, step, the chunk confidence against the refresh threshold."""
    conf = "–" if s.confidence is None else f"{s.confidence:.3f}"
    if s.confidence is not None:
        conf += " (below the threshold: refresh)" if s.confidence < threshold else ""
    elif s.chunk_index >= 0:
        conf = "n/a (this policy gives none)"
    color = {"succeeded": "#1b7f3b", "failed": "#b00020"}.get(s.status)
    msg = f"**{_e(s.message)}**"
    lines = [f'<span style="color:{color}">{msg}</span>' if color else msg,
             f"<small>{_e(s.id)} · {_e(s.status)} · {_e(s.task)} seed {s.seed if s.seed is not None else '…'} · "
             f"step {s.step}/{s.max_steps or '…'} · {_e(s.policy)}</small>",
             f"Chunk confidence: **{conf}** <small>(refresh below {threshold:.2f}; {s.refreshes} refreshes)</small>"]
    if s.oracle_subtask:
        lines.append(f"<small>{ORACLE_NOTE}</small>")
    return "  \n".join(lines)


def plan_markdown(s) -> str:
    """The plan's subtasks numbered, done ones struck through, the current one bold with a marker. Under the learned
    detector the rows follow its estimate, and a row where the simulator's predicates disagree says so (the detector
    advanced before the subtask was done, or has not yet seen one that is), so an operator can audit the detector."""
    p = s.plan
    subtasks = list(s.subtasks) or list(p.subtasks)
    head = (f"**Plan** <small>({_e(p.source)}: {_e(p.matched)}, score {p.score:.2f})</small>  \n"
            f"*{_e(s.instruction)}*")
    if s.scene_instruction and s.scene_instruction != s.instruction:
        head += f"  \n<small>scene instruction given to the policy: {_e(s.scene_instruction)}</small>"
    tracker = "oracle subtask" if s.oracle_subtask else "visual detector"
    rows = []
    for i, text in enumerate(subtasks):
        tracked_done = i < s.subtask_index
        if tracked_done:
            row = f"{i + 1}. ~~{_e(text)}~~ ✓"
        elif i == s.subtask_index and s.active:
            row = f"{i + 1}. **▶ {_e(text)}** <small>({tracker})</small>"
        else:
            row = f"{i + 1}. {_e(text)}"
        if not s.oracle_subtask and tracked_done != (i < s.subtasks_done):
            row += (" <small>(detector: done; the simulator: not yet)</small>" if tracked_done else
                    " <small>(the simulator: done; the detector: not yet)</small>")
        rows.append(row)
    return head + "\n\n" + "\n".join(rows)


def references_markdown(s) -> str:
    """Which demos the latest chunk used: a table of rank, demo id, subtask and score (or nn-replay's distance)."""
    if not s.references:
        return "<small>No references yet.</small>" if s.active else "<small>No references.</small>"
    kind = {"retrieved": "retrieved context (N_e = %d, from %s)" % (len(s.references), _e(s.context)),
            "audited": "what the retriever picks for this subtask — shown for audit, not in this policy's prompt "
                       "(it was trained without context)"}.get(
        s.reference_kind, "window replayed by nn-replay (it takes no retrieved context)")
    rows = [f"**References** <small>— {kind}</small>", "", "| # | demo | subtask | score |", "|---|---|---|---|"]
    for r in s.references:
        score = f"cos {r.score:.3f}" if r.score is not None else (
            f"dist {r.distance:.4f}" if r.distance is not None else "–")
        sub = r.subtask_instruction or f"subtask {r.subtask_index + 1}"
        rows.append(f"| {r.rank} | {_e(r.demo_id)} | {_e(sub)} | {score} |")
    return "\n".join(rows)


def references_strip(jpegs: list[list[bytes | None]], height: int = STRIP_H) -> np.ndarray:
    """One row per reference (its cameras side by side), rows stacked with a white gap, as (H, W, 3) uint8."""
    rows = [camera_strip(cams, height) for cams in jpegs] or [np.full((height, height, 3), 255, np.uint8)]
    w = max(r.shape[1] for r in rows)
    out = []
    for r in rows:
        pad = np.full((r.shape[0], w - r.shape[1], 3), 255, np.uint8)
        out += [np.concatenate([r, pad], axis=1), np.full((4, w, 3), 255, np.uint8)]
    return np.concatenate(out[:-1], axis=0)


def timeline_markdown(s) -> str:
    """Every reference switch (newest last): step, reason (● start, ▲ subtask changed, ✕ low confidence), subtask,
    the closest new reference."""
    if not s.events:
        return "<small>Timeline: no switches yet.</small>"
    n_conf = sum(e.reason == "low-confidence" for e in s.events)
    rows = [f"**Timeline** <small>— {len(s.events)} switches, {n_conf} confidence-triggered</small>", "",
            "| step | | why | subtask | closest reference |", "|---|---|---|---|---|"]
    for e in s.events[-MAX_TIMELINE:]:
        ref = _e(e.demo_ids[0]) if e.demo_ids else "–"
        rows.append(f"| {e.step} | {REASON_MARK.get(e.reason, '?')} | {_e(REASON_TEXT.get(e.reason, e.reason))} | "
                    f"{e.subtask_index + 1} | {ref} |")
    return "\n".join(rows)


__all__ = ["ORACLE_NOTE", "plan_markdown", "references_markdown", "references_strip", "status_markdown",
           "timeline_markdown"]

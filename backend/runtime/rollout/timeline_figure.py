"""One rollout drawn as a figure: which retrieved reference was in the prompt at which step, the subtask boundaries,
each retrieval (start / subtask change / low confidence) and the chunk confidence.

    draw_timeline(result.to_dict(logs=True), "results/eval/timeline_DrawerThenSort.png")
"""

from __future__ import annotations

from pathlib import Path

from backend.runtime.rollout.rollout import LOW_CONFIDENCE, NEXT_CHUNK, START, SUBTASK_CHANGED

REASON_COLOURS = {START: "tab:green", SUBTASK_CHANGED: "tab:blue", LOW_CONFIDENCE: "tab:red", NEXT_CHUNK: "tab:gray"}


def reference_spans(result: dict) -> list[tuple[str, int, int]]:
    """(demo id, first step, last step) of every stretch a reference stayed in the prompt, from the chunk log."""
    chunks = result["chunk_log"]
    end = int(result["steps"])
    spans: list[tuple[str, int, int]] = []
    open_: dict[str, int] = {}
    for i, c in enumerate(chunks):
        nxt = chunks[i + 1]["step"] if i + 1 < len(chunks) else end
        ids = set(c["demo_ids"])
        for d in list(open_):
            if d not in ids:
                spans.append((d, open_.pop(d), c["step"]))
        for d in c["demo_ids"]:
            open_.setdefault(d, c["step"])
        if i + 1 == len(chunks):
            spans += [(d, s, nxt) for d, s in open_.items()]
    return spans


def subtask_boundaries(result: dict) -> list[tuple[int, int]]:
    """(step, new subtask index) wherever the chunk log's subtask changes."""
    out, prev = [], None
    for c in result["chunk_log"]:
        if prev is not None and c["subtask_index"] != prev:
            out.append((c["step"], c["subtask_index"]))
        prev = c["subtask_index"]
    return out


def draw_timeline(result: dict, path: str | Path, subtasks: list[str] | None = None,
                  threshold: float | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    spans = reference_spans(result)
    ids = list(dict.fromkeys(d for d, _, _ in spans))
    fig, (ax, axc) = plt.subplots(2, 1, figsize=(9, 1.8 + 0.22 * len(ids) + 1.4), dpi=110, sharex=True,
                                  gridspec_kw={"height_ratios": [max(2, len(ids)) * 0.22 + 1, 1.4]})
    for d, s, e in spans:
        ax.broken_barh([(s, max(e - s, 1))], (ids.index(d) - 0.4, 0.8), color="tab:gray", alpha=0.7)
    ax.set_yticks(range(len(ids)), ids, fontsize=6)
    ax.invert_yaxis()
    for step, idx in subtask_boundaries(result):
        for a in (ax, axc):
            a.axvline(step, color="k", lw=0.8, ls="--")
        label = subtasks[idx] if subtasks and idx < len(subtasks) else f"subtask {idx}"
        ax.text(step, -0.8, label, fontsize=6, rotation=0, va="bottom")
    for r in result.get("retrieval_log", []):
        ax.plot(r["step"], -0.6, marker="v", color=REASON_COLOURS.get(r["reason"], "k"), ms=5)
    handles = [plt.Line2D([], [], marker="v", ls="", color=c, label=f"retrieval: {k}")
               for k, c in REASON_COLOURS.items()]
    ax.legend(handles=handles, fontsize=6, loc="lower right")
    ax.set_title(f"{result['task']} seed {result['seed']}: references in the prompt "
                 f"({'success' if result['success'] else 'failure: ' + str(result.get('failure_kind'))})",
                 fontsize=9)
    steps = [c["step"] for c in result["chunk_log"]]
    conf = [c["confidence"] if c["confidence"] is not None else float("nan") for c in result["chunk_log"]]
    axc.step(steps, conf, where="post", color="tab:purple")
    if threshold is not None:
        axc.axhline(threshold, color="tab:red", lw=0.8, ls=":")
    axc.set_ylim(0, 1)
    axc.set_ylabel("confidence", fontsize=7)
    axc.set_xlabel("control step (50 Hz)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


__all__ = ["draw_timeline", "reference_spans", "subtask_boundaries"]

"""A suite's table as JSON, markdown and a PNG (success rate per cell and task with 95% Wilson intervals)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from backend.runtime.rollout.wilson import wilson_interval


def _cell_summary(row: dict) -> dict:
    """Per task (k, n, rate, interval) and the pooled average of a finished cell's row."""
    tasks = row["summary"]["tasks"]
    k = sum(t["successes"] for t in tasks.values())
    n = sum(t["n"] for t in tasks.values())
    lo, hi = wilson_interval(k, n)
    return {"tasks": {name: {"successes": t["successes"], "n": t["n"], "success_rate": t["success_rate"],
                             "wilson95": t["wilson95"]} for name, t in tasks.items()},
            "average": {"successes": k, "n": n, "success_rate": k / n if n else None, "wilson95": [lo, hi],
                        "mean_of_task_rates": row["summary"]["average_success_rate"]},
            "oracle_subtask": row["summary"]["oracle_subtask"]}


def build_doc(suite, rows: list[dict], provenance: dict) -> dict:
    cells = []
    for row in rows:
        c = {"name": row["cell"]["name"], "cell": row["cell"]}
        if "missing" in row:
            c["missing"] = row["missing"]
        else:
            c |= _cell_summary(row) | {"wall_s": row.get("wall_s"), "date": row.get("date"),
                                       "checkpoint": row["spec"].get("checkpoint"),
                                       "retriever": row["spec"].get("retriever")}
        cells.append(c)
    return {"suite": suite.name, "title": suite.title, "what": suite.what, "tasks": list(suite.tasks),
            "episodes_per_task": suite.episodes, "data_dir": suite.data_dir, "spec": suite.spec,
            "rollout": suite.rollout, "seeds": "evaluation partition, seeds 0..episodes-1 of its range",
            "cells": cells, "provenance": provenance}


def render_markdown(doc: dict) -> str:
    tasks = doc["tasks"]
    oracle = any(c.get("oracle_subtask") for c in doc["cells"] if "missing" not in c)
    lines = [f"# {doc['title']}", "", doc["what"], "",
             f"{doc['episodes_per_task']} rollouts per task and cell on evaluation seeds; success with the 95% "
             f"Wilson interval. Subtask switching: {'the simulator oracle' if oracle else 'the learned visual planner'}.",
             "", "| cell | " + " | ".join(tasks) + " | average (pooled) |",
             "|---|" + "---|" * (len(tasks) + 1)]
    for c in doc["cells"]:
        if "missing" in c:
            lines.append(f"| {c['name']} | " + " | ".join("—" for _ in tasks) + f" | not run: {c['missing']} |")
            continue
        cols = []
        for t in tasks:
            s = c["tasks"].get(t)
            cols.append("—" if s is None else
                        f"{s['success_rate']:.0%} ({s['successes']}/{s['n']}) [{s['wilson95'][0]:.2f}, "
                        f"{s['wilson95'][1]:.2f}]")
        a = c["average"]
        cols.append(f"**{a['success_rate']:.0%}** [{a['wilson95'][0]:.2f}, {a['wilson95'][1]:.2f}]")
        lines.append(f"| {c['name']} | " + " | ".join(cols) + " |")
    return "\n".join(lines) + "\n"


def render_png(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = [c for c in doc["cells"] if "missing" not in c]
    groups = doc["tasks"] + (["average"] if len(doc["tasks"]) > 1 else [])
    fig, ax = plt.subplots(figsize=(max(5.0, 1.3 * len(groups) * max(1, len(cells)) / 2 + 2), 3.6), dpi=110)
    width = 0.8 / max(1, len(cells))
    x = np.arange(len(groups))
    for i, c in enumerate(cells):
        stats = [c["tasks"].get(t) if t != "average" else c["average"] for t in groups]
        rate = np.array([np.nan if s is None else s["success_rate"] for s in stats])
        lo = np.array([np.nan if s is None else s["wilson95"][0] for s in stats])
        hi = np.array([np.nan if s is None else s["wilson95"][1] for s in stats])
        ax.bar(x + (i - (len(cells) - 1) / 2) * width, rate, width, label=c["name"],
               yerr=np.vstack([rate - lo, hi - rate]), capsize=2, error_kw={"lw": 0.8})
    ax.set_xticks(x, groups, rotation=20, ha="right", fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95% Wilson)")
    ax.set_title(doc["title"], fontsize=9)
    ax.legend(fontsize=7, ncol=2)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_report(suite, rows: list[dict], out_dir: Path, provenance: dict) -> dict:
    doc = build_doc(suite, rows, provenance)
    out_dir.mkdir(parents=True, exist_ok=True)
    base = out_dir / suite.name
    tmp = base.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=float) + "\n")
    tmp.replace(base.with_suffix(".json"))
    base.with_suffix(".md").write_text(render_markdown(doc))
    if any("missing" not in c for c in doc["cells"]):
        render_png(doc, base.with_suffix(".png"))
    return doc


__all__ = ["build_doc", "render_markdown", "render_png", "write_report"]

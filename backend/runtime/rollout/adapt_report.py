"""The adaptation experiment's results as JSON, markdown and a PNG: per variant, success without and with its
demonstrations in the library (same evaluation seeds, 95% Wilson intervals), the demos (which came through teleop),
how the planner planned each rollout, and the weights' SHA-256 before and after."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np

TARGET_RATE = 0.7  # the issue: >= 70% with the demos, and a clear gap over without
TITLE = "Test-time adaptation: a fixed policy with and without a few demonstrations of an unseen variant"
WHAT = ("Task variants no training config includes (sim/tasks/variants.py) get at most 5 demonstrations, in the "
        "library only: nothing is trained. The fixed policy runs on the same evaluation seeds without them (the "
        "library as found) and with them; each rollout is told the instruction planner's plan for the variant's "
        "instruction with the library of that cell. A clear gap: the two 95% Wilson intervals do not overlap.")


def _cell_stats(row: dict) -> dict:
    s = row["summary"]
    plans = Counter((e.get("plan") or {}).get("source") or "unplanned" for e in row["episodes"])
    fits = sum(bool((e.get("plan") or {}).get("matches_scene")) for e in row["episodes"])
    return {"successes": s["successes"], "n": s["n"], "success_rate": s["success_rate"], "wilson95": s["wilson95"],
            "failure_reasons": s["failure_reasons"], "mean_steps": s["mean_steps"],
            "plan_sources": dict(plans), "plans_matching_the_scene": fits, "wall_s": row.get("wall_s"),
            "date": row.get("date")}


def build_doc(spec, rows: list[dict], library: dict, provenance: dict) -> dict:
    from sim.tasks import REGISTRY

    variants = []
    for r in rows:
        wo, wi = _cell_stats(r["without"]), _cell_stats(r["with"])
        demos = r["with"].get("demos", [])
        clear = wi["wilson95"][0] > wo["wilson95"][1]
        cls = REGISTRY[r["variant"]]
        variants.append({
            "variant": r["variant"], "variant_of": getattr(cls, "variant_of", None), "description": cls.description,
            "without": wo, "with": wi, "gap": wi["success_rate"] - wo["success_rate"], "clear_gap": clear,
            "meets_target": bool(wi["success_rate"] >= TARGET_RATE and clear),
            "demos": [{k: d.get(k) for k in ("episode_id", "seed", "via", "n_demos", "frames", "spans",
                                             "teleop_failure")} for d in demos],
            "teleop_episode_ids": [d["episode_id"] for d in demos if d.get("via") == "teleop"],
            "weights": r["weights"], "sha256_before": r["sha256_before"], "sha256_after": r["sha256_after"],
            "weights_unchanged": r["sha256_before"] == r["sha256_after"],
            "seeds": r["without"]["seeds"], "same_seeds": r["without"]["seeds"] == r["with"]["seeds"]})
    rates = {c: [v[c]["success_rate"] for v in variants] for c in ("without", "with")}
    espec = spec.eval_spec(spec.variants[0])
    return {"experiment": "adapt", "title": TITLE, "what": WHAT,
            "policy": {"variant": spec.policy_variant, "checkpoint": str(espec.checkpoint_dir or ""),
                       "retriever": spec.retriever},
            "rollout": spec.rollout.to_dict(), "oracle_subtask": spec.rollout.tracker == "oracle", "plan": spec.plan,
            "episodes_per_cell": spec.episodes, "demos_per_variant": spec.demos,
            "seeds": "evaluation partition, seeds 0..episodes-1 of its range, the same in both cells",
            "demo_seeds": "library partition (backend.library.partitions), chosen to show every instruction text",
            "target": {"with_rate": TARGET_RATE, "clear_gap": "with's Wilson low > without's Wilson high"},
            "average": {c: float(np.mean(v)) for c, v in rates.items()}, "variants": variants,
            "library": library, "provenance": provenance, "data_dir": spec.data_dir}


def _fmt(c: dict) -> str:
    return (f"{c['success_rate']:.0%} ({c['successes']}/{c['n']}) "
            f"[{c['wilson95'][0]:.2f}, {c['wilson95'][1]:.2f}]")


def render_markdown(doc: dict) -> str:
    how = "the simulator oracle" if doc["oracle_subtask"] else "the learned visual planner"
    told = "the instruction planner's plan" if doc["plan"] == "planner" else "the scene's own subtasks"
    lines = [f"# {doc['title']}", "", doc["what"], "",
             f"Policy `{doc['policy']['variant']}` ({doc['policy']['checkpoint'] or 'no checkpoint'}); "
             f"{doc['episodes_per_cell']} rollouts per cell on evaluation seeds; at most {doc['demos_per_variant']} "
             f"demos per variant; subtask switching: {how}; each rollout told {told}. "
             f"Target: >= {doc['target']['with_rate']:.0%} with the demos and non-overlapping intervals.", "",
             "| variant | without demos | with demos | gap | clear gap | target | demos (teleop) | weights |",
             "|---|---|---|---|---|---|---|---|"]
    for v in doc["variants"]:
        n_tel = len(v["teleop_episode_ids"])
        lines.append(f"| {v['variant']} | {_fmt(v['without'])} | {_fmt(v['with'])} | {v['gap']:+.0%} | "
                     f"{'yes' if v['clear_gap'] else 'no'} | {'met' if v['meets_target'] else 'missed'} | "
                     f"{len(v['demos'])} ({n_tel}) | {'unchanged' if v['weights_unchanged'] else 'CHANGED'} |")
    lines += ["", "## Per variant", ""]
    for v in doc["variants"]:
        lines += [f"### {v['variant']} (variant of {v['variant_of']})", "", v["description"], ""]
        for cell in ("without", "with"):
            c = v[cell]
            fails = ", ".join(f"{k}: {n}" for k, n in c["failure_reasons"].items()) or "-"
            plans = ", ".join(f"{k}: {n}" for k, n in c["plan_sources"].items())
            lines.append(f"- **{cell}**: {_fmt(c)}; failures {fails}; plans {plans} "
                         f"({c['plans_matching_the_scene']}/{c['n']} the scene's own subtasks)")
        lines.append("- demos: " + ", ".join(f"`{d['episode_id']}` ({d['via']}, seed {d['seed']}, {d['n_demos']} "
                                             "micro-demos)" for d in v["demos"]))
        for k, h in v["sha256_before"].items():
            lines.append(f"- {k} weights `{Path(v['weights'][k]).name}` sha256 {h[:16]}… before, "
                         f"{v['sha256_after'].get(k, '?')[:16]}… after")
        lines.append("")
    lib = doc["library"]
    lines.append(f"Library: {lib['episodes_before']} episodes before, {lib['episodes_after']} after "
                 f"(same set: {lib['same_episode_set']}).")
    return "\n".join(lines) + "\n"


def render_png(doc: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [v["variant"] for v in doc["variants"]]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(4.5, 2.2 * len(names) + 1.5), 3.6), dpi=110)
    for i, cell in enumerate(("without", "with")):
        rate = np.array([v[cell]["success_rate"] for v in doc["variants"]])
        lo = np.array([v[cell]["wilson95"][0] for v in doc["variants"]])
        hi = np.array([v[cell]["wilson95"][1] for v in doc["variants"]])
        ax.bar(x + (i - 0.5) * 0.38, rate, 0.38, label=f"{cell} demos", yerr=np.vstack([rate - lo, hi - rate]),
               capsize=3, error_kw={"lw": 0.8})
    ax.axhline(doc["target"]["with_rate"], ls="--", lw=0.8, color="grey", label="target (with)")
    ax.set_xticks(x, names, fontsize=8)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success rate (95% Wilson)")
    ax.set_title("Test-time adaptation: success without / with demos", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_adapt_report(spec, rows: list[dict], library: dict, out_dir: Path, provenance: dict) -> dict:
    doc = build_doc(spec, rows, library, provenance)
    out_dir.mkdir(parents=True, exist_ok=True)
    base = out_dir / "adapt"
    tmp = base.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2, default=float) + "\n")
    tmp.replace(base.with_suffix(".json"))
    base.with_suffix(".md").write_text(render_markdown(doc))
    render_png(doc, base.with_suffix(".png"))
    return doc


__all__ = ["TARGET_RATE", "build_doc", "render_markdown", "render_png", "write_adapt_report"]

"""The Recall@K report of a training run: baselines, the paper's ladder, Recall@1 against mining cycles.

    data = EvalData.load(library, episodes_dir, embedder)          # validation queries + library items, as tables
    result = recall_report(run_dir, data)                          # dict: rows, curve, provenance of the run
    write_report(result, "results/retriever_recall")               # .json, .md, .png

Rows (validation queries ranked against every library item; relevance = the DTW-best same-subtask library item
from the query's recorded future):
    frozen features    images + proprio through the untrained towers (cycle 0), L2 nearest neighbour
    text only          instruction cosine (frozen MiniLM), ties broken at random
    base encoder       cycle 0 (untrained towers + frozen MiniLM), cosine over the whole library
    + semantic filter  the paper's second rung, read as training supervision: the encoder trained on the semantic
                       filter's positives alone (the ``no_dtw`` ablation run, when one is given: positive = the
                       semantic nearest neighbour, no DTW); without that run the rung is left out
    one mining cycle   cycle 1, cosine over the whole library
    full               the cycle where the ε = 5 % rule stops (or 5), cosine over the whole library
    base + query-time instruction filter
                       the base encoder ranking only the library items of the 64 highest instruction cosines
                       (ties kept: every item with the query's own instructions stays in); ``relevant_kept`` says
                       how often the relevant item survives that filter at all
Every trained encoder is also scored with that query-time filter in front (``filtered`` in the curve).

Why the query-time filter is not the rung: a rung that filters with one encoder and ranks with the same encoder is
the encoder itself, and filtering by instruction text cuts motions the relevance target counts as matches — in
SingleArmGrasp the DTW-best item is often the same reach towards a cube of another colour, whose instruction the
filter ranks below the 64 items that name the query's colour.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.retriever.checkpoint import load_checkpoint, read_provenance
from models.retriever.data import QUERY_PARTITION, DemoSet, partition_demos
from models.retriever.evaluate import (
    RecallBench, cosine_rank, filter_keeps, filtered_rank, frozen_features, l2_rank, text_rank, text_vectors,
)
from models.retriever.features import FeatureTable

PAPER_LADDER = {"base encoder": (27.8, 52.4), "+ semantic filter": (41.6, 67.9), "one mining cycle": (56.9, 80.7),
                "full": (70.8, 90.1)}  # RoboTwin 2.0 Recall@1 / Recall@5 [%]


@dataclass
class EvalData:
    bench: RecallBench
    q_table: FeatureTable
    lib_table: FeatureTable

    @classmethod
    def load(cls, library, episodes_dir, embedder, progress=None) -> "EvalData":
        queries = partition_demos(episodes_dir, QUERY_PARTITION, library.data_dir, progress)
        items = library.demos()
        if not items or not queries:
            raise ValueError(f"need validation queries ({len(queries)}) and library items ({len(items)})")
        qs, ls = DemoSet.pair(queries, items)
        return cls(RecallBench.build(qs, ls), embedder.table(queries), embedder.table(items))


def stop_cycle(state: dict, epsilon: float = 0.05, max_cycles: int = 5) -> int:
    """The cycle the ε rule would have stopped at: the first m whose following mining changed < ε of the
    positives, else ``max_cycles`` (capped by what the run trained)."""
    done = state["completed"]
    for c in state["cycles"]:
        if c.get("changed_next") is not None and c["changed_next"] < epsilon:
            return min(c["cycle"], max_cycles)
    return min(done, max_cycles)


def recall_report(run_dir, data: EvalData, seed: int = 0, ablations: dict | None = None, progress=None) -> dict:
    run = Path(run_dir)
    state = json.loads((run / "state.json").read_text())
    b, k = data.bench, data.bench.max_k
    qt, lt = text_vectors(data.q_table), text_vectors(data.lib_table)
    rows, curve, embs = {}, [], {}

    def embed(cycle_dir):
        e = load_checkpoint(cycle_dir)
        return e, e.embed_table(data.q_table), e.embed_table(data.lib_table)

    base, qb, lb = embed(run / "cycle_0")
    rows["frozen features"] = b.score(l2_rank(frozen_features(base, data.q_table),
                                              frozen_features(base, data.lib_table), k))
    rows["text only"] = b.score(text_rank(qt, lt, k, np.random.default_rng(seed)))
    for m in range(state["completed"] + 1):
        if m:
            _, qm, lm = embed(run / f"cycle_{m}")
        else:
            qm, lm = qb, lb
        embs[m] = (qm, lm)
        s = b.score(cosine_rank(qm, lm, k))
        s["filtered"] = b.score(filtered_rank(qm, lm, qt, lt, k))
        curve.append({"cycle": m, **s})
        if progress:
            progress(m)
    full = stop_cycle(state)
    scored = {}
    for name, adir in (ablations or {}).items():
        ast = json.loads((Path(adir) / "state.json").read_text())
        _, qa, la = embed(Path(adir) / f"cycle_{stop_cycle(ast)}")
        scored[name] = b.score(cosine_rank(qa, la, k))
    rows["base encoder"] = {k_: v for k_, v in curve[0].items() if k_ not in ("cycle", "filtered")}
    if "no_dtw" in scored:
        rows["+ semantic filter"] = scored["no_dtw"] | {"what": "trained on the semantic filter's positives (no DTW)"}
    if state["completed"] >= 1:
        rows["one mining cycle"] = {k_: v for k_, v in curve[1].items() if k_ not in ("cycle", "filtered")}
    rows["full"] = {k_: v for k_, v in curve[full].items() if k_ not in ("cycle", "filtered")}
    keeps = filter_keeps(qt, lt, b.relevant)
    rows["base + query-time instruction filter"] = curve[0]["filtered"] | keeps
    rows["full + query-time instruction filter"] = curve[full]["filtered"] | keeps
    for name, sc in scored.items():
        rows[f"ablation {name}"] = sc
    return {"rows": rows, "curve": curve, "full_cycle": full, "paper_ladder": PAPER_LADDER,
            "queries": len(b.queries), "library_items": len(b.library),
            "queries_with_relevant": int((b.relevant >= 0).sum()),
            "run": {"dir": str(run), "stopped": state.get("stopped"), "cycles": state["cycles"],
                    "provenance": read_provenance(run / f"cycle_{state['completed']}")}}


def write_report(result: dict, out_prefix: str | Path, provenance: dict | None = None) -> list[Path]:
    out = Path(out_prefix)
    out.parent.mkdir(parents=True, exist_ok=True)
    result = {**result, "provenance": provenance or {}}
    paths = [out.with_suffix(".json"), out.with_suffix(".md"), out.with_suffix(".png")]
    paths[0].write_text(json.dumps(result, indent=1, default=float) + "\n")
    lines = [f"# Retriever Recall@K ({result['queries']} validation queries, {result['library_items']} library items)",
             "", "Relevance: the DTW-best library item of the query's subtask, from its recorded future (offline).",
             "", "| ranker | R@1 | R@5 | R@10 | top-1 same subtask | paper R@1/R@5 |", "|---|---|---|---|---|---|"]
    for name, r in result["rows"].items():
        paper = result["paper_ladder"].get(name)
        lines.append(f"| {name} | {r['recall@1']:.1f} | {r['recall@5']:.1f} | {r['recall@10']:.1f} | "
                     f"{r['top1_same_subtask']:.1f} | {'' if paper is None else f'{paper[0]} / {paper[1]}'} |")
    qf = result["rows"].get("base + query-time instruction filter", {})
    if "relevant_kept" in qf:
        lines += ["", f"The query-time instruction filter (top 64 by instruction cosine) keeps the relevant item for "
                      f"{qf['relevant_kept']:.1f} % of the queries; the relevant item has the query's own instructions "
                      f"for {qf['relevant_same_instructions']:.1f} %."]
    if "+ semantic filter" not in result["rows"]:
        lines += ["", "`+ semantic filter` (an encoder trained on the semantic filter's positives, no DTW) needs the "
                      "`no_dtw` ablation run (`--ablation no_dtw=RUN_DIR`)."]
    lines += ["", f"full = cycle {result['full_cycle']} (ε = 5 % rule or 5 cycles). Run stopped: "
                  f"{result['run']['stopped']}", "",
              "| cycle | R@1 | R@5 | R@10 | R@1 with query-time filter | changed next |", "|---|---|---|---|---|---|"]
    changed = {c["cycle"]: c.get("changed_next") for c in result["run"]["cycles"]}
    for c in result["curve"]:
        ch = changed.get(c["cycle"])
        lines.append(f"| {c['cycle']} | {c['recall@1']:.1f} | {c['recall@5']:.1f} | {c['recall@10']:.1f} | "
                     f"{c['filtered']['recall@1']:.1f} | {'' if ch is None else f'{100 * ch:.1f} %'} |")
    paths[1].write_text("\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.5), dpi=120)
    cyc = [c["cycle"] for c in result["curve"]]
    ax.plot(cyc, [c["recall@1"] for c in result["curve"]], "o-", label="Recall@1")
    ax.plot(cyc, [c["filtered"]["recall@1"] for c in result["curve"]], "s--",
            label="Recall@1, query-time instruction filter first")
    ax.axhline(result["rows"]["frozen features"]["recall@1"], color="gray", ls=":", label="frozen features")
    ax.axhline(result["rows"]["text only"]["recall@1"], color="tab:red", ls=":", label="text only")
    ax.axvline(result["full_cycle"], color="k", lw=0.8, alpha=0.4)
    ax.set_xlabel("mining cycles")
    ax.set_ylabel("Recall@1 [%] (validation)")
    ax.set_xticks(cyc)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(paths[2])
    plt.close(fig)
    return paths


__all__ = ["EvalData", "PAPER_LADDER", "recall_report", "stop_cycle", "write_report"]

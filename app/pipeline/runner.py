"""``run_pipeline``: data → library → retriever → planner → policy → eval, resumable stage by stage.

    result = run_pipeline(PipelineConfig.named("smoke"), data_dir="data", results_dir="results")
    result["stages"]["policy"]["wall_s"], result["eval"]["cells"], result["eval"]["chance"]

A rerun skips the stages the state file records as done with the same inputs, continues an interrupted one (its
command resumes by itself) and refuses to run a stage whose config changed, or one after it (``ConfigChangedError``),
unless ``restart``: that discards the recorded stages from the first changed one on — their outputs too — or, when
nothing changed, from the first stage selected to run. ``until`` stops after a stage; ``only`` runs one stage whose
upstream stages are done.
At the end (also after a partial run) ``results/pipeline_<config>.json`` gets each stage's wall and CPU time, the
totals, the table's figures and the provenance.
"""

from __future__ import annotations

import signal
import sys
import time
from contextlib import contextmanager
from pathlib import Path

from app.pipeline import stages as st
from app.pipeline.config import STAGES, PipelineConfig
from app.pipeline.errors import PipelineError
from app.pipeline.state import DONE, PIPELINE_DIR, STATE_FILE, PipelineState


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


@contextmanager
def _sigterm_interrupts():
    """SIGTERM behaves like Ctrl-C: the running stage records its time and stops its child command."""
    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    try:
        old = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def selected_stages(until: str | None = None, only: str | None = None) -> list[str]:
    for s in (until, only):
        if s is not None and s not in STAGES:
            raise PipelineError(f"unknown stage {s!r}; stages: {', '.join(STAGES)}")
    if until and only:
        raise PipelineError("give --until or --only, not both")
    if only:
        return [only]
    return list(STAGES[: STAGES.index(until) + 1]) if until else list(STAGES)


def _check_data_dir(data_dir: Path, name: str) -> None:
    """One pipeline config per data dir: they would share (and mix) the library, the retriever and the policies."""
    others = sorted(p.parent.name for p in (data_dir / PIPELINE_DIR).glob(f"*/{STATE_FILE}") if p.parent.name != name)
    if others:
        raise PipelineError(f"{data_dir} holds pipeline {others[0]!r} (its library, retriever and policies); give "
                            f"pipeline {name!r} another --data-dir")


def run_pipeline(config: PipelineConfig, data_dir: str | Path, results_dir: str | Path = "results",
                 until: str | None = None, only: str | None = None, restart: bool = False) -> dict:
    """Run the selected stages not yet done; returns the results doc (also written to ``results/pipeline_<name>.json``)."""
    from app.commands.provenance import provenance, write_result

    paths = st.Paths(Path(data_dir), Path(results_dir), config.name)
    todo = selected_stages(until, only)
    _check_data_dir(paths.data_dir, config.name)
    state = PipelineState.load(paths.data_dir, config)
    fps = config.fingerprints()
    stale = state.stale(fps)
    if set(stale) & set(todo) and not restart:  # a stage to run was recorded with other inputs
        state.check(fps)  # raises, saying which stage changed and what --restart discards
    if restart:
        first = stale[0] if stale else todo[0]
        drop = [s for s in STAGES[STAGES.index(first):] if s in state.stages]  # never what it did not make
        for s in drop:
            recorded = state.stages[s].get("outputs", {})
            gone = st.remove_outputs(recorded | {k: str(v) for k, v in paths.outputs(s, config).items()})
            _say(f"--restart: discarded stage {s}" + (f" ({', '.join(gone)})" if gone else ""))
        state.forget(drop)
        restart_data = "data" in drop
    else:
        restart_data = False
    for s in todo:
        missing = [u for u in STAGES[: STAGES.index(s)] if state.status(u) != DONE and u not in todo]
        if missing:
            raise PipelineError(f"stage {s!r} needs {', '.join(missing)} first: run `icivla pipeline run --config "
                                f"{config.name} --until {missing[-1]}`")
    t_run = time.perf_counter()
    n = len(STAGES)
    with _sigterm_interrupts():
        for i, s in enumerate(STAGES, 1):
            if s not in todo:
                continue
            head = f"pipeline {config.name} [{i}/{n}] {s}"
            if state.status(s) == DONE:
                e = state.stages[s]
                _say(f"{head}: done earlier in {_dur(e['wall_s'])} (CPU {_dur(e['cpu_s'])}), skipped")
                continue
            if s == "library" and s not in state.stages:
                st.check_library_is_ours(paths)
            again = s in state.stages
            _say(f"{head}: {'continuing an interrupted run' if again else 'running'}")
            with state.stage(s, fps[s], paths.outputs(s, config)) as entry:
                if s == "data":
                    entry["info"] = st.run_data(config, paths, restart=restart_data)
                elif s == "library":
                    entry["info"] = st.run_library(config, paths)
                elif s == "retriever":
                    entry["info"] = st.run_retriever(config, paths)
                elif s == "planner":
                    entry["info"] = st.run_planner(config, paths)
                elif s == "policy":
                    entry["info"] = st.run_policy(config, paths, entry, state.save)
                else:
                    entry["info"] = st.run_eval(config, paths, provenance())
            _say(f"{head}: done in {_dur(entry['wall_s'])} (CPU {_dur(entry['cpu_s'])})")
    doc = results_doc(config, state, paths, time.perf_counter() - t_run)
    doc["command"] = (f"icivla pipeline run --config {config.name} --data-dir {paths.data_dir} --results-dir "
                      f"{paths.results_dir}" + (f" --until {until}" if until else "") + (f" --only {only}" if only
                                                                                          else "")
                      + (" --restart" if restart else ""))
    write_result(str(paths.results), doc)
    return doc


def results_doc(config: PipelineConfig, state: PipelineState, paths, this_run_s: float) -> dict:
    stages = {s: {k: state.stages[s].get(k) for k in ("status", "wall_s", "cpu_s", "attempts", "load_avg_1m",
                                                       "fingerprint", "outputs", "info")} if s in state.stages else
              {"status": "not run"} for s in STAGES}
    done = [s for s in STAGES if stages[s]["status"] == DONE]
    ev = stages["eval"].get("info") if stages["eval"]["status"] == DONE else None
    checks = None
    if ev and ev.get("chance"):
        ch = ev["chance"]["tasks"]
        chance_rate = sum(t["successes"] for t in ch.values()) / sum(t["n"] for t in ch.values())
        checks = {"chance_success_rate": chance_rate,
                  "beats_chance": {c["name"]: c["success_rate"] > chance_rate for c in ev["cells"]}}
    return {
        "config": config.name, "pipeline_config": config.to_dict(), "data_dir": str(paths.data_dir),
        "state": str(state.path), "complete": len(done) == len(STAGES),
        "stages": stages,
        "totals": {"wall_s": round(sum(stages[s]["wall_s"] for s in done), 2),
                   "cpu_s": round(sum(stages[s]["cpu_s"] for s in done), 2),
                   "this_run_wall_s": round(this_run_s, 2)},
        "eval": ev, "checks": checks,
    }


def _dur(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def summary_table(doc: dict) -> str:
    """The stages' times and the table's rows as a few lines of text."""
    lines = [f"pipeline {doc['config']} ({'complete' if doc['complete'] else 'incomplete'}; data {doc['data_dir']})",
             f"  {'stage':<10} {'status':<9} {'wall':>9} {'CPU':>9}"]
    for s, e in doc["stages"].items():
        if e["status"] == "not run":
            lines.append(f"  {s:<10} {'not run':<9}")
        else:
            lines.append(f"  {s:<10} {e['status']:<9} {_dur(e['wall_s']):>9} {_dur(e['cpu_s']):>9}")
    t = doc["totals"]
    lines.append(f"  {'total':<10} {'':<9} {_dur(t['wall_s']):>9} {_dur(t['cpu_s']):>9}   (this run "
                 f"{_dur(t['this_run_wall_s'])})")
    ev = doc.get("eval")
    if ev:
        how = "oracle subtask" if ev.get("oracle_subtask", True) else "visual planner"
        lines.append(f"  closed loop ({how}), success on evaluation seeds [95% Wilson]:")
        for c in ev["cells"]:
            lines.append(f"    {c['name']:<14} {c['successes']}/{c['n']} = {c['success_rate']:.0%} "
                         f"[{c['wilson95'][0]:.2f}, {c['wilson95'][1]:.2f}]")
        if ev.get("chance"):
            k = sum(x["successes"] for x in ev["chance"]["tasks"].values())
            m = sum(x["n"] for x in ev["chance"]["tasks"].values())
            lines.append(f"    {'chance (hold)':<14} {k}/{m} = {k / m:.0%}")
        lines.append(f"  table: {ev['table']}")
    return "\n".join(lines)


__all__ = ["results_doc", "run_pipeline", "selected_stages", "summary_table"]

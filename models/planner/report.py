"""``results/planner.json`` + ``.md``: the completion detector's boundary accuracy on held-out episodes."""

from __future__ import annotations

import json
from pathlib import Path


def _f(x, nd=1) -> str:
    return "—" if x is None else f"{x:.{nd}f}"


def _row(name: str, o: dict) -> str:
    e, l, a = o["too_early"], o["too_late"], o["abs_error"]
    return (f"| {name} | {o['boundaries']} | {o['missed']} | {e['n']} | {_f(e['mean'])} / {_f(e['median'])} / "
            f"{_f(e['p90'])} | {l['n']} | {_f(l['mean'])} / {_f(l['median'])} / {_f(l['p90'])} | "
            f"{_f(a['median'])} | {_f(100 * o['within_5'], 0)}% | {_f(100 * o['within_10'], 0)}% |")


def write_report(result: dict, out: str | Path) -> tuple[Path, Path]:
    """Write ``out``.json and ``out``.md from an evaluation result (see ``app/commands/planner.py``)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    js, md = out.with_suffix(".json"), out.with_suffix(".md")
    js.write_text(json.dumps(result, indent=1, default=float) + "\n")
    lines = ["# Visual completion detector: subtask boundaries on held-out episodes", "",
             f"Checkpoint `{result['checkpoint']}`, partition `{result['partition']}` of `{result['episodes']}` "
             f"({result['n_episodes']} episodes). Error = the control step the tracker advanced at − the step the "
             "subtask completed (negative: too early); early/late columns give mean / median / p90 of |error| in "
             "control steps. Frames every 5 control steps (the recorded camera rate). Only boundaries between "
             "subtasks are scored (the env ends the episode after the last one). A missed boundary counts as "
             "outside ±5/±10.", ""]
    for name, rep in result["gates"].items():
        g = rep["gate"]
        lines += [f"## Gate `{name}`: p > {g['threshold']}, {g['consecutive']} evaluations in a row, "
                  f"min dwell {g['min_dwell']} steps, every {g['every']} steps", "",
                  "| task | boundaries | missed | early | early mean/med/p90 | late | late mean/med/p90 | "
                  "median abs | ±5 | ±10 |", "|---|---|---|---|---|---|---|---|---|---|",
                  _row("**all**", rep["overall"])]
        lines += [_row(t, o) for t, o in rep["per_task"].items()]
        lines.append("")
    f = result.get("frames")
    if f:
        lines += [f"Frame-level (every sample: current / previous / next subtask): BCE {f['loss']:.3f}, "
                  f"accuracy {100 * f['accuracy']:.1f}% at p = 0.5.", ""]
    p = result.get("provenance", {})
    lines += [f"Made by `{p.get('command')}` at commit `{p.get('commit')}`."]
    md.write_text("\n".join(lines) + "\n")
    return js, md


__all__ = ["write_report"]

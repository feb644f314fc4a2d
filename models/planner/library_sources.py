"""The planner's view of a library: one ``EpisodePlanSource`` per episode (its instruction and ordered subtask
instructions; no frames).

    sources = library_sources(store)               # a backend.library LibraryStore
    sources = [episode_source(row) for row in rows] # rows of ``store.list_episodes``
"""

from __future__ import annotations

from models.planner.instruction import EpisodePlanSource

PAGE = 500


def episode_source(row: dict) -> EpisodePlanSource:
    """An episodes-table row (``episode_id, task, instruction, subtasks=[{name, instruction, start, end}]``)."""
    spans = sorted(row.get("subtasks") or [], key=lambda s: int(s["start"]))
    return EpisodePlanSource(str(row["episode_id"]), str(row.get("task") or ""), str(row.get("instruction") or ""),
                             tuple(str(s["instruction"]) for s in spans))


def library_sources(store, *, task: str | None = None, partition: str | None = "library") -> list[EpisodePlanSource]:
    """Every committed episode of ``store`` (of ``task`` / ``partition`` when given) that has subtasks."""
    out, offset = [], 0
    while True:
        rows, total = store.list_episodes(task=task, partition=partition, offset=offset, limit=PAGE)
        out += [episode_source(r) for r in rows if r.get("subtasks")]
        offset += len(rows)
        if not rows or offset >= total:
            return out


__all__ = ["episode_source", "library_sources"]

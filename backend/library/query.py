"""Read helpers over a (snapshot's) LanceDB table: filters as SQL, full selects, sorted pages, one episode's row."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc

from backend.library.errors import NotFound
from backend.library.table_schema import EPISODES_SCHEMA, sql_str


@dataclass
class Filters:
    task: str | None = None
    subtask: str | None = None
    partition: str | None = None
    source: str | None = None
    episode_id: str | None = None
    extra: list[str] = field(default_factory=list)

    def where(self, subtask_col: str = "subtask_name") -> str | None:
        parts = [f"{col} = {sql_str(v)}" for col, v in (
            ("task", self.task), (subtask_col, self.subtask), ("partition", self.partition),
            ("source", self.source), ("episode_id", self.episode_id)) if v is not None]
        parts += self.extra
        return " AND ".join(parts) or None


def select(table, columns: list[str] | dict, where: str | None, row_id: bool = False) -> pa.Table:
    q = table.search().select(columns).limit(None)
    if row_id:
        q = q.with_row_id(True)
    if where:
        q = q.where(where)
    return q.to_arrow()


def page(table, where: str | None, sort_keys: list[str], columns: list[str] | dict, offset: int,
         limit: int) -> tuple[list[dict], int]:
    """Sort by ``sort_keys`` on a light scan of the matching rows, then fetch only the page's rows."""
    keys = select(table, sort_keys, where, row_id=True)
    total = keys.num_rows
    if total == 0 or offset >= total:
        return [], total
    order = pc.sort_indices(keys, sort_keys=[(k, "ascending") for k in sort_keys])
    ids = keys["_rowid"].take(order[offset:offset + limit]).to_pylist()
    rows = table.take_row_ids(ids).select(columns).with_row_id().to_arrow()
    by_id = {r["_rowid"]: r for r in rows.to_pylist()}
    out = []
    for i in ids:
        r = by_id[i]
        r.pop("_rowid")
        out.append(r)
    return out, total


def fetch_episode_row(table, episode_id: str) -> dict:
    """The row of ``episode_id`` in an episodes table, or ``NotFound``."""
    rows = select(table, EPISODES_SCHEMA.names, f"episode_id = {sql_str(episode_id)}").to_pylist()
    if not rows:
        raise NotFound(f"episode {episode_id!r} not found")
    return rows[0]


def count_by(t: pa.Table, keys: list[str]) -> list[dict]:
    """Rows per distinct ``keys`` as [{key: value, ..., "count": n}], sorted by the keys."""
    if t.num_rows == 0:
        return []
    g = t.group_by(keys).aggregate([([], "count_all")]).to_pylist()
    for r in g:
        r["count"] = r.pop("count_all")
    return sorted(g, key=lambda r: tuple(r[k] for k in keys))


def disk_usage(path: Path) -> int:
    """[bytes] of the files under ``path`` (0 if it does not exist)."""
    if not path.exists():
        return 0
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


__all__ = ["Filters", "count_by", "disk_usage", "fetch_episode_row", "page", "select"]

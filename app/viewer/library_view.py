"""What the "Library" GUI folder shows, as plain functions of library rows: the summary line, episode labels, the
selected episode's subtask table, and a contact sheet of its micro-demos' thumbnails."""

from __future__ import annotations

import html

import cv2
import numpy as np

from backend.library.schema import SOURCES
from backend.library.images import decode_image

ALL = "All"
NO_EPISODES = "(no episodes)"
TILE_W = 96  # [px] width of one thumbnail in the contact sheet (the stored ones are 64 px: shown 1.5×)
COLUMNS = 4
CAPTION_H = 14  # [px]
GAP = 2  # [px] white space right of each tile


def summary_markdown(rows: list[dict]) -> str:
    """E.g. "**Library:** 45 micro-demos / 3 episodes · expert 34 / 2 · teleop 11 / 1"."""
    parts = [f"**Library:** {sum(r['n_demos'] for r in rows)} micro-demos / {len(rows)} episodes"]
    for src in SOURCES:
        mine = [r for r in rows if r["source"] == src]
        parts.append(f"{src} {sum(r['n_demos'] for r in mine)} / {len(mine)}")
    return " · ".join(parts)


def episode_label(row: dict) -> str:
    return f"{row['episode_id']} · {row['task']} · {row['source']} · {row['n_demos']} demos"


def filter_rows(rows: list[dict], task: str, source: str) -> list[dict]:
    """The rows (in add order, as ``Library.list_episodes`` gives them) matching the dropdowns (``ALL`` matches
    anything), newest first."""
    return [r for r in reversed(rows) if task in (ALL, r["task"]) and source in (ALL, r["source"])]


def page_note(offset: int, shown: int, total: int) -> str:
    if total == 0:
        return "<small>No episode matches the filters.</small>"
    return f"<small>Episodes {offset + 1}–{offset + shown} of {total}, newest first.</small>"


def _cell(text) -> str:
    return html.escape(str(text)).replace("|", "&#124;")


def episode_markdown(row: dict, demos: list[dict]) -> str:
    """Header line, the global instruction and a table of the subtask spans with their micro-demo counts."""
    per = [sum(d["subtask_index"] == i for d in demos) for i in range(len(row["subtasks"]))]
    ok = "success" if row["success"] else "failed"
    seed = "" if row["seed"] is None else f" · seed {row['seed']}"
    lines = [f"**{_cell(row['episode_id'])}** · {row['task']} · {row['source']} · {row['partition']} · "
             f"{row['length']} frames · {row['n_demos']} micro-demos · {ok}{seed}", "",
             f"**Instruction:** {_cell(row['instruction'])}", "",
             "| # | name | instruction | frames | demos |", "|---|---|---|---|---|"]
    lines += [f"| {i + 1} | {_cell(s['name'])} | {_cell(s['instruction'])} | {s['start']}..{s['end'] - 1} | {n} |"
              for i, (s, n) in enumerate(zip(row["subtasks"], per))]
    return "\n".join(lines)


def pick_demos(demos: list[dict], n: int = 8) -> list[dict]:
    """Up to ``n`` micro-demos to show: the first of each subtask, then evenly spaced others, in frame order."""
    demos = sorted(demos, key=lambda d: (d["start"], d["subtask_index"]))
    firsts = {}
    for d in demos:
        firsts.setdefault(d["subtask_index"], d)
    chosen = {d["demo_id"]: d for d in list(firsts.values())[:n]}
    rest = [d for d in demos if d["demo_id"] not in chosen]
    if rest and len(chosen) < n:
        k = n - len(chosen)
        for i in np.linspace(0, len(rest) - 1, min(k, len(rest))).round().astype(int):
            chosen.setdefault(rest[i]["demo_id"], rest[i])
    return sorted(chosen.values(), key=lambda d: (d["start"], d["subtask_index"]))


def contact_sheet(jpegs: list[bytes | None], captions: list[str]) -> np.ndarray:
    """Thumbnails in a grid of ``COLUMNS``, each with its caption below (a missing image is a grey tile)."""
    tiles = []
    for data, cap in zip(jpegs, captions, strict=True):
        img = decode_image(data) if data else np.full((48, 64, 3), 90, np.uint8)
        h = round(img.shape[0] * TILE_W / img.shape[1])
        tile = np.full((h + CAPTION_H, TILE_W + GAP, 3), 255, np.uint8)
        tile[:h, :TILE_W] = cv2.resize(img, (TILE_W, h), interpolation=cv2.INTER_LINEAR)
        cv2.putText(tile, cap, (2, h + CAPTION_H - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (30, 30, 30), 1, cv2.LINE_AA)
        tiles.append(tile)
    if not tiles:
        return np.full((CAPTION_H, TILE_W + GAP, 3), 255, np.uint8)
    th = max(t.shape[0] for t in tiles)
    tiles = [np.pad(t, ((0, th - t.shape[0]), (0, 0), (0, 0)), constant_values=255) for t in tiles]
    tiles += [np.full_like(tiles[0], 255)] * (-len(tiles) % COLUMNS)
    rows = [np.concatenate(tiles[i:i + COLUMNS], axis=1) for i in range(0, len(tiles), COLUMNS)]
    return np.concatenate(rows, axis=0)

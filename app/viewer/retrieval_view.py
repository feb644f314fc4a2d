"""What the "Retrieval" GUI folder draws, as plain functions: a reference's markdown and its camera strip, and the
embedding map (matplotlib, Agg, rendered to an RGB array for viser)."""

from __future__ import annotations

import html

import cv2
import numpy as np

from backend.library.images import decode_image

COLOR_BY = ("task", "subtask", "phase")
STRIP_H = 72  # [px] height of each camera in a reference's strip
MAP_SIZE = (5.0, 4.0)  # [in] at 100 dpi


def _e(text) -> str:
    return html.escape(str(text))


def query_markdown(q: dict) -> str:
    kind = "**Live query** (frame " + str(q["start"]) + ")" if q.get("live") else "**Query**"
    return (f"{kind} {_e(q['demo_id'])} · {_e(q['partition'])} · phase {q['phase']:.2f}  \n"
            f"*{_e(q['global_instruction'])}* → {_e(q['subtask_instruction'])} ({_e(q['subtask_name'])})")


def reference_markdown(rank: int, r: dict) -> str:
    """Rank, cosine score, the DTW cost marked offline, the instructions and the phase of one reference."""
    dtw = "–" if r.get("dtw") is None else f"{r['dtw']:.3f}" + (" *(offline)*" if r.get("offline") else "")
    return (f"**#{rank} · cos {r['score']:.4f}** · DTW {dtw}  \n"
            f"{_e(r['demo_id'])} · phase {r['phase']:.2f}  \n"
            f"*{_e(r['global_instruction'])}* → {_e(r['subtask_instruction'])} ({_e(r['subtask_name'])})")


def camera_strip(jpegs: list[bytes | None], height: int = STRIP_H) -> np.ndarray:
    """The cameras side by side at one height (a missing one is a grey tile)."""
    tiles = []
    for data in jpegs:
        img = decode_image(data) if data else np.full((48, 64, 3), 90, np.uint8)
        w = max(1, round(img.shape[1] * height / img.shape[0]))
        tiles.append(cv2.resize(img, (w, height), interpolation=cv2.INTER_LINEAR))
        tiles.append(np.full((height, 2, 3), 255, np.uint8))
    return np.concatenate(tiles[:-1], axis=1) if tiles else np.full((height, height, 3), 255, np.uint8)


def map_image(points: list[dict], color_by: str = "task", query_xy: tuple[float, float] | None = None,
              highlight: list[str] = (), title: str = "") -> np.ndarray:
    """The 2D projection as an (H, W, 3) uint8 image: points coloured by ``color_by``, the top-K ringed, the query
    a black star."""
    import matplotlib
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if color_by not in COLOR_BY:
        raise ValueError(f"color_by must be one of {COLOR_BY}, got {color_by!r}")
    fig = Figure(figsize=MAP_SIZE, dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    xy = np.array([[p["x"], p["y"]] for p in points], np.float32).reshape(-1, 2)
    if color_by == "phase":
        sc = ax.scatter(xy[:, 0], xy[:, 1], c=[p["phase"] for p in points], cmap="viridis", s=14, vmin=0, vmax=1)
        fig.colorbar(sc, ax=ax, label="phase")
    else:
        names = sorted({p[color_by] for p in points})
        cmap = matplotlib.colormaps["tab10" if len(names) <= 10 else "tab20"]
        for i, name in enumerate(names):
            sel = np.array([p[color_by] == name for p in points])
            ax.scatter(xy[sel, 0], xy[sel, 1], s=14, color=cmap(i % cmap.N), label=name)
        if names:
            ax.legend(fontsize=7, loc="best", markerscale=1.2)
    hi = np.array([p["demo_id"] in set(highlight) for p in points], bool)
    if hi.any():
        ax.scatter(xy[hi, 0], xy[hi, 1], s=90, facecolors="none", edgecolors="red", linewidths=1.6, label="top-K")
    if query_xy is not None:
        ax.scatter([query_xy[0]], [query_xy[1]], marker="*", s=220, color="black", label="query")
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.canvas.draw()
    return np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()

"""Cosine similarity of an instruction to candidate sentences, with the frozen all-MiniLM-L6-v2 encoder of the
retriever (``models/retriever/text_encoder.py``), loaded once per process and caching each sentence's vector.

    sims = similarities("grab the blue cube", ["pick up the blue cube", "lift the bar with both arms"])

torch is imported on first use only (``app`` imports the planner at startup).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=1)
def _cache():
    import torch

    from models.retriever.text_encoder import MiniLM, TextCache

    torch.set_num_threads(min(2, torch.get_num_threads()))
    return TextCache(MiniLM.load())


def similarities(text: str, candidates: list[str]) -> np.ndarray:
    """(len(candidates),) cosine of ``text`` to each candidate (vectors are L2-normalised)."""
    if not candidates:
        return np.zeros(0, np.float32)
    cache = _cache()
    q = cache.get([normalise(text)])[0]
    return cache.get([normalise(c) for c in candidates]) @ q


def text_vectors(texts: list[str]) -> np.ndarray:
    """(len(texts), 384) MiniLM vectors of the texts as written (the detector's subtask code)."""
    return _cache().get(list(texts))


def normalise(text: str) -> str:
    return " ".join(text.lower().split())


__all__ = ["normalise", "similarities", "text_vectors"]

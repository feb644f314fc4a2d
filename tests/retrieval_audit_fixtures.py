"""A tiny trained retriever and a tiny indexed library for the retrieval-audit tests (API, panel, browser).

``trained_run(dir)`` runs one real mining cycle of the baby encoder on 12 procedural episodes (seconds) and returns
the run dir, so ``default_checkpoint`` / ``load_checkpoint`` read what ``icivla retriever train`` would have written.
``audit_library(dir)`` holds 5 library and 2 validation episodes of the same toy task, every item embedded.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from backend.library import Library, LibraryConfig
from models.retriever.configuration_retriever import MiningConfig, RetrieverConfig
from models.retriever.data import DemoSet
from models.retriever.embedder import Embedder
from models.retriever.index import index_library
from models.retriever.train import train_retriever
from retriever_fixtures import synthetic_episode, toy_builder, toy_demos

DIM = RetrieverConfig.baby().dim
LIBRARY_SEEDS, VALIDATION_SEEDS = range(100, 105), range(200, 202)
CFG = MiningConfig(top_k=32, n_negatives=7, batch_size=32, epochs_per_cycle=2, max_cycles=1, lr=3e-3, threads=1)


def trained_run(data_dir: Path, dim: int = DIM) -> Path:
    """``<data_dir>/retriever/full`` with cycle_0 and cycle_1 checkpoints (the default location serve looks at)."""
    torch.set_num_threads(1)
    train = toy_demos(range(0, 12), "retriever_train")
    emb = Embedder.create(RetrieverConfig.baby(dim=dim), np.zeros(14), np.ones(14))
    run = data_dir / "retriever" / "full"
    train_retriever(run, emb, DemoSet(train), emb.table(train), CFG, log=lambda s: None)
    return run


def audit_library(data_dir: Path, embedder) -> Library:
    lib = Library(LibraryConfig(data_dir=data_dir, vector_dim=embedder.dim, keep_frames=True))
    b = toy_builder()
    for s, part in [(s, "library") for s in LIBRARY_SEEDS] + [(s, "validation") for s in VALIDATION_SEEDS]:
        ep = synthetic_episode(s, part)
        lib.add_episode(ep, b.from_episode(ep))
    index_library(lib, embedder)
    return lib

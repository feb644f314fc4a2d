"""The encoder as the rest of the workbench uses it: micro-demos or a live query in, unit vectors out.

    emb = Embedder.create(RetrieverConfig(), proprio_low, proprio_high)     # fresh (untrained) towers
    emb = load_checkpoint("data/retriever/full/cycle_5")                   # or a trained one (checkpoint.py)
    v = emb.embed_query(global_instruction, subtask_instruction, images, proprio)   # (dim,) float32
    V = emb.embed_demos(demos)                                             # (n, dim) for library items
    v = emb.embed_demo(demo)                                               # one item, e.g. on insert

The query path takes exactly what the robot observes — the two instructions, the camera images, the proprio —
and nothing that could carry actions or future waypoints (a test checks the signature). Library items are embedded
by the same towers from the same four fields of each micro-demo (``FeatureTable.from_demos``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from models.retriever.configuration_retriever import RetrieverConfig
from models.retriever.features import FeatureTable
from models.retriever.modeling_retriever import RDEncoder
from models.retriever.text_encoder import MiniLM, TextCache


@dataclass
class Query:
    """What the robot observes at time t (the paper's I_q), and nothing else.

    Args:
        global_instruction / subtask_instruction: the task's and the active subtask's instruction.
        images: camera key → (H, W, 3) uint8 RGB frame (or JPEG bytes).
        proprio: (14,) joint positions and gripper openings.
    """

    global_instruction: str
    subtask_instruction: str
    images: dict
    proprio: np.ndarray


class Embedder:
    def __init__(self, model: RDEncoder, text: TextCache):
        self.model = model
        self.text = text

    @classmethod
    def create(cls, config: RetrieverConfig, proprio_low, proprio_high, minilm: MiniLM | None = None) -> "Embedder":
        if config.text_model == "minilm" and minilm is None:
            minilm = MiniLM.load()
        return cls(RDEncoder(config, proprio_low, proprio_high), TextCache(minilm if config.text_model == "minilm"
                                                                          else None))

    @property
    def config(self) -> RetrieverConfig:
        return self.model.config

    @property
    def dim(self) -> int:
        return self.config.dim

    def table(self, demos) -> FeatureTable:
        return FeatureTable.from_demos(list(demos), self.config, self.text)

    @torch.no_grad()
    def embed_table(self, table: FeatureTable, batch_size: int = 512, progress=None) -> np.ndarray:
        """(N, dim) float32 embeddings of every row (eval mode, no gradients)."""
        was = self.model.training
        self.model.eval()
        out = np.zeros((len(table), self.dim), np.float32)
        for s in range(0, len(table), batch_size):
            idx = np.arange(s, min(s + batch_size, len(table)))
            out[idx] = self.model(table.inputs(idx))[0].numpy()
            if progress:
                progress(len(idx))
        self.model.train(was)
        return out

    @torch.no_grad()
    def with_image_features(self, table: FeatureTable, batch_size: int = 512) -> FeatureTable:
        """``table`` with its rows' CNN outputs cached (``FeatureTable.image_features``): embedding and training on
        it then skip the CNNs. Only for frozen CNNs (a cache of CNNs still training would go stale)."""
        if not self.model.cnns_frozen:
            raise RuntimeError("with_image_features needs frozen CNNs (RDEncoder.freeze_cnns)")
        was = self.model.training
        self.model.eval()
        feats = [self.model.image_features({c: torch.from_numpy(a[s:s + batch_size]) for c, a in table.images.items()})
                 .numpy() for s in range(0, len(table), batch_size)]
        self.model.train(was)
        return replace(table, image_features=np.concatenate(feats) if feats else np.zeros((0, 0), np.float32))

    def embed_demos(self, demos, batch_size: int = 512) -> np.ndarray:
        return self.embed_table(self.table(demos), batch_size)

    def embed_demo(self, demo) -> np.ndarray:
        """One micro-demo's vector (dim,): what a library calls when an item is inserted."""
        return self.embed_demos([demo])[0]

    def embed_query(self, global_instruction: str, subtask_instruction: str, images: dict, proprio) -> np.ndarray:
        """The query vector (dim,) from observable inputs only.

        Args:
            global_instruction / subtask_instruction: the task's and the active subtask's instruction.
            images: camera key → (H, W, 3) uint8 RGB frame (or JPEG bytes), every camera of ``config.cameras``.
            proprio: (14,) current joint positions and gripper openings.
        """
        t = FeatureTable.from_query(global_instruction, subtask_instruction, images, proprio, self.config, self.text)
        return self.embed_table(t)[0]

    def embed(self, query: Query) -> np.ndarray:
        return self.embed_query(query.global_instruction, query.subtask_instruction, query.images, query.proprio)


__all__ = ["Embedder", "Query"]

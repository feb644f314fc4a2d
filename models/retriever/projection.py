"""A 2D view of the retriever's embeddings for the audit map: PCA by numpy SVD.

    proj = Projection.fit(vectors)       # (n, dim) unit vectors of the library
    xy = proj.transform(vectors)         # (n, 2); a query outside the library lands in the same plane

PCA (not UMAP): deterministic, instant at the library's size, and a query vector projects with the same two axes.
The sign of each axis is fixed (largest |loading| positive) so a refit after an insert does not flip the picture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Projection:
    mean: np.ndarray  # (dim,)
    axes: np.ndarray  # (2, dim) orthonormal rows (zero rows where the data has fewer directions)
    explained: tuple[float, float]  # share of variance along each axis

    @classmethod
    def fit(cls, vectors: np.ndarray) -> "Projection":
        x = np.asarray(vectors, np.float64)
        if x.ndim != 2 or len(x) == 0:
            raise ValueError(f"vectors must be (n >= 1, dim), got shape {x.shape}")
        mean = x.mean(0)
        _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
        axes = np.zeros((2, x.shape[1]))
        m = min(2, len(vt))
        axes[:m] = vt[:m]
        for a in axes:
            i = int(np.argmax(np.abs(a)))
            if a[i] < 0:
                a *= -1
        var = s ** 2
        tot = float(var.sum())
        expl = [float(var[i] / tot) if tot > 0 and i < len(var) else 0.0 for i in range(2)]
        return cls(mean, axes, (expl[0], expl[1]))

    def transform(self, vectors: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(vectors, np.float64))
        return ((x - self.mean) @ self.axes.T).astype(np.float32)


__all__ = ["Projection"]

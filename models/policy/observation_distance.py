"""How far a library window's observation is from the query's, from observable inputs only: small camera images
and the proprio. Nearest-neighbour replay ranks the library by it; the closed loop and the policy's training can
re-rank the RD-Encoder's best candidates by it (``RerankConfig``).

    dist = ObservationDistance(pool, stats.proprio, ObservationDistanceConfig())
    d = dist(images, proprio, idx)            # (len(idx),) distances of pool windows idx to one observation
    d = dist.between(queries, qi, idx)        # the same for query window qi of another WindowCache

``d = w_overhead · mse(overhead pixels) + (w_wrist / n_wrists) · Σ mse(wrist pixels) + w_proprio · mse(proprio)``,
pixels in [0, 1] at ``image_sizes`` (INTER_AREA when the cache holds larger images), proprio min–max normalised
to [-1, 1] with the given bounds. A pool window's small images are made once, on first use, and kept as uint8.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import cv2
import numpy as np

CAMERAS = ("overhead", "wrist_left", "wrist_right")


@dataclass
class ObservationDistanceConfig:
    """Args:
    cameras: image keys compared (the first is the main camera, weighted by ``w_overhead``; the rest share
        ``w_wrist``).
    image_sizes: camera → (width, height) [px] the pixels are compared at. NOTES: at 40x30 the overhead pixels
        hardly encode where a 4 cm cube is (retrieved cubes sat 2-2.5 cm off); 64x48 keeps the cube ~2-3 px.
    w_overhead, w_wrist, w_proprio: weights of the mean squared differences.
    """

    cameras: tuple[str, ...] = CAMERAS
    image_sizes: dict[str, tuple[int, int]] = field(default_factory=lambda: {
        "overhead": (64, 48), "wrist_left": (32, 24), "wrist_right": (32, 24)})
    w_overhead: float = 1.0
    w_wrist: float = 1.0
    w_proprio: float = 1.0

    def __post_init__(self):
        self.cameras = tuple(self.cameras)
        self.image_sizes = {k: tuple(v) for k, v in self.image_sizes.items()}
        missing = [c for c in self.cameras if c not in self.image_sizes]
        if missing:
            raise ValueError(f"image_sizes has no size for cameras {missing}")
        if min(self.w_overhead, self.w_wrist, self.w_proprio) < 0 or not (
                self.w_overhead or self.w_wrist or self.w_proprio):
            raise ValueError("the weights must be >= 0 and not all 0")

    def weight(self, j: int) -> float:
        """The weight of camera ``cameras[j]``."""
        return self.w_overhead if j == 0 else self.w_wrist / max(1, len(self.cameras) - 1)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["image_sizes"] = {k: list(v) for k, v in self.image_sizes.items()}
        return d


def small_image(img, size: tuple[int, int]) -> np.ndarray:
    """(h, w, 3) uint8 at ``size`` = (w, h): the image itself when it already has that size."""
    img = np.asarray(img)
    w, h = size
    return img if img.shape[:2] == (h, w) else cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)


class _SmallImages:
    """A cache's images of one camera at one size, made on first use (uint8, (N, h*w*3))."""

    def __init__(self, images, size: tuple[int, int]):
        self.images, self.size = images, size
        w, h = size
        self.same = tuple(images.shape[1:3]) == (h, w)
        if not self.same:
            self.small = np.zeros((len(images), h * w * 3), np.uint8)
            self.have = np.zeros(len(images), bool)

    def __getitem__(self, idx: np.ndarray) -> np.ndarray:
        idx = np.asarray(idx, np.int64)
        if self.same:
            return np.asarray(self.images[idx]).reshape(len(idx), -1)
        for i in idx[~self.have[idx]]:
            self.small[i] = small_image(self.images[int(i)], self.size).reshape(-1)
            self.have[i] = True
        return self.small[idx]


class ObservationDistance:
    """Args:
    pool: a ``WindowCache`` (images at any size at least ``cfg.image_sizes``).
    proprio_bounds: a ``Bounds`` of the proprio (the library's ``NormStats.proprio``).
    cfg: ``ObservationDistanceConfig``.
    """

    def __init__(self, pool, proprio_bounds, cfg: ObservationDistanceConfig | None = None):
        self.cfg = cfg or ObservationDistanceConfig()
        absent = [c for c in self.cfg.cameras if c not in pool.images]
        if absent:
            raise ValueError(f"the pool has no {absent} images (has {sorted(pool.images)})")
        self.pool, self.bounds = pool, proprio_bounds
        self.images = {c: _SmallImages(pool.images[c], self.cfg.image_sizes[c]) for c in self.cfg.cameras}
        self.proprio = self._proprio(pool.proprio)
        self._other: dict[int, ObservationDistance] = {}

    def _proprio(self, p) -> np.ndarray:
        return self.bounds.normalize(np.asarray(p, np.float64)).astype(np.float32)

    def __call__(self, images: dict, proprio, idx) -> np.ndarray:
        """(len(idx),) distances of pool windows ``idx`` to the observation (camera → (H, W, 3) uint8, (14,))."""
        absent = [c for c in self.cfg.cameras if c not in images]
        if absent:
            raise ValueError(f"the observation has no {absent} images")
        idx = np.asarray(idx, np.int64)
        d = np.zeros(len(idx), np.float64)
        for j, cam in enumerate(self.cfg.cameras):
            w = self.cfg.weight(j)
            if w:
                q = small_image(images[cam], self.cfg.image_sizes[cam]).reshape(1, -1).astype(np.float32) / 255.0
                d += w * np.mean((self.images[cam][idx].astype(np.float32) / 255.0 - q) ** 2, axis=1)
        if self.cfg.w_proprio:
            d += self.cfg.w_proprio * np.mean((self.proprio[idx] - self._proprio(proprio)) ** 2, axis=1)
        return d

    def between(self, queries, qi: int, idx) -> np.ndarray:
        """Distances of pool windows ``idx`` to window ``qi`` of the ``WindowCache`` ``queries`` (the pool itself
        or another one, whose small images are then kept too)."""
        if queries is self.pool:
            src = self
        else:
            src = self._other.get(id(queries))
            if src is None:
                src = self._other[id(queries)] = ObservationDistance(queries, self.bounds, self.cfg)
        images = {c: src.images[c][np.array([qi])][0].reshape(*self.cfg.image_sizes[c][::-1], 3)
                  for c in self.cfg.cameras}
        return self(images, queries.proprio[qi], idx)


__all__ = ["CAMERAS", "ObservationDistance", "ObservationDistanceConfig", "small_image"]

"""Small JPEGs for the UI, made from the micro-demos' camera images."""

from __future__ import annotations

import io

import numpy as np
from PIL import Image

THUMB_MAX_SIDE = 64  # [px] longest side of a thumbnail
THUMB_QUALITY = 75


def encode_jpeg(image: np.ndarray, quality: int = 90) -> bytes:
    """(H, W, 3) uint8 → JPEG bytes."""
    buf = io.BytesIO()
    Image.fromarray(np.asarray(image, np.uint8)).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


def decode_image(data: bytes) -> np.ndarray:
    """JPEG or PNG bytes → (H, W, 3) uint8. Raises ``ValueError`` for anything else."""
    try:
        with Image.open(io.BytesIO(data)) as im:
            if im.format not in ("JPEG", "PNG"):
                raise ValueError(f"expected a JPEG or PNG image, got {im.format}")
            return np.asarray(im.convert("RGB"))
    except ValueError:
        raise
    except Exception as e:  # PIL raises UnidentifiedImageError, OSError, SyntaxError … on garbage
        raise ValueError(f"not a readable JPEG/PNG image ({type(e).__name__})") from None


def thumbnail(jpeg: bytes, max_side: int = THUMB_MAX_SIDE, quality: int = THUMB_QUALITY) -> bytes:
    """A JPEG (or PNG) → a JPEG whose longest side is at most ``max_side`` px (never upscaled)."""
    with Image.open(io.BytesIO(jpeg)) as im:
        im = im.convert("RGB")
        im.thumbnail((max_side, max_side), Image.Resampling.LANCZOS)
        buf = io.BytesIO()
        im.save(buf, format="JPEG", quality=quality)
        return buf.getvalue()


def thumbnails(images: dict[str, bytes], max_side: int = THUMB_MAX_SIDE) -> dict[str, bytes]:
    return {cam: thumbnail(data, max_side) for cam, data in images.items()}

"""Camera images as bytes: JPEG encoding (micro-demos, recordings), decoding of JPEG/PNG uploads, UI thumbnails."""

from __future__ import annotations

import io

import cv2
import numpy as np
from PIL import Image

THUMB_MAX_SIDE = 64  # [px] longest side of a thumbnail
THUMB_QUALITY = 75


def encode_jpeg(image: np.ndarray, quality: int = 85) -> bytes:
    """(H, W, 3) uint8 RGB → JPEG bytes (OpenCV: ~3× faster than PIL at these sizes)."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {np.shape(image)}")
    return buf.tobytes()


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


__all__ = ["THUMB_MAX_SIDE", "THUMB_QUALITY", "decode_image", "encode_jpeg", "thumbnail", "thumbnails"]

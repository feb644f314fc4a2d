"""Write camera frames to an mp4 (imageio + PyAV/ffmpeg)."""

from __future__ import annotations

import numpy as np

from sim.constants import CONTROL_HZ


def tile(frames: dict[str, np.ndarray]) -> np.ndarray:
    """Place camera images side by side, padded to the tallest, even width/height for H.264."""
    h = max(f.shape[0] for f in frames.values())
    row = np.concatenate([np.pad(f, ((0, h - f.shape[0]), (0, 0), (0, 0))) for f in frames.values()], axis=1)
    return np.pad(row, ((0, row.shape[0] % 2), (0, row.shape[1] % 2), (0, 0)))


def write_camera_video(path: str, images: dict[str, list[np.ndarray]], fps: int = CONTROL_HZ) -> None:
    import av

    keys = list(images)
    n = len(images[keys[0]])
    first = tile({k: images[k][0] for k in keys})
    with av.open(path, "w") as out:
        stream = out.add_stream("libx264", rate=fps)
        stream.width, stream.height = first.shape[1], first.shape[0]
        stream.pix_fmt = "yuv420p"
        for i in range(n):
            frame = av.VideoFrame.from_ndarray(tile({k: images[k][i] for k in keys}), format="rgb24")
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)

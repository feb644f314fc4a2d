"""Camera streams as mp4 files the way LeRobotDataset v3 keeps them: one file per camera, episodes back to back.

Each episode is first encoded on its own (in the worker process that recorded it), then the writer appends its
packets to the camera's file without re-encoding, shifting their timestamps so that frame ``i`` of the file sits at
``i / fps`` seconds. An episode's frames are then ``[from_timestamp, to_timestamp)`` of that file, as LeRobot's
episode metadata records them.

Codec: H.264 (libx264, yuv420p). LeRobot's own default is AV1 (libsvtav1, crf 30, g 2); we keep H.264 because it
encodes these 96-128 px frames fastest on a CPU, every decoder (PyAV, torchcodec, browsers, rerun) reads it, and at
equal quality its files were no larger than SVT-AV1's here. ``VideoConfig(codec="libsvtav1")`` writes AV1 instead.
B-frames are off so decode order equals presentation order and timestamps stay exact after concatenation.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from backend.library.lerobot.open_files import OpenFiles

VIDEO_CODECS = ("libx264", "libsvtav1")


@dataclass(frozen=True)
class VideoConfig:
    """Args:
    codec: libx264 (H.264) or libsvtav1 (AV1, LeRobot's default).
    crf: constant rate factor; lower is better quality. 18 keeps the mean abs error near 2.7/255 at 96-128 px
        (most of it from 4:2:0 chroma subsampling), ~1 kB per frame for the three default cameras.
    gop: frames between key frames; a random frame decodes at most ``gop - 1`` frames after its key frame
        (LeRobot uses 2; 10 is 0.2 s at 50 Hz and makes files ~2x smaller).
    pix_fmt: yuv420p plays everywhere; yuv444p keeps full colour resolution (H.264 only; few browsers play it).
    preset: libx264 speed preset (ignored by libsvtav1, which uses its fastest preset).
    """

    codec: str = "libx264"
    crf: int = 18
    gop: int = 10
    pix_fmt: str = "yuv420p"
    preset: str = "veryfast"

    def __post_init__(self):
        if self.codec not in VIDEO_CODECS:
            raise ValueError(f"codec must be one of {VIDEO_CODECS}, got {self.codec!r}")
        if self.pix_fmt not in ("yuv420p", "yuv444p"):
            raise ValueError(f"pix_fmt must be yuv420p or yuv444p, got {self.pix_fmt!r}")
        if self.codec == "libsvtav1" and self.pix_fmt != "yuv420p":
            raise ValueError("libsvtav1 only encodes yuv420p")
        if self.gop < 1:
            raise ValueError(f"gop must be >= 1, got {self.gop}")

    def options(self) -> dict[str, str]:
        opts = {"g": str(self.gop), "crf": str(self.crf)}
        if self.codec == "libx264":
            opts.update(bf="0", preset=self.preset)
        else:
            opts.update(preset="12")
        return opts


def _quiet():
    import os

    import av

    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner to stderr unless told errors only

    logging.getLogger("libav").setLevel(logging.ERROR)
    av.logging.set_level(av.logging.ERROR)
    return av


def encode_frames(path: str | Path, frames: np.ndarray, fps: int, config: VideoConfig = VideoConfig()) -> None:
    """Encode ``frames`` (T, H, W, 3) uint8 RGB into one mp4 at ``fps``. H and W must be even."""
    av = _quiet()
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"frames must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}")
    if len(frames) == 0:
        raise ValueError("no frames to encode")
    h, w = frames.shape[1:3]
    if h % 2 or w % 2:
        raise ValueError(f"frame size {w}x{h} must be even for {config.pix_fmt}")
    with av.open(str(path), "w") as out:
        stream = out.add_stream(config.codec, rate=fps, options=config.options())
        stream.width, stream.height, stream.pix_fmt = w, h, config.pix_fmt
        stream.codec_context.time_base = Fraction(1, fps)
        frame, prev = None, None
        for i, f in enumerate(frames):
            if prev is None or not np.array_equal(f, prev):  # a held camera frame is converted once
                frame = av.VideoFrame.from_ndarray(f, format="rgb24").reformat(format=config.pix_fmt)
                prev = f
            frame.pts = i
            for packet in stream.encode(frame):
                out.mux(packet)
        for packet in stream.encode():
            out.mux(packet)


class VideoConcatenator:
    """Appends whole single-episode mp4 files into one mp4 by copying packets (no re-encoding).

    All inputs must come from ``encode_frames`` with the same size, codec and settings.
    """

    def __init__(self, path: str | Path, fps: int):
        self.path = Path(path)
        self.fps = fps
        self.frames = 0  # frames written so far = start frame of the next episode
        self._out = None
        self._stream = None
        self._extradata = b""

    def append(self, episode_mp4: str | Path) -> tuple[int, int]:
        """Append one episode; returns (first frame, frame count) of it in this file."""
        av = _quiet()
        start, count = self.frames, 0
        with av.open(str(episode_mp4)) as inp:
            src = inp.streams.video[0]
            extradata = bytes(src.codec_context.extradata or b"")
            if self._out is None:
                self._out = av.open(str(self.path), "w")
                self._stream = self._out.add_stream_from_template(src, opaque=True)
                self._stream.time_base = src.time_base
                self._extradata = extradata
            elif extradata != self._extradata:  # other parameter sets: its packets would decode wrong here
                raise ValueError(f"{episode_mp4} was encoded with other settings (codec parameters differ) than "
                                 f"the episodes before it in {self.path}")
            ticks = Fraction(1, self.fps) / src.time_base
            if ticks.denominator != 1:
                raise ValueError(f"time base {src.time_base} does not hold 1/{self.fps} s exactly")
            offset = start * int(ticks)
            for packet in inp.demux(src):
                if packet.dts is None:  # flush packet
                    continue
                packet.pts += offset
                packet.dts += offset
                packet.stream = self._stream
                self._out.mux(packet)
                count += 1
        self.frames += count
        return start, count

    def close(self) -> None:
        if self._out is not None:
            self._out.close()
            self._out = None


def _open_container(path: str):
    container = _quiet().open(path)
    container.streams.video[0].thread_type = "AUTO"
    return container


# open input containers kept per process (3 cameras x a few partitions); see ``open_files`` for the keying
_containers: OpenFiles = OpenFiles(_open_container, max_open=8)


def decode_frames(path: str | Path, from_timestamp: float, to_timestamp: float, fps: int) -> np.ndarray:
    """Frames with ``from_timestamp <= t < to_timestamp`` [s] of an mp4 as (N, H, W, 3) uint8 RGB."""
    first = round(from_timestamp * fps)
    last = round(to_timestamp * fps)  # exclusive
    out = []
    with _containers.use(path) as inp:
        stream = inp.streams.video[0]
        # always seek: a kept container stands wherever its last read stopped (seeking flushes the decoder)
        inp.seek(int(first / fps / stream.time_base), stream=stream, backward=True, any_frame=False)
        for frame in inp.decode(stream):
            i = round(float(frame.pts * stream.time_base) * fps)
            if i < first:
                continue
            if i >= last:
                break
            out.append(frame.to_ndarray(format="rgb24"))
    if len(out) != last - first:
        raise ValueError(f"{path}: decoded {len(out)} frames in [{from_timestamp}, {to_timestamp}) s, "
                         f"expected {last - first}")
    return np.stack(out)


def video_info(path: str | Path) -> dict:
    """The ``info`` block LeRobot stores with a video feature in meta/info.json."""
    av = _quiet()
    with av.open(str(path)) as inp:
        s = inp.streams.video[0]
        return {
            "video.height": s.height,
            "video.width": s.width,
            "video.codec": s.codec.canonical_name,
            "video.pix_fmt": s.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(s.base_rate),
            "video.channels": 3,
            "has_audio": len(inp.streams.audio) > 0,
        }


def count_frames(path: str | Path) -> int:
    av = _quiet()
    with av.open(str(path)) as inp:
        return sum(1 for p in inp.demux(video=0) if p.dts is not None)


__all__ = ["VIDEO_CODECS", "VideoConcatenator", "VideoConfig", "count_frames", "decode_frames", "encode_frames",
           "video_info"]

"""Lossless export: an episode of a LeRobot v3 dataset as an ``EncodedEpisode`` whose camera streams are the source's
own packets (no decode, no re-encode), so an export of an export holds exactly the frames of the first.

Each episode of our datasets starts on a key frame (it was encoded on its own, then its packets were appended:
``video.VideoConcatenator``), so the packets with ``from_timestamp <= pts < to_timestamp`` decode by themselves.
They are copied into a single-episode mp4 (timestamps rebased to 0), which ``DatasetWriter.add_encoded`` appends
to the new dataset's file as it does any encoded episode.

Packets can share one stream only if their encoder wrote the same parameter sets: a source stream is copied only
when its codec and ``extradata`` (H.264 SPS/PPS) equal what ``encode_frames`` writes at that frame size with the
target ``VideoConfig``; any other source (AV1, another crf or preset) is decoded and re-encoded, once.

Image statistics are computed from the frames a reader will decode (the copied packets, decoded), not from frames
before an encode.

    for ep in export_episodes("data/episodes/tiny/library"):   # EncodedEpisode, or EpisodeData to re-encode
        writer.add_encoded(ep) if isinstance(ep, EncodedEpisode) else writer.add(ep)
"""

from __future__ import annotations

import functools
import shutil
import tempfile
from dataclasses import replace
from fractions import Fraction
from pathlib import Path
from typing import Iterator

import numpy as np

from backend.library.lerobot.layout import INFO_PATH, camera_of
from backend.library.lerobot.reader import list_episodes, read_episode, read_info
from backend.library.lerobot.stats import image_stats
from backend.library.lerobot.video import VideoConfig, _quiet, decode_frames, encode_frames
from backend.library.lerobot.writer import EncodedEpisode
from backend.library.schema import EpisodeData


@functools.lru_cache(maxsize=32)
def _reference_stream(video: VideoConfig, height: int, width: int, fps: int) -> tuple[str, bytes]:
    """(codec name, extradata) that ``encode_frames`` writes for this size and config (a 2-frame probe)."""
    av = _quiet()
    with tempfile.TemporaryDirectory(prefix="icivla-probe-") as tmp:
        path = Path(tmp) / "probe.mp4"
        encode_frames(path, np.zeros((2, height, width, 3), np.uint8), fps, video)
        with av.open(str(path)) as inp:
            s = inp.streams.video[0]
            return s.codec_context.name, bytes(s.codec_context.extradata or b"")


def stream_matches(mp4: str | Path, video: VideoConfig, fps: int) -> bool:
    """Whether the packets of ``mp4`` can share a stream with what ``encode_frames(..., video)`` writes."""
    av = _quiet()
    with av.open(str(mp4)) as inp:
        s = inp.streams.video[0]
        got = s.codec_context.name, bytes(s.codec_context.extradata or b"")
        size = s.codec_context.height, s.codec_context.width
    return got == _reference_stream(video, *size, fps)


def extract_episode(src_mp4: str | Path, from_timestamp: float, to_timestamp: float, fps: int,
                    dst_mp4: str | Path) -> int:
    """Copy the packets of frames ``from_timestamp <= t < to_timestamp`` [s] of ``src_mp4`` into ``dst_mp4``, frame
    ``i`` of the range at ``i / fps`` s. Returns the frame count; raises ValueError unless the range starts on a key
    frame (its packets would not decode alone)."""
    av = _quiet()
    first, last = round(from_timestamp * fps), round(to_timestamp * fps)
    count = 0
    with av.open(str(src_mp4)) as inp, av.open(str(dst_mp4), "w") as out:
        src = inp.streams.video[0]
        ticks = Fraction(1, fps) / src.time_base
        if ticks.denominator != 1:
            raise ValueError(f"{src_mp4}: time base {src.time_base} does not hold 1/{fps} s exactly")
        stream = out.add_stream_from_template(src, opaque=True)
        stream.time_base = src.time_base
        offset = first * int(ticks)
        if first > 0:
            inp.seek(offset, stream=src, backward=True, any_frame=False)
        for packet in inp.demux(src):
            if packet.pts is None:  # flush packet
                continue
            i = round(packet.pts / ticks)
            if i < first:
                continue
            if i >= last:
                break
            if count == 0 and not packet.is_keyframe:
                raise ValueError(f"{src_mp4}: frame {first} is not a key frame; the episode cannot be copied alone")
            packet.pts -= offset
            packet.dts -= offset
            packet.stream = stream
            out.mux(packet)
            count += 1
    if count != last - first:
        raise ValueError(f"{src_mp4}: {count} packets in [{from_timestamp}, {to_timestamp}) s, expected "
                         f"{last - first}")
    return count


def copy_encoded(dataset_dir: str | Path, episode_index: int, work_dir: str | Path,
                 video: VideoConfig = VideoConfig(), meta: dict | None = None) -> EncodedEpisode | None:
    """Episode ``episode_index`` of a dataset as an ``EncodedEpisode`` of the source's own packets, its image stats
    from those packets decoded; None when a camera's stream cannot share one with ``video``'s (re-encode it)."""
    root = Path(dataset_dir)
    info = read_info(root)
    fps = info["fps"]
    if meta is None:
        meta = next(r for r in list_episodes(root) if r["episode_index"] == episode_index)
    work = Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    videos, shapes, stats = {}, {}, {}
    for key, ft in info["features"].items():
        if ft["dtype"] != "video":
            continue
        src = root / info["video_path"].format(video_key=key, chunk_index=meta[f"videos/{key}/chunk_index"],
                                               file_index=meta[f"videos/{key}/file_index"])
        if not stream_matches(src, video, fps):
            return None
        cam = camera_of(key)
        dst = work / f"{cam}.mp4"
        n = extract_episode(src, meta[f"videos/{key}/from_timestamp"], meta[f"videos/{key}/to_timestamp"], fps,
                            dst)
        frames = decode_frames(dst, 0.0, n / fps, fps)  # what a reader of the new dataset will decode
        videos[cam], shapes[cam], stats[cam] = str(dst), tuple(frames.shape[1:]), image_stats(frames)
    ep = read_episode(root, episode_index, images=False, meta=meta)
    return EncodedEpisode(replace(ep, images={}), videos, shapes, stats)


def export_episodes(dataset_dir: str | Path, video: VideoConfig = VideoConfig(),
                    relabel=None) -> Iterator[EncodedEpisode | EpisodeData]:
    """Every episode of a dataset, for ``write_dataset``: copied (``EncodedEpisode``) where the stream allows it,
    else decoded (``EpisodeData``, re-encoded by the writer). ``relabel(episode)`` may change an episode's labels
    (ids, instructions, subtasks) on the way. Each copy's files are removed once the writer took them."""
    root = Path(dataset_dir)
    if not (root / INFO_PATH).is_file():
        raise FileNotFoundError(f"{root} is not a LeRobot v3 dataset (no {INFO_PATH})")
    with tempfile.TemporaryDirectory(prefix="icivla-export-") as tmp:
        for meta in list_episodes(root):
            work = Path(tmp) / f"ep-{meta['episode_index']:06d}"
            enc = copy_encoded(root, meta["episode_index"], work, video, meta)
            if enc is None:
                ep = read_episode(root, meta["episode_index"], meta=meta)
                yield relabel(ep) if relabel else ep
            else:
                yield replace(enc, episode=relabel(enc.episode)) if relabel else enc
            shutil.rmtree(work, ignore_errors=True)


__all__ = ["copy_encoded", "export_episodes", "extract_episode", "stream_matches"]

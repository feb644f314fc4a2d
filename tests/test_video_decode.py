"""``decode_frames`` keeps a file's container open between calls (``backend.library.lerobot.video._containers``): reads
in any order give what a freshly opened file gives, and a file rewritten since is read anew."""

from __future__ import annotations

import threading

import numpy as np

from backend.library.lerobot import video
from backend.library.lerobot.video import decode_frames, encode_frames

FPS = 10


def _frames(n: int, seed: int) -> np.ndarray:
    """Flat-coloured frames, a different grey level each, so a wrong frame is obvious after compression."""
    levels = np.random.default_rng(seed).permutation(np.linspace(20, 235, n)).astype(np.uint8)
    return np.broadcast_to(levels[:, None, None, None], (n, 16, 16, 3)).copy()


def test_reads_of_a_kept_container_match_fresh_reads_in_any_order(tmp_path):
    path = tmp_path / "cam.mp4"
    src = _frames(30, 0)
    encode_frames(path, src, FPS)
    ranges = [(20, 30), (0, 10), (5, 12), (0, 30), (29, 30), (10, 20)]
    got = [decode_frames(path, a / FPS, b / FPS, FPS) for a, b in ranges]
    assert len(video._containers.states(path)) == 1, "one container kept open for the file"
    for (a, b), frames in zip(ranges, got):
        assert frames.shape == (b - a, 16, 16, 3)
        np.testing.assert_allclose(frames[:, 8, 8, 0].astype(float), src[a:b, 8, 8, 0], atol=3)
        video._containers.clear()  # the same range from a freshly opened file
        np.testing.assert_array_equal(decode_frames(path, a / FPS, b / FPS, FPS), frames)


def test_a_rewritten_file_is_read_anew(tmp_path):
    path = tmp_path / "cam.mp4"
    encode_frames(path, _frames(12, 1), FPS)
    before = decode_frames(path, 0.0, 1.2, FPS)
    new = _frames(20, 2)
    encode_frames(path, new, FPS)  # another length, other content, same path
    after = decode_frames(path, 0.0, 2.0, FPS)
    assert len(after) == 20 and not np.array_equal(after[:12], before)
    np.testing.assert_allclose(after[:, 8, 8, 0].astype(float), new[:, 8, 8, 0], atol=3)
    assert len(video._containers.states(path)) == 1, "the old state of the file is dropped"


def test_threads_reading_one_file_get_their_own_ranges(tmp_path):
    path = tmp_path / "cam.mp4"
    src = _frames(40, 3)
    encode_frames(path, src, FPS)
    errors = []

    def read(a: int):
        for _ in range(5):
            f = decode_frames(path, a / FPS, (a + 8) / FPS, FPS)
            if not np.allclose(f[:, 8, 8, 0].astype(float), src[a:a + 8, 8, 8, 0], atol=3):
                errors.append(a)

    threads = [threading.Thread(target=read, args=(a,)) for a in (0, 8, 16, 24, 32)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []

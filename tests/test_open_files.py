"""``OpenFiles``: the readers' per-process LRU of open files. A file is opened once per state, reopened when it is
replaced, rewritten or grown, the least recently used is evicted past ``max_open``, and a forked child starts
empty (its handles would share the parent's file offsets)."""

from __future__ import annotations

import multiprocessing as mp
import os

import pytest

from backend.library.lerobot.open_files import OpenFiles


class _Counting:
    """An opener that records what it opened and returns a real file handle."""

    def __init__(self):
        self.opened: list[str] = []

    def __call__(self, path: str):
        self.opened.append(path)
        return open(path, "rb")


def _read_all(files: OpenFiles, path) -> bytes:
    with files.use(path) as f:
        f.seek(0)
        return f.read()


def test_a_file_is_opened_once_and_reopened_when_replaced_or_grown(tmp_path):
    opener = _Counting()
    files = OpenFiles(opener, max_open=4)
    p = tmp_path / "a.bin"
    p.write_bytes(b"one")
    assert _read_all(files, p) == b"one" and _read_all(files, p) == b"one"
    assert opener.opened == [str(p)], "the second read uses the kept handle"

    tmp = tmp_path / "a.bin.tmp"
    tmp.write_bytes(b"two")  # same size: only the inode (and mtime) tell it apart
    os.replace(tmp, p)
    assert _read_all(files, p) == b"two"
    with open(p, "ab") as f:
        f.write(b"+more")
    assert _read_all(files, p) == b"two+more"
    assert len(opener.opened) == 3 and len(files.states(p)) == 1, "older states of the path are dropped"


def test_the_least_recently_used_file_is_evicted(tmp_path):
    opener = _Counting()
    files = OpenFiles(opener, max_open=2)
    paths = [tmp_path / f"{i}.bin" for i in range(3)]
    for i, p in enumerate(paths):
        p.write_bytes(bytes([i]))
    _read_all(files, paths[0])
    _read_all(files, paths[1])
    _read_all(files, paths[0])  # 0 is now the most recent: 1 goes when 2 comes
    _read_all(files, paths[2])
    assert len(files) == 2 and files.states(paths[1]) == [] and len(files.states(paths[0])) == 1
    _read_all(files, paths[1])
    assert [os.path.basename(p) for p in opener.opened] == ["0.bin", "1.bin", "2.bin", "1.bin"]


def test_max_open_must_be_positive():
    with pytest.raises(ValueError, match="max_open"):
        OpenFiles(open, max_open=0)


_SHARED: OpenFiles | None = None


def _child_report(q) -> None:
    q.put(len(_SHARED))


def test_a_forked_child_starts_with_no_open_files(tmp_path):
    global _SHARED
    _SHARED = OpenFiles(_Counting(), max_open=4)
    p = tmp_path / "a.bin"
    p.write_bytes(b"x")
    _read_all(_SHARED, p)
    assert len(_SHARED) == 1
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    child = ctx.Process(target=_child_report, args=(q,))
    child.start()
    got = q.get(timeout=30)
    child.join(timeout=30)
    assert got == 0, "the child must open its own handles"
    assert len(_SHARED) == 1, "the parent keeps its handle"

"""Pool workers end with their parent: a parent killed by SIGKILL (no ``with`` block, no cleanup) takes the worker
started with ``die_with_parent`` with it; a worker started without it lives on (the orphan the helper prevents)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PARENT = """
import os, sys, time
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from backend.library.worker_process import die_with_parent

def work(_):
    print(os.getpid(), flush=True)
    time.sleep(60)

if __name__ == "__main__":
    init = die_with_parent if sys.argv[1] == "1" else None
    pool = ProcessPoolExecutor(1, mp_context=get_context("spawn"), initializer=init)
    pool.submit(work, 0)
    time.sleep(60)
"""


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    with open(f"/proc/{pid}/stat") as f:  # a zombie waiting for its reaper counts as gone
        return f.read().split(") ")[1][0] != "Z"


def _worker_of_killed_parent(tmp_path, guarded: bool) -> int:
    script = tmp_path / "parent.py"
    script.write_text(PARENT)
    proc = subprocess.Popen([sys.executable, str(script), "1" if guarded else "0"], cwd=ROOT, stdout=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(ROOT)}, text=True)
    worker = int(proc.stdout.readline())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    return worker


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_PDEATHSIG) is Linux's")
def test_a_worker_ends_with_its_killed_parent_and_an_unguarded_one_does_not(tmp_path):
    worker = _worker_of_killed_parent(tmp_path, guarded=True)
    deadline = time.monotonic() + 10
    while _alive(worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(worker)
    orphan = _worker_of_killed_parent(tmp_path, guarded=False)
    try:
        time.sleep(1.0)
        assert _alive(orphan)
    finally:
        os.kill(orphan, signal.SIGKILL)

"""`data generate` interrupted: Ctrl-C to a run with a fake recorder, SIGKILL to a real one; each rerun resumes
and ends as an uninterrupted run would."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from backend.library.generate import generate
from backend.library.generate_config import GenerateConfig
from backend.library.generate_work import WorkDir
from backend.library.lerobot import iter_episodes, read_info
from generate_fakes import SMALL_CAMS, fake_config, fake_record

_CHILD_FAKE = """
import sys
sys.path.insert(0, {tests!r})
from backend.library.generate_config import GenerateConfig
from backend.library.generate import generate
from backend.library.schema import PARTITIONS
from generate_fakes import slow_fake_record
cfg = GenerateConfig(name="fake", tasks=("SingleArmGrasp", "DualArmLift"), episodes={{p: 2 for p in PARTITIONS}})
try:
    generate(cfg, sys.argv[1], workers=2, record=slow_fake_record)
except KeyboardInterrupt:
    sys.exit(130)
"""


def test_ctrl_c_stops_at_once_and_the_rerun_resumes(tmp_path):
    out = tmp_path / "g"
    work = WorkDir(out)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    child = subprocess.Popen([sys.executable, "-c", _CHILD_FAKE.format(tests=str(Path(__file__).parent)), str(out)],
                             env=env, start_new_session=True, stderr=subprocess.PIPE,
                             preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 60
        while len(work.finished()) < 3 and time.monotonic() < deadline and child.poll() is None:
            time.sleep(0.02)
        assert child.poll() is None, child.stderr.read().decode()[-2000:]
        t = time.monotonic()
        os.killpg(child.pid, signal.SIGINT)  # what Ctrl-C in a terminal sends: the whole process group
        assert child.wait(timeout=20) == 130 and time.monotonic() - t < 5
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    n = len(work.finished())
    assert 3 <= n < 30 and not out.exists()
    m = generate(fake_config(2), out, workers=1, record=fake_record)
    ref = generate(fake_config(2), tmp_path / "ref", workers=1, record=fake_record)
    assert m["figures"]["seeds_run"] == 30 - n  # 10 slots x (1 failure + 2 successes)
    assert {p: v["seeds"] for p, v in m["partitions"].items()} == {p: v["seeds"] for p, v in ref["partitions"].items()}


# --- a real kill -----------------------------------------------------------------------------------------------------

_KILL_CFG = dict(name="kill", tasks=("SingleArmGrasp",), camera_sizes=SMALL_CAMS,
                 episodes={"policy_train": 2, "evaluation": 1})
_CHILD = """
import sys
from backend.library.generate import generate
from backend.library.generate_config import GenerateConfig
cfg = GenerateConfig(**{cfg!r})
generate(cfg, sys.argv[1], workers=1)
"""


def test_sigkill_mid_run_then_rerun_equals_an_uninterrupted_run(tmp_path):
    """A real generation killed with SIGKILL (the whole process group, as a session end does) after its first
    episode; the rerun keeps what was finished, records the rest, and ends with the seeds and data of a run that was
    never interrupted, every file valid."""
    out = tmp_path / "g"
    work = WorkDir(out)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    child = subprocess.Popen([sys.executable, "-c", _CHILD.format(cfg=_KILL_CFG), str(out)], env=env,
                             start_new_session=True, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while not [p for p in work.finished()] and time.monotonic() < deadline and child.poll() is None:
            time.sleep(0.02)
        assert child.poll() is None, child.stderr.read().decode()[-2000:]
        os.killpg(child.pid, signal.SIGKILL)
    finally:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGKILL)
        child.wait()
    assert not out.exists()
    finished = work.finished()
    assert 1 <= len(finished) < 3
    for task, seed in finished:  # whole episodes only: every committed directory is complete
        enc, _ = work.load(task, seed)
        assert enc.episode.length > 0 and all(Path(v).stat().st_size > 0 for v in enc.videos.values())

    cfg = GenerateConfig(**_KILL_CFG)
    m = generate(cfg, out, workers=1)
    assert m["figures"]["episodes_resumed"] == len(finished)
    assert m["figures"]["episodes_recorded"] == 3 - len(finished)
    assert not any(p.name.startswith(".") for p in tmp_path.iterdir())  # work dir and leftovers gone
    ref = generate(cfg, tmp_path / "ref", workers=1)
    for p in ("policy_train", "evaluation"):
        assert m["partitions"][p]["seeds"] == ref["partitions"][p]["seeds"]
        info = read_info(out / p)
        a, b = list(iter_episodes(out / p)), list(iter_episodes(tmp_path / "ref" / p))
        assert info["total_episodes"] == len(a) == len(b) and info["total_frames"] == sum(e.length for e in a)
        for x, y in zip(a, b):
            assert x.episode_id == y.episode_id and np.array_equal(x.actions, y.actions)
            assert x.camera_every == 5 and all(len(v) == x.length for v in x.images.values())
            # the same rendered frames through a lossy H.264 round trip, encoded in another process: a clean-clone
            # run once saw a max difference of 4/255, so bound the codec noise, not bit equality; a wrong frame,
            # episode or order differs by far more
            diff = np.abs(x.images["overhead"].astype(int) - y.images["overhead"])
            assert diff.max() <= 8 and diff.mean() <= 0.5
        ts = pq.read_table(out / p / "data").to_pydict()
        assert np.allclose(ts["timestamp"], np.asarray(ts["frame_index"]) / info["fps"])

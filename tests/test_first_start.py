"""The first start on a fresh data dir: the default library is recorded, built out of sight and renamed into place
(with vectors from the retriever the workbench serves), a second start skips it, a build killed with SIGKILL
resumes and never leaves half a library where the workbench reads it, and `icivla serve --no-default-library`
starts without building anything. Checkpoints placed under the checkpoints folder are what `icivla serve` loads
when no flag names one; one that does not load stops the start with a message naming it.

Every checkpoint here is a tiny untrained model made by the test: nothing depends on files shipped in checkpoints/.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.checkpoints import SHIPPED, ShippedCheckpointError, resolve
from app.cli import main
from app.first_start import first_start
from backend.library import Library, LibraryConfig
from backend.library.build import DEFAULTS_DIR
from backend.library.commit_log import PAUSE_ENV, PAUSE_FILE_ENV
from backend.library.config import NORM_STATS_FILE
from backend.library.first_start import (
    STAGING_DIR, DefaultLibraryConfig, ensure_default_library, library_counts, needs_default_library,
)

ROOT = Path(__file__).resolve().parents[1]
SMALL_CAMS = {"overhead": (64, 48), "wrist_left": (48, 36), "wrist_right": (48, 36)}
TINY = DefaultLibraryConfig(tasks=("SingleArmGrasp",), episodes_per_task=2, camera_sizes=SMALL_CAMS)


def _env(**extra) -> dict:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env.update({k: str(v) for k, v in extra.items()})
    return env


# --- tiny checkpoints, laid out as under checkpoints/ -------------------------------------------------------------
def _retriever(root: Path) -> Path:
    from models.retriever.checkpoint import save_checkpoint
    from models.retriever.configuration_retriever import RetrieverConfig
    from models.retriever.embedder import Embedder

    emb = Embedder.create(RetrieverConfig.baby(dim=LibraryConfig().vector_dim), np.zeros(14), np.ones(14))
    return save_checkpoint(emb, root / SHIPPED["retriever"], {"command": "tests/test_first_start.py"})


def _policy(root: Path) -> Path:
    from models.normalization import NormStats
    from models.policy.configuration_policy import PolicyConfig
    from models.policy.policy import TextActionPolicy

    pol = TextActionPolicy.create(PolicyConfig.baby(), NormStats.load(DEFAULTS_DIR / NORM_STATS_FILE),
                                  ["pick up the cube and lift it"], seed=0)
    return pol.save(root / SHIPPED["policy"])


def _detector(root: Path) -> Path:
    from models.planner.checkpoint import save_detector
    from models.planner.configuration_detector import DetectorConfig
    from models.planner.detector import CompletionDetector

    det = CompletionDetector.create(DetectorConfig.baby(), np.zeros(14), np.ones(14))
    return save_detector(det, root / SHIPPED["tracker"])


@pytest.fixture(scope="module")
def shipped(tmp_path_factory) -> Path:
    """A checkpoints folder holding all three parts."""
    root = tmp_path_factory.mktemp("checkpoints")
    _retriever(root), _policy(root), _detector(root)
    return root


@pytest.fixture(scope="module")
def built(tmp_path_factory, shipped):
    """A first start on a fresh data dir with a shipped retriever: (data dir, summary)."""
    data_dir = tmp_path_factory.mktemp("fresh") / "data"
    assert needs_default_library(data_dir) and not data_dir.exists(), "asking creates nothing"
    summary = first_start(data_dir, resolve(root=shipped), TINY, progress=False)
    return data_dir, summary


# --- the default library ------------------------------------------------------------------------------------------
def test_first_start_builds_the_library_then_a_second_start_skips_it(built, shipped):
    data_dir, summary = built
    assert summary["generated"] and summary["episodes"] == 2 and summary["micro_demos"] > 0
    lib = Library(LibraryConfig(data_dir=data_dir))
    st = lib.stats()
    assert (st["n_episodes"], st["n_demos"]) == (2, summary["micro_demos"])
    assert [(r["task"], r["count"]) for r in st["episodes_by_task"]] == [("SingleArmGrasp", 2)]
    assert [r["partition"] for r in st["demos_by_partition"]] == ["library"]
    assert st["n_vectors"] == st["n_demos"], "embedded on insert by the retriever the workbench will serve"
    assert summary["embedded_with"] == str(shipped / "retriever")
    # built in a staging dir and moved: the pointer to the frames is relative to the real data dir, and reads back
    row = lib.list_episodes(limit=1)[0][0]
    assert row["dataset_path"] == "episodes/default/library"
    ep = lib.load_episode(row["episode_id"])
    assert ep.images["overhead"].shape[1:3] == (48, 64)
    assert not (data_dir / STAGING_DIR).exists()
    assert (data_dir / "library" / NORM_STATS_FILE).read_text() == (DEFAULTS_DIR / NORM_STATS_FILE).read_text()

    t0 = time.perf_counter()
    assert first_start(data_dir, resolve(root=shipped), TINY, progress=False) is None
    assert ensure_default_library(data_dir, TINY, progress=False) is None
    assert time.perf_counter() - t0 < 30, "a second start records nothing"
    assert library_counts(data_dir) == (summary["micro_demos"], 2)


def test_cli_default_on_a_built_library_does_nothing(built, capsys):
    data_dir, summary = built
    assert main(["library", "default", "--data-dir", str(data_dir), "--tasks", "SingleArmGrasp", "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res == {"built": False, "micro_demos": summary["micro_demos"], "episodes": 2}
    assert main(["library", "default", "--data-dir", str(data_dir), "--tasks", "NoSuchTask"]) == 2


_BUILD = """
import sys
from backend.library.first_start import DefaultLibraryConfig, ensure_default_library
cfg = DefaultLibraryConfig(tasks=("SingleArmGrasp",), episodes_per_task=2, camera_sizes={cams!r})
ensure_default_library(sys.argv[1], cfg, progress=False)
"""


def test_a_killed_build_resumes_and_never_leaves_half_a_library(built, tmp_path):
    """SIGKILL in the middle of the library build (the first episode's rows written, its commit not yet), then a
    second start: the library appears only whole, equal to the uninterrupted one."""
    src, summary = built
    data_dir = tmp_path / "data"
    shutil.copytree(src / "episodes", data_dir / "episodes")  # the recording is done: the kill hits the build
    marker = tmp_path / "paused"
    child = subprocess.Popen([sys.executable, "-c", _BUILD.format(cams=SMALL_CAMS), str(data_dir)], cwd=ROOT,
                             env=_env(**{PAUSE_ENV: "after_episode", PAUSE_FILE_ENV: marker}),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        deadline = time.monotonic() + 240
        while not marker.exists():
            assert child.poll() is None, child.stdout.read().decode()
            assert time.monotonic() < deadline, "the build never reached its first commit"
            time.sleep(0.2)
    finally:
        os.killpg(child.pid, signal.SIGKILL)
        child.wait()
    assert (data_dir / STAGING_DIR / "library").is_dir(), "the killed build's progress is kept out of sight"
    assert not (data_dir / "library").exists() and needs_default_library(data_dir)

    again = ensure_default_library(data_dir, TINY, progress=False)
    assert again is not None and not again["generated"], "the recorded episodes are reused"
    assert (again["episodes"], again["micro_demos"]) == (2, summary["micro_demos"])
    lib = Library(LibraryConfig(data_dir=data_dir))
    assert lib.stats()["n_vectors"] == 0, "no retriever given: no vectors"
    ops = [h["op"] for h in lib.history()]
    assert ops.count("add") == 2 and "recover" in ops, "the killed add was rolled back, then both were added"
    assert not (data_dir / STAGING_DIR).exists()


def test_serve_no_default_library_starts_empty_with_the_shipped_checkpoints(shipped, tmp_path):
    """`icivla serve --no-default-library` on a fresh data dir records nothing; every part it was not given comes
    from the checkpoints folder."""
    data_dir = tmp_path / "data"
    child = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--no-default-library", "--port", "0",
                              "--viser-port", "0"], cwd=ROOT,
                             env=_env(ICIVLA_DATA_DIR=data_dir, ICIVLA_CHECKPOINTS_DIR=shipped),
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    lines = []
    try:
        deadline = time.monotonic() + 300
        for line in child.stdout:
            lines.append(line)
            if line.startswith("Ctrl-C to stop") or time.monotonic() > deadline:
                break
    finally:
        os.killpg(child.pid, signal.SIGINT)
        try:
            child.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait()
    out = "".join(lines)
    assert "Ctrl-C to stop" in out, out
    for part, rel in SHIPPED.items():
        assert f"checkpoint {part}: {shipped / rel} (shipped)" in out, out
    assert f"retriever loaded from {shipped / 'retriever'}" in out
    assert "[default library]" not in out and not (data_dir / "episodes").exists()
    assert library_counts(data_dir) == (0, 0)


# --- the checkpoints folder ---------------------------------------------------------------------------------------
def test_checkpoints_placed_there_are_picked_up_unless_a_flag_names_another(shipped, tmp_path):
    picked = resolve(root=shipped)
    assert picked.shipped == ("retriever", "policy", "tracker")
    assert (picked.retriever, picked.policy, picked.tracker) == (
        str(shipped / "retriever"), str(shipped / "policy"), str(shipped / "planner" / "detector.safetensors"))
    assert picked.embedder is not None and picked.embedder.dim == LibraryConfig().vector_dim
    mine = resolve(policy="my/policy", root=shipped)
    assert mine.policy == "my/policy" and "policy" not in mine.shipped and mine.retriever == picked.retriever
    assert resolve(root=shipped, use_shipped=False) == resolve(root=tmp_path)  # nothing there: the old defaults
    assert resolve(root=tmp_path).lines() == []


def test_the_picked_policy_serves_on_the_default_library(built, shipped):
    from backend.runtime.runs.policies import load_policies

    data_dir, _ = built
    picked = resolve(root=shipped)
    choices = load_policies(data_dir, picked.policy, picked.retriever)
    assert [c.name for c in choices] == ["learned", "nn-replay"]
    assert str(shipped / "policy") in choices[0].describe() and str(shipped / "retriever") in choices[0].describe()


@pytest.mark.parametrize("part", list(SHIPPED))
def test_a_corrupt_shipped_checkpoint_stops_the_start_naming_it(shipped, tmp_path, part):
    root = tmp_path / "checkpoints"
    shutil.copytree(shipped, root)
    target = root / SHIPPED[part]
    f = target / "model.safetensors" if target.is_dir() else target
    f.write_bytes(f.read_bytes()[:-300])  # a torn copy
    with pytest.raises(ShippedCheckpointError, match=f"the shipped {part} checkpoint does not load") as e:
        resolve(root=root)
    assert str(target) in str(e.value) and "--no-shipped-checkpoints" in str(e.value)
    assert resolve(root=root, use_shipped=False).shipped == ()


def test_serve_refuses_a_corrupt_shipped_checkpoint(shipped, tmp_path):
    root = tmp_path / "checkpoints"
    shutil.copytree(shipped, root)
    (root / "policy" / "config.json").write_text("{not json")
    res = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--port", "0", "--viser-port", "0"], cwd=ROOT,
                         env=_env(ICIVLA_DATA_DIR=tmp_path / "data", ICIVLA_CHECKPOINTS_DIR=root),
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 2, res.stdout + res.stderr
    assert "the shipped policy checkpoint does not load" in res.stderr and "corrupt JSON" in res.stderr
    assert not (tmp_path / "data" / "episodes").exists(), "it stops before the first start records anything"

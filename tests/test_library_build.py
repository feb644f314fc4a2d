"""`library build`: statistics come from policy_train only, only the library partition enters the library, re-runs
add nothing; a fresh data dir gets the shipped default statistics."""

from __future__ import annotations

import json

import pytest

from app.cli import main
from backend.library.build import DEFAULTS_DIR, build_library, ensure_stats, fit_training_stats, install_stats
from backend.library.generate import generate
from backend.library.generate_config import GenerateConfig
from backend.library import NORM_STATS_FILE, WORKSPACE_FILE, Library, LibraryConfig

SMALL_CAMS = {"overhead": (64, 48), "wrist_left": (48, 36), "wrist_right": (48, 36)}


@pytest.fixture(scope="module")
def episodes(tmp_path_factory):
    cfg = GenerateConfig(name="test", tasks=("SingleArmGrasp",), camera_sizes=SMALL_CAMS,
                         episodes={"policy_train": 1, "library": 1, "evaluation": 1})
    out = tmp_path_factory.mktemp("gen") / "episodes"
    return out, generate(cfg, out, workers=2)


def test_stats_are_fitted_on_policy_train_only(episodes):
    out, _ = episodes
    stats, bounds = fit_training_stats(out)
    assert stats.meta["partition"] == "policy_train" and stats.meta["episodes"] == 1
    assert (bounds.high > bounds.low).all()


def test_build_adds_the_library_partition_once(episodes, tmp_path, monkeypatch):
    from backend.library.lerobot import reader

    out, manifest = episodes
    lib = Library(LibraryConfig(data_dir=tmp_path))
    install_stats(tmp_path, *fit_training_stats(out))
    res = build_library(lib, out)
    assert res["episodes_added"] == 1 and res["micro_demos_added"] > 0
    ids = {r["episode_id"] for r in lib.list_episodes(limit=100)[0]}
    assert ids == set(manifest["partitions"]["library"]["episode_ids"])
    assert not ids & set(manifest["partitions"]["evaluation"]["episode_ids"])
    decoded = []
    real = reader.decode_frames
    monkeypatch.setattr(reader, "decode_frames", lambda *a, **k: decoded.append(a) or real(*a, **k))
    assert build_library(lib, out)["episodes_added"] == 0, "a re-run adds only what is missing"
    assert decoded == [], "and decodes no video of the episodes it skips"
    with pytest.raises(ValueError, match="only the library partition"):
        build_library(lib, out, partition="evaluation")


def test_cli_build_and_stats(episodes, tmp_path, capsys):
    out, _ = episodes
    assert main(["library", "build", "--episodes", str(out), "--data-dir", str(tmp_path), "--json"]) == 0
    built = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert built["stats_fitted"] and built["counts"]["episodes"] == 1
    assert main(["library", "stats", "--data-dir", str(tmp_path), "--json"]) == 0
    st = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert st["n_demos"] == built["counts"]["micro_demos"] > 0


def test_cli_build_on_a_training_only_generation_fits_the_statistics_and_says_no_episodes(episodes, tmp_path,
                                                                                          capsys):
    import shutil

    out, _ = episodes
    train_only = tmp_path / "train-only"
    shutil.copytree(out / "policy_train", train_only / "policy_train")
    data = tmp_path / "data"
    assert main(["library", "build", "--episodes", str(train_only), "--data-dir", str(data), "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["library_partition"] is False and res["stats_fitted"] and res["episodes_added"] == 0
    stats = json.loads((data / "library" / NORM_STATS_FILE).read_text())
    assert stats["meta"]["fitted_on"] == str(train_only / "policy_train")
    assert (data / "library" / WORKSPACE_FILE).is_file()
    assert res["counts"] == {"micro_demos": 0, "episodes": 0}
    # neither partition: a clear error, no traceback
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["library", "build", "--episodes", str(empty), "--data-dir", str(tmp_path / "d2")]) == 2
    assert "no policy_train dataset" in capsys.readouterr().err


def test_fresh_data_dir_gets_the_shipped_defaults_and_keeps_its_own(tmp_path):
    assert ensure_stats(tmp_path)
    lib_dir = tmp_path / "library"
    assert (lib_dir / NORM_STATS_FILE).read_text() == (DEFAULTS_DIR / NORM_STATS_FILE).read_text()
    own = '{"low": [0, 0, 0], "high": [1, 1, 1], "meta": {}}'
    (lib_dir / WORKSPACE_FILE).write_text(own)
    assert not ensure_stats(tmp_path), "existing statistics are never replaced"
    assert (lib_dir / WORKSPACE_FILE).read_text() == own


def test_cli_exports_the_library_as_lerobot_v3(episodes, tmp_path, capsys):
    from backend.library.lerobot import list_episodes

    out, manifest = episodes
    assert main(["library", "build", "--episodes", str(out), "--data-dir", str(tmp_path)]) == 0
    dest = tmp_path / "export"
    assert main(["data", "export", "--data-dir", str(tmp_path), "--out", str(dest), "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["episodes"] == 1
    assert [r["episode_id"] for r in list_episodes(dest)] == manifest["partitions"]["library"]["episode_ids"]
    assert main(["data", "export", "--data-dir", str(tmp_path), "--out", str(dest)]) == 2, "no silent overwrite"
    assert main(["data", "export", "--data-dir", str(tmp_path), "--source", "teleop", "--out",
                 str(tmp_path / "none")]) == 2, "nothing to export is an error"


def test_cli_build_grows_a_library_from_a_library_only_generation_and_embeds_on_insert(episodes, tmp_path, capsys):
    """More library episodes for a library that has its statistics need no policy_train run; `--retriever` gives
    the added micro-demos their vectors as they go in, and the statistics stay the ones the library was cut with."""
    import shutil

    import numpy as np

    from models.retriever.checkpoint import save_checkpoint
    from models.retriever.configuration_retriever import RetrieverConfig
    from models.retriever.embedder import Embedder

    out, manifest = episodes
    more = tmp_path / "library-only"
    shutil.copytree(out / "library", more / "library")
    data = tmp_path / "data"
    # a library without statistics cannot be cut from a library-only run: a clear error, nothing written
    assert main(["library", "build", "--episodes", str(more), "--data-dir", str(data)]) == 2
    assert "no policy_train dataset" in capsys.readouterr().err
    assert Library(LibraryConfig(data_dir=data)).counts() == (0, 0)
    install_stats(data, *fit_training_stats(out))
    before = (data / "library" / NORM_STATS_FILE).read_text()
    emb = Embedder.create(RetrieverConfig.baby(dim=LibraryConfig().vector_dim), np.zeros(14), np.ones(14))
    ck = save_checkpoint(emb, tmp_path / "retriever", {"command": "tests/test_library_build.py"})
    assert main(["library", "build", "--episodes", str(more), "--data-dir", str(data), "--retriever",
                 str(tmp_path / "missing"), "--json"]) == 2, "a retriever that does not load is refused up front"
    assert "does not load" in capsys.readouterr().err
    assert Library(LibraryConfig(data_dir=data)).counts() == (0, 0)
    assert main(["library", "build", "--episodes", str(more), "--data-dir", str(data), "--retriever", str(ck),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["episodes_added"] == 1 and not res["stats_fitted"] and res["embedded_with"] == str(ck)
    assert (data / "library" / NORM_STATS_FILE).read_text() == before
    vecs = Library(LibraryConfig(data_dir=data)).vectors()
    assert len(vecs) == res["counts"]["micro_demos"] > 0 and all(v is not None for v in vecs.values())

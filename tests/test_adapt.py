"""`icivla eval adapt` on a tiny setup (a two-episode SingleArmGrasp library, an untrained baby policy): the
experiment runs end to end with one rollout per cell, writes the JSON/markdown/PNG, leaves the library's episode set
as it found it and the weights' hashes unchanged, cleans up after a killed run, and a demonstration recorded through
the teleop session lands in the library with segmented subtasks."""

from __future__ import annotations

import json

import pytest
import torch

from app.cli import main
from backend.library import Library, LibraryConfig
from backend.library.partitions import EVALUATION, LIBRARY, partition_of
from backend.runtime.rollout.adapt_weights import sha256_file
from backend.runtime.rollout.adapt_demos import DemoJournal, episode_ids
from library_fixtures import cache_dir as _cache_dir, write_builder_files
from policy_fixtures import episodes

torch.set_num_threads(1)
VARIANT = "SortCubesSwapped"
SMALL = {"overhead": (64, 48), "wrist_left": (48, 36), "wrist_right": (48, 36)}


@pytest.fixture(scope="module")
def data_dir(pytestconfig, tmp_path_factory):
    """A data dir whose library holds two real SingleArmGrasp expert episodes (seeds 0 and 1)."""
    eps = episodes(_cache_dir(pytestconfig, tmp_path_factory))
    d = tmp_path_factory.mktemp("data")
    write_builder_files(d, eps)
    lib = Library(LibraryConfig(data_dir=d))
    for e in eps:
        lib.add_episode(e)
    return d


@pytest.fixture(scope="module")
def checkpoint(data_dir, tmp_path_factory):
    """An untrained baby policy of the full variant (the loop runs; it will not succeed)."""
    from backend.library import NORM_STATS_FILE, library_root
    from backend.runtime.rollout.pool import library_pool
    from models.normalization import NormStats
    from models.policy.configuration_policy import PolicyConfig
    from models.policy.policy import TextActionPolicy

    cfg = PolicyConfig.baby()
    pool = library_pool(data_dir, cfg)
    ck = tmp_path_factory.mktemp("runs") / "policy-full" / "checkpoint"
    TextActionPolicy.create(cfg, NormStats.load(library_root(data_dir) / NORM_STATS_FILE), pool.instructions()).save(ck)
    return ck


def _run(data_dir, checkpoint, out, *extra):
    return main(["eval", "adapt", "--variants", VARIANT, "--demos", "2", "--teleop", VARIANT, "--teleop-speed", "0",
                 "--episodes", "1", "--workers", "1", "--max-steps", "30", "--tracker", "oracle", "--no-record",
                 "--checkpoint", str(checkpoint), "--data-dir", str(data_dir), "--out-dir", str(out), "--json",
                 *extra])


def test_adapt_runs_both_cells_and_leaves_library_and_weights_as_found(data_dir, checkpoint, tmp_path, capsys,
                                                                       monkeypatch):
    import backend.runtime.rollout.adapt as adapt

    monkeypatch.setattr(adapt.AdaptSpec, "env_config", lambda self: _small_env())  # cheap demo cameras
    lib = Library(LibraryConfig(data_dir=data_dir))
    found = episode_ids(lib)
    caches = set((data_dir / "cache" / "policy").iterdir())
    weights = checkpoint / "model.safetensors"
    sha = sha256_file(weights)
    out = tmp_path / "eval"
    assert _run(data_dir, checkpoint, out) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    doc = json.loads((out / "adapt.json").read_text())
    assert printed["variants"] == doc["variants"]
    (v,) = doc["variants"]
    assert v["variant"] == VARIANT and v["variant_of"] == "SortCubes"
    for cell in ("without", "with"):
        c = v[cell]
        assert c["n"] == 1 and 0 <= c["wilson95"][0] <= c["success_rate"] <= c["wilson95"][1] <= 1
    assert v["same_seeds"] and [partition_of(s) for s in v["seeds"]] == [EVALUATION]
    # without the demos the planner has only the families (which refuse the swapped mapping); with them, the library
    assert v["without"]["plan_sources"] == {"unplanned": 1}
    assert v["with"]["plan_sources"] == {"library-episode": 1} and v["with"]["plans_matching_the_scene"] == 1
    demos = v["demos"]
    assert len(demos) == 2 and [d["via"] for d in demos] == ["teleop", "expert"]
    assert v["teleop_episode_ids"] == [demos[0]["episode_id"]] and demos[0]["episode_id"].startswith("teleop-")
    assert all(partition_of(d["seed"]) == LIBRARY and d["n_demos"] > 0 for d in demos)
    assert [s["instruction"] for s in demos[0]["spans"]][0].startswith("put the")  # the segmenter's labels
    # nothing learned moved, and the library holds exactly what it held
    assert v["weights_unchanged"] and v["sha256_before"]["policy"] == v["sha256_after"]["policy"] == sha
    assert sha256_file(weights) == sha
    assert episode_ids(Library(LibraryConfig(data_dir=data_dir))) == found
    assert doc["library"]["same_episode_set"] and doc["library"]["episodes_after"] == len(found)
    assert not DemoJournal(data_dir).path.exists()
    assert set((data_dir / "cache" / "policy").iterdir()) == caches  # the cells' pool caches are gone again
    md = (out / "adapt.md").read_text()
    assert f"| {VARIANT} |" in md and "unchanged" in md
    assert (out / "adapt.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    # a killed run left its demos and journal behind: the next run deletes them first (cells are read back)
    from backend.runtime.rollout.adapt_demos import record_expert_demo

    DemoJournal(data_dir).begin(VARIANT)
    lib.add_episode(record_expert_demo(VARIANT, demos[1]["seed"], _small_env()))
    assert len(episode_ids(lib)) == len(found) + 1
    stamp = (out / "adapt" / f"{VARIANT}-with.json").stat().st_mtime_ns
    assert _run(data_dir, checkpoint, out) == 0
    again = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert again["library"]["recovered_from_a_killed_run"] == [f"{VARIANT}-expert-{demos[1]['seed']:06d}"]
    assert episode_ids(Library(LibraryConfig(data_dir=data_dir))) == found
    assert (out / "adapt" / f"{VARIANT}-with.json").stat().st_mtime_ns == stamp  # finished cells are not re-run


def test_a_library_holding_the_variant_is_refused(data_dir, checkpoint, tmp_path, capsys):
    from backend.library.schema import EpisodeData  # noqa: F401  (what the library holds)
    from backend.runtime.rollout.adapt_demos import record_expert_demo

    lib = Library(LibraryConfig(data_dir=data_dir))
    ep = record_expert_demo(VARIANT, 290_123, _small_env())
    lib.add_episode(ep)
    try:
        assert _run(data_dir, checkpoint, tmp_path / "eval") == 2
        assert "already holds episodes of ['SortCubesSwapped']" in capsys.readouterr().err
    finally:
        lib.delete_episode(ep.episode_id)


def test_changed_weights_fail_loudly(tmp_path):
    from backend.runtime.rollout.adapt_weights import check_unchanged as _check_unchanged, weights_hashes
    from backend.runtime.rollout.adapt_demos import AdaptationError

    f = tmp_path / "model.safetensors"
    f.write_bytes(b"weights")
    files = {"policy": str(f)}
    before = weights_hashes(files)
    assert _check_unchanged(before, files, "now") == before
    f.write_bytes(b"weights!")
    with pytest.raises(AdaptationError, match="weights changed now: policy"):
        _check_unchanged(before, files, "now")


def test_teleop_demo_lands_in_the_library_with_segmented_subtasks(data_dir):
    """The scripted operator drives the teleop session (engage, targets, gripper, record, stop, Save): the saved
    episode is a teleop episode of the variant whose spans tile it in the variant's subtask order."""
    from backend.runtime import TeleopSession
    from backend.runtime.teleop.scripted import ScriptedOperator
    from sim import make_env

    lib = Library(LibraryConfig(data_dir=data_dir))
    before = set(episode_ids(lib))
    session = TeleopSession(_small_env(), speed=None, record_rrd=False, library=lib).start()
    try:
        demo = ScriptedOperator(session).record(VARIANT, 290_007)
    finally:
        session.stop()
    assert demo.success and demo.episode_id is not None, demo.failure
    try:
        row = lib.get_episode(demo.episode_id)
        assert row["source"] == "teleop" and row["partition"] == LIBRARY and row["task"] == VARIANT
        env = make_env(VARIANT)
        env.reset(seed=290_007)
        want = [s.instruction for s in env.episode.subtasks]
        env.close()
        spans = sorted(row["subtasks"], key=lambda s: s["start"])
        assert [s["instruction"] for s in spans] == want
        assert spans[0]["start"] == 0 and spans[-1]["end"] == demo.frames
        assert all(a["end"] == b["start"] and a["end"] - a["start"] > 20 for a, b in zip(spans, spans[1:]))
        assert demo.n_demos > 0 and lib.list_demos(episode_id=demo.episode_id)[1] == demo.n_demos
    finally:
        lib.delete_episode(demo.episode_id)
    assert set(episode_ids(lib)) == before


def _small_env():
    from sim import EnvConfig

    return EnvConfig(camera_sizes=dict(SMALL))

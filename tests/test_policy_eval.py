"""`icivla policy eval` and `icivla policy diagnose` on a real (two-episode) library: evaluation seeds only, results
with Wilson intervals, failure reasons and the oracle flag, merged per variant; the offline report's conditions."""

from __future__ import annotations

import json

import pytest
import torch

from app.cli import main
from backend.library import Library, LibraryConfig
from backend.library.partitions import EVALUATION, VALIDATION, partition_of
from backend.runtime.rollout.pool import library_pool
from library_fixtures import cache_dir as _cache_dir, write_builder_files
from models.policy.configuration_policy import PolicyConfig
from models.policy.policy import TextActionPolicy
from policy_fixtures import episodes

torch.set_num_threads(1)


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


def test_eval_nn_replay_writes_rates_intervals_and_reasons_on_evaluation_seeds(data_dir, tmp_path, capsys):
    out = tmp_path / "policy_eval.json"
    args = ["policy", "eval", "--variant", "nn-replay", "--task", "SingleArmGrasp", "--episodes", "2", "--workers",
            "1", "--max-steps", "60", "--data-dir", str(data_dir), "--out", str(out), "--json"]
    assert main(args) == 0
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    doc = json.loads(out.read_text())
    v = doc["variants"]["nn-replay"]
    t = v["tasks"]["SingleArmGrasp"]
    assert t["n"] == 2 and 0 <= t["successes"] <= 2 and t["success_rate"] == t["successes"] / 2
    lo, hi = t["wilson95"]
    assert 0 <= lo <= t["success_rate"] <= hi <= 1
    assert sum(t["failure_reasons"].values()) == 2 - t["successes"]
    assert set(t["failure_reasons"]) <= {"time limit", "order violation", "physics diverged", "invalid action"}
    assert doc["oracle_subtask"] and v["oracle_subtask"] and printed["oracle_subtask"]
    eps = v["episodes"]["SingleArmGrasp"]
    assert [partition_of(e["seed"]) for e in eps] == [EVALUATION] * 2
    assert all(e["steps"] <= 60 and e["recording"].endswith(".rrd") for e in eps)
    md = out.with_suffix(".md").read_text()
    assert "| nn-replay | SingleArmGrasp |" in md and "oracle subtask" in md
    # a second variant lands beside the first (a baby checkpoint, untrained: the loop runs, it will not succeed)
    stats = library_pool(data_dir, PolicyConfig.baby())
    ck = tmp_path / "ck"
    TextActionPolicy.create(PolicyConfig.baby(), _stats(data_dir), stats.instructions()).save(ck)
    assert main(["policy", "eval", "--variant", "full", "--checkpoint", str(ck), "--task", "SingleArmGrasp",
                 "--episodes", "1", "--workers", "1", "--max-steps", "20", "--no-record", "--data-dir",
                 str(data_dir), "--out", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert set(doc["variants"]) == {"nn-replay", "full"}
    full = doc["variants"]["full"]["episodes"]["SingleArmGrasp"][0]
    assert full["chunks"] == 2 and full["retrievals"] >= 1 and full["recording"] is None


def _stats(data_dir):
    from backend.library import NORM_STATS_FILE, library_root
    from models.normalization import NormStats

    return NormStats.load(library_root(data_dir) / NORM_STATS_FILE)


def test_eval_errors_are_clear_and_write_nothing(data_dir, tmp_path, capsys):
    out = tmp_path / "e.json"
    base = ["policy", "eval", "--task", "SingleArmGrasp", "--episodes", "1", "--workers", "1", "--data-dir",
            str(data_dir), "--out", str(out)]
    assert main([*base, "--variant", "full"]) == 2
    assert "no policy checkpoint" in capsys.readouterr().err
    assert main([*base[:2], "--variant", "nn-replay", "--task", "NoSuchTask", *base[4:]]) == 2
    assert "unknown tasks" in capsys.readouterr().err
    visual = [*base, "--variant", "nn-replay", "--tracker", "visual", "--tracker-checkpoint", "d.safetensors"]
    assert main([*visual, "--gate", "threshold"]) == 2
    assert "not KEY=VALUE" in capsys.readouterr().err
    assert main([*visual, "--gate", "threshold=2"]) == 2
    assert "threshold must be in (0, 1)" in capsys.readouterr().err
    assert main([*base, "--variant", "nn-replay", "--gate", "threshold=0.8"]) == 2
    assert "only read by tracker 'visual'" in capsys.readouterr().err
    assert not out.exists()


def test_eval_on_validation_seeds_says_so(data_dir, tmp_path):
    out = tmp_path / "v.json"
    assert main(["policy", "eval", "--variant", "nn-replay", "--task", "SingleArmGrasp", "--episodes", "1",
                 "--workers", "1", "--max-steps", "10", "--no-record", "--partition", "validation", "--seed-offset",
                 "7", "--data-dir", str(data_dir), "--out", str(out)]) == 0
    v = json.loads(out.read_text())["variants"]["nn-replay"]
    seed = v["episodes"]["SingleArmGrasp"][0]["seed"]
    assert partition_of(seed) == VALIDATION and v["seeds"] == {"partition": "validation", "offset": 7, "per_task": 1}


def test_diagnose_reports_error_well_formedness_and_the_swaps(data_dir, tmp_path):
    from models.policy.data import WindowCache  # noqa: F401  (the cache format the verb reads)

    cfg = PolicyConfig.baby()
    pool = library_pool(data_dir, cfg)
    val = tmp_path / "val"
    pool.save(val)  # the two library episodes stand in for validation windows (contexts come from the other one)
    ck = tmp_path / "ck"
    TextActionPolicy.create(cfg, _stats(data_dir), pool.instructions()).save(ck)
    out = tmp_path / "offline.json"
    assert main(["policy", "diagnose", "--variant", "full", "--checkpoint", str(ck), "--val-cache", str(val),
                 "--data-dir", str(data_dir), "--windows", "6", "--threads", "1", "--out", str(out)]) == 0
    rep = json.loads(out.read_text())["variants"]["full"]
    c = rep["conditions"]
    assert rep["n_windows"] == 6
    for name in ("reference", "wrong-phase", "no-context", "swapped-images"):
        assert c[name]["n"] == 6 and c[name]["well_formed"] == 1.0, name
        assert len(c[name]["mae_per_dim"]) == 14 and c[name]["mae"] > 0
    assert "another task" in c["wrong-task"]["unavailable"]  # a one-task library
    assert c["reference"]["change_vs_reference"] == 0.0
    for name in ("reference", "no-context"):  # the task-space steering check rides along
        st = c[name]["steering"]
        assert st["n"] == 6 and set(st) >= {"x", "y", "z", "mean_abs_error_cm", "recorded_std_cm"}


def test_diagnose_without_library_demos_measures_no_context_only(data_dir, tmp_path, capsys):
    """A training-only data dir (statistics, no micro-demos: `library build` on a policy_train generation) still
    gets the no-context error and the goal check; the context conditions say why they are missing."""
    import shutil

    from backend.library import NORM_STATS_FILE, library_root

    cfg = PolicyConfig.baby()
    pool = library_pool(data_dir, cfg)
    val = tmp_path / "val"
    pool.save(val)
    ck = tmp_path / "ck"
    TextActionPolicy.create(cfg, _stats(data_dir), pool.instructions()).save(ck)
    bare = tmp_path / "bare"
    library_root(bare).mkdir(parents=True)
    for f in library_root(data_dir).iterdir():
        if f.is_file():  # the statistics files, not the tables
            shutil.copy(f, library_root(bare) / f.name)
    assert (library_root(bare) / NORM_STATS_FILE).is_file()
    out = tmp_path / "offline.json"
    args = ["policy", "diagnose", "--variant", "no-context", "--checkpoint", str(ck), "--val-cache", str(val),
            "--data-dir", str(bare), "--windows", "4", "--threads", "1", "--out", str(out)]
    assert main(args) == 0
    assert "measuring without context only" in capsys.readouterr().err
    c = json.loads(out.read_text())["variants"]["no-context"]["conditions"]
    assert c["no-context"]["n"] == 4 and c["no-context"]["mae"] > 0
    for name in ("reference", "wrong-phase", "wrong-task", "swapped-images"):
        assert "no micro-demos" in c[name]["unavailable"], name
    # nn-replay replays the library: without one it is an error, not an empty report
    assert main(["policy", "diagnose", "--variant", "nn-replay", "--val-cache", str(val), "--data-dir", str(bare),
                 "--windows", "4", "--out", str(tmp_path / "nn.json")]) == 2
    assert "no micro-demos" in capsys.readouterr().err


def test_eval_suite_runs_cells_reports_missing_ones_and_resumes(data_dir, tmp_path, capsys):
    """`icivla eval main`: the cells with a checkpoint run (nn-replay needs none), the others are listed as not run
    with the command that makes them; JSON + markdown + PNG are written; a rerun skips the finished cells."""
    root = tmp_path / "runs"
    pool = library_pool(data_dir, PolicyConfig.baby())
    TextActionPolicy.create(PolicyConfig.baby(), _stats(data_dir), pool.instructions()).save(
        root / "policy-full" / "checkpoint")
    out = tmp_path / "eval"
    args = ["eval", "main", "--task", "SingleArmGrasp", "--episodes", "2", "--workers", "1", "--max-steps", "40",
            "--tracker", "oracle", "--no-record", "--data-dir", str(data_dir), "--checkpoint-root", str(root), "--out-dir", str(out),
            "--json"]
    assert main(args) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    cells = {c["name"]: c for c in doc["cells"]}
    assert list(cells) == ["no context", "naive ICL", "full ICI-VLA", "nn-replay"]
    assert "policy-no-context" in cells["no context"]["missing"] and "icivla policy train" in cells["naive ICL"]["missing"]
    for name in ("full ICI-VLA", "nn-replay"):
        t = cells[name]["tasks"]["SingleArmGrasp"]
        assert t["n"] == 2 and 0 <= t["wilson95"][0] <= t["success_rate"] <= t["wilson95"][1] <= 1
        assert cells[name]["average"]["n"] == 2 and cells[name]["oracle_subtask"] is True
    md = (out / "main.md").read_text()
    assert "| full ICI-VLA |" in md and "not run: no policy checkpoint" in md
    assert (out / "main.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    finished = out / "main" / "nn-replay.json"
    stamp = finished.stat().st_mtime_ns
    assert main(args) == 0  # resumes: finished cells are read back, not re-run
    assert finished.stat().st_mtime_ns == stamp
    capsys.readouterr()
    assert main([*args[:-1], "--episodes", "1", "--json"]) == 0  # another setting re-runs the cell
    assert finished.stat().st_mtime_ns != stamp
    assert json.loads(finished.read_text())["summary"]["tasks"]["SingleArmGrasp"]["n"] == 1


def test_timeline_figure_draws_references_boundaries_and_retrievals(data_dir, tmp_path, capsys):
    ck = tmp_path / "ck"
    pool = library_pool(data_dir, PolicyConfig.baby())
    TextActionPolicy.create(PolicyConfig.baby(), _stats(data_dir), pool.instructions()).save(ck)
    out = tmp_path / "fig"
    assert main(["eval", "timeline", "--task", "SingleArmGrasp", "--checkpoint", str(ck), "--data-dir",
                 str(data_dir), "--out-dir", str(out)]) == 0
    assert (out / "timeline_SingleArmGrasp.png").read_bytes()[:4] == b"\x89PNG"
    d = json.loads((out / "timeline_SingleArmGrasp.json").read_text())["rollout"]
    from backend.runtime.rollout.timeline_figure import reference_spans

    spans = reference_spans(d)
    used = {i for c in d["chunk_log"] for i in c["demo_ids"]}
    assert spans and {s[0] for s in spans} == used
    assert all(0 <= a < b <= d["steps"] for _, a, b in spans)
    assert d["retrieval_log"][0]["reason"] == "start"


def test_eval_suite_with_the_visual_planner_needs_its_detector(data_dir, tmp_path, capsys):
    """The tables default to the learned planner; without its detector checkpoint the command says so and writes no
    table."""
    out = tmp_path / "eval"
    assert main(["eval", "main", "--task", "SingleArmGrasp", "--episodes", "1", "--workers", "1", "--no-record",
                 "--data-dir", str(data_dir), "--checkpoint-root", str(tmp_path / "none"), "--out-dir", str(out),
                 "--tracker-checkpoint", str(tmp_path / "missing.safetensors")]) == 2
    assert "no completion-detector checkpoint" in capsys.readouterr().err
    assert not (out / "main.json").exists()

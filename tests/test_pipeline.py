"""`icivla pipeline run --config smoke` end to end in a throwaway data dir, killed mid-stage and continued: finished
stages are skipped and their outputs kept, the interrupted one resumes; a changed config is refused with a message
naming the stage and --restart; the results file has every stage's time, the table and the chance row."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

from app.cli import main
from app.pipeline.config import STAGES, PipelineConfig
from app.pipeline.errors import ConfigChangedError, PipelineError
from app.pipeline.runner import run_pipeline, selected_stages
from app.pipeline.state import state_path

ROOT = Path(__file__).resolve().parents[1]
SMOKE = PipelineConfig.named("smoke")


# ------------------------------------------------------------------------------------------------ config, no runs
def test_presets_are_valid_and_fingerprints_chain_downstream():
    default = PipelineConfig.named("default")
    assert default.tasks == SMOKE.tasks == ("SingleArmGrasp",)
    assert SMOKE.policy_config == SMOKE.retriever_config == "baby" and not SMOKE.index_library
    fp = SMOKE.fingerprints()
    assert list(fp) == list(STAGES) and len(set(fp.values())) == len(STAGES)
    more_steps = replace(SMOKE, policy_steps=500).fingerprints()
    assert [s for s in STAGES if more_steps[s] != fp[s]] == ["policy", "eval"]
    more_data = replace(SMOKE, episodes={**SMOKE.episodes, "library": 7}).fingerprints()
    assert all(more_data[s] != fp[s] for s in STAGES)
    assert replace(SMOKE, workers=2, threads=2).fingerprints() == fp  # how it runs is not what it makes
    other_planner = replace(SMOKE, planner_steps=61).fingerprints()
    assert [s for s in STAGES if other_planner[s] != fp[s]] == ["planner", "eval"]  # the policies do not read it
    fewer_select = replace(SMOKE, planner_select_episodes=7).fingerprints()
    assert [s for s in STAGES if fewer_select[s] != fp[s]] == ["planner", "eval"]
    assert [s for s in STAGES if replace(SMOKE, eval_tracker="visual").fingerprints()[s] != fp[s]] == ["eval"]


def test_default_preset_trains_the_recipe_and_fine_tunes_the_context_variants(tmp_path):
    """The default preset's policy commands: no-context first, from scratch with the recipe's overrides and vision
    pretraining; naive-icl and full `--init-from` its checkpoint for the fine-tuning length, with the pipeline's
    RD-Encoder; the table's rollouts advance subtasks with the planner stage's detector."""
    from app.pipeline.stages import Paths, policy_argv

    d = PipelineConfig.named("default")
    paths = Paths(tmp_path / "data", tmp_path / "results", d.name)
    assert d.eval_tracker == "visual" and d.finetune_from == "no-context" and d.episodes["policy_train"] == 2400
    nc = policy_argv(d, paths, "no-context")
    assert "--init-from" not in nc and "--retriever" not in nc
    assert nc[nc.index("--steps") + 1] == "9600" and nc[nc.index("--vision-pretrain-steps") + 1] == "3000"
    assert [nc[i + 1] for i, a in enumerate(nc) if a == "--set"] == list(d.policy_overrides)
    assert "goal_tokens=true" in d.policy_overrides and nc[nc.index("--tower-lr-scale") + 1] == "0.0"
    for v in ("naive-icl", "full"):
        ft = policy_argv(d, paths, v)
        assert ft[ft.index("--init-from") + 1] == str(paths.policy("no-context") / "checkpoint")
        assert ft[ft.index("--steps") + 1] == "900" and ft[ft.index("--lr") + 1] == "0.0003"
        assert ft[ft.index("--retriever") + 1] == str(paths.retriever) and "--vision-pretrain-steps" not in ft
        assert [ft[i + 1] for i, a in enumerate(ft) if a == "--set"] == list(d.policy_overrides)
    # the smoke preset: every variant from scratch, no overrides
    sm = policy_argv(SMOKE, paths, "full")
    assert "--init-from" not in sm and "--set" not in sm and "--vision-pretrain-steps" not in sm


def test_the_planner_stage_tunes_on_a_sample_of_policy_train(tmp_path, capsys):
    """The default preset's 2,400 policy_train episodes would take ~18 min to cache for the detector's gate: the
    stage passes its cap, and `planner train` refuses a bad cap or tuning on its training partition before reading
    data."""
    from app.cli import main
    from app.pipeline.stages import Paths, planner_argv

    d = PipelineConfig.named("default")
    argv = planner_argv(d, Paths(tmp_path / "data", tmp_path / "results", d.name))
    assert argv[:2] == ["planner", "train"] and argv[argv.index("--select-episodes") + 1] == "100"
    assert argv[argv.index("--select-partition") + 1] == "policy_train"
    assert "--select-episodes" not in planner_argv(replace(d, planner_select_episodes=None), Paths(
        tmp_path / "data", tmp_path / "results", d.name))
    base = ["planner", "train", "--episodes", str(tmp_path / "none")]
    assert main([*base, "--select-episodes", "0"]) == 2 and "--select-episodes must be >= 1" in capsys.readouterr().err
    assert main([*base, "--select-partition", "retriever_train"]) == 2
    assert "is the training partition" in capsys.readouterr().err


@pytest.mark.parametrize("change, message", [
    ({"variants": ("no-dtw",)}, "variants must be"),
    ({"retriever_config": "baby", "index_library": True}, r"only the default \(256-d\) retriever"),
    ({"episodes": {"policy_train": 3}}, "every stage needs retriever_train"),
    ({"name": "a/b"}, "name must be"),
    ({"eval_tracker": "psychic"}, "eval_tracker must be"),
    ({"finetune_from": "no-context"}, "is not one of the variants"),
    ({"variants": ("no-context", "full"), "finetune_from": "no-context"}, "finetune_steps"),
    ({"policy_overrides": ("goal_tokens",)}, "KEY=VALUE"),
    ({"planner_config": "huge"}, "planner_config"),
    ({"planner_select_episodes": 0}, "planner_select_episodes"),
])
def test_bad_configs_are_refused(change, message):
    with pytest.raises(ValueError, match=message):
        replace(SMOKE, **change)


def test_stage_selection():
    from app.commands.pipeline import STAGE_NAMES  # the CLI's copy (it imports nothing heavy)

    assert STAGE_NAMES == STAGES
    assert selected_stages() == list(STAGES)
    assert selected_stages(until="retriever") == ["data", "library", "retriever"]
    assert selected_stages(only="eval") == ["eval"]
    with pytest.raises(PipelineError, match="unknown stage 'train'"):
        selected_stages(only="train")


def test_only_a_stage_whose_upstream_is_not_done_says_what_to_run(tmp_path):
    with pytest.raises(PipelineError,
                       match=r"stage 'policy' needs data, library, retriever, planner first.*--until planner"):
        run_pipeline(SMOKE, tmp_path / "data", tmp_path / "results", only="policy")


def test_one_pipeline_config_per_data_dir(tmp_path):
    other = state_path(tmp_path, "default")
    other.parent.mkdir(parents=True)
    other.write_text(json.dumps({"config": "default", "stages": {}}))
    with pytest.raises(PipelineError, match="holds pipeline 'default'.*another --data-dir"):
        run_pipeline(SMOKE, tmp_path, tmp_path / "results", until="data")


# ------------------------------------------------------------------------------------------------ the real thing
def _wait_for(pred, proc, timeout_s: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if pred():
            return
        if proc.poll() is not None:
            pytest.fail(f"the pipeline ended (rc {proc.returncode}) before {what}")
        time.sleep(0.5)
    proc.kill()
    pytest.fail(f"timed out waiting for {what}")


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """The smoke pipeline killed (SIGTERM) while recording episodes, then run again to the end in-process.
    Returns (data dir, results dir, the killed run's state, the rerun's stderr)."""
    base = tmp_path_factory.mktemp("pipeline")
    data, results = base / "data", base / "results"
    env = dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL="egl")
    args = ["pipeline", "run", "--config", "smoke", "--data-dir", str(data), "--results-dir", str(results)]
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", *args], env=env, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    work = data / "episodes" / ".pipeline-smoke.generate" / "episodes"
    # 5 episode dirs: up to 2 (one per worker) may still be in flight when the signal lands
    _wait_for(lambda: work.is_dir() and len(list(work.iterdir())) >= 5, proc, 600, "5 episodes were recorded")
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    killed = json.loads(state_path(data, "smoke").read_text())
    return data, results, killed, err


def test_a_killed_stage_is_recorded_as_running_with_its_time(smoke_run):
    data, _, killed, err = smoke_run
    assert "interrupted: finished stages are kept" in err
    entry = killed["stages"]["data"]
    assert entry["status"] == "running" and entry["attempts"] == 1 and entry["wall_s"] > 0
    assert list(killed["stages"]) == ["data"]
    assert not (data / "episodes" / "pipeline-smoke").exists()  # generate writes the partitions only when complete


@pytest.fixture(scope="module")
def finished(smoke_run):
    data, results, _, _ = smoke_run
    from io import StringIO
    from contextlib import redirect_stderr

    err = StringIO()
    with redirect_stderr(err):
        rc = main(["pipeline", "run", "--config", "smoke", "--data-dir", str(data), "--results-dir", str(results)])
    assert rc == 0, err.getvalue()
    return data, results, err.getvalue()


def test_the_rerun_continues_the_interrupted_stage_and_runs_every_stage(finished):
    data, results, err = finished
    assert f"[1/{len(STAGES)}] data: continuing an interrupted run" in err
    manifest = json.loads((data / "episodes" / "pipeline-smoke" / "manifest.json").read_text())
    assert manifest["figures"]["episodes_resumed"] >= 3  # the killed run's finished episodes were kept, not re-recorded
    state = json.loads(state_path(data, "smoke").read_text())
    assert [s for s in STAGES if state["stages"][s]["status"] == "done"] == list(STAGES)
    assert state["stages"]["data"]["attempts"] == 2
    assert (data / "retriever" / "full" / "cycle_1").is_dir()
    assert (data / "runs" / "policy-full" / "checkpoint" / "config.json").is_file()
    assert (data / "planner" / "detector.safetensors").is_file()  # trained, though smoke's table uses the oracle


def test_results_hold_every_stage_time_the_table_and_chance(finished):
    data, results, _ = finished
    doc = json.loads((results / "pipeline_smoke.json").read_text())
    assert doc["complete"] and doc["config"] == "smoke"
    assert all(doc["stages"][s]["wall_s"] > 0 and doc["stages"][s]["cpu_s"] > 0 for s in STAGES)
    assert doc["totals"]["wall_s"] == pytest.approx(sum(doc["stages"][s]["wall_s"] for s in STAGES), abs=0.05)
    assert doc["provenance"]["commit"] and doc["command"].startswith("icivla pipeline run --config smoke")
    cells = {c["name"]: c for c in doc["eval"]["cells"]}
    assert set(cells) == {"full ICI-VLA", "nn-replay"}
    assert all(c["n"] == SMOKE.eval_episodes and 0 <= c["successes"] <= c["n"] for c in cells.values())
    chance = doc["eval"]["chance"]["tasks"]["SingleArmGrasp"]
    assert (chance["successes"], chance["n"]) == (0, SMOKE.eval_episodes)  # doing nothing never lifts the cube
    assert doc["checks"]["chance_success_rate"] == 0
    # nearest-neighbour replay of the 50-episode library beats it (measured 3/10 on these seeds); the baby policy
    # does not (0/20 at every training length tried), so its row is only checked to be there
    assert cells["nn-replay"]["successes"] >= 1 and doc["checks"]["beats_chance"]["nn-replay"]
    assert (results / "pipeline_smoke" / "main.md").read_text().count("| full ICI-VLA |") == 1


def test_a_third_run_skips_every_stage_and_keeps_the_outputs(finished, capsys):
    data, results, _ = finished
    ck = data / "runs" / "policy-full" / "checkpoint" / "config.json"
    before = ck.stat().st_mtime_ns
    t0 = time.perf_counter()
    assert main(["pipeline", "run", "--config", "smoke", "--data-dir", str(data), "--results-dir", str(results)]) == 0
    err = capsys.readouterr().err
    assert all(f"[{i}/{len(STAGES)}] {s}: done earlier in" in err and "skipped" in err for i, s in enumerate(STAGES, 1))
    assert time.perf_counter() - t0 < 30 and ck.stat().st_mtime_ns == before


def test_a_changed_config_is_refused_then_restart_reruns_only_what_changed(finished, capsys):
    data, results, _ = finished
    changed = replace(SMOKE, eval_episodes=2)
    with pytest.raises(ConfigChangedError, match=r"since stage 'eval' ran.*--restart to discard eval"):
        run_pipeline(changed, data, results)
    assert run_pipeline(changed, data, results, until="policy")["stages"]["eval"]["status"] == "done"  # not reached
    assert main(["pipeline", "run", "--config", "smoke", "--data-dir", str(data), "--results-dir", str(results),
                 "--only", "eval"]) == 0  # the unchanged preset still runs (nothing to do)
    other = results / "pipeline_smoke" / "ablations.md"  # another table written beside the main one
    other.write_text("kept")
    main_cells = results / "pipeline_smoke" / "main"
    assert main_cells.is_dir()
    stale = main_cells / "stale.json"
    stale.write_text("{}")
    doc = run_pipeline(changed, data, results, restart=True)
    err = capsys.readouterr().err
    assert "--restart: discarded stage eval" in err and "[5/6] policy: done earlier" in err
    assert other.read_text() == "kept" and not stale.exists()  # the main table's files went, nothing else
    assert (results / "pipeline_smoke" / "main.json").is_file() and (results / "pipeline_smoke" / "chance.json").is_file()
    assert all(c["n"] == 2 for c in doc["eval"]["cells"])
    assert doc["stages"]["data"]["attempts"] == 2  # upstream untouched

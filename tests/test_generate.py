"""`data generate`: a real (small) expert generation checked for partition leakage, noise and layout, plus fast
scheduler checks with a fake recorder (failed seeds, growth, atomicity) and the CLI; interruptions are in
test_generate_interrupt.py."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from app.cli import main
from backend.library.generate import MANIFEST, RecordJob, generate, read_manifest
from backend.library.generate_config import GenerateConfig
from backend.library.generate_work import ConfigMismatchError, RunLockedError, WorkDir
from backend.library.lerobot import (
    is_dataset, iter_episodes, list_episodes, read_episode,
)
from backend.library.partitions import PARTITIONS, SEED_RANGES, partition_of
from generate_fakes import SMALL_CAMS, fake_config, fake_record


# --- one real generation, shared by the module --------------------------------------------------------------------


@pytest.fixture(scope="module")
def gen(tmp_path_factory):
    """SingleArmGrasp (~150 steps), one episode in policy_train (noisy) and one in evaluation (clean): one per worker.
    All five partitions are exercised by the fake-recorder tests below."""
    cfg = GenerateConfig(name="test", tasks=("SingleArmGrasp",), camera_sizes=SMALL_CAMS,
                         episodes={"policy_train": 1, "evaluation": 1})
    out = tmp_path_factory.mktemp("gen") / "episodes"
    manifest = generate(cfg, out, workers=2)
    return out, manifest


def _episodes(out, manifest):
    return {p: list(iter_episodes(out / v["dataset"], images=False)) for p, v in manifest["partitions"].items()
            if v["dataset"]}


def test_manifest_lists_ranges_ids_counts_and_config(gen):
    out, manifest = gen
    on_disk = read_manifest(out)
    assert on_disk["partitions"] == manifest["partitions"] and on_disk["config"]["name"] == "test"
    assert set(manifest["partitions"]) == set(PARTITIONS)
    for p, v in manifest["partitions"].items():
        assert v["seed_range"] == [SEED_RANGES[p].start, SEED_RANGES[p].stop]
        if p in ("policy_train", "evaluation"):
            assert v["counts"] == {"SingleArmGrasp": 1} and v["dataset"] == p and is_dataset(out / p)
            assert [r["episode_id"] for r in list_episodes(out / p)] == v["episode_ids"]
        else:
            assert v["dataset"] is None and not (out / p).exists()
    fig = manifest["figures"]
    assert fig["episodes_kept"] == 2 and fig["bytes_per_episode"]["videos"] > 0 and fig["episodes_per_min"] > 0
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")], "staging left behind"
    assert not (out / ".shards").exists()


def test_no_evaluation_seed_or_action_reaches_other_partitions(gen):
    out, manifest = gen
    eps = _episodes(out, manifest)
    seeds = {p: {e.seed for e in es} for p, es in eps.items()}
    for p, s in seeds.items():
        assert all(partition_of(x) == p for x in s)  # seed ranges decide, nothing else
        assert all(e.partition == p for e in eps[p])
    parts = list(seeds)
    for i, a in enumerate(parts):
        for b in parts[i + 1:]:
            assert not seeds[a] & seeds[b], (a, b)
    # No action row (let alone a whole array) of an evaluation episode appears in any other partition.
    eval_rows = {r.tobytes() for e in eps["evaluation"] for r in e.actions}
    for p, es in eps.items():
        if p == "evaluation":
            continue
        for e in es:
            assert not any(np.array_equal(e.actions, ev.actions) for ev in eps["evaluation"])
            assert not eval_rows & {r.tobytes() for r in e.actions}, f"{p} shares action rows with evaluation"


def test_training_runs_noisy_and_evaluation_clean(gen):
    out, manifest = gen
    eps = _episodes(out, manifest)
    (train,), (ev,) = eps["policy_train"], eps["evaluation"]
    assert manifest["partitions"]["policy_train"]["noisy_seeds"] == {"SingleArmGrasp": [train.seed]}
    noise = train.executed - train.actions
    assert 0.01 < noise[:, :6].std() < 0.03 and np.all(noise[:, 6] == 0)  # 0.02 rad on arm joints, grippers clean
    assert np.array_equal(ev.executed, ev.actions)
    assert manifest["partitions"]["evaluation"]["noisy_seeds"] == {"SingleArmGrasp": []}


def test_generated_episode_reads_back_with_images_and_subtasks(gen):
    out, _ = gen
    ep = read_episode(out / "evaluation", 0)
    assert ep.success and ep.task == "SingleArmGrasp" and ep.source == "expert"
    assert {k: v.shape[1:] for k, v in ep.images.items()} == {c: (h, w, 3) for c, (w, h) in SMALL_CAMS.items()}
    assert [s.name for s in ep.subtasks] == ["reach_cube", "grasp_cube", "lift_cube"]
    assert ep.subtasks[0].start == 0 and ep.subtasks[-1].end == ep.length


def test_cli_export_rewrites_a_partition(gen, tmp_path, capsys):
    out, _ = gen
    assert main(["data", "export", "--src", str(out), "--partition", "policy_train", "--out", str(tmp_path / "x"),
                 "--json"]) == 0
    res = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert res["episodes"] == 1
    a, b = read_episode(out / "policy_train", 0), read_episode(tmp_path / "x", 0)
    assert np.array_equal(a.actions, b.actions) and a.episode_id == b.episode_id
    assert np.abs(a.images["overhead"].astype(int) - b.images["overhead"]).mean() < 3  # re-encoded once more


# --- the scheduler, with a fake recorder (no simulation) -----------------------------------------------------------


def test_failed_seeds_are_replaced_by_the_next_seeds_of_the_range(tmp_path):
    m = generate(fake_config(2), tmp_path / "g", workers=1, record=fake_record)
    for p, v in m["partitions"].items():
        start = SEED_RANGES[p].start  # fails
        assert v["seeds"] == {"SingleArmGrasp": [start + 1, start + 2], "DualArmLift": [start + 1, start + 2]}
        assert v["failed_seeds"]["SingleArmGrasp"] == {str(start): "fake failure"}
        eps = list(iter_episodes(tmp_path / "g" / p, images=False))
        assert [e.seed for e in eps] == [start + 1, start + 2] * 2  # sorted by (task, seed)
        assert all(e.actions[0, 0] == e.seed for e in eps)


def test_all_five_partitions_are_disjoint_in_seeds_and_actions(tmp_path):
    m = generate(fake_config(2), tmp_path / "g", workers=1, record=fake_record)
    eps = _episodes(tmp_path / "g", m)
    assert set(eps) == set(PARTITIONS)
    seen: dict[int, str] = {}
    for p, es in eps.items():
        for e in es:
            assert partition_of(e.seed) == p == e.partition and seen.setdefault(e.seed, p) == p
    eval_rows = {r.tobytes() for e in eps["evaluation"] for r in e.actions}
    assert all(not eval_rows & {r.tobytes() for r in e.actions} for p, es in eps.items() if p != "evaluation"
               for e in es)


def test_more_episodes_later_keep_every_seed_in_its_partition(tmp_path):
    small = generate(fake_config(2), tmp_path / "small", workers=1, record=fake_record)
    big = generate(fake_config(5), tmp_path / "big", workers=2, record=fake_record)
    for p in PARTITIONS:
        for task in ("SingleArmGrasp", "DualArmLift"):
            a, b = small["partitions"][p]["seeds"][task], big["partitions"][p]["seeds"][task]
            assert b[: len(a)] == a and len(b) == 5 and all(partition_of(s) == p for s in b)


def _always_fail(job: RecordJob) -> dict:
    return {"job": job, "success": False, "failure": "fake failure", "steps": 6, "encoded": None}


def test_shortfall_when_an_expert_keeps_failing(tmp_path):
    m = generate(fake_config(1, max_tries_per_episode=1.0), tmp_path / "g", workers=1, record=_always_fail)
    assert m["partitions"]["library"]["failed_seeds"]["DualArmLift"] == {
        str(s): "fake failure" for s in range(200_000, 200_003)}  # 1 episode x 1 try + 2 spare seeds
    assert all(v["shortfall"] == {"SingleArmGrasp": 1, "DualArmLift": 1} for v in m["partitions"].values())
    assert all(v["dataset"] is None for v in m["partitions"].values())
    assert (tmp_path / "g" / MANIFEST).is_file()


def _boom(job: RecordJob) -> dict:
    if job.partition == "validation":
        # fail after the other worker's quick fake episodes are in: with 2 workers and a loaded machine the
        # validation job could otherwise fail before any seed was committed (seen once in a full run)
        time.sleep(1.0)
        raise RuntimeError("killed mid-run")
    return fake_record(job)


@pytest.mark.parametrize("workers", [1, 2])
def test_a_failed_generation_leaves_no_dataset_and_the_rerun_resumes(tmp_path, workers):
    with pytest.raises(RuntimeError, match="killed mid-run"):
        generate(fake_config(1), tmp_path / "g", workers=workers, record=_boom)
    assert [p.name for p in tmp_path.iterdir()] == [".g.generate"]  # finished seeds only, no dataset
    kept_before = WorkDir(tmp_path / "g").finished()
    assert kept_before and all(partition_of(seed) != "validation" for _, seed in kept_before)
    m = generate(fake_config(1), tmp_path / "g", workers=workers, record=fake_record)
    fig = m["figures"]
    assert fig["episodes_kept"] == 10 and fig["episodes_resumed"] == sum(v is None for v in kept_before.values())
    assert fig["seeds_run"] == 20 - len(kept_before)  # 10 slots x (one failure + one success), none run twice
    ref = generate(fake_config(1), tmp_path / "ref", workers=1, record=fake_record)
    assert {p: v["seeds"] for p, v in m["partitions"].items()} == {p: v["seeds"] for p, v in
                                                                     ref["partitions"].items()}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g", "ref"]


def test_another_config_is_refused_until_restart(tmp_path):
    with pytest.raises(RuntimeError):
        generate(fake_config(1), tmp_path / "g", workers=1, record=_boom)
    with pytest.raises(ConfigMismatchError, match=r"another config \(differs in episodes; \d+ seeds recorded\)"):
        generate(fake_config(2), tmp_path / "g", workers=1, record=fake_record)
    assert WorkDir(tmp_path / "g").finished()  # refusing lost nothing
    m = generate(fake_config(2), tmp_path / "g", workers=1, restart=True, record=fake_record)
    assert m["figures"]["episodes_resumed"] == 0 and m["partitions"]["library"]["counts"]["DualArmLift"] == 2


def test_a_second_run_into_the_same_dir_is_refused_while_one_runs(tmp_path):
    cfg = fake_config(1)
    with WorkDir(tmp_path / "g").session(cfg.to_dict()):
        with pytest.raises(RunLockedError, match="another `data generate`"):
            generate(cfg, tmp_path / "g", workers=1, record=fake_record)
    generate(cfg, tmp_path / "g", workers=1, record=fake_record)  # the lock died with its holder


def test_existing_output_needs_overwrite(tmp_path):
    generate(fake_config(1), tmp_path / "g", workers=1, record=fake_record)
    with pytest.raises(FileExistsError):
        generate(fake_config(1), tmp_path / "g", workers=1, record=fake_record)
    with pytest.raises(RuntimeError):  # a failed overwrite keeps the old data
        generate(fake_config(1), tmp_path / "g", workers=1, overwrite=True, record=_boom)
    assert read_manifest(tmp_path / "g")["config"]["name"] == "fake"
    generate(fake_config(2), tmp_path / "g", workers=1, overwrite=True, restart=True, record=fake_record)
    assert read_manifest(tmp_path / "g")["partitions"]["library"]["counts"]["DualArmLift"] == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g"]


def test_named_configs():
    tiny, full = GenerateConfig.named("tiny"), GenerateConfig.named("full")
    assert tiny.tasks and all(n == 1 for n in tiny.episodes.values()) and set(tiny.episodes) == set(PARTITIONS)
    assert sum(full.episodes.values()) == 300 and full.tasks == ()
    assert GenerateConfig.named("bench").episodes == {"policy_train": 1, "evaluation": 1}
    with pytest.raises(ValueError):
        GenerateConfig.named("huge")
    with pytest.raises(ValueError, match="unknown tasks"):
        GenerateConfig(tasks=("NoSuchTask",)).task_list()


def test_cli_refuses_another_config_into_an_unfinished_dir(tmp_path, capsys):
    out = tmp_path / "g"
    with WorkDir(out).session(fake_config(1).to_dict()):
        pass
    assert main(["data", "generate", "--config", "tiny", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "unfinished run of another config" in err and "differs in" in err and "restart" in err
    assert WorkDir(out).matches(fake_config(1).to_dict())  # untouched


def test_grasp_faults_split_the_training_seeds_of_regrasping_tasks_and_hover_faults_go_everywhere_else():
    from backend.library.partitions import POLICY_TRAIN

    cfg = GenerateConfig(grasp_shift=0.04, hover_shift=0.03)
    first = SEED_RANGES[POLICY_TRAIN].start
    assert [cfg.fault("SingleArmGrasp", POLICY_TRAIN, first + i) for i in range(4)] == ["grasp", "hover"] * 2
    assert cfg.fault_shifts("SingleArmGrasp", POLICY_TRAIN, first + 1) == {"grasp_shift": 0.0, "hover_shift": 0.03}
    assert GenerateConfig(grasp_shift=0.04).fault("SingleArmGrasp", POLICY_TRAIN, first + 1) is None
    assert cfg.fault("SortCubes", POLICY_TRAIN, first) == "hover", "no grasp fault: its expert does not regrasp"
    assert [GenerateConfig(grasp_shift=0.04).fault("SortCubes", POLICY_TRAIN, first + i) for i in range(2)] == \
        [None, None]
    assert cfg.fault("SingleArmGrasp", "evaluation", SEED_RANGES["evaluation"].start) is None
    assert cfg.fault("SingleArmGrasp", "library", SEED_RANGES["library"].start) is None
    assert GenerateConfig().fault("SingleArmGrasp", POLICY_TRAIN, first) is None, "off by default"
    with pytest.raises(ValueError, match="grasp_shift"):
        GenerateConfig(grasp_shift=-0.01)
    with pytest.raises(ValueError, match="seed_offset"):
        GenerateConfig(seed_offset=-1)


def test_seed_offset_takes_later_seeds_of_each_range(tmp_path):
    """fake_record fails offsets 0, 3, 6, ... of a range; from offset 10 the first two seeds tried succeed."""
    cfg = GenerateConfig(name="fake", tasks=("SingleArmGrasp",), episodes={"policy_train": 2, "library": 1},
                         seed_offset=10)
    m = generate(cfg, tmp_path / "o", workers=1, record=fake_record)
    pt, lib = SEED_RANGES["policy_train"].start, SEED_RANGES["library"].start
    assert m["partitions"]["policy_train"]["seeds"]["SingleArmGrasp"] == [pt + 10, pt + 11]
    assert m["partitions"]["library"]["seeds"]["SingleArmGrasp"] == [lib + 10]
    assert "failed_seeds" not in m["partitions"]["library"] or not m["partitions"]["library"]["failed_seeds"]


def test_a_faulty_job_records_the_regrasp(tmp_path):
    from backend.library.generate import record_episode
    from backend.library.lerobot import VideoConfig

    job = RecordJob("SingleArmGrasp", SEED_RANGES["policy_train"].start, "policy_train", 0.0, str(tmp_path / "s"),
                    SMALL_CAMS, VideoConfig(), grasp_shift=0.045)
    r = record_episode(job)
    assert r["success"] and r["grasp_faults"] == 30 and r["encoded"] is not None
    clean = record_episode(RecordJob("SingleArmGrasp", job.seed, "policy_train", 0.0, str(tmp_path / "c"),
                                     SMALL_CAMS, VideoConfig()))
    assert clean["success"] and clean["grasp_faults"] == 0 and r["steps"] > clean["steps"] + 30


def test_cli_episode_counts_and_grasp_shift(tmp_path, capsys):
    from app.commands.data import _overrides
    from argparse import Namespace

    cfg = GenerateConfig.named("full")
    args = Namespace(tasks=["SingleArmGrasp"], episodes=["policy_train=3", "evaluation=0"], grasp_shift=0.03,
                     hover_shift=None, seed_offset=2400, name="rec")
    o = _overrides(args, cfg)
    assert o["tasks"] == ("SingleArmGrasp",) and o["grasp_shift"] == 0.03 and o["name"] == "rec"
    assert o["seed_offset"] == 2400 and "hover_shift" not in o
    assert o["episodes"]["policy_train"] == 3 and "evaluation" not in o["episodes"]
    assert o["episodes"]["library"] == cfg.episodes["library"]
    for bad in (["policy_train"], ["policy_train=x"], ["nowhere=3"]):
        assert main(["data", "generate", "--config", "tiny", "--out", str(tmp_path / "g"), "--episodes", *bad]) == 2
        assert "error:" in capsys.readouterr().err
    assert not (tmp_path / "g").exists()

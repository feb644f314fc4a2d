"""The adaptation variants: registered but in no default config; their experts succeed (also
``test_experts.py``, which runs every registered task); the planner plans them from their demos — laid out either
way round — and not without them; the demo seeds show every instruction text the variant writes."""

from __future__ import annotations

import pytest

from models.planner.families import slot_hints
from models.planner.instruction import FAMILY, LIBRARY, EpisodePlanSource, UnknownInstructionError, plan_instruction
from models.planner.layout import fit_to_layout, step_arm
from sim import EnvConfig, make_env
from sim.tasks import REGISTRY, list_tasks, list_variants

VARIANTS = ["SortCubesSwapped", "SortThenDrawer", "LiftCubeHigh"]


def test_variants_are_registered_but_in_no_default_config():
    from app.pipeline.config import PipelineConfig
    from backend.library.first_start import DefaultLibraryConfig
    from backend.library.generate_config import GenerateConfig

    assert list_variants() == VARIANTS and set(VARIANTS) <= set(REGISTRY)
    assert not set(VARIANTS) & set(list_tasks())
    for cfg in (GenerateConfig.full(), GenerateConfig.bench(), GenerateConfig.tiny(),
                DefaultLibraryConfig().generate_config()):
        assert not set(VARIANTS) & set(cfg.task_list()), cfg.name
    for name in ("default", "smoke"):
        assert not set(VARIANTS) & set(PipelineConfig.named(name).tasks)


@pytest.mark.parametrize("task", VARIANTS)
def test_variant_expert_succeeds(physics_envs, task):
    from sim.experts.runner import run_expert

    rec = run_expert(physics_envs(task), 290_001)
    assert rec.success, rec.failure
    assert [s["name"] for s in rec.subtasks] == [s.name for s in physics_envs(task).episode.subtasks]


def _sources(task, seeds):
    env = make_env(task, EnvConfig(render=False))
    try:
        out = []
        for seed in seeds:
            env.reset(seed=seed)
            out.append(EpisodePlanSource(f"{task}-{seed}", task, env.instruction,
                                         tuple(s.instruction for s in env.episode.subtasks)))
        return out
    finally:
        env.close()


@pytest.mark.parametrize("task", VARIANTS)
def test_planner_plans_the_variant_from_its_demos_and_not_without(task):
    from backend.library.partitions import EVALUATION, partition_seeds
    from backend.runtime.rollout.adapt_demos import demo_seeds

    demos = _sources(task, demo_seeds(task, 5))
    env = make_env(task, EnvConfig(render=False))
    mirrored = 0
    try:
        for seed in partition_seeds(EVALUATION, 8):
            env.reset(seed=seed)
            want = [s.instruction for s in env.episode.subtasks]
            hints = slot_hints(task, env.episode.params)
            plan = plan_instruction(env.instruction, demos, hints=hints)
            assert plan.source == LIBRARY and plan.library_task == task and plan.subtasks == want, seed
            mirrored += plan.mirrored
            try:
                without = plan_instruction(env.instruction, hints=hints)
            except UnknownInstructionError as e:  # the swapped mapping is no family's
                assert task == "SortCubesSwapped" and "bin of its own colour" in str(e)
                continue
            assert without.source == FAMILY and without.task == REGISTRY[task].variant_of
            assert without.subtasks != want
    finally:
        env.close()
    # a demo laid out the other way round is mirrored only when no demo with the scene's layout is as near
    one = demos[:1]
    env = make_env(task, EnvConfig(render=False))
    try:
        for seed in partition_seeds(EVALUATION, 8):
            env.reset(seed=seed)
            if env.instruction != one[0].instruction:
                continue
            plan = plan_instruction(env.instruction, one, hints=slot_hints(task, env.episode.params))
            assert plan.subtasks == [s.instruction for s in env.episode.subtasks]
            mirrored += plan.mirrored
    finally:
        env.close()
    assert mirrored >= 1


def test_fit_to_layout_mirrors_only_a_plan_laid_out_the_other_way():
    plan = ["put the red cube in the blue bin with the left gripper",
            "put the blue cube in the red bin with the right gripper"]
    assert step_arm(plan[0]) == ("red", "left")
    assert fit_to_layout(plan, {"red_arm": "left", "blue_arm": "right"}) == (plan, False)
    flipped, m = fit_to_layout(plan, {"red_arm": "right", "blue_arm": "left"})
    assert m and flipped == ["put the red cube in the blue bin with the right gripper",
                             "put the blue cube in the red bin with the left gripper"]
    assert fit_to_layout(plan, {"red_arm": "right", "blue_arm": "right"}) == (plan, False)  # mixed: keep
    assert fit_to_layout(plan, {}) == (plan, False)
    assert fit_to_layout(["lift the bar with both arms"], {"bar_arm": "left"}) == (["lift the bar with both arms"],
                                                                                    False)


@pytest.mark.parametrize("task", VARIANTS)
def test_demo_seeds_show_every_instruction_text(task):
    from backend.library.partitions import LIBRARY, partition_of
    from backend.runtime.rollout.adapt_demos import demo_seeds

    seeds = demo_seeds(task, 5)
    assert len(seeds) == 5 == len(set(seeds)) and {partition_of(s) for s in seeds} == {LIBRARY}
    shown = {t for src in _sources(task, seeds) for t in (src.instruction, *src.subtasks)}
    every = {t for src in _sources(task, range(290_000, 290_060)) for t in (src.instruction, *src.subtasks)}
    assert shown == every
    assert demo_seeds(task, 5) == seeds  # a pure function of the task


def test_plan_seeds_scene_mode_gives_the_scenes_subtasks():
    from backend.runtime.rollout.adapt_eval import plan_seeds

    plans = plan_seeds("SortThenDrawer", [400_000, 400_001], library=None, scene=True)
    env = make_env("SortThenDrawer", EnvConfig(render=False))
    try:
        for seed, p in plans.items():
            env.reset(seed=seed)
            assert p["source"] == "scene" and p["subtasks"] == [s.instruction for s in env.episode.subtasks]
    finally:
        env.close()


def test_lift_cube_high_is_single_arm_grasp_s_scene_with_a_new_height(physics_envs):
    """Seed for seed SingleArmGrasp's layout (the cube red), and lifted only when its centre passes 20 cm: the
    SingleArmGrasp expert's successful episode, replayed in the variant, grasps but does not succeed."""
    from sim.experts.runner import run_expert
    from sim.tasks.variants import HIGH_LIFT_Z

    high, sag = make_env("LiftCubeHigh", EnvConfig(render=False)), physics_envs("SingleArmGrasp")
    try:
        for seed in (400_000, 400_001, 400_002):
            high.reset(seed=seed)
            sag.reset(seed=seed)
            assert high.episode.params["arm"] == sag.episode.params["arm"] and high.episode.params["color"] == "red"
            assert (high.state.body_pos("cube") == sag.state.body_pos("cube")).all()
            assert [s.name for s in high.episode.subtasks] == ["reach_cube", "grasp_cube", "lift_cube_high"]
        rec = run_expert(sag, 400_003)
        assert rec.success
        high.reset(seed=400_003)
        for a in rec.executed:
            high.step(a)
        z = high.state.body_pos("cube")[2]
        assert 0.10 < z < HIGH_LIFT_Z and high.state.grasped(high.episode.params["arm"], "cube")
        assert not high.episode.subtasks[2].done(high.state)
    finally:
        high.close()

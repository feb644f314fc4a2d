"""Scripted experts: succeed over seeds, correct injected noise, recover from a dropped object and from a grasp that
closed off centre, emit ordered subtask boundaries; deliberately broken experts (a stage skipped, stages out of order)
fail."""

from __future__ import annotations

import numpy as np
import pytest

from sim.constants import GRIPPER_DIM
from sim.experts import SKILLS, ScriptedExpert, Skill
from sim.experts.base import ArmGoal, Phase
from sim.experts.runner import NoiseConfig, run_expert
from sim.tasks import REGISTRY


@pytest.fixture(scope="module")
def envs(physics_envs):
    return physics_envs


@pytest.mark.parametrize("task", sorted(REGISTRY))
def test_expert_succeeds_on_more_seeds(envs, task):
    env = envs(task)
    for seed in (1, 2):
        rec = run_expert(env, seed)
        assert rec.success, f"{task} seed {seed}: {rec.failure or 'timeout'} {rec.subtasks}"


@pytest.mark.parametrize("task", ["SortCubes", "DrawerPlace"])
def test_subtask_boundaries_are_ordered_and_cover_the_episode(envs, task):
    rec = run_expert(envs(task), 3)
    assert rec.success
    starts = [s["start"] for s in rec.subtasks]
    ends = [s["end"] for s in rec.subtasks]
    assert starts[0] == 0 and ends[-1] == rec.steps
    assert all(e == s for e, s in zip(ends[:-1], starts[1:])), "subtasks must tile the episode"
    assert all(e - s >= 3 for s, e in zip(starts, ends)), "each subtask lasts at least its hold_steps"
    assert [s["name"] for s in rec.subtasks] == [s.name for s in envs(task).episode.subtasks]


def test_noise_is_corrected_and_labels_stay_clean(envs):
    env = envs("SingleArmGrasp")
    rec = run_expert(env, 4, NoiseConfig(joint_std=0.03))
    assert rec.success, rec.failure
    diff = rec.executed - rec.actions
    assert 0.02 < np.std(diff[:, :6]) < 0.04, "executed = label + noise"
    assert np.all(diff[:, [6, 13]] == 0), "gripper commands carry no noise at gripper_flip_prob=0"
    # Labels are a function of the state the noise produced: a clean run of the same seed takes other actions.
    clean = run_expert(env, 4)
    n = min(len(clean.actions), len(rec.actions))
    assert np.abs(clean.actions[20:n] - rec.actions[20:n]).max() > 0.01


def test_expert_recovers_a_dropped_cube(envs):
    env = envs("SingleArmGrasp")
    env.reset(5)
    expert = ScriptedExpert(env, SKILLS["SingleArmGrasp"](env.episode))
    dropped = False
    for _ in range(env.max_steps):
        _, info = env.step(expert.act())
        if info["subtask"] == "lift_cube" and not dropped and env.state.body_pos("cube")[2] > 0.05:
            # Knock the cube out of the gripper back onto the table, 5 cm away.
            pos = env.state.body_pos("cube")
            env.task.set_free_pose(env.state, "cube", (pos[0], pos[1] + 0.05, 0.02))
            dropped = True
        if info["terminated"]:
            break
    assert dropped
    assert info["success"], "the closed-loop expert should re-grasp and lift the cube"


def _phases(env, seed, noise):
    """run_expert with the expert's (subtask, phase) sequence recorded (consecutive repeats folded)."""
    from sim.experts import make_expert

    env.reset(seed)
    expert = make_expert(env)
    seen = []

    def on_step(t, obs, info):
        if not seen or seen[-1] != expert.phase_name:
            seen.append(expert.phase_name)

    return run_expert(env, seed, noise, expert=expert, on_step=on_step), seen


def test_grasp_fault_makes_the_expert_regrasp(envs):
    """A grasp fault sends the executed gripper sideways and closes it there: the episode records the expert
    noticing the off-centre close, reopening, re-approaching and grasping again, with its labels never shifted."""
    env = envs("SingleArmGrasp")
    clean, clean_phases = _phases(env, 6, NoiseConfig())
    rec, phases = _phases(env, 6, NoiseConfig(grasp_shift=0.045, grasp_shift_steps=30))
    assert clean.success and rec.success, rec.failure
    assert clean.grasp_faults == 0 and rec.grasp_faults == 30
    assert clean_phases.count("close") == 1 <= clean_phases.count("approach")
    first_close = phases.index("close")
    assert "approach" in phases[first_close:] and phases[first_close:].count("close") >= 2, phases
    assert rec.steps > clean.steps + 30, "the regrasp costs time"
    # During the fault the executed gripper is held open, then closed, whatever the label says; outside it the
    # executed actions are the labels (no joint noise here).
    diff = np.abs(rec.executed - rec.actions)
    faulted = np.flatnonzero(diff.max(axis=1) > 1e-9)
    assert len(faulted) == 30 and np.all(np.diff(faulted) == 1)
    assert diff[faulted][:, :6].max() + diff[faulted][:, 7:13].max() > 0.02, "the arm was sent elsewhere"
    arm = env.episode.params["arm"]
    g = GRIPPER_DIM[arm]
    assert np.all(rec.executed[faulted[:12], g] == 1.0) and np.all(rec.executed[faulted[12:], g] == 0.0)
    assert rec.actions[faulted[-1], g] == 1.0, "by the fault's end the expert's label reopens the gripper"


def test_a_hover_fault_in_a_pick_and_place_task_is_corrected_too(envs):
    """Experts that do not regrasp still re-centre before descending: SortCubes with the fault held for its steps
    still sorts both cubes (data generation gives these tasks hover faults for the goal localiser's windows)."""
    env = envs("SortCubes")
    clean, _ = _phases(env, 3, NoiseConfig())
    rec, _ = _phases(env, 3, NoiseConfig(hover_shift=0.04, hover_shift_steps=25))
    assert clean.success and rec.success, rec.failure
    assert rec.hover_faults == 25 and rec.steps > clean.steps


def test_hover_fault_makes_the_expert_steer_back_before_descending(envs):
    """A hover fault holds the executed gripper off centre as the expert starts its descent: for exactly its
    steps the executed arm differs from the labels, the fingers follow the labels, and the expert, which descends
    only once centred, goes back over the cube and still grasps it, later than without the fault."""
    env = envs("SingleArmGrasp")
    clean, _ = _phases(env, 6, NoiseConfig())
    rec, phases = _phases(env, 6, NoiseConfig(hover_shift=0.03, hover_shift_steps=25))
    assert clean.success and rec.success, rec.failure
    assert rec.hover_faults == 25 and rec.grasp_faults == 0 and rec.steps > clean.steps
    diff = np.abs(rec.executed - rec.actions)
    faulted = np.flatnonzero(diff.max(axis=1) > 1e-9)
    assert len(faulted) == 25 and np.all(np.diff(faulted) == 1)
    g = GRIPPER_DIM[env.episode.params["arm"]]
    assert np.all(diff[faulted, g] == 0.0), "the fingers stay the expert's"
    assert phases.index("descend") < phases.index("close")


def test_grasp_fault_validation():
    with pytest.raises(ValueError):
        NoiseConfig(grasp_shift=-0.01)
    with pytest.raises(ValueError):
        NoiseConfig(grasp_shift=0.02, grasp_shift_steps=0)


def test_stages_out_of_order_fail(envs):
    env = envs("SortCubes")
    env.reset(0)
    good = SKILLS["SortCubes"](env.episode)
    expert = ScriptedExpert(env, list(reversed(good)))  # places the second cube first
    for _ in range(env.max_steps):
        _, info = env.step(expert.act())
        if info["terminated"]:
            break
    assert not info["success"]
    assert info["failure"] and "completed before" in info["failure"]


def test_skipped_stage_fails(envs):
    env = envs("DualArmLift")
    env.reset(0)
    good = SKILLS["DualArmLift"](env.episode)

    def left_only_up(s):
        p = s.gripper_pos("left")
        return {"left": ArmGoal(np.array([p[0], p[1], 0.16]), 0.0, 0.0, tol=0.01)}

    # The right-end grasp is skipped: the left arm lifts alone.
    broken = [good[0], Skill([Phase("lift_alone", left_only_up)]), good[2]]
    expert = ScriptedExpert(env, broken)
    for _ in range(env.max_steps):
        _, info = env.step(expert.act())
        if info["terminated"]:
            break
    assert not info["success"]
    assert env.progress.index == 1, "stuck at the skipped stage"


def test_experts_on_one_env_share_its_ik_and_stay_deterministic(envs):
    """The IK is built once per model and settings (``sim.ik.shared_ik``); an episode recorded after others on the
    same env commands exactly what it commands with an IK built afresh."""
    import sim.ik
    from sim.env import NEUTRAL_ARM
    from sim.ik import IKConfig, shared_ik

    env = envs("SingleArmGrasp")
    noise = NoiseConfig(joint_std=0.02)
    sim.ik._SHARED.pop(env.model, None)  # the next expert builds its IK afresh
    first = np.asarray(run_expert(env, 5, noise).actions)
    a, b = ScriptedExpert(env, []), ScriptedExpert(env, [])
    assert a.ik is b.ik is shared_ik(env.model, IKConfig(), neutral=NEUTRAL_ARM)
    assert shared_ik(env.model, IKConfig(iterations=5), neutral=NEUTRAL_ARM) is not a.ik
    run_expert(env, 4, noise)  # the shared IK solves a whole other episode
    np.testing.assert_array_equal(np.asarray(run_expert(env, 5, noise).actions), first)

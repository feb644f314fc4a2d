"""The gripper ("ee") action frame: a recorded chunk survives joint → gripper pose → IK → joint, a written
displacement moves the gripper by that much, the expert's own chunks still solve the task when executed through it,
and a policy in that frame hands out joint targets."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from models.normalization import NormStats
from models.policy.action_frame import fit_frame_stats, to_model, to_robot
from models.policy.configuration_policy import PolicyConfig
from models.policy.policy import TextActionPolicy
from sim.constants import ARM_OFFSET, GRIPPER_DIMS
from sim.env import NEUTRAL_ARM, AlohaEnv, EnvConfig
from sim.experts.runner import run_expert
from sim.kinematics import GripperKinematics
from sim.tasks import make_task

RIGHT = ARM_OFFSET["right"]


@pytest.fixture(scope="module")
def kin():
    return GripperKinematics()


@pytest.fixture(scope="module")
def episode():
    env = AlohaEnv(make_task("SingleArmGrasp"), EnvConfig(render=False))
    return env, run_expert(env, 0)


def _chunks(rec, every=40):
    """(origin proprio, 8 labels 5 steps apart) at every ``every``-th control step: the policy's windows."""
    for s in range(0, len(rec.actions) - 40, every):
        yield rec.proprio[s].astype(np.float64), rec.actions[s:s + 40:5].astype(np.float64)


def _neutral():
    return np.concatenate([NEUTRAL_ARM, [1.0], NEUTRAL_ARM, [1.0]])


def test_recorded_chunks_survive_the_round_trip_as_gripper_poses(kin, episode):
    _, rec = episode
    worst_pos, worst_rot = 0.0, 0.0
    for origin, chunk in _chunks(rec):
        model = to_model(chunk, origin, "ee")
        assert model.shape == chunk.shape
        np.testing.assert_array_equal(model[:, list(GRIPPER_DIMS)], chunk[:, list(GRIPPER_DIMS)])  # grippers as is
        back = to_robot(model, origin, "ee")
        p_back, r_back = kin.batch_poses(back)
        p_rec, r_rec = kin.batch_poses(chunk)
        worst_pos = max(worst_pos, float(np.linalg.norm(p_back - p_rec, axis=-1).max()))
        cos = (np.trace(np.swapaxes(r_back, -1, -2) @ r_rec, axis1=-2, axis2=-1) - 1) / 2
        worst_rot = max(worst_rot, float(np.arccos(np.clip(cos, -1, 1)).max()))
    assert worst_pos < 0.004 and worst_rot < 0.03, (worst_pos, worst_rot)


def test_a_written_displacement_moves_the_gripper_by_that_much(kin):
    q = _neutral()
    p0, _ = kin.poses(q)
    model = np.zeros((8, 14))
    model[:, list(GRIPPER_DIMS)] = 1.0
    model[:, RIGHT] = np.linspace(0.01, 0.08, 8)  # right gripper 1..8 cm along world x
    model[:, RIGHT + 2] = -0.03  # and 3 cm down
    joints = to_robot(model, q, "ee")
    p, _ = kin.batch_poses(joints)
    want = p0[1] + np.stack([np.linspace(0.01, 0.08, 8), np.zeros(8), np.full(8, -0.03)], axis=1)
    assert np.linalg.norm(p[:, 1] - want, axis=-1).max() < 0.003
    assert np.linalg.norm(p[:, 0] - p0[0], axis=-1).max() < 1e-3  # the left arm, told to hold, holds
    assert np.abs(joints[:, RIGHT:RIGHT + 6] - q[RIGHT:RIGHT + 6]).max() > 0.05  # the joints did move
    # and writing those joint targets in the frame gives the displacement back
    np.testing.assert_allclose(to_model(joints, q, "ee")[:, RIGHT:RIGHT + 3], model[:, RIGHT:RIGHT + 3], atol=3e-3)


def test_the_experts_chunks_executed_through_the_frame_still_grasp(episode):
    env, rec = episode
    env.reset(0)
    ok = False
    for s in range(0, len(rec.actions), 40):
        origin = env.state.proprio().astype(np.float64)
        idx = np.minimum(s + 5 * np.arange(8), len(rec.actions) - 1)
        for a in to_robot(to_model(rec.actions[idx], origin, "ee"), origin, "ee"):
            for _ in range(5):
                _, info = env.step(a)
                ok = ok or info["success"]
                if ok or info["terminated"] or info["truncated"]:
                    break
            if ok or info["terminated"] or info["truncated"]:
                break
        if ok or info["terminated"] or info["truncated"]:
            break
    assert ok


def test_fitted_bins_span_the_gripper_motions(episode):
    _, rec = episode
    origins, chunks = map(np.stack, zip(*_chunks(rec, every=10)))
    stats = NormStats.fit([rec.actions], [rec.proprio])
    fitted = fit_frame_stats(stats, chunks, origins, "ee")
    np.testing.assert_array_equal(fitted.action.low[list(GRIPPER_DIMS)], stats.action.low[list(GRIPPER_DIMS)])
    model = to_model(chunks, origins, "ee").reshape(-1, 14)
    assert np.all(model >= fitted.action.low - 1e-9) and np.all(model <= fitted.action.high + 1e-9)
    width = (fitted.action.high - fitted.action.low)[RIGHT:RIGHT + 3]
    assert np.all(width < 0.5) and np.all(width > 0.01)  # metres of chunk motion, not the joint range
    assert fitted.meta["action_frame"] == "ee"


def test_a_policy_in_the_gripper_frame_hands_out_joint_targets(episode):
    env, rec = episode
    cfg = replace(PolicyConfig.baby(), action_frame="ee")
    origins, chunks = map(np.stack, zip(*_chunks(rec, every=10)))
    stats = fit_frame_stats(NormStats.fit([rec.actions], [rec.proprio]), chunks, origins, "ee")
    pol = TextActionPolicy.create(cfg, stats, ["pick up the red cube", "grasp the red cube"])
    rng = np.random.default_rng(0)
    imgs = {c: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for c, (w, h) in cfg.image_sizes.items()}
    out = pol.infer({"images": imgs, "proprio": origins[0], "instruction": "pick up the red cube",
                     "subtask_instruction": "grasp the red cube"})
    k = cfg.text.chunk_len
    assert out["action_frame"] == "ee" and out["actions"].shape == (k, 14)
    # whatever an untrained model writes, the answer is reachable joint targets near the arm, not gripper offsets
    assert np.all(np.isfinite(out["actions"]))
    lo, hi = env.model.actuator_ctrlrange[RIGHT:RIGHT + 6].T
    arm = out["actions"][:, RIGHT:RIGHT + 6]
    assert np.all(arm >= lo - 1e-3) and np.all(arm <= hi + 1e-3)  # inside the joints' ranges
    assert np.abs(arm - origins[0][RIGHT:RIGHT + 6]).max() < np.pi  # no flipped-wrist branch
    written = pol.codec.decode_actions(out["text"]).actions  # what the model wrote: gripper offsets
    np.testing.assert_allclose(out["actions"], to_robot(written, origins[0], "ee"), atol=1e-6)
    assert not np.allclose(out["actions"][:, :6], written[:, :6], atol=1e-3)


def test_goal_tokens_in_the_gripper_frame_are_the_offset_from_where_each_gripper_is(episode):
    """goal_frame="gripper": the 6 goal numbers are each gripper's subtask-end position minus its position now
    (forward kinematics of the window's proprio), and decoding them adds that position back."""
    from models.policy.action_frame import gripper_positions
    from models.policy.policy import fit_goal_bounds
    from models.policy.prompt import Window

    _, rec = episode
    cfg = replace(PolicyConfig.baby(), action_frame="ee", goal_tokens=True, goal_frame="gripper")
    origins, chunks = map(np.stack, zip(*_chunks(rec, every=10)))
    goals = np.repeat(rec.gripper_pos[-1][None].astype(np.float64), len(origins), 0)  # (N, 2, 3) base frame
    here = gripper_positions(origins)
    np.testing.assert_allclose(here[0], rec.gripper_pos[0], atol=1e-4)  # FK = the episode's own gripper positions
    stats = fit_goal_bounds(fit_frame_stats(NormStats.fit([rec.actions], [rec.proprio]), chunks, origins, "ee"),
                            goals, proprio=origins)
    lo, hi = (np.asarray(stats.meta["goal_bounds"][b]) for b in ("low", "high"))
    assert np.all(lo <= (goals - here).min((0, 1))) and np.all(hi >= (goals - here).max((0, 1)))
    pol = TextActionPolicy.create(cfg, stats, ["pick up the red cube", "grasp the red cube"])
    rng = np.random.default_rng(0)
    imgs = {c: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for c, (w, h) in cfg.image_sizes.items()}
    i = len(origins) // 2
    w = Window("grasp the red cube", origins[i], imgs, chunks[i], goal=goals[i])
    p = pol.builder.build("pick up the red cube", w, [], with_target=True)
    levels = pol.vocab.levels(p.ids[p.target_start:p.target_start + 6])
    bins = cfg.text.bins
    want = np.rint((goals[i] - here[i] - lo) / (hi - lo) * (bins - 1)).ravel()
    np.testing.assert_array_equal(levels, want)
    back = pol.builder.goal_from_levels(levels, origins[i])
    assert np.abs(back - goals[i]).max() <= (hi - lo).max() / (bins - 1)  # within one level
    with pytest.raises(ValueError, match="goal_frame"):
        replace(cfg, goal_frame="sideways")


def test_diagnose_goal_check_forces_the_true_goal_and_reports_both_steerings(pytestconfig, tmp_path_factory):
    """A goal-token policy handed a goal writes exactly that goal and a chunk after it; the diagnostics' goal
    section compares generated and forced steering, over all sampled windows and the episode-start ones."""
    from library_fixtures import cache_dir
    from models.policy.diagnostics import goal_check
    from models.policy.policy import fit_goal_bounds
    from policy_fixtures import window_caches

    cfg = replace(PolicyConfig.baby(), action_frame="ee", goal_tokens=True, goal_frame="gripper")
    (val, _), stats = window_caches(cache_dir(pytestconfig, tmp_path_factory), cfg)
    k = cfg.text.chunk_len
    stats = fit_frame_stats(stats, np.asarray(val.actions[:, :k]), np.asarray(val.proprio), "ee")
    stats = fit_goal_bounds(stats, np.asarray(val.goal), proprio=np.asarray(val.proprio))
    pol = TextActionPolicy.create(cfg, stats, val.instructions())
    w = val.window(0)
    obs = {"images": w.images, "proprio": w.proprio, "instruction": val.global_instruction[0],
           "subtask_instruction": w.subtask_instruction}
    out = pol.infer(obs, [], goal=w.goal)
    np.testing.assert_array_equal(out["goal"], w.goal)
    assert out["actions"].shape == (k, 14) and len(out["text"].split()) == k * 14  # the chunk only, after the goal
    gen = pol.infer(obs, [])
    assert gen["goal"].shape == (2, 3) and len(gen["text"].split()) == k * 14
    idx = np.arange(len(val))
    rep = goal_check(pol, val, idx)
    assert rep["all"]["n"] == len(val) and rep["start"]["n"] >= 1  # the episode's first window is a start
    for name in ("steering_generated", "steering_forced_goal"):
        assert set(rep["all"][name]) >= {"x", "y", "z", "n"}
    assert rep["all"]["goal_error_cm_median"] > 0
    assert "per_task" not in rep  # one task: the overall figures say it all
    val.text["task"] = [t if i % 2 else "OtherTask" for i, t in enumerate(val.task)]  # a two-task set
    per = goal_check(pol, val, idx)["per_task"]
    assert sorted(per) == sorted({"OtherTask", val.task[1]}) and sum(p["n"] for p in per.values()) == len(val)
    assert all(p["goal_error_cm_median"] > 0 and len(p["chunk_end_error_cm"]) == 3 for p in per.values())
    plain = TextActionPolicy.create(replace(cfg, goal_tokens=False), stats, val.instructions())
    assert goal_check(plain, val, idx) == {}
    with pytest.raises(ValueError, match="no goal tokens"):
        plain.infer(obs, [], goal=w.goal)

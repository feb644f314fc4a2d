"""Goal-warped replay: a demo's chunk warped to its own goal is the demo's chunk; warped to a goal elsewhere it
ends there; a library pool's windows get their subtask-end positions; a goal-token policy's goal estimate is the
goal its full decode writes; nn-replay with frame "goal" hands out the warped chunk."""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from models.normalization import NormStats
from models.policy.action_frame import fit_frame_stats, gripper_positions
from models.policy.goal_warp import warp_chunk, window_goals
from sim.constants import ARM_OFFSET, GRIPPER_DIMS
from sim.env import AlohaEnv, EnvConfig
from sim.experts.runner import run_expert
from sim.tasks import make_task


@pytest.fixture(scope="module")
def rec():
    env = AlohaEnv(make_task("SingleArmGrasp"), EnvConfig(render=False))
    return run_expert(env, 0)


def _arm(rec) -> int:
    moved = np.linalg.norm(rec.gripper_pos[-1] - rec.gripper_pos[0], axis=-1)  # (2,) the arm that did the task
    return int(np.argmax(moved))


def test_a_chunk_warped_to_its_own_goal_is_the_chunk(rec):
    s = 20
    chunk = rec.actions[s:s + 40:5].astype(np.float64)
    goal = rec.gripper_pos[60].astype(np.float64)
    out = warp_chunk(chunk, rec.proprio[s], goal, rec.proprio[s], goal)
    np.testing.assert_allclose(gripper_positions(out), gripper_positions(chunk), atol=0.004)
    np.testing.assert_array_equal(out[:, list(GRIPPER_DIMS)], chunk[:, list(GRIPPER_DIMS)])


def test_a_chunk_that_reaches_its_goal_reaches_a_moved_goal_and_starts_as_the_demo(rec):
    a = _arm(rec)
    s, e = 0, 35  # a chunk of the reach: the goal is where it ends
    chunk = rec.actions[s:s + 40:5].astype(np.float64)
    demo_goal = gripper_positions(chunk[-1])
    shift = np.zeros((2, 3))
    shift[a] = [0.03, -0.02, 0.0]
    out = warp_chunk(chunk, rec.proprio[s], demo_goal, rec.proprio[s], demo_goal + shift)
    p_out, p_demo = gripper_positions(out), gripper_positions(chunk)
    np.testing.assert_allclose(p_out[-1, a], demo_goal[a] + shift[a], atol=0.005)  # ends at the query's goal
    moved = np.linalg.norm(p_demo[:, a] - p_demo[0, a], axis=-1) / np.linalg.norm(demo_goal[a] - p_demo[0, a])
    early = np.argmax(moved > 0)  # the first target that has moved: shifted by about its share of the way
    assert np.linalg.norm(p_out[early, a] - p_demo[early, a]) < np.linalg.norm(shift[a]) * (moved[early] + 0.2)
    np.testing.assert_allclose(p_out[:, 1 - a], p_demo[:, 1 - a], atol=0.004)  # the idle arm is untouched
    far = warp_chunk(chunk, rec.proprio[s], demo_goal, rec.proprio[s], demo_goal + 10 * shift, max_shift=0.05)
    assert np.linalg.norm(gripper_positions(far)[-1, a] - demo_goal[a]) == pytest.approx(0.05, abs=0.006)


def test_an_arm_whose_correction_is_under_min_shift_is_replayed_as_recorded(rec):
    """min_shift: a 1 cm correction of the moving arm is below a 2 cm dead band, so that arm's joint targets are the
    recorded ones exactly (no IK round trip); a 3 cm one is above it and is warped as without the band."""
    a = _arm(rec)
    s = 0
    chunk = rec.actions[s:s + 40:5].astype(np.float64)
    demo_goal = gripper_positions(chunk[-1])
    off = ARM_OFFSET["left" if a == 0 else "right"]
    for size, warped in ((0.01, False), (0.03, True)):
        shift = np.zeros((2, 3))
        shift[a] = [size, 0.0, 0.0]
        out = warp_chunk(chunk, rec.proprio[s], demo_goal, rec.proprio[s], demo_goal + shift, min_shift=0.02)
        plain = warp_chunk(chunk, rec.proprio[s], demo_goal, rec.proprio[s], demo_goal + shift)
        if warped:  # the moving arm as without the band (the idle one, with no correction, is under it either way)
            np.testing.assert_allclose(out[:, off:off + 7], plain[:, off:off + 7])
        else:
            np.testing.assert_allclose(out[:, off:off + 7], chunk[:, off:off + 7], atol=1e-6)  # float32 out
            assert np.abs(plain[:, off:off + 6] - chunk[:, off:off + 6]).max() > 1e-3  # the band is what kept it


def test_a_two_handed_hold_is_replayed_as_recorded_unless_told_to_warp(rec):
    s = 0
    chunk = rec.actions[s:s + 40:5].astype(np.float64)
    chunk[:, list(GRIPPER_DIMS)] = 0.0  # both grippers commanded closed: both hands hold something
    demo_goal = gripper_positions(chunk[-1])
    goal = demo_goal + [[0.03, 0.0, 0.0], [0.0, 0.03, 0.0]]
    np.testing.assert_array_equal(warp_chunk(chunk, rec.proprio[s], demo_goal, rec.proprio[s], goal), chunk)
    warped = warp_chunk(chunk, rec.proprio[s], demo_goal, rec.proprio[s], goal, two_handed="warp")
    assert np.abs(gripper_positions(warped)[-1] - gripper_positions(chunk)[-1]).max() > 0.02
    with pytest.raises(ValueError, match="two_handed"):
        warp_chunk(chunk, rec.proprio[s], demo_goal, rec.proprio[s], goal, two_handed="sometimes")


def test_window_goals_are_the_subtask_end_positions_of_a_library_pool(rec):
    """Windows of two subtasks of one episode (and one of another): the first subtask's goal is where the next
    subtask's first window starts; the last subtask's is where its last window's chunk ends."""
    starts = [0, 10, 20, 30, 40, 50]
    sub = np.array([0, 0, 0, 1, 1, 0])
    pool = SimpleNamespace(
        goal=None, episode_id=["e1"] * 5 + ["e2"], subtask_index=sub,
        phase=np.array([0.0, 0.4, 0.8, 0.1, 0.6, 0.0], np.float32),
        proprio=rec.proprio[starts].astype(np.float32),
        actions=np.stack([rec.actions[s:s + 40:5] for s in starts]).astype(np.float32))
    g = window_goals(pool)
    here = gripper_positions(pool.proprio.astype(np.float64))
    ends = gripper_positions(pool.actions[:, -1].astype(np.float64))
    for i in range(3):
        np.testing.assert_allclose(g[i], here[3], atol=1e-6)  # e1 subtask 0 → e1 subtask 1's first window
    for i in (3, 4):
        np.testing.assert_allclose(g[i], ends[4], atol=1e-6)  # e1's last subtask → its last window's chunk end
    np.testing.assert_allclose(g[5], ends[5], atol=1e-6)
    with_goal = SimpleNamespace(**vars(pool) | {"goal": np.zeros((6, 2, 3))})
    np.testing.assert_array_equal(window_goals(with_goal), 0.0)


def test_goal_estimate_is_the_goal_a_full_decode_writes(rec):
    from models.policy.configuration_policy import PolicyConfig
    from models.policy.policy import TextActionPolicy, fit_goal_bounds

    cfg = replace(PolicyConfig.baby(), action_frame="ee", goal_tokens=True, goal_frame="gripper")
    starts = range(0, len(rec.actions) - 40, 10)
    origins = rec.proprio[list(starts)].astype(np.float64)
    chunks = np.stack([rec.actions[s:s + 40:5] for s in starts]).astype(np.float64)
    goals = np.repeat(rec.gripper_pos[-1][None].astype(np.float64), len(origins), 0)
    stats = fit_goal_bounds(fit_frame_stats(NormStats.fit([rec.actions], [rec.proprio]), chunks, origins, "ee"),
                            goals, proprio=origins)
    pol = TextActionPolicy.create(cfg, stats, ["pick up the red cube", "grasp the red cube"], seed=3)
    rng = np.random.default_rng(0)
    for i in (0, len(origins) // 2):
        imgs = {c: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for c, (w, h) in cfg.image_sizes.items()}
        obs = {"images": imgs, "proprio": origins[i], "instruction": "pick up the red cube",
               "subtask_instruction": "grasp the red cube"}
        np.testing.assert_array_equal(pol.estimate_goal(obs), pol.infer(obs)["goal"])
    plain = TextActionPolicy.create(PolicyConfig.baby(), NormStats.fit([rec.actions], [rec.proprio]), ["a"])
    with pytest.raises(ValueError, match="no goal tokens"):
        plain.estimate_goal(obs)


def test_nn_replay_in_the_goal_frame_replays_the_warped_neighbour(rec):
    from models.policy.nn_replay import NNReplayConfig, NNReplayPolicy
    from models.policy.observation_distance import ObservationDistanceConfig

    sizes = {"overhead": (8, 6)}
    starts = [0, 40, 80]
    rng = np.random.default_rng(1)
    n = len(starts)
    pool = SimpleNamespace(
        goal=None, episode_id=["e1"] * n, subtask_index=np.zeros(n, np.int32), phase=np.linspace(0, 1, n),
        proprio=rec.proprio[starts].astype(np.float32),
        actions=np.stack([rec.actions[s:s + 40:5] for s in starts]).astype(np.float32),
        images={"overhead": rng.integers(0, 256, (n, 6, 8, 3), dtype=np.uint8)},
        task=["SingleArmGrasp"] * n, global_instruction=["pick it"] * n, subtask_instruction=["reach"] * n,
        demo_id=[f"d{i}" for i in range(n)])
    stats = NormStats.fit([rec.actions], [rec.proprio])
    cfg = NNReplayConfig(distance=ObservationDistanceConfig(cameras=("overhead",), image_sizes=sizes), frame="goal")
    with pytest.raises(ValueError, match="goal estimator"):
        NNReplayPolicy(pool, stats, cfg)
    target = gripper_positions(pool.actions[1, -1].astype(np.float64)) + [[0.0, 0.0, 0.0], [0.02, 0.01, 0.0]]
    policy = NNReplayPolicy(pool, stats, cfg, goal_estimator=lambda obs: target)
    obs = {"images": {"overhead": pool.images["overhead"][1]}, "proprio": pool.proprio[1],
           "instruction": "pick it", "subtask_instruction": "reach"}
    out = policy.infer(obs)
    assert out["demo_id"] == "d1"
    want = warp_chunk(pool.actions[1], pool.proprio[1], window_goals(pool)[1], pool.proprio[1], target)
    np.testing.assert_allclose(out["actions"], want, atol=1e-5)
    np.testing.assert_array_equal(out["goal"], target)
    with pytest.raises(ValueError, match="frame"):
        NNReplayConfig(frame="sideways")


def test_eval_spec_checks_the_distance_weights_and_the_goal_frames_estimator():
    from backend.runtime.rollout.evaluate import EvalSpec

    spec = EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, distance={"w_wrist": 4})
    d = spec.distance_config()
    assert (d.w_overhead, d.w_wrist, d.w_proprio) == (1.0, 4.0, 1.0)
    with pytest.raises(ValueError, match="unknown weights"):
        EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, distance={"w_sideways": 1})
    with pytest.raises(ValueError, match=">= 0"):
        EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, distance={"w_wrist": -1})
    with pytest.raises(ValueError, match="or --checkpoint"):
        EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, replay_frame="goal")
    spec = EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, replay_frame="goal", checkpoint="ck")
    assert str(spec.checkpoint_dir) == "ck"
    assert EvalSpec(variant="nn-replay", tasks=["SingleArmGrasp"], episodes=1, checkpoint="ck").checkpoint_dir is None


def test_shared_subtasks_draw_an_instruction_from_every_task_that_recorded_it():
    from models.policy.instruction_match import InstructionIndex

    tasks = ["Grasp", "Grasp", "Grasp", "High", "High", "Other"]
    glob = ["pick up the red cube"] * 3 + ["lift the red cube high"] * 2 + ["sort the cubes"]
    subs = ["reach red", "reach red", "lift red", "reach red", "lift red high", "reach red"]
    own = InstructionIndex(tasks, glob, subs)
    shared = InstructionIndex(tasks, glob, subs, share_subtasks=True)
    # the variant's own task only, by default; with sharing every task's windows of that exact instruction, its own first
    assert own.candidates("lift the red cube high", "reach red").tolist() == [3]
    assert shared.candidates("lift the red cube high", "reach red").tolist() == [3, 0, 1, 5]
    # a subtask only the variant recorded comes from it alone either way
    assert shared.candidates("lift the red cube high", "lift red high").tolist() == [4]
    # an instruction recorded nowhere falls back to the most similar one within the task, as before
    assert shared.candidates("lift the red cube high", "lift red very high").tolist() == [4]
    assert own.candidates("pick up the red cube", "lift red").tolist() == [2]


def test_in_hand_replays_an_open_arm_as_recorded_and_a_closed_one_as_gripper_motion(rec):
    from models.policy.action_frame import to_model, to_robot
    from models.policy.nn_replay import closed_arms, in_hand
    from sim.constants import ARM_OFFSET as OFF

    a = _arm(rec)
    arm, other = ("left", "right") if a == 0 else ("right", "left")
    s = 20
    chunk = rec.actions[s:s + 40:5].astype(np.float64)
    q = rec.proprio[s].astype(np.float64).copy()
    q[OFF[arm]:OFF[arm] + 6] += 0.05  # the query's arm is elsewhere
    last = np.ones(14)
    obs = {"proprio": q, "last_action": last}
    assert closed_arms(obs) == []
    np.testing.assert_array_equal(in_hand(chunk, rec.proprio[s], obs), chunk)  # both open: as recorded
    last[OFF[arm] + 6] = 0.0  # the acting arm was told to close
    assert closed_arms(obs) == [arm]
    out = in_hand(chunk, rec.proprio[s], obs)
    moved = to_robot(to_model(chunk, rec.proprio[s], "ee"), q, "ee")
    np.testing.assert_allclose(out[:, OFF[arm]:OFF[arm] + 7], moved[:, OFF[arm]:OFF[arm] + 7])
    np.testing.assert_array_equal(out[:, OFF[other]:OFF[other] + 7], chunk[:, OFF[other]:OFF[other] + 7])
    assert closed_arms({"proprio": np.zeros(14)}) == ["left", "right"]  # no last action: the measured grippers


def test_the_adaptation_spec_hands_its_retrieval_options_to_each_cell():
    from backend.runtime.rollout.adapt import AdaptSpec

    spec = AdaptSpec(variants=["LiftCubeHigh"], policy_variant="nn-replay", replay_frame="in-hand",
                     share_subtasks=False)
    cell = spec.eval_spec("LiftCubeHigh")
    assert not cell.share_subtasks and cell.replay_frame == "in-hand" and cell.tasks == ["LiftCubeHigh"]
    assert AdaptSpec(variants=["LiftCubeHigh"]).eval_spec("LiftCubeHigh").share_subtasks  # the default


def test_bad_replay_options_on_the_command_line_are_clear_errors(tmp_path, capsys):
    from app.cli import main

    base = ["policy", "eval", "--variant", "nn-replay", "--task", "SingleArmGrasp", "--episodes", "1",
            "--data-dir", str(tmp_path), "--out", str(tmp_path / "out.json")]
    for extra, said in [(["--distance", "w_wrist=x"], "--distance: w_wrist='x' is not a number"),
                        (["--distance", "w_sideways=1"], "unknown weights ['w_sideways']"),
                        (["--gate", "fall_back"], "--gate: 'fall_back' is not KEY=VALUE"),
                        (["--replay-frame", "goal"], "or --checkpoint"),
                        (["--goal-localizer", str(tmp_path)], "with --replay-frame goal"),
                        (["--replay-frame", "goal", "--goal-localizer", str(tmp_path / "none")], "--goal-localizer: "),
                        (["--replay-neighbours", "0"], "replay_neighbours must be >= 1")]:
        assert main(base + extra) == 2
        assert said in capsys.readouterr().err
    assert not (tmp_path / "out.json").exists()

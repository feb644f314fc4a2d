"""Teleop: the IK controller reaches reachable targets, clamps unreachable ones without exploding, and the session
records a demonstration, proposes subtask spans and saves it with its micro-demos to the library."""

from __future__ import annotations

import numpy as np
import pytest

from sim import EnvConfig, make_env  # first: sets MUJOCO_GL before mink imports mujoco
from sim.constants import ARMS
from sim.ik import top_down_rotation
from sim.teleop import TeleopConfig, TeleopController, step_towards

import mink  # noqa: E402  (after sim)

TASK = "SingleArmGrasp"


@pytest.fixture(scope="module")
def env():
    e = make_env(TASK, EnvConfig(render=False))
    yield e
    e.close()


@pytest.fixture
def ctl(env):
    env.reset(seed=0)
    c = TeleopController(env.model)
    c.reset(env.state)
    return c


def run(env, ctl, ticks: int) -> np.ndarray:
    for _ in range(ticks):
        action = ctl.step(env.state)
        assert np.all(np.isfinite(action))
        env.step(action)
    return action


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(mink.SO3.from_matrix(a).inverse().multiply(mink.SO3.from_matrix(b)).log()))


def test_reachable_target_is_reached_within_a_few_mm(env, ctl):
    goal = env.state.gripper_pos("left") + np.array([0.06, 0.05, -0.12])
    ctl.set_target("left", goal, yaw=0.3)
    right_start = env.state.gripper_pos("right")
    run(env, ctl, 75)  # 1.5 s; the reference moves at 0.4 m/s
    assert np.linalg.norm(env.state.gripper_pos("left") - goal) < 0.004
    assert rotation_angle(env.state.gripper_mat("left"), top_down_rotation(0.3)) < 0.05
    assert not ctl.status["left"].clamped and ctl.status["left"].distance < 0.002
    assert np.linalg.norm(env.state.gripper_pos("right") - right_start) < 0.004  # the other arm holds its pose


def test_reference_steps_are_bounded(env, ctl):
    start = env.state.gripper_pos("left")
    ctl.set_target("left", start + np.array([0.0, 0.3, 0.0]))
    run(env, ctl, 5)
    moved = np.linalg.norm(env.state.gripper_pos("left") - start)
    assert moved < 5 * TeleopConfig().max_speed / 50 + 0.002  # no jump towards a far target


def test_unreachable_target_clamps_within_limits_and_stays_usable(env, ctl):
    start = env.state.gripper_pos("left")
    far = start + np.array([0.0, 2.0, 0.0])  # 2 m in front of the robot
    ctl.set_target("left", far)
    action = run(env, ctl, 100)
    st = ctl.status["left"]
    assert st.clamped and not st.ik_failed
    assert st.distance > 1.0
    lo, hi = env.model.jnt_range[:, 0], env.model.jnt_range[:, 1]
    for arm, sl in zip(ARMS, (slice(0, 6), slice(7, 13))):
        ids = [env.model.joint(f"{arm}/{j}").id for j in ("waist", "shoulder", "elbow", "forearm_roll",
                                                          "wrist_angle", "wrist_rotate")]
        assert np.all(action[sl] >= lo[ids] - 1e-6) and np.all(action[sl] <= hi[ids] + 1e-6)
    assert np.all(np.isfinite(env.data.qpos)) and not env.diverged
    reached = env.state.gripper_pos("left")
    assert reached[1] > start[1] + 0.15  # it went as far as it could towards the target
    # Back to a reachable target: the clamp releases and the arm gets there.
    goal = start + np.array([0.0, 0.08, -0.08])
    ctl.set_target("left", goal)
    run(env, ctl, 100)
    assert not ctl.status["left"].clamped
    assert np.linalg.norm(env.state.gripper_pos("left") - goal) < 0.005


def test_ik_failure_holds_the_last_good_solution(env, ctl, monkeypatch):
    ctl.set_target("left", env.state.gripper_pos("left") + np.array([0.02, 0.0, 0.0]))
    good = run(env, ctl, 3)

    def broken(*_, **__):
        raise mink.NoSolutionFound("daqp")

    monkeypatch.setattr(ctl.ik, "solve", broken)
    held = ctl.step(env.state)
    np.testing.assert_array_equal(held, good)
    assert ctl.status["left"].ik_failed and ctl.status["left"].clamped
    monkeypatch.undo()
    run(env, ctl, 3)
    assert not ctl.status["left"].ik_failed


@pytest.mark.parametrize("pos, kw, match", [
    ([np.nan, 0.0, 0.2], {}, "finite"),
    ([0.0, 0.2], {}, "3 finite"),
    ([0.0, 0.0, 0.2], {"rot": -np.eye(3)}, "reflection"),
    ([0.0, 0.0, 0.2], {"rot": np.zeros((3, 3))}, "degenerate"),
    ([0.0, 0.0, 0.2], {"rot": np.eye(3), "yaw": 0.0}, "not both"),
])
def test_bad_targets_are_rejected(ctl, pos, kw, match):
    with pytest.raises(ValueError, match=match):
        ctl.set_target("left", pos, **kw)


def test_bad_arm_and_gripper_inputs(ctl):
    with pytest.raises(ValueError, match="unknown arm"):
        ctl.set_target("middle", [0, 0, 0.2])
    with pytest.raises(ValueError, match="finite"):
        ctl.set_gripper("left", float("nan"))
    ctl.set_gripper("right", 7.0)
    assert ctl.grip["right"] == 1.0


def test_step_towards_caps_translation_and_rotation():
    p, r = step_towards(np.zeros(3), np.eye(3), np.array([1.0, 0.0, 0.0]), top_down_rotation(0.0), 0.01, 0.05)
    assert np.isclose(np.linalg.norm(p), 0.01)
    assert np.isclose(rotation_angle(np.eye(3), r), 0.05)


# --- the session --------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def library_dir(tmp_path_factory):
    """A data dir whose library can cut micro-demos (fitted statistics written as the server expects)."""
    from backend.library import NORM_STATS_FILE, WORKSPACE_FILE
    from models.normalization import NormStats, WorkspaceBounds

    d = tmp_path_factory.mktemp("data")
    root = d / "library"
    root.mkdir(parents=True)
    rng = np.random.default_rng(0)
    NormStats.fit([rng.uniform(-2.5, 2.5, (50, 14))], [rng.uniform(-2.5, 2.5, (50, 14))]).save(root / NORM_STATS_FILE)
    WorkspaceBounds(np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 0.6])).save(root / WORKSPACE_FILE)
    return d


@pytest.fixture(scope="module")
def session(library_dir):
    from backend.runtime import TeleopSession

    small = {"overhead": (64, 48), "wrist_left": (48, 36), "wrist_right": (48, 36)}
    s = TeleopSession(EnvConfig(camera_sizes=small), speed=None, recordings_dir=library_dir / "recordings",
                      data_dir=library_dir, max_frames=400).start()
    s.engage(TASK, seed=1).result(timeout=120)
    yield s
    s.stop()


def wait_frames(session, n: int, timeout: float = 60.0) -> None:
    import time

    deadline = time.monotonic() + timeout
    while session.snapshot().frames < n:
        assert time.monotonic() < deadline, f"only {session.snapshot().frames} frames recorded"
        time.sleep(0.01)


def test_session_records_segments_and_saves_to_the_library(session, library_dir):
    from backend.library import Library, LibraryConfig
    from backend.runtime import TeleopError

    before = session.refresh_library_count().result(timeout=60)[0]
    session.start_recording().result(timeout=30)
    snap = session.snapshot()
    assert snap.recording and snap.arms["right"].grip == 1.0
    goal = snap.arms["right"].gripper_pos + np.array([0.0, 0.05, -0.1])
    session.set_target("right", goal)
    wait_frames(session, 40)
    session.set_gripper("right", 0.0)
    wait_frames(session, 70)
    session.set_gripper("right", 1.0)
    wait_frames(session, 90)
    spans = session.stop_recording().result(timeout=30)
    snap = session.snapshot()
    assert not snap.recording and snap.pending and snap.frames >= 90
    assert spans[0].start == 0 and spans[-1].end == snap.frames
    assert all(a.end == b.start for a, b in zip(spans, spans[1:]))
    assert np.linalg.norm(snap.arms["right"].gripper_pos - goal) < 0.01  # the arm followed the target
    assert list((library_dir / "recordings").glob("*_teleop_*.rrd"))
    with pytest.raises(TeleopError, match="save or discard"):
        session.start_recording().result(timeout=30)

    labels = [f"teleop label {i}" for i in range(len(spans))]
    result = session.save(labels).result(timeout=120)
    assert result.n_demos > 0 and result.library_demos == before + result.n_demos
    snap = session.snapshot()
    assert snap.library_demos == before + result.n_demos and not snap.pending
    lib = Library(LibraryConfig(data_dir=library_dir))
    ep = lib.get_episode(result.episode_id)
    assert ep["source"] == "teleop" and ep["partition"] == "library"
    mine, total = lib.list_demos(episode_id=result.episode_id, limit=1000)
    assert total == result.n_demos
    assert {d["subtask_instruction"] for d in mine} <= set(labels)
    with pytest.raises(TeleopError, match="nothing to save"):
        session.save()


def test_session_discard_and_too_short(session, library_dir):
    from backend.runtime import TeleopError

    session.start_recording().result(timeout=30)
    wait_frames(session, 12)
    session.stop_recording().result(timeout=30)
    n_files = len(list((library_dir / "recordings").glob("*.rrd")))
    session.discard().result(timeout=30)
    assert not session.snapshot().pending
    assert len(list((library_dir / "recordings").glob("*.rrd"))) == n_files - 1
    started, stopped = session.start_recording(), session.stop_recording()  # queued together: a tick or two
    started.result(timeout=30)
    with pytest.raises(TeleopError, match="too short"):
        stopped.result(timeout=30)
    assert not session.snapshot().recording and not session.snapshot().pending
    with pytest.raises(ValueError, match="finite"):
        session.set_target("left", [np.inf, 0.0, 0.0])


def test_panel_text_shows_clamp_recording_and_proposal():
    from app.viewer.teleop_panel import proposal_markdown, teleop_markdown
    from backend.library.schema import SubtaskSpan
    from backend.runtime.teleop import ArmView, TeleopSnapshot

    arm = lambda clamped, d: ArmView(np.zeros(3), np.eye(3), np.zeros(3), np.eye(3), 0.0, clamped, d)  # noqa: E731
    s = TeleopSnapshot(engaged=True, recording=True, frames=12, ticks_per_s=48.0, library_demos=7,
                       arms={"left": arm(True, 0.123), "right": arm(False, 0.0004)})
    text = teleop_markdown(s)
    assert "recording 12 frames" in text and "library: 7 micro-demos" in text
    assert "Left: **IK clamped**, 12.3 cm from target" in text and "Right: tracking (0 mm)" in text
    spans = (SubtaskSpan("reach_cube", "move above the cube", 0, 40), SubtaskSpan("grasp_cube", "grasp it", 40, 90))
    table = proposal_markdown(TeleopSnapshot(proposal=spans, frames=90))
    assert "| 1 | reach_cube | 0..39 |" in table and "| 2 | grasp_cube | 40..89 |" in table


def test_panel_moves_gizmos_to_the_grippers_and_draws_clamps(session):
    """The panel without a browser: gizmos at the grippers after a reset, a gizmo pose → the session's target,
    an out-of-reach target → the red clamp line and "IK clamped" in the status."""
    import time

    import viser

    from app.viewer.teleop_panel import TeleopPanel

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        panel = TeleopPanel(server, session)
        s = session.snapshot()
        panel.refresh(s)
        assert np.allclose(panel.gizmos["left"].position, s.arms["left"].gripper_pos, atol=1e-5)
        g = panel.gizmos["left"]
        g.position = tuple(s.arms["left"].gripper_pos + np.array([0.0, 0.0, 1.5]))  # as a client drag would
        panel._on_gizmo("left", g)
        deadline = time.monotonic() + 30
        while not session.snapshot().arms["left"].clamped:
            assert time.monotonic() < deadline, "the far target never clamped"
            time.sleep(0.05)
        panel.refresh()
        assert panel.clamp_lines["left"].visible and "Left: **IK clamped**" in panel.status.content
        session.set_target("left", s.arms["left"].gripper_pos)
        while session.snapshot().arms["left"].clamped:
            assert time.monotonic() < deadline, "the clamp never released"
            time.sleep(0.05)
        panel.refresh()
        assert not panel.clamp_lines["left"].visible
    finally:
        server.stop()


def test_api_drives_the_session(session, library_dir):
    from fastapi.testclient import TestClient

    from backend.api import create_app

    app = create_app(data_dir=library_dir, recordings_dir=library_dir / "recordings", teleop=session)
    with TestClient(app, base_url="http://127.0.0.1") as client:
        st = client.get("/api/teleop").json()
        assert st["engaged"] and not st["recording"] and set(st["arms"]) == {"left", "right"}
        assert client.post("/api/teleop/target", json={"arm": "left", "position": [0, 0]}).status_code == 422
        assert client.post("/api/teleop/target", json={"arm": "up", "position": [0, 0, 0.2]}).status_code == 422
        assert client.post("/api/teleop/engage", json={"task": "NoSuchTask"}).status_code == 404
        assert client.post("/api/teleop/recording/save").status_code == 409
        before = client.get("/api/library/stats").json()["n_demos"]
        assert client.post("/api/teleop/recording/start").json()["recording"]
        pos = np.asarray(client.get("/api/teleop").json()["arms"]["left"]["gripper"]) + [0.03, 0.0, -0.05]
        assert client.post("/api/teleop/target", json={"arm": "left", "position": pos.tolist(),
                                                       "wxyz": [1, 0, 0, 0]}).status_code == 204
        assert client.post("/api/teleop/gripper", json={"arm": "left", "opening": 0.0}).status_code == 204
        wait_frames(session, 20)
        st = client.post("/api/teleop/recording/stop").json()
        assert not st["recording"] and st["proposal"] and st["proposal"][-1]["end"] == st["frames"]
        assert st["arms"]["left"]["grip"] == 0.0
        saved = client.post("/api/teleop/recording/save", json={"labels": ["via the API"]}).json()
        assert saved["n_demos"] > 0
        assert client.get("/api/library/stats").json()["n_demos"] == before + saved["n_demos"]
        ep = client.get(f"/api/library/episodes/{saved['episode_id']}").json()
        assert ep["source"] == "teleop" and ep["subtasks"][0]["instruction"] == "via the API"
        assert client.post("/api/teleop/recording/discard").status_code == 409  # nothing left to discard


def test_recording_starts_from_the_requested_seed(session):
    session.start_recording(seed=3).result(timeout=30)
    assert session.snapshot().seed == 3 and session.snapshot().recording
    session.discard().result(timeout=30)
    assert not session.snapshot().recording

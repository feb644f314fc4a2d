"""Teleoperation in a real headless Chromium: dragging a gripper gizmo moves the simulated gripper; a short recorded
demo is labelled and saved, the library count goes up in the UI and in GET /api/library/stats, and the "Library"
panel shows the new episode.

The drag: viser's transform gizmo is drei's ``PivotControls``; its arrow handles are meshes in the WebGL canvas. The
test reads the client's camera (``client.camera``: pose and vertical fov, OpenCV axes: x right, y down, z forward),
projects a point 80% up a gizmo's world-z arrow (world axes: the panel places the gizmos unrotated) to canvas pixels,
presses the mouse there and moves it to the projection of that point 10 cm lower. drei turns the motion into a
translation along the arrow, viser's client sends it, and the gizmo's ``on_update`` sets the arm's target.
"""

from __future__ import annotations

import json
import re
import time
import urllib.request

import numpy as np
import pytest

from browser_utils import (
    body_text, chromium, chromium_available, click_button, maybe_screenshot, open_viser, text_box_near_label,
)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not chromium_available(), reason="needs /usr/bin/chromium and the playwright package"),
]

LIBRARY = re.compile(r"library: (\d+) micro-demos")


def write_builder_files(data_dir) -> None:
    """Fitted statistics where the library's default micro-demo builder reads them (the training split's, normally)."""
    from backend.library import NORM_STATS_FILE, WORKSPACE_FILE
    from models.normalization import NormStats, WorkspaceBounds

    root = data_dir / "library"
    root.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    NormStats.fit([rng.uniform(-2.5, 2.5, (50, 14))], [rng.uniform(-2.5, 2.5, (50, 14))]).save(root / NORM_STATS_FILE)
    WorkspaceBounds(np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 0.6])).save(root / WORKSPACE_FILE)


@pytest.fixture(scope="module")
def workbench(tmp_path_factory):
    from app.serve import Workbench

    data = tmp_path_factory.mktemp("data")
    write_builder_files(data)
    wb = Workbench(api_port=0, viser_port=0, data_dir=data, recordings_dir=data / "recordings").start()
    try:
        yield wb
    finally:
        wb.stop()


@pytest.fixture(scope="module")
def page(workbench):
    # Build the teleop env while Chromium starts (and let go of it): "Start teleop" then only resets it.
    workbench.teleop.engage(workbench.task, workbench.seed)
    warm = workbench.teleop.disengage()
    with chromium() as ctx:
        p = open_viser(ctx, workbench.viser_url)
        warm.result(timeout=120)
        click_button(p, "Start teleop")
        p.wait_for_function("() => document.body.innerText.includes('Teleop: on')", timeout=60_000)
        yield p


def api_library_demos(wb) -> int:
    with urllib.request.urlopen(wb.api_url + "api/library/stats", timeout=30) as r:
        return json.load(r)["n_demos"]


def ui_library_demos(page) -> int:
    m = LIBRARY.search(body_text(page))
    assert m, "no 'library: N micro-demos' on the page"
    return int(m.group(1))


def project(client, box: dict, point) -> tuple[float, float]:
    """World point [m] → canvas pixel, with the client's camera (viser: P_world = R p_cam + t, OpenCV axes)."""
    import mink

    cam = client.camera
    rot = mink.SO3(np.asarray(cam.wxyz, float)).normalize().as_matrix()
    p = rot.T @ (np.asarray(point, float) - np.asarray(cam.position, float))
    f = (box["height"] / 2) / np.tan(cam.fov / 2)
    return box["x"] + box["width"] / 2 + f * p[0] / p[2], box["y"] + box["height"] / 2 + f * p[1] / p[2]


def drag_gizmo(page, wb, arm: str, delta_z: float) -> np.ndarray:
    """Drag ``arm``'s gizmo by its world-z arrow by ``delta_z`` [m]; returns the gizmo position before the drag."""
    from app.viewer.teleop_panel import GIZMO_SCALE

    client = next(iter(wb.viewer.server.get_clients().values()))
    box = page.locator("canvas").first.bounding_box()
    start = np.asarray(wb.viewer.teleop_panel.gizmos[arm].position, float)
    grab = start + np.array([0.0, 0.0, 0.8 * GIZMO_SCALE])
    (x0, y0), (x1, y1) = project(client, box, grab), project(client, box, grab + np.array([0.0, 0.0, delta_z]))
    page.mouse.move(x0, y0)
    page.mouse.down()
    for i in (1, 2):  # drei maps the pointer's offset from where it went down: two moves suffice
        page.mouse.move(x0 + (x1 - x0) * i / 2, y0 + (y1 - y0) * i / 2)
    page.mouse.up()
    return start


def press(page, name: str) -> None:
    """Click a button by a DOM click event: under software WebGL each real click waits ~1 s for stable frames."""
    page.get_by_role("button", name=name).dispatch_event("click")


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not (v := cond()):
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)
    return v


def test_dragging_a_gizmo_moves_the_gripper(page, workbench):
    before = drag_gizmo(page, workbench, "left", -0.10)
    wait_for(lambda: workbench.teleop.snapshot().arms["left"].target_pos[2] < before[2] - 0.05, 10,
             "the drag to reach the session")
    target = workbench.teleop.snapshot().arms["left"].target_pos
    assert abs(target[2] - (before[2] - 0.10)) < 0.03 and np.allclose(target[:2], before[:2], atol=0.01)
    wait_for(lambda: np.linalg.norm(workbench.teleop.snapshot().arms["left"].gripper_pos - target) < 0.01, 20,
             "the gripper to follow")
    page.wait_for_function("() => document.body.innerText.includes('Left: tracking')", timeout=10_000)
    maybe_screenshot(page, "teleop_drag")


def test_record_label_and_save_grows_the_library(page, workbench):
    n_ui, n_api = ui_library_demos(page), api_library_demos(workbench)
    assert n_ui == n_api
    press(page, "Start recording")
    page.wait_for_function("() => /recording \\d+ frames/.test(document.body.innerText)", timeout=20_000)
    wait_for(lambda: workbench.viewer.teleop_panel._episode_id == workbench.teleop.snapshot().episode_id, 10,
             "the gizmos to snap back after the reset")
    drag_gizmo(page, workbench, "right", -0.08)
    press(page, "Close right")
    wait_for(lambda: workbench.teleop.snapshot().frames >= 30, 30, "30 frames")
    press(page, "Open right")
    wait_for(lambda: workbench.teleop.snapshot().frames >= 45, 30, "45 frames")
    press(page, "Stop recording")
    page.get_by_role("button", name="Save to library").wait_for(state="visible", timeout=20_000)
    snap = workbench.teleop.snapshot()
    text = body_text(page)
    assert snap.pending and "Proposed subtasks" in text and snap.proposal[0].name in text
    box = text_box_near_label(page, "Subtask 1 label")
    assert box.input_value() == snap.proposal[0].instruction
    box.fill("reach over the cube by teleop")
    wait_for(lambda: workbench.viewer.teleop_panel.label_boxes[0].value == "reach over the cube by teleop", 10,
             "the edited label to reach the server")
    press(page, "Save to library")
    saved = wait_for(lambda: workbench.teleop.snapshot().last_saved, 60, "the save")
    assert saved.n_demos > 0
    page.wait_for_function(f"() => document.body.innerText.includes('library: {n_ui + saved.n_demos} micro-demos')",
                           timeout=20_000)
    maybe_screenshot(page, "teleop_saved")
    assert api_library_demos(workbench) == n_api + saved.n_demos
    with urllib.request.urlopen(workbench.api_url + f"api/library/episodes/{saved.episode_id}", timeout=30) as r:
        ep = json.load(r)
    assert ep["source"] == "teleop" and ep["partition"] == "library"
    assert ep["subtasks"][0]["instruction"] == "reach over the cube by teleop"
    # The Library panel (which polls the library every 2 s) lists and shows the new teleop episode.
    header = json.dumps(f"{saved.episode_id} · {workbench.task} · teleop · library")
    page.wait_for_function(f"() => document.body.innerText.includes({header})", timeout=10_000)
    assert text_box_near_label(page, "Episode").input_value().startswith(f"{saved.episode_id} · ")

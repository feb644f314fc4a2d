"""The viser UI in a real headless Chromium: it loads, shows the task selector, "Run expert" runs the expert, and the
finished run shows up under "Recordings" with a "Replay in rerun" link to 127.0.0.1."""

from __future__ import annotations

import re

import pytest

from browser_utils import (
    body_text, chromium, chromium_available, click_button, image_bytes, image_src, maybe_screenshot, open_viser,
    text_box_near_label,
)

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not chromium_available(), reason="needs /usr/bin/chromium and the playwright package"),
]

SUBTASK = re.compile(r"Subtask (\d+)/(\d+)")


@pytest.fixture(scope="module")
def workbench(tmp_path_factory):
    from app.serve import Workbench

    wb = Workbench(api_port=0, viser_port=0, data_dir=tmp_path_factory.mktemp("data"),
                   recordings_dir=tmp_path_factory.mktemp("recordings")).start()
    try:
        yield wb
    finally:
        wb.stop()


@pytest.fixture(scope="module")
def page(workbench):
    with chromium() as ctx:
        yield open_viser(ctx, workbench.viser_url)


def subtask_number(page) -> int:
    m = SUBTASK.search(body_text(page))
    assert m, "no 'Subtask i/n' label on the page"
    return int(m.group(1))


def test_page_shows_task_selector_and_status(page, workbench):
    task_box = text_box_near_label(page, "Task")
    assert task_box.get_attribute("role") == "combobox"
    assert task_box.input_value() == workbench.task
    text = body_text(page)
    assert workbench.session.snapshot().instruction in text
    assert subtask_number(page) == 1
    for label in ("Overhead camera", "Left wrist camera", "Right wrist camera"):
        assert (image_src(page, label) or "").startswith("blob:")


def test_run_expert_updates_images_and_subtask(page, workbench):
    before_src = image_src(page, "Overhead camera")
    before = image_bytes(page, "Overhead camera")
    click_button(page, "Run expert")
    page.wait_for_function(
        "() => { const m = document.body.innerText.match(/Subtask (\\d+)\\/\\d+/); return m && +m[1] > 1; }",
        timeout=60_000,
    )
    assert subtask_number(page) > 1
    maybe_screenshot(page, "run_expert")
    assert image_src(page, "Overhead camera") != before_src
    assert image_bytes(page, "Overhead camera") != before
    assert workbench.session.snapshot().step > 0


def test_stop_halts_the_run(page, workbench):
    click_button(page, "Run expert")
    page.wait_for_function("() => document.body.innerText.includes('Status: running')", timeout=30_000)
    click_button(page, "Stop")
    page.wait_for_function("() => /Status: (stopped|done)/.test(document.body.innerText)", timeout=30_000)
    step = workbench.session.snapshot().step
    page.wait_for_timeout(500)
    assert workbench.session.snapshot().step == step


def test_finished_run_is_listed_and_replays_in_rerun(page, workbench):
    from backend.runtime.recording import list_recordings

    directory = workbench.session.recordings_dir
    before = {r.name for r in list_recordings(directory)}
    click_button(page, "Run expert")
    for _ in range(300):  # the file appears (renamed into place) when the run ends
        new = [r.name for r in list_recordings(directory) if r.name not in before]
        if new:
            break
        page.wait_for_timeout(200)
    assert new and "_expert_" in new[0], "no recording of the run appeared within 60 s"
    newest = new[0]
    page.wait_for_function("() => document.body.innerText.includes('Status: done')", timeout=30_000)
    box = text_box_near_label(page, "Recording")
    page.wait_for_function("([el, name]) => el.value === name", arg=[box.element_handle(), newest], timeout=10_000)
    click_button(page, "Replay in rerun")
    link = page.get_by_role("link", name="open the rerun viewer")
    link.wait_for(state="visible", timeout=30_000)
    maybe_screenshot(page, "replay_link")
    href = link.get_attribute("href")
    assert href == workbench.replay.url and href.startswith("http://127.0.0.1:")
    assert workbench.replay.running, workbench.replay._log_tail()
    assert workbench.replay.path.name == newest

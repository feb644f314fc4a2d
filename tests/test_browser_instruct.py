"""The Instruct panel in a real headless Chromium: a workbench on a tiny library (two real SingleArmGrasp expert
episodes, no trained checkpoint: it serves nearest-neighbour replay). Free text that maps to nothing gets the
planner's message and nothing runs; an instruction for the three-stage grasp-and-lift task, Run: the rollout plays,
the references strip changes at least once, the run ends with a success or failure message and its rerun log is one
click away."""

from __future__ import annotations

import time

import pytest

from browser_utils import body_text, chromium, chromium_available, maybe_screenshot, open_viser, text_box_near_label

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not chromium_available(), reason="needs /usr/bin/chromium and the playwright package"),
]

# Every 50 ms: the references table's rows and the strip's image source, as the browser shows them.
WATCH = """() => {
    window.__refs = []; window.__srcs = [];
    const strip = () => [...document.querySelectorAll('p')].find(p => p.innerText.trim() === 'References strip');
    setInterval(() => {
        const t = [...document.querySelectorAll('table')].find(t => /demo\\s+subtask\\s+score/.test(t.innerText));
        const rows = t ? t.querySelector('tbody').innerText : '';
        if (rows && window.__refs[window.__refs.length - 1] !== rows) window.__refs.push(rows);
        const p = strip();
        const img = p && p.nextElementSibling && p.nextElementSibling.querySelector('img');
        if (img && img.src && window.__srcs[window.__srcs.length - 1] !== img.src) window.__srcs.push(img.src);
    }, 50);
}"""


@pytest.fixture(scope="module")
def workbench(pytestconfig, tmp_path_factory):
    from app.serve import Workbench
    from library_fixtures import cache_dir
    from runs_fixtures import SMALL_CAMERAS, tiny_run_library
    from sim import EnvConfig

    data = tmp_path_factory.mktemp("data")
    tiny_run_library(cache_dir(pytestconfig, tmp_path_factory), data)
    wb = Workbench(api_port=0, viser_port=0, data_dir=data, recordings_dir=tmp_path_factory.mktemp("recordings"),
                   env_config=EnvConfig(camera_sizes=SMALL_CAMERAS), speed=1.0).start()
    try:
        wb.runs.load()
        yield wb
    finally:
        wb.stop()


def test_type_an_instruction_run_and_watch_the_references_switch_to_an_outcome(workbench):
    t0 = time.monotonic()
    panel = workbench.viewer.instruct
    with chromium() as ctx:
        page = open_viser(ctx, workbench.viser_url)
        page.get_by_text("nearest-neighbour replay", exact=False).first.wait_for(timeout=20_000)
        box = text_box_near_label(page, "Instruction (free text)")
        box.fill("make me a sandwich")
        box.press("Enter")
        page.get_by_role("button", name="Run", exact=True).click()
        page.get_by_text("Nothing runs:", exact=False).wait_for(timeout=30_000)
        assert "don't know how to do" in body_text(page) and workbench.runs.latest() is None

        box.fill("pick up the cube and lift it")
        box.press("Enter")
        seed = text_box_near_label(page, "Seed (empty: auto)")
        seed.fill("0")  # the library's own scene: nn-replay can copy its way through it
        seed.press("Enter")
        page.evaluate(WATCH)
        page.get_by_role("button", name="Run", exact=True).click()
        outcome = page.get_by_text("success: all 3 subtasks", exact=False).or_(
            page.get_by_text("failed: ", exact=False))
        outcome.first.wait_for(timeout=60_000)
        page.get_by_role("button", name="Open in rerun", exact=True).wait_for(timeout=10_000)  # its log, one click
        maybe_screenshot(page, "instruct_panel")
        refs, srcs = page.evaluate("() => [window.__refs, window.__srcs]")
        text = body_text(page)
    state = workbench.runs.latest()
    assert state.status in ("succeeded", "failed") and state.message in text
    assert len(refs) >= 2, refs  # the references table changed at least once while the run played
    assert len(srcs) >= 2 and panel.ref_changes >= 1  # and so did the thumbnail strip
    assert "SingleArmGrasp-expert-" in refs[0] and refs[0] != refs[-1]
    for subtask in state.subtasks:  # the plan, with every subtask
        assert subtask in text
    assert "oracle subtask" in text and "Timeline" in text and "subtask changed" in text
    print(f"browser run: {state.status} in {state.step} steps, {len(refs)} reference sets, "
          f"{time.monotonic() - t0:.1f} s")

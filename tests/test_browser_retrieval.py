"""The Retrieval panel in a real headless Chromium: a workbench started on a data dir holding a trained (tiny)
retriever at the default location and an indexed library; "Random" shows K reference thumbnails and the map, "Show #1"
offers "Open in rerun" for the reference's episode, and "Query this frame" runs a live query from a validation
frame."""

from __future__ import annotations

import pytest

from browser_utils import body_text, chromium, chromium_available, image_src, maybe_screenshot, open_viser

pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not chromium_available(), reason="needs /usr/bin/chromium and the playwright package"),
]

K = 3


@pytest.fixture(scope="module")
def workbench(tmp_path_factory):
    from app.serve import Workbench
    from backend.library import LibraryConfig
    from backend.runtime.retrieval import default_checkpoint
    from models.retriever.checkpoint import load_checkpoint
    from retrieval_audit_fixtures import audit_library, trained_run

    data = tmp_path_factory.mktemp("data")
    dim = LibraryConfig().vector_dim  # the workbench opens the library with the default width
    trained_run(data, dim=dim)
    audit_library(data, load_checkpoint(default_checkpoint(data)))
    wb = Workbench(api_port=0, viser_port=0, data_dir=data, recordings_dir=tmp_path_factory.mktemp("rec")).start()
    try:
        yield wb
    finally:
        wb.stop()


def test_retrieval_panel_shows_k_thumbnails_and_the_map(workbench):
    assert workbench.retrieval.loaded  # found at <data dir>/retriever/full/cycle_1 with no flag
    panel = workbench.viewer.retrieval_panel
    panel.k.value = K
    with chromium() as ctx:
        page = open_viser(ctx, workbench.viser_url)
        page.get_by_role("button", name="Random").click()
        for i in range(1, K + 1):
            page.locator(f"xpath=//p[normalize-space(.)='Reference {i}']").wait_for(timeout=20_000)
        page.locator("xpath=//p[normalize-space(.)='Embedding map']").wait_for(timeout=20_000)
        page.wait_for_function("""() => [...document.querySelectorAll('img')].filter(i => i.src.startsWith('blob:')
                                   && i.complete && i.naturalWidth > 0).length >= 3 + 3 + 1""", timeout=20_000)
        maybe_screenshot(page, "retrieval_panel")
        for label in [f"Reference {i}" for i in range(1, K + 1)] + ["Embedding map"]:
            assert (image_src(page, label) or "").startswith("blob:"), label
        assert page.locator("xpath=//p[normalize-space(.)='Reference 4']").count() == 0
        text = body_text(page)
        q = panel.result["query"]["demo_id"]
        assert q in text and "(offline)" in text and "cos " in text
        assert panel.result["references"][0]["subtask_instruction"] in text

        page.get_by_role("button", name="Show #1").click()
        page.get_by_role("button", name="Open in rerun").wait_for(timeout=20_000)  # frames stored: writable
        assert panel.shown_episode == panel.result["references"][0]["episode_id"]
        page.get_by_role("button", name="Query this frame").click()
        page.wait_for_function("() => document.body.innerText.includes('(frame 0)')", timeout=20_000)
        assert panel.result["query"].get("live"), panel.message.content
        assert len(panel.result["references"]) == K

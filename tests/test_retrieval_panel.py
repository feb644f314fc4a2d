"""The "Retrieval" GUI folder without a browser: a real indexed library and a retriever trained here behind a viser
server; the test sets GUI values server-side, which runs their callbacks as a client would."""

from __future__ import annotations

import numpy as np
import pytest
import viser

from app.viewer import retrieval_panel as rp
from app.viewer.retrieval_view import map_image
from backend.library import Library, LibraryConfig
from backend.runtime.retrieval import NO_RETRIEVER, RetrievalService, default_checkpoint
from models.retriever.checkpoint import load_checkpoint
from retrieval_audit_fixtures import DIM, audit_library, trained_run
from retriever_fixtures import synthetic_episode, toy_builder


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    d = tmp_path_factory.mktemp("audit-panel")
    trained_run(d)
    lib = audit_library(d, load_checkpoint(default_checkpoint(d)))
    return RetrievalService(lib, default_checkpoint(d))


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


@pytest.fixture()
def panel(server, service, tmp_path):
    p = rp.RetrievalPanel(server, service, recordings_dir=tmp_path, replay=None, poll_s=0.05, k=3)
    p.refresh(force=True)
    yield p
    p.folder.remove()


def click(handle, value) -> None:
    handle.value = value  # runs the callbacks, as a client's click does


def test_random_query_shows_k_references_and_the_map(panel, service):
    assert "retriever loaded" in panel.status.content and panel.map.visible  # the map is there before a query
    click(panel.partition, "validation")
    click(panel.actions, "Random")
    res = panel.result
    assert res is not None and res["query"]["partition"] == "validation"
    assert panel.demo_id.value == res["query"]["demo_id"]
    imgs = [h for h in panel._ref_handles if isinstance(h, viser.GuiImageHandle)]
    assert [h.label for h in imgs] == [rp.reference_image_label(i) for i in (1, 2, 3)]
    assert all(h.image.shape[0] == 72 and h.image.shape[1] > 3 * 72 for h in imgs)  # three cameras side by side
    mds = [h.content for h in panel._ref_handles if isinstance(h, viser.GuiMarkdownHandle)]
    r0 = res["references"][0]
    assert f"cos {r0['score']:.4f}" in mds[0] and "(offline)" in mds[0] and r0["subtask_instruction"] in mds[0]
    assert res["query"]["demo_id"] in panel.query_md.content
    click(panel.k, 5)  # a new K re-runs the query
    assert len(panel.result["references"]) == 5
    assert sum(isinstance(h, viser.GuiImageHandle) for h in panel._ref_handles) == 5


def test_map_switches_colour_and_highlights_the_query(panel, service):
    click(panel.demo_id, service.library().list_demos(partition="library")[0][0]["demo_id"])
    panel.search()
    by_task = panel.map.image.copy()
    click(panel.color_by, "phase")
    assert panel.map.image.shape == by_task.shape and not np.array_equal(panel.map.image, by_task)
    plain = map_image(service.map()["points"], "phase", title=panel._map_title())
    assert not np.array_equal(panel.map.image, plain)  # the star and the rings are drawn


def test_show_reference_episode_and_unknown_query(panel, service):
    click(panel.demo_id, service.library().list_demos(partition="validation")[0][0]["demo_id"])
    panel.search()
    ref = panel.result["references"][0]
    show = [h for h in panel._ref_handles if isinstance(h, viser.GuiButtonHandle)][0]
    click(show, True)
    assert panel.shown_episode == ref["episode_id"]
    assert panel.episode_md.content.startswith(f"**{ref['episode_id']}**") and panel.episode_sheet.visible
    assert "No rerun recording" in panel.rerun_md.content and not panel.rerun_button.visible
    click(panel.demo_id, "nope/0/0")
    assert panel.search() is None and "not found" in panel.message.content and panel._ref_handles == []


def test_map_follows_the_library_version(panel, service):
    lib = service.library()
    n = len(service.map()["points"])
    ep = synthetic_episode(91, "library")
    lib.add_episode(ep, toy_builder().from_episode(ep))  # embedded on insert by the service's hook
    panel._polled_at = -float("inf")
    panel.refresh()
    assert f"PCA of {n + len(toy_builder().from_episode(ep))} library vectors" in panel._map_title()
    lib.delete_episode(ep.episode_id)


def test_without_a_retriever_the_panel_says_how_to_get_one(server, tmp_path):
    lib = Library(LibraryConfig(data_dir=tmp_path, vector_dim=DIM, keep_frames=False))
    ep = synthetic_episode(3, "library")
    lib.add_episode(ep, toy_builder().from_episode(ep))
    p = rp.RetrievalPanel(server, RetrievalService(lib), poll_s=0.05)
    try:
        p.refresh(force=True)
        assert "no retriever loaded: run `icivla retriever train`" in p.status.content and not p.map.visible
        click(p.actions, "Random")
        assert p.result is None and NO_RETRIEVER.split(":")[0] in p.message.content
    finally:
        p.folder.remove()

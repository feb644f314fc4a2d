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
    return RetrievalService(lib, default_checkpoint(d), builder=toy_builder())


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
    assert "No rerun viewer" in panel.rerun_md.content and not panel.rerun_button.visible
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


def test_live_query_from_a_validation_frame(panel, service):
    ep = service.library().list_episodes(partition="validation")[0][0]["episode_id"]
    assert ep in panel.live_episode.options
    click(panel.live_episode, ep)
    click(panel.live_step, 7)  # not a micro-demo start (the toy builder's stride is 5)
    before = panel.map.image.copy()
    click(panel.live_button, True)
    res = panel.result
    assert res["query"]["live"] and res["query"]["demo_id"] == f"{ep}@7" and res["query"]["start"] == 7
    assert len(res["references"]) == 3 and all(r["episode_id"] != ep for r in res["references"])
    assert all(r["dtw"] is not None and r["offline"] for r in res["references"])  # its recorded future, offline
    assert "Live query" in panel.query_md.content
    assert sum(isinstance(h, viser.GuiImageHandle) for h in panel._ref_handles) == 3
    assert not np.array_equal(panel.map.image, before)  # the star moved to the live query
    q = service.embedder.embed_query(res["query"]["global_instruction"], res["query"]["subtask_instruction"],
                                     {c: service.library().load_episode(ep).images[c][7]
                                      for c in service.embedder.config.cameras},
                                     service.library().load_episode(ep).proprio[7])
    np.testing.assert_allclose(res["vector"], q, atol=1e-5)  # exactly the robot's query path
    click(panel.k, 4)  # a new K re-runs the live query
    assert panel.result["query"]["live"] and len(panel.result["references"]) == 4
    with pytest.raises(ValueError, match="step must be"):
        service.live_query(ep, 10_000, 3)


def test_open_in_rerun_writes_the_episode_once_and_replays_it(server, service, tmp_path):
    from backend.runtime.recording import ReplayViewer, read_summary, read_texts
    from backend.runtime.recording.episode_rrd import REFERENCE_LOG

    with ReplayViewer() as replay:
        p = rp.RetrievalPanel(server, service, recordings_dir=tmp_path, replay=replay, poll_s=0.05, k=3)
        try:
            p.refresh(force=True)
            click(p.partition, "validation")
            click(p.actions, "Random")
            ref = p.result["references"][0]
            show = [h for h in p._ref_handles if isinstance(h, viser.GuiButtonHandle)][0]
            click(show, True)
            assert p.shown_episode == ref["episode_id"] and p.rerun_button.visible  # frames stored: can write one
            url = p.open_rerun()
            assert url and url.startswith("http://127.0.0.1:") and replay.running
            assert "open the rerun viewer" in p.rerun_md.content
            rec = p.episode_recording()
            assert rec.parent == tmp_path / "library_episodes" and ref["episode_id"].split("-")[0] in rec.name
            ep = service.library().load_episode(ref["episode_id"])
            summary = read_summary(rec)
            assert summary.steps == list(range(ep.length)) and summary.entities["retrieval/reference"] == ep.length
            texts = read_texts(rec, REFERENCE_LOG)
            assert len(texts) == 1 and ref["demo_id"] in texts[0] and f"frames {ref['start']}" in texts[0]
            mtime = rec.stat().st_mtime_ns
            assert p.open_rerun() and p.episode_recording() == rec and rec.stat().st_mtime_ns == mtime  # cached
        finally:
            p.folder.remove()

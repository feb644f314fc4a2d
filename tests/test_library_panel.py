"""The "Library" GUI folder without a browser: a real library (micro-demos cut from a real expert episode) behind a
viser server; the test sets the GUI handles' values server-side, which runs their callbacks as a client would."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import viser

from app.viewer import library_panel as lp
from app.viewer.library_view import ALL, NO_EPISODES, pick_demos
from backend.library import Library, LibraryConfig
from library_fixtures import builder, cache_dir, cached_episode, variant


@pytest.fixture(scope="module")
def episodes(pytestconfig, tmp_path_factory):
    """An expert episode (all 3 subtasks) and a teleop one (its first 60 frames, 2 subtasks) of another task name."""
    ep = cached_episode(cache_dir(pytestconfig, tmp_path_factory), seed=0)
    a = variant(ep, "panel-expert")
    b = variant(ep, "panel-teleop", source="teleop", frames=60)
    b.task = "OtherTask"
    return a, b


@pytest.fixture(scope="module")
def cut(episodes):
    b = builder(list(episodes))
    return lambda ep: b.from_episode(ep)


@pytest.fixture()
def library(tmp_path, episodes, cut):
    lib = Library(LibraryConfig(data_dir=tmp_path))
    for ep in episodes:
        lib.add_episode(ep, cut(ep))
    return lib


@pytest.fixture(scope="module")
def server():
    s = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield s
    s.stop()


@pytest.fixture()
def panel(server, library):
    p = lp.LibraryPanel(server, lambda: library, poll_s=0.2)
    p.refresh(force=True)
    yield p
    p.folder.remove()


def click(handle, value=True) -> None:
    handle.value = value  # a button's value assignment runs its click callbacks, as a client's click does


def label_of(panel, episode_id: str) -> str:
    return next(lab for lab, e in panel._labels.items() if e == episode_id)


def test_summary_list_detail_and_thumbnails(panel, library, episodes, cut):
    a, b = episodes
    na, nb = len(cut(a)), len(cut(b))
    assert panel.summary.content == (f"**Library:** {na + nb} micro-demos / 2 episodes · expert {na} / 1 · "
                                     f"teleop {nb} / 1")
    assert panel.task.options == (ALL, "OtherTask", "SingleArmGrasp")
    assert panel.episode.options == (f"panel-teleop · OtherTask · teleop · {nb} demos",
                                     f"panel-expert · SingleArmGrasp · expert · {na} demos")  # newest first
    assert panel.episode.value == panel.episode.options[0] and panel.selected()["episode_id"] == "panel-teleop"
    click(panel.episode, label_of(panel, "panel-expert"))
    text = panel.detail.content
    assert text.startswith(f"**panel-expert** · SingleArmGrasp · expert · library · {a.length} frames · "
                           f"{na} micro-demos")
    demos, _ = library.list_demos(episode_id="panel-expert")
    for i, s in enumerate(a.subtasks):
        n = sum(d["subtask_index"] == i for d in demos)
        assert f"| {i + 1} | {s.name} | {s.instruction} | {s.start}..{s.end - 1} | {n} |" in text
    assert panel.thumbs.visible
    shown = pick_demos(demos, lp.N_THUMBS)
    assert len(shown) == min(lp.N_THUMBS, na) and {d["subtask_index"] for d in shown} == {0, 1, 2}
    # 8 tiles, 4 a row: 64x48 thumbnails at 1.5x + a caption row + a gap
    assert panel.thumbs.image.shape == (2 * (72 + 14), 4 * (96 + 2), 3)
    overhead = panel.thumbs.image.copy()
    click(panel.camera, "wrist_right")
    assert not np.array_equal(panel.thumbs.image, overhead)
    assert set(panel.label_boxes) == {None, 0, 1, 2} and panel.label_boxes[1].value == a.subtasks[1].instruction


def test_filters_and_paging(panel, monkeypatch):
    click(panel.source, "expert")
    assert [panel._labels[o] for o in panel.episode.options] == ["panel-expert"]
    click(panel.task, "OtherTask")
    assert panel.episode.options == (NO_EPISODES,) and panel.selected() is None
    assert not panel.thumbs.visible and panel.detail.content == "" and panel.label_boxes == {}
    assert "No episode matches" in panel.note.content
    click(panel.source, ALL)
    assert [panel._labels[o] for o in panel.episode.options] == ["panel-teleop"]
    click(panel.task, ALL)
    monkeypatch.setattr(lp, "PAGE", 1)
    panel.refresh(force=True)
    assert [panel._labels[o] for o in panel.episode.options] == ["panel-teleop"]
    click(panel.pager, "Next")
    assert [panel._labels[o] for o in panel.episode.options] == ["panel-expert"]
    assert "Episodes 2–2 of 2" in panel.note.content
    click(panel.pager, "Next")  # past the end: stays on the last page
    assert [panel._labels[o] for o in panel.episode.options] == ["panel-expert"]
    click(panel.pager, "Prev")
    assert [panel._labels[o] for o in panel.episode.options] == ["panel-teleop"]


def test_relabel_updates_the_store(panel, library):
    click(panel.episode, label_of(panel, "panel-expert"))
    panel.label_boxes[1].value = "grasp the cube from above"
    panel.label_boxes[None].value = "pick up the cube, gently"
    click(panel.save_button)
    ep = library.get_episode("panel-expert")
    assert ep["subtasks"][1]["instruction"] == "grasp the cube from above"
    assert ep["instruction"] == "pick up the cube, gently"
    demos, _ = library.list_demos(episode_id="panel-expert", subtask=ep["subtasks"][1]["name"])
    assert demos and {d["subtask_instruction"] for d in demos} == {"grasp the cube from above"}
    h = library.history(limit=1)[0]
    assert (h["op"], h["episode_id"]) == ("relabel", "panel-expert")
    assert "grasp the cube from above" in panel.detail.content and "Saved 2 label(s)" in panel.message.content
    assert panel.selected()["episode_id"] == "panel-expert"  # the selection survives the reload
    click(panel.save_button)
    assert "No label changed" in panel.message.content and library.history(limit=1)[0]["seq"] == h["seq"]
    panel.label_boxes[0].value = "   "
    click(panel.save_button)
    assert "Relabel refused" in panel.message.content and library.history(limit=1)[0]["seq"] == h["seq"]


def test_delete_needs_confirmation(panel, library, cut, episodes):
    click(panel.episode, label_of(panel, "panel-expert"))
    click(panel.delete_button)
    assert library.has_episode("panel-expert") and "Confirm delete" in panel.message.content
    panel.confirm.value = True
    click(panel.delete_button)
    assert not library.has_episode("panel-expert")
    h = library.history(limit=1)[0]
    assert (h["op"], h["episode_id"]) == ("delete", "panel-expert")
    assert [panel._labels[o] for o in panel.episode.options] == ["panel-teleop"]
    assert panel.summary.content.endswith("expert 0 / 0 · teleop %d / 1" % len(cut(episodes[1])))
    assert panel.task.options == (ALL, "OtherTask") and not panel.confirm.value


def test_polls_for_episodes_added_elsewhere(panel, library, episodes, cut, tmp_path):
    import time

    other = Library(LibraryConfig(data_dir=tmp_path))  # as the teleop session or the API would hold it
    ep = copy.deepcopy(episodes[1])
    ep.episode_id = "panel-new"
    other.add_episode(ep, cut(ep))
    panel._polled_at = time.monotonic()
    panel.refresh()  # within poll_s: not checked yet
    assert "panel-new" not in panel._labels.values()
    time.sleep(panel.poll_s)
    panel.refresh()
    assert panel.selected()["episode_id"] == "panel-new"  # the newest was selected: the selection follows it
    assert "/ 3 episodes" in panel.summary.content and panel.detail.content.startswith("**panel-new**")

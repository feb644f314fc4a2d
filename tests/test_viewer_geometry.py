"""MjModel → viewer meshes: every visible geom of every registered task converts; frame/collision groups are hidden."""

from __future__ import annotations

import numpy as np
import pytest

from app.viewer.geometry import HIDDEN_GROUPS, geom_mesh, geom_rgba, to_rgb255, visible_geoms
from sim import EnvConfig, list_tasks, make_env


@pytest.fixture(scope="module", params=list_tasks())
def model(request):
    env = make_env(request.param, EnvConfig(render=False))
    yield env.model
    env.close()


def test_visible_geoms_convert_to_meshes(model):
    geoms = visible_geoms(model)
    assert geoms, "nothing to draw"
    for g in geoms:
        assert int(model.geom_group[g]) not in HIDDEN_GROUPS
        verts, faces = geom_mesh(model, g)
        assert verts.ndim == 2 and verts.shape[1] == 3 and len(verts) >= 3
        assert faces.ndim == 2 and faces.shape[1] == 3 and len(faces) >= 1
        assert faces.max() < len(verts)
        assert np.all(np.isfinite(verts))
        rgba = geom_rgba(model, g)
        assert rgba.shape == (4,) and 0 < rgba[3] <= 1
        assert all(0 <= c <= 255 for c in to_rgb255(rgba))


def test_robot_meshes_are_visible(model):
    bodies = {model.body(int(model.geom_bodyid[g])).name for g in visible_geoms(model)}
    assert any(b.startswith("left/") for b in bodies) and any(b.startswith("right/") for b in bodies)

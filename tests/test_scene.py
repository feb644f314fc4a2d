"""The render-fast scene: far fewer visual triangles, physics identical to the model as shipped, mesh cache reused."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from sim.assets import cache_dir
from sim.scene import VISUAL_GROUP, SceneConfig, build_spec, compile_scene
from sim.tasks import make_task

TASK = "SingleArmGrasp"  # adds a free cube, so contacts with an object are part of the comparison


@pytest.fixture(scope="module")
def models():
    add = make_task(TASK).add_objects
    return compile_scene(SceneConfig(render_fast=True), add), compile_scene(SceneConfig(render_fast=False), add)


def visual_triangles(m: mujoco.MjModel) -> int:
    """Triangles of the mesh geoms that cameras draw (visual group), counted per geom."""
    return int(sum(
        m.mesh_facenum[m.geom_dataid[g]]
        for g in range(m.ngeom)
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and m.geom_group[g] == VISUAL_GROUP
    ))


def collides(m, g) -> bool:
    return bool(m.geom_contype[g] or m.geom_conaffinity[g])


def test_render_fast_has_far_fewer_visual_triangles(models):
    fast, shipped = models
    nf, ns = visual_triangles(fast), visual_triangles(shipped)
    assert ns > 200_000, ns  # the shipped CAD meshes
    assert nf < ns / 5, f"render-fast visual triangles {nf} vs shipped {ns}"
    # Rendering settings of the shipped model are what render-fast turns off.
    assert shipped.vis.quality.offsamples > 0 and fast.vis.quality.offsamples == 0
    assert fast.vis.quality.shadowsize == 0 and not fast.light_castshadow.any()
    assert not fast.mat_reflectance.any()


def test_visual_geoms_carry_no_physics(models):
    for m in models:
        for g in range(m.ngeom):
            if m.geom_group[g] == VISUAL_GROUP:
                assert not collides(m, g), m.geom(g).name


def _mesh_data(m, mesh_id):
    v0, nv = m.mesh_vertadr[mesh_id], m.mesh_vertnum[mesh_id]
    f0, nf = m.mesh_faceadr[mesh_id], m.mesh_facenum[mesh_id]
    return m.mesh_vert[v0 : v0 + nv], m.mesh_face[f0 : f0 + nf]


GEOM_FIELDS = ("geom_type", "geom_bodyid", "geom_size", "geom_pos", "geom_quat", "geom_friction", "geom_solref",
               "geom_solimp", "geom_margin", "geom_gap", "geom_condim", "geom_contype", "geom_conaffinity",
               "geom_priority", "geom_rbound", "geom_aabb")
MODEL_FIELDS = ("body_mass", "body_inertia", "body_ipos", "body_iquat", "body_pos", "body_quat", "body_gravcomp",
                "dof_armature", "dof_damping", "dof_frictionloss", "jnt_range", "jnt_stiffness", "qpos0",
                "actuator_gainprm", "actuator_biasprm", "actuator_ctrlrange", "eq_data", "opt.timestep")


def test_collision_geoms_and_meshes_identical(models):
    fast, shipped = models
    assert fast.ngeom == shipped.ngeom and fast.nbody == shipped.nbody and fast.nv == shipped.nv
    n_mesh_colliders = 0
    for g in range(shipped.ngeom):
        assert fast.geom(g).name == shipped.geom(g).name
        if not collides(shipped, g):
            continue
        assert collides(fast, g)
        for f in GEOM_FIELDS:
            assert np.array_equal(getattr(fast, f)[g], getattr(shipped, f)[g]), (shipped.geom(g).name, f)
        if shipped.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
            n_mesh_colliders += 1
            a, b = fast.geom_dataid[g], shipped.geom_dataid[g]
            assert fast.mesh(a).name == shipped.mesh(b).name
            for x, y in zip(_mesh_data(fast, a), _mesh_data(shipped, b)):
                assert np.array_equal(x, y), shipped.mesh(b).name
    assert n_mesh_colliders > 0
    for f in MODEL_FIELDS:
        obj_f, obj_s = fast, shipped
        for part in f.split("."):
            obj_f, obj_s = getattr(obj_f, part), getattr(obj_s, part)
        assert np.array_equal(obj_f, obj_s), f


def test_physics_identical_rollout(models):
    """Same controls on both models → bit-identical trajectories (contacts with the cube included)."""
    trajs = []
    for m in models:
        d = mujoco.MjData(m)
        lo, hi = m.actuator_ctrlrange.T
        q = []
        for t in range(600):
            d.ctrl[:] = np.clip(0.6 * np.sin(0.01 * t + np.arange(m.nu)), lo, hi)
            mujoco.mj_step(m, d)
            q.append(d.qpos.copy())
        trajs.append(np.array(q))
    assert np.array_equal(trajs[0], trajs[1])
    assert np.abs(trajs[0][-1] - trajs[0][0]).max() > 0.1  # the arms did move


def _cache_snapshot(root: Path) -> dict[str, tuple[int, int, int]]:
    return {p.name: (p.stat().st_mtime_ns, p.stat().st_ino, p.stat().st_size) for p in (root / "meshes").glob("*")}


def test_mesh_cache_written_once_then_reused(tmp_path, monkeypatch):
    monkeypatch.setenv("ICIVLA_CACHE_DIR", str(tmp_path / "cache"))
    assert cache_dir() == tmp_path / "cache"
    spec = build_spec(SceneConfig(render_fast=True))
    first = _cache_snapshot(cache_dir())
    assert first and all(n.endswith(".obj") for n in first), first  # no stray temporaries
    used = {Path(m.file) for m in spec.meshes if m.name.endswith("__vis")}
    assert used and all(p.parent == cache_dir() / "meshes" and p.is_file() for p in used)
    assert {p.name for p in used} == set(first)
    spec.compile()

    spec2 = build_spec(SceneConfig(render_fast=True))
    assert _cache_snapshot(cache_dir()) == first, "the second build rewrote or added cache files"
    assert {Path(m.file) for m in spec2.meshes if m.name.endswith("__vis")} == used
    # A different decimation target is a different cache entry; the old ones stay untouched.
    build_spec(SceneConfig(render_fast=True, visual_faces=800))
    third = _cache_snapshot(cache_dir())
    assert len(third) > len(first) and all(third[k] == v for k, v in first.items())

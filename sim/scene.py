"""Build the ALOHA 2 scene programmatically (MjSpec): robot + task objects + our cameras + render-fast settings."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import mujoco
import numpy as np

from sim.assets import aloha_dir
from sim.constants import ARMS
from sim.mesh_cache import face_count, simplified_mesh

VISUAL_GROUP = 2
FRAME_GROUP = 1  # aluminium frame geoms of the shipped scene


@dataclass
class SceneConfig:
    """How the scene is built.

    Args:
        render_fast: no shadows, no reflections, no anti-aliasing, decimated visual meshes, frame hidden from cameras.
            Off gives the model as shipped (for the benchmark's baseline).
        visual_faces: target triangle count per decimated visual mesh (only meshes above it are decimated).
        gravcomp: gravity compensation on the arm bodies, so the position servos track targets within millimetres.
        overhead_fovy: vertical field of view [deg] of our overhead workspace camera.
        overhead_pos / overhead_target: where that camera sits and looks [m, world frame].
        balanced_lighting: dimmer scene lights and headlight, little specular, so object colours survive (the
            three shipped lights at 0.7 plus the 0.6 headlight wash light, untextured faces out to white).
    """

    render_fast: bool = True
    balanced_lighting: bool = True  # the shipped lights saturate untextured tops (a red cube renders pink)
    visual_faces: int = 400  # bench sweep: 1500 → 400 faces gave ~1.7x steps/s with no visible change at these sizes
    gravcomp: bool = True
    overhead_fovy: float = 48.0
    overhead_pos: tuple[float, float, float] = (0.0, -0.32, 0.82)
    overhead_target: tuple[float, float, float] = (0.0, 0.0, 0.0)
    extra: dict = field(default_factory=dict)


def _look_at_xyaxes(pos, target) -> np.ndarray:
    fwd = np.asarray(target, float) - np.asarray(pos, float)
    fwd /= np.linalg.norm(fwd)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return np.concatenate([x, y])


def _decimate_visual_meshes(spec: mujoco.MjSpec, target_faces: int) -> None:
    visual_meshes = {g.meshname for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH and g.group == VISUAL_GROUP}
    renamed: dict[str, str] = {}
    for mesh in list(spec.meshes):
        if mesh.name not in visual_meshes or not mesh.file.endswith(".stl"):
            continue
        src = Path(mesh.file)
        if face_count(src) <= target_faces:
            continue
        new = spec.add_mesh()
        new.name = f"{mesh.name}__vis"
        new.file = str(simplified_mesh(src, target_faces))
        new.scale = mesh.scale
        renamed[mesh.name] = new.name
    for g in spec.geoms:
        if g.group == VISUAL_GROUP and g.meshname in renamed:
            g.meshname = renamed[g.meshname]


def build_spec(config: SceneConfig, add_objects: Callable[[mujoco.MjSpec], None] | None = None) -> mujoco.MjSpec:
    root = aloha_dir()
    spec = mujoco.MjSpec.from_file(str(root / "scene.xml"))
    # Absolute asset paths, so the spec compiles wherever it is used from and cached meshes can sit elsewhere.
    assets = root / "assets"
    spec.meshdir = ""
    spec.texturedir = str(assets)
    for m in spec.meshes:
        m.file = str(assets / m.file)

    if config.gravcomp:
        for body in spec.bodies:
            if body.name.split("/")[0] in ARMS:
                body.gravcomp = 1.0

    cam = spec.worldbody.add_camera()
    cam.name = "workspace_cam"
    cam.pos = np.asarray(config.overhead_pos, float)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = _look_at_xyaxes(config.overhead_pos, config.overhead_target)
    cam.fovy = config.overhead_fovy

    if config.balanced_lighting:
        for light in spec.lights:
            light.diffuse = np.full(3, 0.3)
            light.specular = np.full(3, 0.1)
        spec.visual.headlight.diffuse = np.full(3, 0.3)
        spec.visual.headlight.ambient = np.full(3, 0.2)

    if config.render_fast:
        spec.visual.quality.offsamples = 0
        spec.visual.quality.shadowsize = 0
        for light in spec.lights:
            light.castshadow = False
        for mat in spec.materials:
            mat.reflectance = 0.0
        _decimate_visual_meshes(spec, config.visual_faces)

    if add_objects is not None:
        add_objects(spec)
    return spec


def compile_scene(config: SceneConfig, add_objects=None) -> mujoco.MjModel:
    spec = build_spec(config, add_objects)
    model = spec.compile()
    return model

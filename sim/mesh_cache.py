"""Simplified copies of the robot's *visual* meshes, cached on disk.

Rendering the shipped ALOHA 2 visual meshes (~538k triangles) on a CPU rasteriser is the main cost of a camera
frame. Visual geoms get decimated copies; collision geoms keep the original meshes, so physics is unchanged.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from sim.assets import cache_dir

_VERSION = 2


def _cluster_vertices(verts: np.ndarray, faces: np.ndarray, cells: int) -> tuple[np.ndarray, np.ndarray]:
    """Merge vertices on a grid of ``cells`` per bounding-box diagonal; drops faces that collapse.

    Quadric decimation alone stalls on the CAD meshes' non-manifold seams; clustering first removes them.
    """
    cell = np.linalg.norm(verts.max(0) - verts.min(0)) / cells
    _, inv = np.unique(np.round(verts / cell).astype(np.int64), axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    merged = np.zeros((inv.max() + 1, 3))
    np.add.at(merged, inv, verts)
    merged /= np.bincount(inv)[:, None]
    f = inv[faces]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[keep]
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    return merged, f[np.sort(first)]


def simplified_mesh(src: Path, target_faces: int) -> Path:
    """Return the path of an OBJ with about ``target_faces`` triangles made from ``src`` (cached by content)."""
    import fast_simplification
    import trimesh

    data = src.read_bytes()
    key = hashlib.sha1(data + f"{target_faces}:{_VERSION}".encode()).hexdigest()[:16]
    out = cache_dir() / "meshes" / f"{src.stem}-{key}.obj"
    if out.is_file():
        return out
    mesh = trimesh.load(src, force="mesh", process=True)
    verts, faces = np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces)
    if len(faces) > target_faces:
        verts, faces = fast_simplification.simplify(verts, faces, 1.0 - target_faces / len(faces))
    if len(faces) > 1.5 * target_faces:
        verts, faces = _cluster_vertices(verts, faces, cells=80)
        if len(faces) > target_faces:
            verts, faces = fast_simplification.simplify(verts, faces, 1.0 - target_faces / len(faces))
    mesh = trimesh.Trimesh(verts, faces, process=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".tmp{np.random.randint(1 << 30)}.obj")
    mesh.export(tmp)
    tmp.replace(out)  # atomic: concurrent builders never see half a file
    return out


def face_count(src: Path) -> int:
    import trimesh

    return len(trimesh.load(src, force="mesh", process=False).faces)

"""The structure's mesh for the report: load it and decimate it to a size a browser or a plot can take."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from core.errors import UserError


def load_mesh(path: Path) -> trimesh.Trimesh:
    """Read the mesh stage's file as one triangle mesh in ENU metres (a scene is concatenated)."""
    try:
        loaded = trimesh.load(path, process=False)
    except Exception as err:  # trimesh raises many types for a corrupt file
        raise UserError(f"{path}: cannot read mesh: {err}") from err
    if isinstance(loaded, trimesh.Scene):
        # A GLB written by us is in glTF axes; any other scene is taken as it is.
        loaded = loaded.to_geometry()
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise UserError(f"{path}: not a triangle mesh")
    return loaded


def decimate(mesh: trimesh.Trimesh, max_faces: int) -> trimesh.Trimesh:
    """``mesh`` with at most ``max_faces`` triangles (quadric decimation, open3d), vertex colours kept."""
    if len(mesh.faces) <= max_faces:
        return mesh
    import open3d as o3d

    o3d_mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(mesh.vertices, dtype=float)),
                                         o3d.utility.Vector3iVector(np.asarray(mesh.faces, dtype=np.int32)))
    colours = vertex_colours(mesh)
    if colours is not None:
        o3d_mesh.vertex_colors = o3d.utility.Vector3dVector(colours[:, :3].astype(float) / 255.0)
    simple = o3d_mesh.simplify_quadric_decimation(target_number_of_triangles=int(max_faces))
    simple.remove_degenerate_triangles()
    simple.remove_unreferenced_vertices()
    result = trimesh.Trimesh(np.asarray(simple.vertices), np.asarray(simple.triangles), process=False)
    if colours is not None and simple.has_vertex_colors():
        rgb = np.clip(np.asarray(simple.vertex_colors) * 255.0 + 0.5, 0, 255).astype(np.uint8)
        result.visual.vertex_colors = np.column_stack([rgb, np.full(len(rgb), 255, np.uint8)])
    return result


def vertex_colours(mesh: trimesh.Trimesh) -> np.ndarray | None:
    """The mesh's own RGBA vertex colours (uint8, (n, 4)), or None when it has none."""
    if mesh.visual.kind != "vertex":
        return None
    return np.asarray(mesh.visual.vertex_colors, dtype=np.uint8)

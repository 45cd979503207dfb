"""The structure as a triangle mesh: fine enough that its faceting stays below 0.1 mm; PLY export.

The mesh serves the ray caster (which surface a ray meets first) and the truth
(``truth/structure.ply``, against which reconstructed meshes are measured). Each
triangle carries the id of the chart it belongs to (``chart.LATERAL``, a box face,
a cap), so a hit knows its surface without a search.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import trimesh

from core.atomic import write_bytes_atomic
from geometry.chart import CAP_BOTTOM, CAP_TOP, LATERAL
from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from geometry.structures import FACES, face_point, face_width_m, top_radius_m

CHORD_ERROR_M = 5e-5
"""Largest distance between the true round surface and a facet (half the 0.1 mm budget)."""


def segments_for(radius_m: float, chord_error_m: float = CHORD_ERROR_M) -> int:
    """Facets around a circle so the sagitta r (1 - cos(pi / n)) stays within ``chord_error_m``."""
    return max(8, math.ceil(math.pi / math.acos(1.0 - chord_error_m / radius_m)))


def _round_mesh(spec: CylinderSpec | FrustumSpec, chord_error_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    # A frustum's generators are straight and each side quad is planar (its two chords are
    # parallel), so one ring at each end is exact in height; only the chords cost accuracy.
    n = segments_for(max(spec.base_radius_m, top_radius_m(spec)), chord_error_m)
    azimuth = 2.0 * math.pi * np.arange(n) / n
    rings = [(spec.base_radius_m, 0.0), (top_radius_m(spec), spec.height_m)]
    ring_vertices = [np.stack([r * np.sin(azimuth), r * np.cos(azimuth), np.full(n, z)], axis=-1) for r, z in rings]
    vertices = np.concatenate([*ring_vertices, [[0.0, 0.0, 0.0], [0.0, 0.0, spec.height_m]]])
    b, t = np.arange(n), n + np.arange(n)
    b1, t1 = np.roll(b, -1), np.roll(t, -1)
    bottom_centre, top_centre = 2 * n, 2 * n + 1
    # Winding: counterclockwise seen from outside, so normals point outwards.
    side = np.concatenate([np.stack([b, t, b1], axis=-1), np.stack([b1, t, t1], axis=-1)])
    top = np.stack([np.full(n, top_centre), t1, t], axis=-1)
    bottom = np.stack([np.full(n, bottom_centre), b, b1], axis=-1)
    triangles = np.concatenate([side, top, bottom])
    charts = np.concatenate([np.full(2 * n, LATERAL), np.full(n, CAP_TOP), np.full(n, CAP_BOTTOM)])
    return vertices, triangles, charts


def _box_mesh(spec: BoxSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    vertices, triangles, charts = [], [], []
    for index, face in enumerate(FACES):
        width = face_width_m(spec, face)
        quad = ((0.0, 0.0), (width, 0.0), (width, spec.height_m), (0.0, spec.height_m))
        corners = [face_point(spec, face, u, h) for u, h in quad]
        base = len(vertices)
        vertices += corners
        triangles += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
        charts += [index, index]
    # Left edges at the top, east -> north -> west -> south, run counterclockwise seen from above.
    ring = [face_point(spec, face, 0.0, 0.0) for face in ("east", "north", "west", "south")]
    for chart, z, order in ((CAP_TOP, spec.height_m, (0, 1, 2, 3)), (CAP_BOTTOM, 0.0, (3, 2, 1, 0))):
        base = len(vertices)
        vertices += [np.array([ring[i][0], ring[i][1], z]) for i in order]
        triangles += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
        charts += [chart, chart]
    return np.array(vertices), np.array(triangles), np.array(charts)


def structure_mesh(spec: CylinderSpec | FrustumSpec | BoxSpec,
                   chord_error_m: float = CHORD_ERROR_M) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(vertices (n, 3) ENU m, triangles (m, 3), chart id per triangle (m,)) of a structure, closed."""
    if isinstance(spec, BoxSpec):
        return _box_mesh(spec)
    return _round_mesh(spec, chord_error_m)


def write_ply(path: Path, vertices: np.ndarray, triangles: np.ndarray) -> Path:
    """Write the mesh as binary PLY, atomically."""
    mesh = trimesh.Trimesh(vertices=vertices, faces=triangles, process=False)
    return write_bytes_atomic(path, mesh.export(file_type="ply"))

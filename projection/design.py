"""The job's design structure as a second opinion on the mesh: how squarely a point is seen, and box edges.

The Poisson mesh rounds a pier's corners over a few centimetres. Measured against that
rounded mesh, the far face seen from a corner column (60 degrees off square-on) looks
much squarer near the edge than it is, and the segmentation's artefacts of such oblique
views (the concrete's grain foreshortened into streaks) were placed as cracks 5-10 cm
from the edge. The design surface's normal does not round off: incidence is taken
against it where the job names a structure.

A pier's vertical edges are also where the images see the structure's silhouette and
the shadowed chamfer along it: thin dark lines with concrete on one side. The
segmentation's valley test drops most of them; what it keeps lies along the edge, and
:func:`along_box_edge` names such cracks. The price: a crack that runs within the band
of a corner, along it, is not reported (one crossing the corner is).
"""

from __future__ import annotations

import math

import numpy as np

from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from geometry.structures import FACES, box_face_index, box_frame_xy, cone_half_angle, face_normal

StructureSpec = CylinderSpec | FrustumSpec | BoxSpec


def design_normals(structure: StructureSpec, points: np.ndarray) -> np.ndarray:
    """(n, 3) outward unit normals of the design surface at (or nearest to) ENU ``points`` (n, 3)."""
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    if isinstance(structure, BoxSpec):
        # Each point's face as the crack locations assign it; that face's normal.
        normals = np.array([face_normal(structure, face) for face in FACES])
        return normals[box_face_index(structure, points)]
    radial = points[:, :2] / np.maximum(np.linalg.norm(points[:, :2], axis=1, keepdims=True), 1e-12)
    # A frustum's wall leans in by its half-angle: the normal tilts up by the same angle.
    half_angle = cone_half_angle(structure)
    return np.concatenate([radial * math.cos(half_angle), np.full((len(points), 1), math.sin(half_angle))], axis=1)


def oblique(structure: StructureSpec, points: np.ndarray, centre: np.ndarray, limit_deg: float) -> np.ndarray:
    """(n,) True where the ray from ``centre`` meets the design surface at ``points`` beyond ``limit_deg``."""
    rays = np.asarray(points, dtype=float).reshape(-1, 3) - np.asarray(centre, dtype=float)
    rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
    cosine = np.abs(np.sum(rays * design_normals(structure, points), axis=1))
    return cosine < math.cos(math.radians(limit_deg))


def edge_distance_m(structure: BoxSpec, points: np.ndarray) -> np.ndarray:
    """(n,) horizontal distance (m) of surface points to the box's nearest vertical edge."""
    x, y = box_frame_xy(structure, np.asarray(points, dtype=float).reshape(-1, 3)).T
    return np.hypot(np.abs(x) - structure.width_m / 2.0, np.abs(y) - structure.depth_m / 2.0)


def along_box_edge(structure: StructureSpec | None, points: np.ndarray, band_m: float,
                   share: float = 0.8) -> bool:
    """True when at least ``share`` of a crack's points lie within ``band_m`` of a vertical edge of a box."""
    if not isinstance(structure, BoxSpec) or len(points) == 0:
        return False
    return float(np.mean(edge_distance_m(structure, points) < band_m)) >= share

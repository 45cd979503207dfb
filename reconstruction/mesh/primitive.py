"""The primitive path: fit the job's cylinder, frustum or box to points and mesh it exactly.

The fit is :func:`reconstruction.shapefit.fit_structure` (robust least squares with inlier
re-selection); its correction maps the points onto the design surface, so its inverse maps
the design surface onto the points: the fitted primitive is the design shape under that
similarity (radius = design radius x its scale). Fallback when dense depth fails, the fast
mode for CPU-only users, and the yardstick the dense mesh is compared with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d

from geometry.mesh import structure_mesh
from geometry.specs import BoxSpec
from reconstruction.shapefit import ShapeFit, StructureSpec, fit_structure
from reconstruction.similarity import Similarity


@dataclass(frozen=True)
class PrimitiveFit:
    """A fitted primitive: the design shape placed and sized by ``to_world``."""

    spec: StructureSpec
    """The job's design structure (shape and nominal size)."""
    to_world: Similarity
    """Design frame (axis = ENU z through the origin) -> the frame of the points."""
    shape: ShapeFit

    def params(self) -> dict[str, Any]:
        """The fitted parameters for ``mesh/stats.json`` (metres, degrees)."""
        scale = self.to_world.scale
        axis = self.to_world.rotation @ np.array([0.0, 0.0, 1.0])
        params: dict[str, Any] = {
            "axis_point_m": [round(float(v), 6) for v in self.to_world.apply(np.zeros(3))],
            "axis_direction": [round(float(v), 8) for v in axis],
            "tilt_deg": round(math.degrees(math.acos(float(np.clip(axis[2], -1.0, 1.0)))), 5),
            "scale_to_design": round(scale, 8), "scale_sigma": self.shape.scale_sigma,
            "height_m": round(self.spec.height_m * scale, 6)}
        if isinstance(self.spec, BoxSpec):
            params.update(width_m=self.spec.width_m * scale, depth_m=self.spec.depth_m * scale,
                          rotation_deg=self.spec.rotation_deg)
        else:
            params["base_radius_m"] = self.spec.base_radius_m * scale
            params["top_radius_m"] = getattr(self.spec, "top_radius_m", self.spec.base_radius_m) * scale
        return params


def fit_primitive(spec: StructureSpec, points: np.ndarray, prior_scale_sigma: float = 0.05,
                  prior_tilt_sigma_deg: float = 2.0, seed: int = 0) -> PrimitiveFit:
    """Fit ``spec``'s shape to ENU ``points`` (n, 3), its size free within ``prior_scale_sigma``.

    The priors are loose on purpose: here the points, not the design, set the size, so the
    fitted radius is a measurement (the SfM stage's own fit uses tight GPS-derived priors).
    """
    shape = fit_structure(spec, points, prior_scale_sigma, prior_tilt_sigma_deg, seed=seed)
    return PrimitiveFit(spec, shape.correction.inverse(), shape)


def primitive_mesh(fit: PrimitiveFit) -> o3d.geometry.TriangleMesh:
    """The exact closed mesh of the fitted primitive (chord error under 0.05 mm on round shapes)."""
    vertices, triangles, _ = structure_mesh(fit.spec)
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(fit.to_world.apply(vertices)),
                                     o3d.utility.Vector3iVector(np.asarray(triangles, dtype=np.int32)))
    mesh.compute_vertex_normals()
    return mesh

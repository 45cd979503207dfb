"""Screened Poisson surface reconstruction (Kazhdan & Hoppe 2013) of an oriented cloud, with density trimming.

Tool choice, measured on the demo mission's fused cloud (609k points, depth 9, 2 threads;
vertex distance to the true cylinder, median / p95): Open3D 12.0 s, 0.150 / 0.771 mm;
pymeshlab 47.6 s, 0.139 / 0.716 mm; pycolmap 10.4 s, 0.157 / 0.952 mm untrimmed (and its
default trim returned an empty mesh on a 200k-point cylinder, FINDINGS.md). Open3D: as fast
as pycolmap, a quarter of pymeshlab's time for 0.05 mm at p95, and it returns the
per-vertex densities we trim by."""

from __future__ import annotations

import math

import numpy as np
import open3d as o3d

from core.stats import mad_sigma

OCTREE_SCALE = 1.1
"""Open3D's default ``scale``: the octree's cube is 1.1 times the cloud's bounding box."""


def octree_extent_m(cloud: o3d.geometry.PointCloud) -> float:
    """Edge of the Poisson octree's cube: the cloud's longest bounding-box side times :data:`OCTREE_SCALE`."""
    return float(np.max(cloud.get_max_bound() - cloud.get_min_bound())) * OCTREE_SCALE


def octree_depth(extent_m: float, cell_m: float, lowest: int = 7, highest: int = 11) -> int:
    """The octree depth whose finest cell is about ``cell_m`` in a cube of edge ``extent_m``."""
    return int(np.clip(math.ceil(math.log2(max(extent_m / cell_m, 2.0))), lowest, highest))


def auto_depth(cloud: o3d.geometry.PointCloud, cell_m: float) -> int:
    """The octree depth whose finest cell is about ``cell_m`` over the cloud's bounding box."""
    return octree_depth(octree_extent_m(cloud), cell_m)


def poisson(cloud: o3d.geometry.PointCloud, depth: int, num_threads: int = -1) -> tuple[o3d.geometry.TriangleMesh,
                                                                                          np.ndarray]:
    """Poisson mesh of an oriented cloud (normals required) and its per-vertex sample densities."""
    if not cloud.has_normals():
        raise ValueError("Poisson meshing needs an oriented cloud (normals)")
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        mesh, densities = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(cloud, depth=depth,
                                                                                   n_threads=num_threads)
    return mesh, np.asarray(densities)


def density_threshold(densities: np.ndarray, robust_sigmas: float = 4.0) -> float:
    """A trimming level chosen from the densities themselves: ``robust_sigmas`` below their median.

    Where the cloud supports the surface, densities cluster tightly (about the log of the
    samples per finest cell); the surface Poisson invents to close the shape has far lower
    ones. A fixed level is fragile: pycolmap's default trim of 10 emptied a mesh whose
    densities were 6.7-8.7 (FINDINGS.md).
    """
    median = float(np.median(densities))
    sigma = mad_sigma(densities - median)
    return median - robust_sigmas * sigma

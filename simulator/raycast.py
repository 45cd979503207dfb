"""First hits of rays on a triangle mesh, with Embree through open3d's ``RaycastingScene``.

Measured on the 2-core machine (tests/benchmarks/bench_render.py, the 3 M rays of a
2000 x 1500 view on the tower's 1664-triangle mesh, machine shared with other jobs):
open3d ``cast_rays`` 0.17-0.27 s/MP, trimesh + embreex ``intersects_first`` 0.16-0.31
s/MP, identical hit masks: on so small a mesh they are within noise. On a 201k-triangle
mesh FINDINGS.md measured open3d 2.5x faster, so open3d it is.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d


class RayCaster:
    """A static scene of one mesh; ``cast`` returns ray parameters and triangle ids."""

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray) -> None:
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(np.asarray(vertices, np.float32)),
                                  o3d.core.Tensor(np.asarray(triangles, np.uint32)))

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(t (n,) float32, inf on a miss; triangle id (n,) int64, -1 on a miss) for rays from ``origin``.

        ``origin`` is one point (3,) or one per ray (n, 3); ``dirs`` is (3, n), component-major.
        """
        rays = np.empty((dirs.shape[1], 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs.T
        result = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t = result["t_hit"].numpy()
        ids = result["primitive_ids"].numpy().astype(np.int64)
        ids[~np.isfinite(t)] = -1
        return t, ids

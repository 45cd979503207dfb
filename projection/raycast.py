"""Nearest hits of rays from COLMAP cameras on a triangle mesh (issue 7: ray casting).

Backend: Embree through open3d's ``RaycastingScene``, picked by measurement: on the
201k-triangle cylinder of FINDINGS.md, ``tests/benchmarks/bench_raycast.py`` has raw
``cast_rays`` 1.2-1.35x faster than trimesh + embreex ``intersects_first``, which gives
only triangle ids (FINDINGS.md: ``intersects_location`` is 2x slower again, hit masks
identical). The same benchmark measures this module against raw ``cast_rays``.

Precision: Embree works in float32, which at a tower's height (z ~ 100 m) is only
good to ~5e-6 m. The scene is therefore built relative to the mesh's centre, and each
hit is re-intersected in float64 with the plane of the triangle Embree reported, so a
hit lies on the float64 mesh to ~1e-12 m; Embree only picks the triangle.

Cameras follow ARCHITECTURE.md: COLMAP's x right, y down, z forward, ``cam_from_world``
(X_cam = R X_world + t), the top-left pixel's centre at (0.5, 0.5). Pixels are
undistorted as COLMAP's ``CamFromImg`` does (see ``Undistortion``): vectorised here for
the models the pipeline produces (SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL,
OPENCV), by pycolmap itself for any other model and for the rare pixel the vectorised
Newton iteration does not settle, so every COLMAP camera is handled as SfM estimated it.

Speed (issue 7 asks for >= 50 % of raw Embree's throughput, bench_raycast.py): pycolmap's
per-point ``cam_from_img`` cost more than Embree itself on a 2 MP image, hence the vectorised
undistortion. The numpy work before and after Embree runs in blocks of ``BLOCK_RAYS`` rays,
one component per contiguous array, so that a block's temporaries stay in the CPU cache:
on 2 M rays that made the same arithmetic ~3x faster than whole-array passes, which are
bound by memory traffic; Embree gets ``CHUNK_RAYS`` at a time for the same reason. Normals
and incidence angles, which the pipeline does not read, are computed only when asked for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property, lru_cache

import numpy as np
import open3d as o3d
import pycolmap

CHUNK_RAYS = 1 << 17
"""Rays per Embree call. Small enough that a chunk's float32 rays and Embree's answers (~6 MB)
are still in cache when the numpy refinement reads them: on bench_raycast.py's 2 M rays, 2^16
to 2^18 were ~15 % faster end to end than one call per 2 MP image (2^21), whose per-call
overhead this does not bring back."""

BLOCK_RAYS = 1 << 14
"""Rays per numpy pass before and after Embree: ~20 arrays of 128 kB fit a 2-3 MB L2 cache."""

NEWTON_SETTLED = 1e-9
"""A pixel's undistortion is accepted when the last Newton step moved its point in the
normalised plane less than this: Newton converges quadratically, so the error left is
~1e-18, far below float64's resolution there (~1e-16). Pixels above it go to pycolmap."""


@dataclass(frozen=True)
class Undistortion:
    """COLMAP's ``CamFromImg`` for SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL and OPENCV, vectorised.

    COLMAP lifts a pixel to the normalised plane, u0 = ((x - cx) / fx, (y - cy) / fy), and
    then solves x + D(x) = u0 for the undistorted point x by Newton's method from x = u0
    (``BasePerspectiveCameraModel::IterativeUndistortion``, colmap/sensor/models.h: exact
    Jacobian, trust region |step| <= max(0.1 |x|, 0.1), stop when |step|^2 < 1e-10, at most
    100 iterations, no point on failure, which pycolmap returns as NaN). This class runs the
    same iteration on whole arrays:

    - radial models (and OPENCV without tangential terms): D(x) = x (k1 r^2 + k2 r^4) keeps x
      on the line through u0, and on that line COLMAP's 2-D Newton step is exactly the 1-D
      Newton step for the scale s of x = s u0 on g(s) = s (1 + k1 q s^2 + k2 q^2 s^4) - 1,
      q = |u0|^2 (derived here: J u0 = (1 + 3 k1 |x|^2 + 5 k2 |x|^4) u0). So the iteration
      from s = 1 follows COLMAP's path and ends on the same root;
    - OPENCV with tangential terms: COLMAP's 2-D Newton step with the analytic Jacobian.

    Both cut a step to COLMAP's trust region as COLMAP does. Each pixel gets the same fixed
    number of iterations (``iterations``, chosen per camera on a sample of its image, see
    ``_iterations_needed``), so a result never depends on the other pixels of a call. A
    pixel whose last step is not below ``NEWTON_SETTLED`` (near the fold of a strong
    distortion, or past it, where COLMAP fails) is handed to pycolmap, whose answer, NaN
    included, is then the result. Unlike COLMAP, the iteration does not stop at
    |step| < 1e-5 but goes on to float64's resolution: it lands on the same root, closer
    (COLMAP's own error after a last step of size h is ~h^2 |g''/2g'|, up to ~1e-10 for
    h ~ 1e-5; its answers map back onto their pixel to ~1e-8 px, these to ~1e-12 px).
    """

    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    iterations: int = 0
    """Newton iterations per pixel; 0 for a camera without distortion (COLMAP's first step is then 0)."""

    MAX_ITERATIONS = 60

    @classmethod
    def of(cls, camera: pycolmap.Camera) -> Undistortion | None:
        """The vectorised undistortion of ``camera``, or None for a model this class does not cover."""
        p = [float(value) for value in camera.params]
        return _undistortion(camera.model.name, tuple(p), int(camera.width), int(camera.height))

    @property
    def radial(self) -> bool:
        """True when the distortion has no tangential terms: the 1-D iteration applies."""
        return self.p1 == 0.0 and self.p2 == 0.0

    def normalised(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Undistorted normalised coordinates (u, v) of pixels (x, y), and where they did not settle (for pycolmap).

        Meant for one block (``BLOCK_RAYS``) at a time, so that the iteration's temporaries stay in cache.
        """
        # The lift as COLMAP writes it, (x - c) / f, so that the iteration starts from the same point.
        u = x - self.cx
        u /= self.fx
        v = y - self.cy
        v /= self.fy
        if not self.iterations:
            return u, v, ~np.isfinite(u + v)
        if self.radial:
            scale, unsettled = self._radial(u * u + v * v)
            u *= scale
            v *= scale
            return u, v, unsettled
        return self._tangential(u, v)

    def _radial(self, q: np.ndarray, iterations: int | None = None,
                sizes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Scale s (x = s u0) for squared distorted radii q = |u0|^2 after ``iterations`` Newton steps on
        g(s) = s (1 + k1 q s^2 + k2 q^2 s^4) - 1 from s = 1, and where it did not settle.

        ``sizes`` (iterations, n), if given, receives each step's length in the normalised plane.
        """
        # Per pixel a = k1 |x|^2 + k2 |x|^4 and g'(s) - 1 = 3 k1 |x|^2 + 5 k2 |x|^4, |x|^2 = q s^2:
        # with c1 = k1 q and c2 = k2 q^2 they are w (c1 + c2 w) and w (3 c1 + 5 c2 w), w = s^2.
        c1 = q * self.k1
        c2 = q * q * self.k2 if self.k2 else None
        radius = np.sqrt(q)
        radius_max = float(radius.max(initial=0.0))
        s = np.ones_like(q)
        step, a, b = (np.empty_like(q) for _ in range(3))
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            for i in range(self.iterations if iterations is None else iterations):
                if i == 0:                              # s = 1: w = 1
                    np.copyto(a, c1)
                    np.multiply(c1, 3.0, out=b)
                    if c2 is not None:
                        a += c2
                        b += 5.0 * c2
                else:
                    w = s * s
                    if c2 is None:
                        np.multiply(w, c1, out=a)
                        np.multiply(a, 3.0, out=b)
                    else:
                        np.multiply(w, c2, out=a)
                        np.multiply(a, 5.0, out=b)
                        a += c1
                        a *= w
                        b += 3.0 * c1               # c1 changes per pixel: an array, not a constant
                        b *= w
                a += 1.0
                np.multiply(a, s, out=step)
                step -= 1.0                             # g(s) = s (1 + a) - 1
                b += 1.0
                step /= b                               # Newton step in s; r_d = |u0| times it in the plane
                # COLMAP's trust region: a step longer than max(0.1 |x|, 0.1) in the normalised plane
                # is cut to that length. A block whose longest step is under 0.1 has none to cut.
                size = np.abs(step, out=a)
                if not float(size.max(initial=0.0)) * radius_max <= 0.1:
                    size *= radius
                    limit = np.maximum(0.1 * np.abs(s) * radius, 0.1)
                    over = np.flatnonzero(size > limit)
                    step[over] *= limit[over] / size[over]
                s -= step
                if sizes is not None:
                    np.multiply(np.abs(step), radius, out=sizes[i])
            unsettled = ~(np.abs(step) * radius <= NEWTON_SETTLED)
        return s, unsettled

    def _tangential(self, u0: np.ndarray, v0: np.ndarray, iterations: int | None = None,
                    sizes: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(u, v) after ``iterations`` of COLMAP's 2-D Newton steps from (u0, v0), and where they did not settle.

        OPENCV with tangential terms p1, p2; the Jacobian is derived here by hand from COLMAP's
        distortion du = u radial + 2 p1 u v + p2 (r^2 + 2 u^2), dv = v radial + 2 p2 u v + p1 (r^2 + 2 v^2),
        radial = k1 r^2 + k2 r^4. ``sizes`` as in ``_radial``.
        """
        k1, k2, p1, p2 = self.k1, self.k2, self.p1, self.p2
        u, v = u0.copy(), v0.copy()
        step_u = step_v = np.zeros_like(u)
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            for i in range(self.iterations if iterations is None else iterations):
                step_u, step_v, r2 = _tangential_newton_step(u, v, u0, v0, k1, k2, p1, p2)
                size2 = step_u * step_u
                size2 += step_v * step_v
                if not float(size2.max(initial=0.0)) <= 0.01:
                    limit2 = np.maximum(0.01 * r2, 0.01)   # COLMAP's trust region, as in _radial
                    over = np.flatnonzero(size2 > limit2)
                    cut = np.sqrt(limit2[over] / size2[over])
                    step_u[over] *= cut
                    step_v[over] *= cut
                u -= step_u
                v -= step_v
                if sizes is not None:
                    np.hypot(step_u, step_v, out=sizes[i])
            unsettled = ~(np.hypot(step_u, step_v) <= NEWTON_SETTLED)
        return u, v, unsettled


def _tangential_newton_step(u: np.ndarray, v: np.ndarray, u0: np.ndarray, v0: np.ndarray, k1: float, k2: float,
                            p1: float, p2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One Newton step of the OPENCV undistortion (see ``Undistortion._tangential``): (step_u, step_v, r^2).

    In-place arithmetic throughout: the arrays are the whole image's pixels."""
    uu, uv, vv = u * u, u * v, v * v
    r2 = uu + vv
    one_radial = k2 * r2
    one_radial += k1
    one_radial *= r2
    one_radial += 1.0                       # 1 + k1 r^2 + k2 r^4
    slope = (4.0 * k2) * r2
    slope += 2.0 * k1                       # d(radial)/du = u slope, d(radial)/dv = v slope
    f_u = u * one_radial
    f_u += (2.0 * p1) * uv
    f_u += p2 * (r2 + 2.0 * uu)
    f_u -= u0                               # residual x + D(x) - u0
    f_v = v * one_radial
    f_v += (2.0 * p2) * uv
    f_v += p1 * (r2 + 2.0 * vv)
    f_v -= v0
    tangential = (2.0 * p1) * v
    tangential += (2.0 * p2) * u            # shared by both diagonal terms
    j_uu = uu * slope
    j_uu += one_radial
    j_uu += tangential
    j_uu += (4.0 * p2) * u
    j_vv = vv * slope
    j_vv += one_radial
    j_vv += tangential
    j_vv += (4.0 * p1) * v
    j_uv = uv * slope
    j_uv += (2.0 * p1) * u
    j_uv += (2.0 * p2) * v                  # the Jacobian is symmetric for this model
    det = j_uu * j_vv
    det -= j_uv * j_uv
    step_u = j_vv * f_u
    step_u -= j_uv * f_v
    step_u /= det
    step_v = j_uu * f_v
    step_v -= j_uv * f_u
    step_v /= det
    return step_u, step_v, r2


@lru_cache(maxsize=64)
def _undistortion(model: str, params: tuple[float, ...], width: int, height: int) -> Undistortion | None:
    """Build (and cache: stage.py casts a few pixels per call) the undistortion of one camera."""
    if model == "SIMPLE_PINHOLE":
        f, cx, cy = params
        return Undistortion(f, f, cx, cy)
    if model == "PINHOLE":
        return Undistortion(*params)
    if model == "SIMPLE_RADIAL":
        f, cx, cy, k1 = params
        base = Undistortion(f, f, cx, cy, k1)
    elif model == "RADIAL":
        f, cx, cy, k1, k2 = params
        base = Undistortion(f, f, cx, cy, k1, k2)
    elif model == "OPENCV":
        base = Undistortion(*params)
    else:
        return None
    if base.k1 == base.k2 == base.p1 == base.p2 == 0.0:
        return base                                 # COLMAP's first Newton step is exactly 0
    return Undistortion(base.fx, base.fy, base.cx, base.cy, base.k1, base.k2, base.p1, base.p2,
                        iterations=_iterations_needed(base, width, height))


PYCOLMAP_PIXEL_COST = 20.0
"""What one pixel handed to pycolmap costs, in vectorised Newton iterations of one pixel (measured
on bench_raycast.py's camera: ~100 ns against ~5 ns; more for pixels near a fold, where COLMAP
takes many iterations)."""


def _iterations_needed(camera: Undistortion, width: int, height: int) -> int:
    """The fixed iteration count that makes a width x height image cheapest: vectorised Newton for the
    pixels that settle within it, pycolmap for the rest (``PYCOLMAP_PIXEL_COST``).

    Measured on a 65 x 65 grid over the image, edges and corners included: for typical lenses
    all of it settles in 3-6 iterations; a strong distortion's pixels near the fold (where
    x + D(x) turns back, and Newton crawls or COLMAP fails) are left to pycolmap.
    """
    gx, gy = np.meshgrid(np.linspace(0.0, width, 65), np.linspace(0.0, height, 65))
    u0 = (gx.ravel() - camera.cx) / camera.fx
    v0 = (gy.ravel() - camera.cy) / camera.fy
    count = Undistortion.MAX_ITERATIONS
    sizes = np.empty((count, len(u0)))
    if camera.radial:
        camera._radial(u0 * u0 + v0 * v0, count, sizes)
    else:
        camera._tangential(u0, v0, count, sizes)
    # The run-time test after K iterations: is step K within NEWTON_SETTLED?
    with np.errstate(invalid="ignore"):
        unsettled = ~(sizes <= NEWTON_SETTLED)
    iterations = np.arange(1, count + 1)
    cost = iterations + PYCOLMAP_PIXEL_COST * unsettled.mean(axis=1)
    return int(iterations[np.argmin(cost)])


@dataclass(frozen=True)
class PosedCamera:
    """A COLMAP camera (intrinsics and distortion) with its pose ``cam_from_world`` = [R | t] (3, 4)."""

    camera: pycolmap.Camera
    cam_from_world: np.ndarray

    def __post_init__(self) -> None:
        matrix = np.asarray(self.cam_from_world, dtype=float)
        if matrix.shape != (3, 4):
            raise ValueError(f"cam_from_world must be 3x4, got {matrix.shape}")
        object.__setattr__(self, "cam_from_world", matrix)

    @property
    def rotation(self) -> np.ndarray:
        """R of X_cam = R X_world + t."""
        return self.cam_from_world[:, :3]

    @property
    def centre(self) -> np.ndarray:
        """Projection centre in world coordinates, C = -R^T t."""
        return -self.rotation.T @ self.cam_from_world[:, 3]

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return int(self.camera.width), int(self.camera.height)

    def ray_directions(self, xy: np.ndarray) -> np.ndarray:
        """Unit world directions (n, 3) of the rays through pixels ``xy`` (n, 2); NaN where undistortion fails."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        directions = np.empty((3, len(xy)))
        undistortion = Undistortion.of(self.camera)
        for lo in range(0, len(xy), BLOCK_RAYS):
            self._directions_block(undistortion, xy[lo:lo + BLOCK_RAYS], directions[:, lo:lo + BLOCK_RAYS])
        return np.ascontiguousarray(directions.T)

    def _directions_block(self, undistortion: Undistortion | None, xy: np.ndarray, directions: np.ndarray,
                          rays: np.ndarray | None = None) -> np.ndarray | None:
        """Write the unit world directions of one block of pixels into ``directions`` (3, b) float64 (one
        row per component) and, if given, into ``rays`` (b, 3) float32 with zeros where there is none;
        return where there is none (None: everywhere there is one)."""
        if undistortion is None:
            uv = self.camera.cam_from_img(np.ascontiguousarray(xy))
            u, v = uv[:, 0].copy(), uv[:, 1].copy()
            failed = np.flatnonzero(~np.isfinite(u + v))
        else:
            u, v, unsettled = undistortion.normalised(xy[:, 0], xy[:, 1])
            failed = np.flatnonzero(unsettled)
            if len(failed):
                # pycolmap for the few pixels the vectorised iteration cannot vouch for: its answer,
                # NaN included, is the reference.
                uv = self.camera.cam_from_img(np.ascontiguousarray(xy[failed]))
                u[failed], v[failed] = uv[:, 0], uv[:, 1]
                failed = failed[~np.isfinite(uv[:, 0] + uv[:, 1])]
        # World direction R^T [u, v, 1] / |[u, v, 1]| (R preserves length), one component at a time:
        # d_k = u R_0k + v R_1k + R_2k.
        inverse_length = u * u
        inverse_length += v * v
        inverse_length += 1.0
        np.sqrt(inverse_length, out=inverse_length)
        np.divide(1.0, inverse_length, out=inverse_length)
        rotation = self.rotation
        for k in range(3):
            component = np.multiply(u, rotation[0, k], out=directions[k])
            component += v * rotation[1, k]
            component += rotation[2, k]
            component *= inverse_length
            if rays is not None:
                rays[:, k] = component
        if not len(failed):
            return None
        if rays is not None:
            rays[failed] = 0.0
        invalid = np.zeros(len(u), bool)
        invalid[failed] = True
        return invalid

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (n, 2) and camera depths (n,) of world ``points`` (n, 3); pixels are NaN behind the camera."""
        cam = np.einsum("ij,kj->ik", np.asarray(points, dtype=float).reshape(-1, 3), self.rotation)
        cam += self.cam_from_world[:, 3]
        return self.camera.img_from_cam(cam), cam[:, 2]

    def in_frame(self, points: np.ndarray, margin_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (n, 2) of world ``points`` and (n,) True where they fall in front of the camera, inside
        the image (pixel centres' half-open range [0, size)) and at least ``margin_px`` from its edges."""
        xy, depth = self.project(points)
        width, height = self.size
        low, x_end, y_end = margin_px, width - margin_px, height - margin_px
        with np.errstate(invalid="ignore"):
            inside = (depth > 0) & (xy[:, 0] >= low) & (xy[:, 0] < x_end) & (xy[:, 1] >= low) & (xy[:, 1] < y_end)
        return xy, inside


@dataclass(frozen=True)
class RayHits:
    """Nearest hits of n rays. Misses have NaN points and normals, triangle -1 and infinite distance.

    ``normals`` are worked out on first use, from ``triangles``: the pipeline reads only
    points, distances and ``ok``, and writing 64 MB of normals and angles for a 2 MP image
    cost ~15 % of a cast (bench_raycast.py).
    """

    points: np.ndarray
    """(n, 3) float64 hit points in world coordinates."""
    triangles: np.ndarray
    """(n,) int64 index of the triangle hit."""
    distances: np.ndarray
    """(n,) distance from the ray's origin to the hit, in mesh units (metres)."""
    cosines: np.ndarray
    """(n,) cosine of the angle between the ray and the face normal (negative: the face looks at the ray's
    origin); NaN on a miss."""
    miss: np.ndarray
    """(n,) True where the ray hits nothing, or has no direction (a pixel pycolmap could not undistort)."""
    grazing: np.ndarray
    """(n,) True where a hit's incidence exceeds the caster's limit: too oblique to place a crack on."""
    face_normals: tuple[np.ndarray, np.ndarray, np.ndarray] = field(repr=False, compare=False)
    """The caster's unit face normals, one array per component with a NaN entry last (index -1, a miss)."""

    @property
    def ok(self) -> np.ndarray:
        """(n,) hits that are neither misses nor grazing: the ones to keep."""
        return ~(self.miss | self.grazing)

    @cached_property
    def normals(self) -> np.ndarray:
        """(n, 3) unit face normals as the mesh orients them."""
        return np.stack([np.take(component, self.triangles) for component in self.face_normals], axis=1)


RayFill = Callable[[int, int, np.ndarray], "np.ndarray | None"]
"""fill(lo, hi, rays): write the float32 directions of rays lo..hi into ``rays`` (hi - lo, 3), zero where
there is none, and the float64 ones into the caller's array; return where there is none (None: nowhere)."""


class MeshCaster:
    """A static triangle mesh (vertices, faces in ENU metres) to cast rays and camera pixels on."""

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, grazing_limit_deg: float = 75.0) -> None:
        """``grazing_limit_deg``: hits more oblique than this are flagged ``grazing``."""
        vertices = np.asarray(vertices, dtype=float)
        faces = np.asarray(faces, dtype=np.int64)
        if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3 or not len(faces):
            raise ValueError("need vertices (n, 3) and at least one face (m, 3)")
        self.grazing_limit_deg = float(grazing_limit_deg)
        self._grazing_cos = float(np.cos(np.radians(self.grazing_limit_deg)))
        self._origin = 0.5 * (vertices.min(axis=0) + vertices.max(axis=0))
        local = vertices - self._origin
        a, b, c = local[faces[:, 0]], local[faces[:, 1]], local[faces[:, 2]]
        normals = np.cross(b - a, c - a)
        lengths = np.linalg.norm(normals, axis=1, keepdims=True)
        normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
        # Plane n.x = h of each face about the centre, one contiguous array per component (the
        # per-block gathers read them), plus a NaN entry that index -1 (a miss) picks up, so
        # misses come out NaN without a pass of their own.
        self._normals = tuple(np.append(normals[:, k], np.nan) for k in range(3))
        self._heights = np.append(np.einsum("ij,ij->i", normals, a), np.nan)
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(local.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> RayHits:
        """Nearest hits of rays from ``origins`` ((3,) shared, or (n, 3)) along unit ``directions`` (n, 3).

        Rays with a non-finite direction count as misses.
        """
        directions = np.asarray(directions, dtype=float).reshape(-1, 3)
        origins = np.asarray(origins, dtype=float)
        if origins.shape != ((3,) if origins.ndim == 1 else directions.shape):
            raise ValueError(f"origins must be (3,) or {directions.shape}, got {origins.shape}")

        def fill(lo: int, hi: int, rays: np.ndarray) -> np.ndarray | None:
            block = directions[lo:hi]
            for k in range(3):                      # per column: numpy is slow on an inner axis of 3
                rays[:, k] = block[:, k]
            invalid = ~np.isfinite(block[:, 0] + block[:, 1] + block[:, 2])
            if not invalid.any():
                return None
            # Embree returns a miss for a NaN direction, but that is not documented: zero it ourselves.
            rays[invalid] = 0.0
            return invalid

        return self._trace(origins, directions.T, fill)

    def cast_pixels(self, view: PosedCamera, xy: np.ndarray) -> RayHits:
        """Nearest hits of the rays of camera ``view`` through pixels ``xy`` (n, 2), COLMAP convention."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        directions = np.empty((3, len(xy)))
        undistortion = Undistortion.of(view.camera)

        def fill(lo: int, hi: int, rays: np.ndarray) -> np.ndarray | None:
            # Pixels to float64 and float32 directions in one pass over the block.
            return view._directions_block(undistortion, xy[lo:hi], directions[:, lo:hi], rays)

        return self._trace(view.centre, directions, fill)

    def visible_from(self, view: PosedCamera, points: np.ndarray, tolerance_m: float = 1e-3) -> np.ndarray:
        """(n,) True where ``view`` sees each surface point (n, 3) well enough to have projected it.

        That is: the point lies in front of the camera, it is the first hit on the ray from
        the camera's centre (the mesh is not hit more than ``tolerance_m`` before it:
        no occlusion), and that hit is not grazing. Pixel bounds are not checked here.
        """
        clear, grazing = self.sight_lines(view, points, tolerance_m)
        return clear & ~grazing

    def sight_lines(self, view: PosedCamera, points: np.ndarray, tolerance_m: float = 1e-3
                    ) -> tuple[np.ndarray, np.ndarray]:
        """(clear, grazing), each (n,): whether the line from ``view``'s centre to each surface point (n, 3) is
        clear (the point lies in front of the camera and is the first hit, within ``tolerance_m``), and whether
        that hit is too oblique to place a crack on (the caster's grazing limit)."""
        points = np.asarray(points, dtype=float).reshape(-1, 3)
        offsets = points - view.centre
        ranges = np.sqrt(np.einsum("ij,ij->i", offsets, offsets))
        with np.errstate(invalid="ignore", divide="ignore"):
            hits = self.cast(view.centre, offsets / ranges[:, None])
            in_front = np.einsum("ij,j->i", offsets, view.rotation[2]) > 0
            clear = in_front & ~hits.miss & (hits.distances >= ranges - tolerance_m)
            return clear, hits.grazing

    def _trace(self, origins: np.ndarray, directions: np.ndarray, fill: RayFill) -> RayHits:
        """Embree on float32 rays about the mesh centre, ``CHUNK_RAYS`` per call, then the float64 refinement.

        ``directions`` (3, n) float64, one row per component, is read only after ``fill`` has
        written each block of it. Both sides run in ``BLOCK_RAYS`` blocks (module docstring):
        this numpy work, not Embree, is what decides the throughput against raw ``cast_rays``.
        The (n, 3) outputs are stored component-major (transposed (3, n) arrays) for the same
        reason: each component is written contiguously.
        """
        n = directions.shape[1]
        hits = RayHits(points=np.empty((3, n)).T, triangles=np.empty(n, np.int64), distances=np.empty(n),
                       cosines=np.empty(n), miss=np.empty(n, bool), grazing=np.empty(n, bool),
                       face_normals=self._normals)
        shared = origins.ndim == 1
        local = origins - self._origin
        heights = self._heights
        if shared and n >= len(heights) // 8:
            # h - n.o per face once, rather than n.o per ray: the same arithmetic in the same order
            # as _finish's per-ray form, hence the same bits.
            heights = heights - self._dot_normals(self._normals, local)
        rays = np.empty((min(n, CHUNK_RAYS), 6), np.float32)
        if shared:
            for k in range(3):
                rays[:, k] = local[k]
        for first in range(0, n, CHUNK_RAYS):
            last = min(n, first + CHUNK_RAYS)
            chunk = rays[:last - first]
            invalid = np.zeros(last - first, bool)
            for lo in range(first, last, BLOCK_RAYS):
                hi = min(last, lo + BLOCK_RAYS)
                block = chunk[lo - first:hi - first]
                if not shared:
                    block[:, :3] = local[lo:hi]
                bad = fill(lo, hi, block[:, 3:])
                if bad is not None:
                    invalid[lo - first:hi - first] = bad
            result = self._scene.cast_rays(o3d.core.Tensor.from_numpy(chunk))
            t_embree, primitives = result["t_hit"].numpy(), result["primitive_ids"].numpy()
            for lo in range(first, last, BLOCK_RAYS):
                hi = min(last, lo + BLOCK_RAYS)
                part = slice(lo - first, hi - first)
                self._finish(hits, lo, hi, t_embree[part], primitives[part], invalid[part], heights,
                             None if heights is not self._heights else local if shared else local[lo:hi],
                             origins if shared else origins[lo:hi], directions[:, lo:hi])
        return hits

    @staticmethod
    def _dot_normals(normals: tuple[np.ndarray, ...] | list[np.ndarray], local: np.ndarray) -> np.ndarray:
        """n . o for normal components ``normals`` and origins ``local`` ((3,) or (b, 3)), in a fixed order."""
        dot = normals[0] * local[..., 0]
        dot += normals[1] * local[..., 1]
        dot += normals[2] * local[..., 2]
        return dot

    def _finish(self, hits: RayHits, lo: int, hi: int, t_embree: np.ndarray, primitives: np.ndarray,
                invalid: np.ndarray, heights: np.ndarray, local: np.ndarray | None, origin: np.ndarray,
                directions: np.ndarray) -> None:
        """Write hits lo..hi: flags, cosines and the exact float64 ray-plane intersection with Embree's triangle.

        ``heights``: the planes' h of n.x = h, less n.o already when ``local`` (the origins about the
        mesh centre) is None; ``directions`` (3, b).
        """
        miss = hits.miss[lo:hi]
        np.isfinite(t_embree, out=miss)
        np.logical_not(miss, out=miss)
        miss |= invalid
        triangles = hits.triangles[lo:hi]
        triangles[:] = primitives
        np.putmask(triangles, miss, -1)
        # mode "wrap" takes index -1 (a miss) to the NaN entry, as the default does, and is the fastest.
        normals = [np.take(component, triangles, mode="wrap") for component in self._normals]
        h = np.take(heights, triangles, mode="wrap")
        if local is not None:
            h -= self._dot_normals(normals, local)
        cos = hits.cosines[lo:hi]
        np.multiply(normals[0], directions[0], out=cos)
        cos += normals[1] * directions[1]
        cos += normals[2] * directions[2]
        distances = hits.distances[lo:hi]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.divide(h, cos, out=distances)
        size = np.abs(cos)
        # Embree's t is kept only where the ray runs along the plane and the division means nothing.
        along = size < 1e-12
        if along.any():
            t[along] = t_embree[along]
        points = hits.points.T[:, lo:hi]
        for k in range(3):
            np.multiply(directions[k], t, out=points[k])
            points[k] += origin[..., k]
        np.putmask(distances, miss, np.inf)
        # Incidence above the limit is |cos| below the limit's cosine; NaN (a miss) is neither.
        np.less(size, self._grazing_cos, out=hits.grazing[lo:hi])

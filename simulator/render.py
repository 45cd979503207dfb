"""One view of the structure: camera rays, exact hits, pixel footprints, concrete, cracks, sunlight.

Per pixel: the ray through its centre meets the mesh (``raycast``), is snapped onto the
exact surface (``chart``), and its ray differentials (Igehy 1999, "Tracing ray
differentials": dP/dx = t dD/dx + (dt/dx) D with dt/dx = -t (dD/dx . N) / (D . N))
give the Jacobian J from pixel offsets to metres on the surface. J sets how much
texture a pixel may show (``noise``) and how much of it each crack covers
(``coverage``), so every width is resolved exactly without supersampling. The result is
linear radiance; the camera's own effects come after (``sensor``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

from flightplan.spec import SurfaceSpec
from geometry.chart import Chart, chart_for
from geometry.mesh import structure_mesh
from geometry.optics import Intrinsics, Pose, camera_rays, project
from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from simulator.concrete import Concrete, SurfaceImage
from simulator.coverage import band_coverage, inside_fraction
from simulator.cracks import Crack, CrackPath, build_mark
from simulator.noise import Octave
from simulator.raycast import RayCaster

CORE_REFLECTANCE = 0.1
"""Radiance of a crack's core relative to the concrete around it (a shadowed gap)."""
EDGE_SOFTNESS = 0.5
"""Width of a crack's soft edge as a fraction of its width (the profile's integral stays the width)."""
MASK_COVERAGE = 0.1
"""A pixel belongs to the crack mask when the crack covers at least this fraction of it."""
AMBIENT, SUN = 0.5, 0.9
"""Sky light and direct sunlight on a surface facing the sun, in irradiance units."""
SKY_GRADIENT_CELL_M = 3.0
"""Size of the smooth illumination gradient (sky occlusion, reflected light) on the surface."""
SKY, GROUND = 1.4, 0.22
"""Radiance of rays that miss the structure, above and below the horizon."""


@dataclass
class Rendering:
    """Linear radiance of one view and its crack truth."""

    radiance: np.ndarray
    """(H, W) float32, linear."""
    coverage: np.ndarray
    """(H, W) float32: fraction of each pixel covered by a crack (the largest over cracks)."""
    crack_pixels: dict[str, int]
    """Per crack id, how many pixels it covers by at least ``MASK_COVERAGE``."""


class _PreparedPath:
    """A crack path ready for per-pixel queries: vertices in an approximate metric frame, a KD tree."""

    def __init__(self, crack_id: str, path: CrackPath, chart: Chart) -> None:
        self.crack_id = crack_id
        self.path = path
        self.points_enu = chart.point(path.chart, path.c1, path.c2)
        mid_scale = chart.scale_at(np.array([float(np.median(path.c2))]))[0]
        self.tree = cKDTree(np.stack([path.c1 * mid_scale[0], path.c2 * mid_scale[1]], axis=-1))
        self.mid_scale = mid_scale
        self.max_width_m = float(path.widths_m.max())


def _band_pixels(intr: Intrinsics, pose: Pose, points: np.ndarray, radius_px: float) -> np.ndarray:
    """Mask (H, W) of the pixels within ``radius_px`` of a path's projection (only those are shaded)."""
    uv, depth = project(intr, pose, points)
    mask = np.zeros((intr.height, intr.width), np.uint8)
    limit = 4.0 * max(intr.width, intr.height)
    good = (depth > 0) & np.all(np.abs(uv) < limit, axis=1)
    # Draw each run of points in front of the camera; 4 fractional bits keep sub-pixel positions.
    runs = np.split(np.arange(len(uv)), np.nonzero(np.diff(good.astype(np.int8)))[0] + 1)
    polylines = [np.round((uv[run] - 0.5) * 16).astype(np.int32) for run in runs if good[run[0]] and len(run) > 1]
    if polylines:
        cv2.polylines(mask, polylines, False, 1, thickness=max(1, 2 * math.ceil(radius_px) + 1), shift=4)
    return mask.astype(bool)


def _path_coverage(prepared: _PreparedPath, c1: np.ndarray, c2: np.ndarray, scale: np.ndarray,
                   jacobian: np.ndarray, period: float | None) -> np.ndarray:
    """Coverage of pixels (native c1, c2, scale (n, 2), J (n, 2, 2)) by one crack path.

    The pixel is the origin of its own local metric frame; the nearest of the candidate
    segments (around the KD tree's nearest vertices) gives the signed distance, the
    width there, and the direction along which the footprint spreads the distance.
    """
    path = prepared.path
    if period is not None:
        # Bring the pixel's azimuth onto the path's unwrapped branch before the tree lookup.
        c1 = path.c1[0] + (c1 - path.c1[0] + period / 2.0) % period - period / 2.0
    k = min(4, len(path.c1))
    _, nearest = prepared.tree.query(np.stack([c1 * prepared.mid_scale[0], c2 * prepared.mid_scale[1]], axis=-1), k=k)
    nearest = np.asarray(nearest).reshape(len(c1), k)
    # The segments on either side of each near vertex (repeats are harmless: the nearest wins).
    segments = np.clip(np.concatenate([nearest - 1, nearest], axis=1), 0, len(path.c1) - 2)

    def local(vertex: np.ndarray) -> np.ndarray:
        # Path vertices in the pixel's own metric frame: native differences times the pixel's scale.
        return np.stack([(path.c1[vertex] - c1[:, None]) * scale[:, None, 0],
                         (path.c2[vertex] - c2[:, None]) * scale[:, None, 1]], axis=-1)

    a, b = local(segments), local(segments + 1)
    ab = b - a
    length = np.maximum(np.linalg.norm(ab, axis=-1), 1e-12)
    lam = -np.einsum("nki,nki->nk", a, ab) / length**2
    closest = a + np.clip(lam, 0.0, 1.0)[..., None] * ab
    best = np.argmin(np.linalg.norm(closest, axis=-1), axis=1)
    rows = np.arange(len(c1))
    seg, lam, length = segments[rows, best], lam[rows, best], length[rows, best]
    tangent = ab[rows, best] / length[:, None]
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)
    d0 = -np.einsum("ni,ni->n", a[rows, best], normal)
    g = np.einsum("ni,nij->nj", normal, jacobian)
    h = np.einsum("ni,nij->nj", tangent, jacobian)
    t = np.clip(lam, 0.0, 1.0)
    width = path.widths_m[seg] + t * (path.widths_m[seg + 1] - path.widths_m[seg])
    softness = EDGE_SOFTNESS * width
    coverage = band_coverage(d0, width, softness, g)
    first, last = seg == 0, seg == len(path.c1) - 2
    along = lam * length
    coverage[first] *= inside_fraction(along[first], softness[first], h[first])
    coverage[last] *= inside_fraction(length[last] - along[last], softness[last], h[last])
    return coverage


class Renderer:
    """Renders views of one scene: structure, concrete, cracks and sun are fixed at construction."""

    def __init__(self, structure: CylinderSpec | FrustumSpec | BoxSpec, surface: SurfaceSpec, cracks: list[Crack],
                 stain_area: tuple[float, float, float, float]) -> None:
        self.chart = chart_for(structure)
        vertices, triangles, self.triangle_chart = structure_mesh(structure)
        self.caster = RayCaster(vertices, triangles)
        self.concrete = Concrete(surface, self.chart.seam_m, stain_area)
        self.paths = [_PreparedPath(crack.id, path, self.chart) for crack in cracks for path in crack.paths]
        # Each mark's prepared path and its albedo factor, in the scene's order.
        self.marks = {_PreparedPath(f"mark {n}", build_mark(mark, self.chart), self.chart): mark.albedo_factor
                      for n, mark in enumerate(surface.marks)}
        self.crack_ids = [crack.id for crack in cracks]
        rng = np.random.default_rng([surface.seed, 0x5A11])
        sun_azimuth = math.radians(surface.sun_azimuth_deg if surface.sun_azimuth_deg is not None
                                   else rng.uniform(0.0, 360.0))
        elevation = math.radians(surface.sun_elevation_deg)
        self.sun = np.array([math.sin(sun_azimuth) * math.cos(elevation), math.cos(sun_azimuth) * math.cos(elevation),
                             math.sin(elevation)])
        self.sky_gradient = Octave(SKY_GRADIENT_CELL_M, rng)
        self._rays: dict[tuple[Intrinsics, tuple[float, float]], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def _camera_rays(self, intr: Intrinsics, offset: tuple[float, float]) -> tuple[np.ndarray, ...]:
        """Cached camera-frame rays (3, H, W) float32 and their derivatives along the pixel x and y axes."""
        key = (intr, offset)
        if key not in self._rays:
            if len(self._rays) >= 16:  # a handful of (camera, sub-pixel) keys per run; bound the memory
                self._rays.clear()
            rays = np.moveaxis(camera_rays(intr, offset), -1, 0)
            # Central differences of the ray grid: exact for the pinhole part, second order for k1.
            self._rays[key] = tuple(np.ascontiguousarray(a, np.float32)
                                    for a in (rays, np.gradient(rays, axis=2), np.gradient(rays, axis=1)))
        return self._rays[key]

    def render(self, intr: Intrinsics, pose: Pose, samples_per_pixel: int = 1) -> Rendering:
        """Render one view; ``samples_per_pixel`` (rounded up to a square) jittered sub-pixels, averaged.

        With several samples each one integrates its own sub-pixel exactly, so the crack
        coverage stays exact and only the texture gains sharpness and anti-aliasing.
        """
        k = math.ceil(math.sqrt(samples_per_pixel))
        offsets = [((i + 0.5) / k, (j + 0.5) / k) for j in range(k) for i in range(k)]
        results = [self._render_at(intr, pose, offset, 1.0 / k) for offset in offsets]
        radiance = np.mean([r[0] for r in results], axis=0, dtype=np.float32)
        coverage = np.mean([r[1] for r in results], axis=0, dtype=np.float32)
        counts = {crack_id: max(r[2][crack_id] for r in results) for crack_id in self.crack_ids}
        return Rendering(radiance=radiance, coverage=coverage, crack_pixels=counts)

    def surface_image(self, intr: Intrinsics, pose: Pose, offset: tuple[float, float] = (0.5, 0.5),
                      pixel_scale: float = 1.0) -> tuple[SurfaceImage, np.ndarray]:
        """Per-pixel surface quantities of a view and the world ray directions (3, H, W).

        Everything is computed for every pixel in float32 (micrometre precision at tower
        scale) and masked afterwards: cheaper than gathering the hits, as nearly all pixels hit.
        """
        rays, drays_x, drays_y = self._camera_rays(intr, offset)
        shape = (intr.height, intr.width)
        rotation = pose.rotation.astype(np.float32)
        centre = pose.centre.astype(np.float32)

        def to_world(cam: np.ndarray) -> np.ndarray:
            # world_i = sum_j R_ji cam_j (R is cam_from_world).
            return np.einsum("ji,jn->in", rotation, cam.reshape(3, -1)).astype(np.float32)

        d = to_world(rays)
        t, triangles = self.caster.cast(centre, d)
        hit = triangles >= 0
        chart_ids = np.where(hit, self.triangle_chart[np.maximum(triangles, 0)], -1)
        t = np.where(hit, t, 1.0).astype(np.float32)
        t = self.chart.snap(centre, d, t, chart_ids)
        points = centre[:, None] + t * d
        hits = self.chart.locate(points, chart_ids)
        n = hits.normal
        d_dot_n = (d * n).sum(axis=0)
        d_dot_n = np.where(np.abs(d_dot_n) > 1e-6, d_dot_n, -1e-6)
        dp = []
        for dd_cam in (drays_x, drays_y):
            dd = to_world(dd_cam) * np.float32(pixel_scale)
            dt = -t * (dd * n).sum(axis=0) / d_dot_n
            dp.append(t * dd + dt * d)
        jacobian = np.stack([np.stack([(e * dp_b).sum(axis=0) for dp_b in dp]) for e in (hits.e1, hits.e2)])
        footprint = np.sqrt(np.maximum((dp[0] ** 2).sum(axis=0), (dp[1] ** 2).sum(axis=0)))
        footprint = np.where(hit, footprint, 0.0).astype(np.float32)
        origin = (float(np.median(hits.tex[0, hit])), float(np.median(hits.tex[1, hit]))) if hit.any() else (0.0, 0.0)
        img = SurfaceImage(hit=hit.reshape(shape), chart=chart_ids.reshape(shape), c1=hits.c1.reshape(shape),
                           c2=hits.c2.reshape(shape), scale=hits.scale.reshape(2, *shape),
                           du=(hits.tex[0] - np.float32(origin[0])).reshape(shape),
                           dv=(hits.tex[1] - np.float32(origin[1])).reshape(shape), origin=origin,
                           jacobian=jacobian.reshape(2, 2, *shape), footprint=footprint.reshape(shape),
                           normal=n.reshape(3, *shape))
        return img, d.reshape(3, *shape)

    def _coverages(self, intr: Intrinsics, pose: Pose, img: SurfaceImage,
                   paths: list[_PreparedPath]) -> list[tuple[_PreparedPath, np.ndarray, np.ndarray]]:
        """Per path that the view sees: the pixels near it (H, W) bool and its coverage of them."""
        if not img.hit.any():
            return []
        min_footprint = float(img.footprint[img.hit].min())
        out = []
        for prepared in paths:
            # Pixels farther than the widest point plus two footprints see none of this path.
            radius_px = prepared.max_width_m * (0.5 + EDGE_SOFTNESS) / max(min_footprint, 1e-9) + 3.0
            near = _band_pixels(intr, pose, prepared.points_enu, radius_px) & (img.chart == prepared.path.chart)
            if not near.any():
                continue
            values = _path_coverage(prepared, img.c1[near].astype(np.float64), img.c2[near].astype(np.float64),
                                    img.scale[:, near].T.astype(np.float64),
                                    np.moveaxis(img.jacobian[:, :, near], -1, 0).astype(np.float64),
                                    self.chart.c1_period).astype(np.float32)
            out.append((prepared, near, values))
        return out

    def crack_coverage(self, intr: Intrinsics, pose: Pose, img: SurfaceImage) -> tuple[np.ndarray, dict[str, int]]:
        """Crack coverage (H, W) of a view (largest over paths) and the mask pixel count per crack."""
        coverage = np.zeros(img.hit.shape, np.float32)
        counts = dict.fromkeys(self.crack_ids, 0)
        for prepared, near, values in self._coverages(intr, pose, img, self.paths):
            coverage[near] = np.maximum(coverage[near], values)
            counts[prepared.crack_id] += int(np.count_nonzero(values >= MASK_COVERAGE))
        return coverage, counts

    def _apply_marks(self, intr: Intrinsics, pose: Pose, img: SurfaceImage, albedo: np.ndarray) -> None:
        """Multiply the albedo under each mark by its factor, in proportion to the mark's coverage."""
        for prepared, near, values in self._coverages(intr, pose, img, list(self.marks)):
            albedo[near] *= 1.0 + np.float32(self.marks[prepared] - 1.0) * values

    def _render_at(self, intr: Intrinsics, pose: Pose, offset: tuple[float, float],
                   pixel_scale: float) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
        img, dirs = self.surface_image(intr, pose, offset, pixel_scale)
        coverage, counts = self.crack_coverage(intr, pose, img)
        albedo = self.concrete.albedo(img)
        self._apply_marks(intr, pose, img, albedo)
        sun = np.maximum(np.einsum("i,ihw->hw", self.sun.astype(np.float32), img.normal), 0.0)
        gradient = 1.0 + 0.15 * self.sky_gradient.sample(img.du, img.dv, img.origin)
        irradiance = AMBIENT * gradient + SUN * sun
        radiance = albedo * irradiance * (1.0 - (1.0 - CORE_REFLECTANCE) * coverage)
        up = dirs[2] / np.sqrt((dirs**2).sum(axis=0))
        background = np.where(up > 0.0, SKY * (0.8 + 0.2 * up), GROUND)
        return np.where(img.hit, radiance, background).astype(np.float32), coverage, counts

"""Analytic surface coordinates of a structure: the chart every shade and crack is computed in.

A *chart* maps a surface point to native coordinates (round: azimuth in degrees and
height; box: face, ``u_m`` and height; CONTRACTS.md, "Inspection spec YAML"), and
gives at each point the metric scale of those coordinates, the unit tangents along
them, the exact normal, and continuous texture coordinates in metres. Mesh hits are
snapped onto the exact surface first, so nothing downstream sees the faceting.
Pure numpy, no I/O.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from geometry.structures import FACES, face_direction, face_normal, face_point, face_width_m, radius_at, top_radius_m

LATERAL = 0
"""Chart id of a round structure's side (box faces are 0..3 in ``FACES`` order)."""
CAP_TOP = 4
CAP_BOTTOM = 5


@dataclass
class SurfaceHits:
    """Surface coordinates of n hit points, component-major ((k, n) arrays, so each row is contiguous).

    Caps have NaN native coordinates.
    """

    chart: np.ndarray
    """(n,) int: LATERAL or a face index, CAP_TOP, CAP_BOTTOM."""
    c1: np.ndarray
    """(n,) azimuth_deg (round) or u_m (box)."""
    c2: np.ndarray
    """(n,) height_m."""
    scale: np.ndarray
    """(2, n) metres on the surface per unit of c1 and of c2."""
    e1: np.ndarray
    """(3, n) unit tangent along increasing c1."""
    e2: np.ndarray
    """(3, n) unit tangent along increasing c2."""
    normal: np.ndarray
    """(3, n) outward unit normal."""
    tex: np.ndarray
    """(2, n) texture coordinates in metres, continuous around the structure except at one seam."""


def _with_caps(points: np.ndarray, chart: np.ndarray, out: SurfaceHits) -> SurfaceHits:
    """Fill the entries of hits on the flat top and bottom: texture in plan coordinates."""
    caps = chart >= CAP_TOP
    if caps.any():
        out.c1[caps] = np.nan
        out.c2[caps] = np.nan
        out.tex[:, caps] = points[:2, caps]
        out.scale[:, caps] = 1.0
        for vector, value in ((out.e1, (1.0, 0.0, 0.0)), (out.e2, (0.0, 1.0, 0.0)), (out.normal, (0.0, 0.0, 1.0))):
            vector[:, caps] = np.array(value, vector.dtype)[:, None]
        out.normal[2, chart == CAP_BOTTOM] = -1.0
    return out


def _cap_t(origin: np.ndarray, dirs: np.ndarray, height_m: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        return (height_m - origin[2]) / dirs[2]


def _refined(exact: np.ndarray, t_mesh: np.ndarray) -> np.ndarray:
    """The exact root where it is a finite, nearby refinement of the mesh hit; the mesh hit elsewhere."""
    return np.where(np.isfinite(exact) & (np.abs(exact - t_mesh) < 1e-3), exact, t_mesh).astype(t_mesh.dtype)


class RoundChart:
    """Cylinder or frustum: c1 = azimuth (deg, clockwise from north), c2 = height (m)."""

    c1_period = 360.0
    """c1 wraps: differences are taken modulo this."""

    def __init__(self, spec: CylinderSpec | FrustumSpec) -> None:
        self.spec = spec
        self.slope = (top_radius_m(spec) - spec.base_radius_m) / spec.height_m
        """dr/dh, negative for a tower tapering upwards."""
        self.seam_m = 2.0 * math.pi * spec.base_radius_m
        """Texture period along c1 (the seam is at azimuth 180, the texture fades across it)."""

    def snap(self, origin: np.ndarray, dirs: np.ndarray, t_mesh: np.ndarray, chart: np.ndarray) -> np.ndarray:
        """Exact ray parameters on the true surface for rays from ``origin`` (3,) along ``dirs`` (3, n).

        Side: the ray O + tD meets x^2 + y^2 = (r0 + k z)^2 where the quadratic
        a t^2 + b t + c = 0 has a = Dx^2 + Dy^2 - k^2 Dz^2, b = 2 (Ox Dx + Oy Dy - k (r0 + k Oz) Dz),
        c = Ox^2 + Oy^2 - (r0 + k Oz)^2; the root nearer the mesh hit is the same sheet.
        """
        r0, k = self.spec.base_radius_m, self.slope
        o, d = origin, dirs
        r_o = r0 + k * o[2]
        a = d[0] ** 2 + d[1] ** 2 - k * k * d[2] ** 2
        b = 2.0 * (o[0] * d[0] + o[1] * d[1] - k * r_o * d[2])
        c = o[0] ** 2 + o[1] ** 2 - r_o**2
        root = np.sqrt(np.maximum(b * b - 4.0 * a * c, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            near, far = (-b - root) / (2.0 * a), (-b + root) / (2.0 * a)
        side = np.where(np.abs(near - t_mesh) <= np.abs(far - t_mesh), near, far)
        if (chart == LATERAL).all():
            return _refined(side, t_mesh)
        caps = _cap_t(origin, dirs, np.where(chart == CAP_TOP, self.spec.height_m, 0.0))
        return _refined(np.where(chart == LATERAL, side, caps), t_mesh)

    def scale_at(self, c2: np.ndarray) -> np.ndarray:
        """(n, 2) metres on the surface per degree of azimuth and per metre of height, at heights ``c2``."""
        c2 = np.asarray(c2, dtype=float)
        return np.stack([radius_at(self.spec, c2) * math.pi / 180.0, np.full_like(c2, math.hypot(1.0, self.slope))],
                        axis=-1)

    def locate(self, points: np.ndarray, chart: np.ndarray) -> SurfaceHits:
        """Surface coordinates of points (3, n) lying on the surface (the dtype of ``points`` is kept)."""
        x, y, z = points
        azimuth = np.arctan2(x, y)
        sin_a, cos_a = np.sin(azimuth), np.cos(azimuth)
        generator = math.hypot(1.0, self.slope)
        zeros, ones = np.zeros_like(x), np.ones_like(x)
        radius = self.spec.base_radius_m + self.slope * z
        azimuth_deg = np.degrees(azimuth)
        hits = SurfaceHits(
            chart=chart, c1=azimuth_deg % 360.0, c2=z.copy(),
            scale=np.stack([radius * (math.pi / 180.0), np.full_like(x, generator)]),
            e1=np.stack([cos_a, -sin_a, zeros]),
            e2=np.stack([self.slope * sin_a, self.slope * cos_a, ones]) / generator,
            normal=np.stack([sin_a, cos_a, np.full_like(x, -self.slope)]) / generator,
            # Texture u: arc length at the base radius from azimuth -180 (the seam faces south).
            tex=np.stack([(azimuth_deg + 180.0) * (self.seam_m / 360.0), z * generator]))
        return _with_caps(points, chart, hits)

    def point(self, chart: int, c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
        """ENU points at native coordinates (chart is LATERAL for a round structure)."""
        azimuth = np.radians(np.asarray(c1, dtype=float))
        radius = radius_at(self.spec, np.asarray(c2, dtype=float))
        return np.stack([radius * np.sin(azimuth), radius * np.cos(azimuth), np.asarray(c2, dtype=float)], axis=-1)

    def tex_of(self, chart: int, c1: float, c2: float) -> tuple[float, float]:
        """Texture coordinates of a native point, not wrapped (azimuths past 180 give u past the seam)."""
        return (c1 + 180.0) * self.seam_m / 360.0, c2 * math.hypot(1.0, self.slope)

    def parse(self, point: list[float | str]) -> tuple[int, float, float]:
        """A scene point [azimuth_deg, h_m] as (chart, c1, c2); a box point is a ``ValueError``."""
        if len(point) != 2 or any(isinstance(v, str) for v in point):
            raise ValueError(f"{point} is not [azimuth_deg, h_m] (the structure is round)")
        return LATERAL, float(point[0]) % 360.0, float(point[1])

    def problem(self, chart: int, c1: float, c2: float) -> str | None:
        """Why a native point is off the structure, or None."""
        if not 0.0 <= c2 <= self.spec.height_m:
            return f"height {c2} m is off the structure (0 to {self.spec.height_m} m)"
        return None

    def location(self, chart: int, c1: float, c2: float) -> dict[str, float | str]:
        """The ``location`` object of the truth."""
        return {"azimuth_deg": round(c1 % 360.0, 4), "height_m": round(c2, 5)}


class BoxChart:
    """Box pier: chart = face index in ``FACES``, c1 = u_m from the face's left edge, c2 = height."""

    c1_period = None

    def __init__(self, spec: BoxSpec) -> None:
        self.spec = spec
        # Texture u runs counterclockwise round the pier, continuous across corners: each face's
        # u runs from its left edge, and east -> north -> west -> south is the order that chains them.
        order = ("east", "north", "west", "south")
        starts = np.cumsum([0.0] + [face_width_m(spec, f) for f in order[:-1]])
        self._tex_start = np.array([starts[order.index(face)] for face in FACES])
        self.seam_m = 2.0 * (spec.width_m + spec.depth_m)
        self._origin = np.array([face_point(spec, f, 0.0, 0.0) for f in FACES])
        self._along = np.array([face_direction(spec, f) for f in FACES])
        self._normal = np.array([face_normal(spec, f) for f in FACES])

    def snap(self, origin: np.ndarray, dirs: np.ndarray, t_mesh: np.ndarray, chart: np.ndarray) -> np.ndarray:
        """Exact ray parameters on the planes of the hit faces (the mesh is exact; this removes float32 error)."""
        faces = np.clip(chart, 0, 3)
        normal = self._normal[faces].T
        along_normal = ((self._origin[faces] - origin).T * normal).sum(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            side = along_normal / (dirs * normal).sum(axis=0)
        caps = _cap_t(origin, dirs, np.where(chart == CAP_TOP, self.spec.height_m, 0.0))
        return _refined(np.where(chart < CAP_TOP, side, caps), t_mesh)

    @staticmethod
    def scale_at(c2: np.ndarray) -> np.ndarray:
        """(n, 2) metres per unit of u_m and of height: a face is flat."""
        return np.ones((np.size(c2), 2))

    def locate(self, points: np.ndarray, chart: np.ndarray) -> SurfaceHits:
        """Surface coordinates of points (3, n) lying on the surface (the dtype of ``points`` is kept)."""
        faces = np.clip(chart, 0, 3)
        along = self._along[faces].T.astype(points.dtype)
        u = ((points - self._origin[faces].T) * along).sum(axis=0)
        z = points[2]
        hits = SurfaceHits(
            chart=chart, c1=u, c2=z.copy(), scale=np.ones((2, len(u)), points.dtype), e1=along,
            e2=np.stack([np.zeros_like(u), np.zeros_like(u), np.ones_like(u)]),
            normal=self._normal[faces].T.astype(points.dtype),
            tex=np.stack([self._tex_start[faces] + u, z]).astype(points.dtype))
        return _with_caps(points, chart, hits)

    def point(self, chart: int, c1: np.ndarray, c2: np.ndarray) -> np.ndarray:
        """ENU points at native coordinates on face ``FACES[chart]``."""
        return face_point(self.spec, FACES[chart], c1, c2)

    def tex_of(self, chart: int, c1: float, c2: float) -> tuple[float, float]:
        """Texture coordinates of a native point."""
        return float(self._tex_start[chart] + c1), c2

    def parse(self, point: list[float | str]) -> tuple[int, float, float]:
        """A scene point [face, u_m, h_m] as (chart, c1, c2); a round point is a ``ValueError``."""
        if len(point) != 3 or not isinstance(point[0], str):
            raise ValueError(f"{point} is not [face, u_m, h_m] (the structure is a box)")
        if point[0] not in FACES:
            raise ValueError(f"unknown face {point[0]!r} (faces: {', '.join(FACES)})")
        return FACES.index(point[0]), float(point[1]), float(point[2])

    def problem(self, chart: int, c1: float, c2: float) -> str | None:
        """Why a native point is off the structure, or None."""
        width = face_width_m(self.spec, FACES[chart])
        if not 0.0 <= c1 <= width:
            return f"u {c1} m is off the {FACES[chart]} face (0 to {width} m)"
        if not 0.0 <= c2 <= self.spec.height_m:
            return f"height {c2} m is off the structure (0 to {self.spec.height_m} m)"
        return None

    def location(self, chart: int, c1: float, c2: float) -> dict[str, float | str]:
        """The ``location`` object of the truth."""
        return {"face": FACES[chart], "u_m": round(c1, 5), "height_m": round(c2, 5)}


Chart = RoundChart | BoxChart


def chart_for(spec: CylinderSpec | FrustumSpec | BoxSpec) -> Chart:
    """The chart of a structure spec."""
    return BoxChart(spec) if isinstance(spec, BoxSpec) else RoundChart(spec)

"""Fit the job's structure (cylinder, frustum, box; axis vertical, design size known) to sparse points.

Pure numpy/scipy, no I/O. The points come roughly aligned to ENU already (from the
GPS similarity); the fit finds the small correction ``p' = c + s R (p - c) + (tx, ty, 0)``
that puts them on the design surface, whose axis is the ENU z axis through the origin:

- ``R`` tilts about the two horizontal axes (a round structure's surface does not
  change under a turn about its own axis, so yaw is fitted only for a box);
- ``s`` is the scale correction that the known radius or width pins down;
- ``tx, ty`` move the axis (the height is left to the GPS).

Gaussian priors (the GPS fit's own uncertainty on tilt, scale and position) keep
unobservable directions where the GPS put them, e.g. the scale and the position along
the face when only one face of a pier is seen. The uncertainty comes from a spatial
block bootstrap: SfM point errors are correlated over an image footprint, so resampling
single points would be optimistic. Each replicate also draws its prior centres from
the priors (a parametric bootstrap of the prior information), so a direction the points
do not fix keeps the prior's spread instead of reporting none.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from core.stats import mad_sigma
from geometry.specs import BoxSpec, CylinderSpec, FrustumSpec
from geometry.structures import box_frame_xy, radius_at
from reconstruction.similarity import Similarity

StructureSpec = CylinderSpec | FrustumSpec | BoxSpec


@dataclass(frozen=True)
class ShapeFit:
    """The correction that puts the points on the design surface, and how well it is known."""

    correction: Similarity
    """Applied after the GPS similarity: aligned points -> points on the design surface."""
    scale_sigma: float
    """1-sigma of the relative scale correction (block bootstrap)."""
    tilt_sigma_deg: float
    """1-sigma of the axis tilt correction, degrees."""
    residual_rms_m: float
    """RMS distance of the inlier points to the design surface after the correction."""
    inliers: int
    fits_yaw: bool
    """True for a box: its faces fix the turn about the vertical axis; a round surface does not."""


MIN_FIT_POINTS = 20
"""Fewer points on the seen design surface fit nothing (a face with fewer is not seen; with fewer in
all the GPS alignment stands, :func:`_no_fit`)."""


def _box_planes(spec: BoxSpec, points: np.ndarray) -> np.ndarray:
    """Signed distances (n, 4) of ENU points to the box's east, west, north and south face planes."""
    x, y = box_frame_xy(spec, points).T
    return np.stack([x - spec.width_m / 2.0, -x - spec.width_m / 2.0,
                     y - spec.depth_m / 2.0, -y - spec.depth_m / 2.0], axis=1)


def _surface_distance(spec: StructureSpec, points: np.ndarray, faces: np.ndarray | None = None) -> np.ndarray:
    """Signed distance (outside positive) of ENU points to the design surface.

    A box is taken as its face planes, unbounded, each point on the plane of its face
    in ``faces`` (fixed by :func:`_assign_faces`, so a point cannot hop to another plane
    during the fit). The faces' edges are left out on purpose: a point mismatched just
    past an edge, or an edge seen with a few millimetres of GPS offset, would otherwise
    pull the roll, scale and position along the face that a single face cannot fix;
    two adjacent faces still fix their corner line, two opposite ones the scale.
    """
    if isinstance(spec, BoxSpec):
        planes = _box_planes(spec, points)
        if faces is None:
            faces = np.argmin(np.abs(planes), axis=1)
        return np.take_along_axis(planes, faces[:, None], axis=1)[:, 0]
    return np.hypot(points[:, 0], points[:, 1]) - radius_at(spec, points[:, 2])


def _assign_faces(spec: BoxSpec, points: np.ndarray, min_extent: float = 0.1) -> np.ndarray:
    """Each point's face (0-3: east, west, north, south; -1: none) at the GPS alignment.

    The nearest plane, kept only where the face is seen: its points must spread along
    it over ``min_extent`` of the face's length. The column of points on a corner edge,
    or a few mismatched points, are no view of the neighbouring face, and a plane fitted
    to them alone would swing the roll about the face that is seen.
    """
    faces = np.argmin(np.abs(_box_planes(spec, points)), axis=1)
    x, y = box_frame_xy(spec, points).T
    along = np.where(faces < 2, y, x)
    for face in range(4):
        on_face = faces == face
        length = spec.depth_m if face < 2 else spec.width_m
        if on_face.sum() < MIN_FIT_POINTS or np.ptp(np.quantile(along[on_face], [0.05, 0.95])) < min_extent * length:
            faces[on_face] = -1
    return faces


def _correction(params: np.ndarray, pivot: np.ndarray, fits_yaw: bool) -> Similarity:
    tilt_x, tilt_y, yaw, log_scale, tx, ty = params if fits_yaw else (*params[:2], 0.0, *params[2:])
    rotation = Rotation.from_rotvec([tilt_x, tilt_y, yaw]).as_matrix()
    scale = math.exp(log_scale)
    return Similarity(scale, rotation, pivot - scale * rotation @ pivot + np.array([tx, ty, 0.0]))


def _solve(spec: StructureSpec, points: np.ndarray, faces: np.ndarray | None, pivot: np.ndarray, start: np.ndarray,
           fits_yaw: bool, prior_sigma: np.ndarray, point_sigma: float,
           prior_centre: np.ndarray | None = None) -> np.ndarray:
    """Robust least squares over the correction parameters (Cauchy on points, Gaussian priors).

    The Cauchy loss is applied to the point residuals only, as the residual
    ``sign(r) f sqrt(log(1 + (r/f)^2))`` whose square is scipy's Cauchy cost: robustified
    priors (scipy's ``loss`` acts on every residual) grow only logarithmically, too weak
    where a direction is unobservable, e.g. the scale when one pier face is seen. A
    redescending loss rather than soft-L1, whose pull grows without bound: a few hundred
    mismatched points then outweighed the priors and turned a one-face fit by 2 degrees.
    """
    prior_index = [0, 1, 3, 4, 5] if fits_yaw else [0, 1, 2, 3, 4]
    centre = np.zeros(len(prior_index)) if prior_centre is None else prior_centre
    f_scale = 3.0

    def residuals(params: np.ndarray) -> np.ndarray:
        correction = _correction(params, pivot, fits_yaw)
        # Distances in the input's units (divided by the scale): measured after the correction, the
        # points' own scatter shrinks with the scale, so chi^2 fell as s^2 and pulled every fit small.
        scaled = _surface_distance(spec, correction.apply(points), faces) / (correction.scale * point_sigma)
        robust = np.sign(scaled) * f_scale * np.sqrt(np.log1p((scaled / f_scale) ** 2))
        return np.concatenate([robust, (params[prior_index] - centre) / prior_sigma])

    return least_squares(residuals, start, x_scale="jac").x


def _subset(faces: np.ndarray | None, index: np.ndarray) -> np.ndarray | None:
    return None if faces is None else faces[index]


def _blocks(points: np.ndarray, count: int) -> np.ndarray:
    """Spatial block labels: a coarse grid over the two widest extents of the points."""
    centred = points - points.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    uv = centred @ vt[:2].T
    side = max(1, round(math.sqrt(count)))
    edges = [np.quantile(uv[:, k], np.linspace(0, 1, side + 1)[1:-1]) for k in range(2)]
    return np.searchsorted(edges[0], uv[:, 0]) * side + np.searchsorted(edges[1], uv[:, 1])


def _no_fit(prior_scale_sigma: float, prior_tilt_sigma_deg: float, fits_yaw: bool) -> ShapeFit:
    """No correction, and the GPS fit's own uncertainties: too few points lie on the design surface."""
    return ShapeFit(correction=Similarity.identity(), scale_sigma=prior_scale_sigma,
                    tilt_sigma_deg=prior_tilt_sigma_deg, residual_rms_m=0.0, inliers=0, fits_yaw=fits_yaw)


def fit_structure(spec: StructureSpec, points: np.ndarray, prior_scale_sigma: float, prior_tilt_sigma_deg: float,
                  prior_position_sigma_m: float = 1.0, max_points: int = 4000, bootstrap: int = 40,
                  seed: int = 0, pivot: np.ndarray | None = None) -> ShapeFit:
    """Fit the design surface of ``spec`` to ENU-aligned ``points`` (n, 3); see the module docstring.

    ``prior_*`` are the 1-sigma uncertainties of the GPS fit the points come from (scale:
    relative; tilt: degrees; position: metres, of the horizontal translation), each about
    ``pivot``: the correction turns and scales about it, and its prior keeps it in place. The
    GPS fit's errors are those of its fixes' weighted centroid, so that is the pivot to give;
    None takes the points' centroid. About the points, a turn the fit makes to put one pier face
    on its plane left the face where the GPS turn's error had swung it, along the face, which no
    point can see: 1-2 cm on random one-face scenes (the GPS turn's 1.3 degrees at 1.2 m).
    """
    rng = np.random.default_rng(seed)
    points = np.asarray(points, dtype=float)
    if len(points) > max_points:
        points = points[rng.choice(len(points), max_points, replace=False)]
    fits_yaw = isinstance(spec, BoxSpec)
    pivot = points.mean(axis=0) if pivot is None else np.asarray(pivot, dtype=float)
    tilt_sigma = math.radians(max(prior_tilt_sigma_deg, 1e-3))
    prior_sigma = np.array([tilt_sigma, tilt_sigma, max(prior_scale_sigma, 1e-5), max(prior_position_sigma_m, 1e-4),
                            max(prior_position_sigma_m, 1e-4)])
    start = np.zeros(6 if fits_yaw else 5)
    faces = _assign_faces(spec, points) if isinstance(spec, BoxSpec) else None
    seen = faces >= 0 if faces is not None else np.ones(len(points), dtype=bool)
    if seen.sum() < MIN_FIT_POINTS:
        return _no_fit(prior_scale_sigma, prior_tilt_sigma_deg, fits_yaw)
    # Passes that re-select the inliers (4 robust sigmas) and tighten the noise level, from the GPS
    # alignment's own spread, at least 2 cm (FINDINGS.md: a few centimetres off the design surface; a
    # short or noisy flight leaves more, and a fixed cut would then keep no point at all).
    start_distance = np.abs(_surface_distance(spec, points, faces))
    params, point_sigma = start, max(0.02, mad_sigma(start_distance[seen]))
    keep = seen & (start_distance < 4.0 * point_sigma)
    for _ in range(4):
        params = _solve(spec, points[keep], _subset(faces, keep), pivot, params, fits_yaw, prior_sigma, point_sigma)
        distance = _surface_distance(spec, _correction(params, pivot, fits_yaw).apply(points), faces)
        point_sigma = max(mad_sigma(distance[keep]), 1e-5)
        selected = seen & (np.abs(distance) < 4.0 * point_sigma)
        if selected.sum() < MIN_FIT_POINTS:
            break
        keep = selected
    inlier_points, inlier_faces = points[keep], _subset(faces, keep)
    correction = _correction(params, pivot, fits_yaw)
    residual = _surface_distance(spec, correction.apply(inlier_points), inlier_faces)
    labels = _blocks(inlier_points, count=16)
    block_ids = np.unique(labels)
    scales, tilts = [], []
    for _ in range(bootstrap):
        chosen = np.concatenate([np.flatnonzero(labels == b) for b in rng.choice(block_ids, len(block_ids))])
        replicate = _solve(spec, inlier_points[chosen], _subset(inlier_faces, chosen), pivot, params, fits_yaw,
                           prior_sigma, point_sigma, prior_centre=rng.normal(0.0, prior_sigma))
        scales.append(math.exp(replicate[3 if fits_yaw else 2] - params[3 if fits_yaw else 2]) - 1.0)
        tilts.append(math.degrees(math.hypot(replicate[0] - params[0], replicate[1] - params[1])))
    return ShapeFit(correction=correction, scale_sigma=float(np.std(scales)),
                    tilt_sigma_deg=float(np.sqrt(np.mean(np.square(tilts)))),
                    residual_rms_m=float(np.sqrt(np.mean(residual ** 2))), inliers=int(keep.sum()),
                    fits_yaw=fits_yaw)

"""Measure the cracks of one binocular pair in metres: ``towerscan pair LEFT RIGHT --rig rig.yaml -o OUT/``.

The method of seed 000 ("binocular vision-based crack measurement"), on this project's segmenter:

1. the left image is segmented as ``towerscan segment`` does (:func:`segmentation.segment.segment_image`:
   grid CNN, Otsu refinement, skeleton, width feature pairs);
2. SIFT features of both images are matched (Lowe's ratio test), undistorted and triangulated with the
   rig (``P_left = K_l [I | 0]``, ``P_right = K_r [R | t]``);
3. the crack's surface is a plane ``n · X = d`` found by RANSAC over triples of triangulated matches (seed 000:
   three points span a plane, the one with most points near it wins) and refitted by least squares on its
   inliers (the smallest singular vector of the centred inliers); along the crack, local planes (the same
   fit on the matches near each skeleton point) follow a curved surface, the global plane standing in where
   too few matches are near;
4. every skeleton point and both edge points of every width pair are centrally projected onto their plane:
   the ray from the left optical centre through the undistorted pixel, ``X = (d / (n · r)) r`` (seed 000's
   intersection of the viewing ray with the crack plane, re-derived: its equations were lost in extraction);
5. length = cumulative 3-D distance along the skeleton, width = 3-D distance between a pair's two edge points
   (seed 000), written as ``cracks.json`` (``towerscan.cracks/1``, ``frame: "camera"``: the left camera's
   frame, metres, x right, y down, z forward); skeleton pieces that meet at a junction, or face each other
   across a gap the segmentation left, are one crack (:mod:`stereo.strands`), and its max width is that of
   its widest stretch of 10 GSD (:func:`sustained_max_along`).

Pixel conventions: features use COLMAP's (pixel centre at +0.5), OpenCV's calibration its own (centre at
integer coordinates); skeleton and edge points are shifted by −0.5 before they are undistorted.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import cv2
import numpy as np
from pydantic import Field
from scipy.spatial import cKDTree

from core.atomic import write_json_atomic
from core.errors import UserError
from core.models import Strict
from geometry.polylines import SUSTAINED_HELD, SUSTAINED_RUN_GSD, arc_length, resample, sustained_max
from segmentation.io import read_gray
from segmentation.model import fuse_for_inference, load_checkpoint, resolve_device
from segmentation.segment import SegmentConfig, segment_image
from segmentation.skeleton import Segment
from segmentation.tiling import GridGeometry
from segmentation.widths import WidthPair
from stereo.rig import Rig, RigCamera, read_rig
from stereo.strands import GapRule, MeasuredPath, Strand, crack_strands

CRACKS_SCHEMA = "towerscan.cracks/1"
CRACKS_JSON = "cracks.json"
COLMAP_TO_OPENCV_PX = -0.5
"""Shift from COLMAP pixel coordinates (the features') to OpenCV's (the calibration's)."""
EDGE_SIGMA_PX = 0.25
"""One-sigma error of a sub-pixel edge point (the width profile's half-contrast crossing), for the width
uncertainty: two edges, so a width's pixel error is √2 times it."""


class PairOptions(Strict):
    """How a binocular pair is measured: segmentation, matching, the surface's planes, the measures."""

    segment: SegmentConfig = SegmentConfig()
    """The left image's segmentation, as ``towerscan segment`` would run it."""
    match_scale: Annotated[float, Field(gt=0, le=1)] = 0.5
    """SIFT runs on the images scaled by this: the plane needs many matches, not full-resolution ones (a
    least-squares plane over thousands of matches averages their error), and a 5-MP pair matches in a
    quarter of the time."""
    equalise: bool = True
    """Local contrast equalisation (CLAHE) before SIFT: concrete is a low-contrast texture (the simulator's
    rig pair: a gray spread of 0.036), where SIFT's contrast threshold keeps 9 keypoints at half scale and
    4557 after it."""
    max_features: Annotated[int, Field(ge=100)] = 8000
    ratio: Annotated[float, Field(gt=0, lt=1)] = 0.75
    """Lowe's ratio test: best over second-best descriptor distance below this."""
    min_matches: Annotated[int, Field(ge=3)] = 30
    """Fewer matches that triangulate in front of both cameras mean the images do not overlap."""
    max_reprojection_px: Annotated[float, Field(gt=0)] = 2.0
    """A triangulated match whose reprojection in either image is further off (full-resolution pixels) is a
    false match."""
    ransac_iterations: Annotated[int, Field(ge=1)] = 500
    inlier_disparity_px: Annotated[float, Field(gt=0)] = 2.0
    """RANSAC's inlier distance, as a disparity error: a point at depth z is on the plane within
    ``px · z² / (f · b)`` (the depth error of ``px`` pixels of disparity; f focal length, b baseline), so the
    threshold follows the triangulation's own accuracy at every distance."""
    local_planes: bool = True
    """Project onto local planes along the crack (curved surfaces); false: the global plane everywhere."""
    local_radius: Annotated[float, Field(gt=0)] = 0.1
    """Radius of a local plane's neighbourhood as a fraction of the distance to the surface: 0.1 is 10 cm at
    1 m, where a 2-m tower radius bends the surface by 2.5 mm (r² / 2R), below the plane's residual. In the
    image the radius is this fraction of the focal length, whatever the distance."""
    min_local_matches: Annotated[int, Field(ge=3)] = 12
    """Fewest matches a local plane is fitted to; below it the global plane is used."""
    smooth_window: Annotated[int, Field(ge=1)] = 7
    """Moving average along the skeleton before it is projected: an 8-connected pixel path zig-zags, and its
    length through the pixel centres is up to 8 % too long on a straight crack at 22.5°."""
    max_width_run_gsd: Annotated[float, Field(gt=0)] = SUSTAINED_RUN_GSD
    """The max width is that of the widest stretch of crack this many ground pixels long (GSD: depth over the
    focal length, along the path): the flight pipeline's run (``geometry.polylines.SUSTAINED_RUN_GSD``), ten
    independent profiles whatever the distance."""
    max_width_held: Annotated[float, Field(gt=0, le=1)] = SUSTAINED_HELD
    """A stretch's width is the width it holds along this share of its length (``SUSTAINED_HELD``, the
    flight's too): a wide spot must cover four fifths of the run to set the max."""
    gaps: GapRule | None = GapRule()
    """Skeleton pieces in line across a gap are one crack (:mod:`stereo.strands`); None: junctions only."""
    seed: int = 0
    """RANSAC's random seed: the same pair gives the same plane."""


@dataclass(frozen=True)
class Plane:
    """``n · X = d`` in the left camera's frame (unit ``n`` facing the camera, ``d > 0`` its distance, metres)."""

    normal: np.ndarray
    distance_m: float

    @staticmethod
    def fit(points: np.ndarray) -> Plane:
        """Least-squares plane of (N ≥ 3, 3) points: through their centroid, normal the smallest singular vector."""
        centroid = points.mean(axis=0)
        normal = np.linalg.svd(points - centroid, full_matrices=False)[2][2]
        return Plane.facing_camera(normal, float(normal @ centroid))

    @staticmethod
    def facing_camera(normal: np.ndarray, distance: float) -> Plane:
        """The plane with its normal turned so that its distance from the optical centre is positive."""
        return Plane(-normal, -distance) if distance < 0 else Plane(normal, distance)

    def residuals(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distances of (N, 3) points from the plane, metres."""
        return np.abs(points @ self.normal - self.distance_m)


@dataclass(frozen=True)
class Surface:
    """The crack's surface as the matches measured it."""

    plane: Plane
    points: np.ndarray
    """Every triangulated match (N, 3), metres."""
    pixels: np.ndarray
    """Their undistorted left pixels (N, 2), OpenCV's convention."""
    inliers: np.ndarray
    """The global plane's inliers (bool, N)."""
    thresholds_m: np.ndarray
    """Each match's inlier distance (N)."""

    @property
    def rms_mm(self) -> float:
        """RMS distance of the inliers from the global plane, mm."""
        return float(np.sqrt(np.mean(self.plane.residuals(self.points[self.inliers]) ** 2)) * 1000.0)


def _read_pair_image(path: Path, rig: Rig, rig_path: Path) -> np.ndarray:
    """Gray float32 of one image of the pair; unreadable or of another size than the rig's is a UserError."""
    gray = read_gray(Path(path))
    size = (gray.shape[1], gray.shape[0])
    if size != tuple(rig.image_size):
        raise UserError(f"{path}: {size[0]}x{size[1]} px, but {rig_path} is for a "
                        f"{rig.image_size[0]}x{rig.image_size[1]} camera")
    return gray


def sift_matches(left: np.ndarray, right: np.ndarray, options: PairOptions) -> tuple[np.ndarray, np.ndarray]:
    """SIFT matches passing the ratio test: (left pixels (N, 2), right pixels (N, 2)), OpenCV's convention."""
    sift = cv2.SIFT_create(nfeatures=options.max_features)
    found = []
    for gray in (left, right):
        if options.match_scale < 1:  # scaled first: a quarter of the pixels to convert
            gray = cv2.resize(gray, None, fx=options.match_scale, fy=options.match_scale, interpolation=cv2.INTER_AREA)
        image = np.clip(gray * 255.0, 0, 255).astype(np.uint8)
        if options.equalise:
            image = cv2.createCLAHE(clipLimit=3.0, tileGridSize=(8, 8)).apply(image)
        found.append(sift.detectAndCompute(image, None))
    (kp_left, desc_left), (kp_right, desc_right) = found
    if desc_left is None or desc_right is None or len(kp_left) < 2 or len(kp_right) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    matcher = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    good = [m for m, n in (pair for pair in matcher.knnMatch(desc_left, desc_right, k=2) if len(pair) == 2)
            if m.distance < options.ratio * n.distance]

    def full_resolution(keypoints: list, indices: list[int]) -> np.ndarray:
        # Resizing by s maps pixel centres x → (x + 0.5) s − 0.5 (OpenCV's centres at integers); undo it.
        xy = np.array([keypoints[i].pt for i in indices], dtype=float).reshape(-1, 2)
        return (xy + 0.5) / options.match_scale - 0.5

    return (full_resolution(kp_left, [m.queryIdx for m in good]),
            full_resolution(kp_right, [m.trainIdx for m in good]))


def ideal_pixels(pixels: np.ndarray, camera: RigCamera) -> np.ndarray:
    """Undistorted pixels (N, 2) of distorted ones, same K (OpenCV's convention)."""
    if len(pixels) == 0:
        return np.zeros((0, 2))
    matrix = camera.matrix
    return cv2.undistortPoints(pixels.reshape(-1, 1, 2).astype(np.float64), matrix, camera.distortion,
                               P=matrix).reshape(-1, 2)


def triangulate(left_px: np.ndarray, right_px: np.ndarray, rig: Rig,
                max_reprojection_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangulated matches in front of both cameras and reprojecting within ``max_reprojection_px``:
    (points (N, 3) in the left frame, their undistorted left pixels (N, 2))."""
    ideal_left, ideal_right = ideal_pixels(left_px, rig.left), ideal_pixels(right_px, rig.right)
    if len(ideal_left) == 0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    rotation, translation = rig.rotation, rig.translation.reshape(3, 1)
    projection_left = rig.left.matrix @ np.hstack([np.eye(3), np.zeros((3, 1))])
    projection_right = rig.right.matrix @ np.hstack([rotation, translation])
    homogeneous = cv2.triangulatePoints(projection_left, projection_right, ideal_left.T, ideal_right.T)
    points = (homogeneous[:3] / homogeneous[3]).T
    in_right = points @ rotation.T + translation.ravel()
    keep = (points[:, 2] > 0) & (in_right[:, 2] > 0)
    for projection, ideal in ((projection_left, ideal_left), (projection_right, ideal_right)):
        reprojected = np.hstack([points, np.ones((len(points), 1))]) @ projection.T
        with np.errstate(divide="ignore", invalid="ignore"):
            error = np.linalg.norm(reprojected[:, :2] / reprojected[:, 2:] - ideal, axis=1)
        keep &= error < max_reprojection_px
    return points[keep], ideal_left[keep]


def ransac_plane(points: np.ndarray, thresholds_m: np.ndarray, iterations: int,
                 rng: np.random.Generator) -> np.ndarray:
    """The inliers (bool, N) of the plane through three of the points that has the most points near it.

    Seed 000: a plane through each random triple of triangulated matches, scored by its inliers; all
    triples are scored together (vectorised), a few hundred at a time to bound the memory."""
    best = np.zeros(len(points), dtype=bool)
    triples = rng.integers(0, len(points), size=(iterations, 3))
    for start in range(0, iterations, 200):
        a, b, c = (points[triples[start:start + 200, k]] for k in range(3))
        normals = np.cross(b - a, c - a)
        norms = np.linalg.norm(normals, axis=1)
        usable = norms > 1e-12  # a repeated or collinear triple spans no plane
        normals = normals[usable] / norms[usable, None]
        offsets = np.einsum("ij,ij->i", normals, a[usable])
        inliers = np.abs(points @ normals.T - offsets) < thresholds_m[:, None]
        if inliers.size:
            winner = int(np.argmax(inliers.sum(axis=0)))
            if inliers[:, winner].sum() > best.sum():
                best = inliers[:, winner]
    return best


def fit_surface(points: np.ndarray, pixels: np.ndarray, rig: Rig, options: PairOptions) -> Surface:
    """The global plane of the triangulated matches: RANSAC over triples, then least squares on the inliers
    (twice: the refitted plane's inliers are refitted once more). Fewer than three inliers is a UserError."""
    focal_px = float(rig.left.matrix[0, 0])
    thresholds = options.inlier_disparity_px * points[:, 2] ** 2 / (focal_px * rig.baseline_m)
    inliers = ransac_plane(points, thresholds, options.ransac_iterations, np.random.default_rng(options.seed))
    if inliers.sum() < 3:
        raise UserError(f"fewer than 3 matches on the surface ({int(inliers.sum())} of {len(points)} "
                        "triangulated matches lie on one plane)")
    plane = Plane.fit(points[inliers])
    refitted = plane.residuals(points) < thresholds
    if refitted.sum() >= 3:
        inliers = refitted
        plane = Plane.fit(points[inliers])
    return Surface(plane, points, pixels, inliers, thresholds)


def _fit_sets(points: np.ndarray, sets: np.ndarray, members: np.ndarray, count: int
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares planes of ``count`` sets of points at once, set ``k`` being ``points[members[sets == k]]``:
    (normals (count, 3), distances (count,), sizes (count,)), each normal the eigenvector of its set's covariance
    with the smallest eigenvalue (the smallest singular vector of :meth:`Plane.fit`), turned to face the camera.
    Sets of fewer than three points get a zero normal."""
    origin = points.mean(axis=0)  # centred, so that the covariance's sums do not cancel at a metre's distance
    chosen = points[members] - origin
    sizes = np.bincount(sets, minlength=count).astype(float)
    safe = np.maximum(sizes, 1.0)
    centroid = np.stack([np.bincount(sets, chosen[:, i], count) for i in range(3)], axis=1) / safe[:, None]
    moments = np.empty((count, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            moments[:, i, j] = moments[:, j, i] = np.bincount(sets, chosen[:, i] * chosen[:, j], count) / safe
    covariance = moments - centroid[:, :, None] * centroid[:, None, :]
    normals = np.linalg.eigh(covariance)[1][:, :, 0]
    normals[sizes < 3] = 0.0
    distances = np.einsum("ij,ij->i", normals, centroid + origin)
    flip = distances < 0
    normals[flip], distances[flip] = -normals[flip], -distances[flip]
    return normals, distances, sizes


def local_planes(surface: Surface, ideal_px: np.ndarray, rig: Rig, options: PairOptions) -> list[Plane]:
    """The plane to project each undistorted left pixel (N, 2) onto: the least-squares plane of the matches
    within ``local_radius`` of it (one pass rejecting those off it by more than their inlier distance, then
    refitted), or the global plane where fewer than ``min_local_matches`` remain. All the pixels' planes are
    fitted at once (a 5-MP crack's 2000 skeleton points one by one took 0.7 s)."""
    if not options.local_planes or len(ideal_px) == 0:
        return [surface.plane] * len(ideal_px)
    # A radius of ``local_radius`` times the distance is ``local_radius`` times the focal length in pixels.
    radius_px = options.local_radius * float(rig.left.matrix[0, 0])
    near = cKDTree(ideal_px).sparse_distance_matrix(cKDTree(surface.pixels), radius_px, output_type="ndarray")
    sets, members = near["i"].astype(int), near["j"].astype(int)
    enough = np.bincount(sets, minlength=len(ideal_px)) >= options.min_local_matches
    normals, distances, _ = _fit_sets(surface.points, sets, members, len(ideal_px))
    residuals = np.abs(np.einsum("ij,ij->i", surface.points[members], normals[sets]) - distances[sets])
    kept = residuals < surface.thresholds_m[members]
    normals, distances, sizes = _fit_sets(surface.points, sets[kept], members[kept], len(ideal_px))
    local = enough & (sizes >= options.min_local_matches)
    return [Plane(normals[k], float(distances[k])) if local[k] else surface.plane for k in range(len(ideal_px))]


def central_projection(ideal_px: np.ndarray, camera: RigCamera, planes: list[Plane]) -> np.ndarray:
    """Points (N, 3) where the rays from the left optical centre through undistorted pixels (N, 2) meet their
    planes: ``X = (d / (n · r)) r``, r = K⁻¹ (u, v, 1) (seed 000's central projection onto the crack plane)."""
    if len(ideal_px) == 0:
        return np.zeros((0, 3))
    rays = np.hstack([ideal_px, np.ones((len(ideal_px), 1))]) @ np.linalg.inv(camera.matrix).T
    normals = np.array([p.normal for p in planes])
    distances = np.array([p.distance_m for p in planes])
    along = distances / np.einsum("ij,ij->i", rays, normals)
    return rays * along[:, None]


def smooth_path(pixels: np.ndarray, window: int) -> np.ndarray:
    """Moving average along a path (N, 2), its ends kept, the window shrunk near them."""
    if len(pixels) <= 2 or window <= 1:
        return pixels.astype(float)
    half = window // 2
    kernel_sum = np.concatenate([[np.zeros(2)], np.cumsum(pixels.astype(float), axis=0)])
    index = np.arange(len(pixels))
    reach = np.minimum(half, np.minimum(index, len(pixels) - 1 - index))
    return (kernel_sum[index + reach + 1] - kernel_sum[index - reach]) / (2 * reach + 1)[:, None]


def unit_tangents(points: np.ndarray) -> np.ndarray:
    """Unit tangents (N, 3) of a polyline (N, 3) by central differences (one-sided at the ends); zero where it
    has no length."""
    if len(points) < 2:
        return np.zeros_like(points, dtype=float)
    gradient = np.gradient(points, axis=0)
    norms = np.linalg.norm(gradient, axis=1, keepdims=True)
    return np.divide(gradient, norms, out=np.zeros_like(gradient), where=norms > 0)


def measure_path(segment: Segment, pairs: list[WidthPair], surface: Surface, rig: Rig,
                 options: PairOptions) -> MeasuredPath:
    """Project one segment's smoothed skeleton and its width pairs' edges onto the surface; widths at the
    skeleton points from the pairs' 3-D edge distances (seed 000), by arc length."""
    path_px = smooth_path(segment.pixels[:, ::-1] + 0.5, options.smooth_window)  # (row, col) → COLMAP (x, y)
    ideal = ideal_pixels(path_px + COLMAP_TO_OPENCV_PX, rig.left)
    points = central_projection(ideal, rig.left, local_planes(surface, ideal, rig, options))
    arc = arc_length(points)
    gsd = points[:, 2] / float(rig.left.matrix[0, 0]) * 1000.0
    if not pairs:
        return MeasuredPath(points, np.zeros(len(points)), path_px, gsd, False)
    centres = np.array([p.skeleton_px for p in pairs], dtype=float)
    edges = np.array([p.edge_px for p in pairs], dtype=float).reshape(-1, 2)
    ideal_centres = ideal_pixels(centres + COLMAP_TO_OPENCV_PX, rig.left)
    centre_planes = local_planes(surface, ideal_centres, rig, options)
    edge_points = central_projection(ideal_pixels(edges + COLMAP_TO_OPENCV_PX, rig.left), rig.left,
                                     [plane for plane in centre_planes for _ in range(2)])
    # Each pair sits on a skeleton pixel: its station along the path is that of the nearest skeleton point.
    nearest = cKDTree(path_px).query(centres)[1]
    station = arc[nearest]
    # A profile runs along the normal to the skeleton in the image, which on a surface at an angle to the image
    # (or where the profile's own tangent is off) is not the crack's normal on the surface: the width is the
    # part of the edge-to-edge step across the crack's 3-D tangent there (seed 000 takes the whole step).
    step = edge_points[0::2] - edge_points[1::2]
    tangent = unit_tangents(points)[nearest]
    step -= np.einsum("ij,ij->i", step, tangent)[:, None] * tangent
    widths_mm = np.linalg.norm(step, axis=1) * 1000.0
    order = np.argsort(station, kind="stable")
    return MeasuredPath(points, np.interp(arc, station[order], widths_mm[order]), path_px, gsd, True)


RUN_SAMPLES = 20
"""Width samples per run of :func:`sustained_max_along` (its resolution along the crack: a twentieth of the run)."""


def sustained_max_along(arc_mm: np.ndarray, widths: np.ndarray, run_mm: float, held: float) -> float:
    """:func:`geometry.polylines.sustained_max` of widths (N) at uneven stations ``arc_mm`` (N, increasing)
    along a path: resampled evenly along it first, so that a stretch weighs the crack by length, not by how
    closely the skeleton's points lie (a diagonal step is 1.4 px)."""
    if len(widths) == 0:
        return 0.0
    if arc_mm[-1] <= run_mm:
        return float(np.quantile(widths, 1.0 - held))  # the whole path is one stretch
    _, even = resample(np.asarray(arc_mm, dtype=float)[:, None], widths, run_mm / RUN_SAMPLES)
    return sustained_max(even, arc_mm[-1] / (len(even) - 1), run_mm, held)


def orientation(polyline_m: np.ndarray, branched: bool) -> str:
    """vertical / horizontal / diagonal from the main path's principal direction against the camera's vertical
    (its y axis: a rig held level), within 30°; branched where the crack has branches."""
    if branched:
        return "branched"
    if len(polyline_m) < 2:
        return "diagonal"
    direction = np.linalg.svd(polyline_m - polyline_m.mean(axis=0), full_matrices=False)[2][0]
    from_vertical = math.degrees(math.atan2(math.hypot(direction[0], direction[2]), abs(direction[1])))
    if from_vertical <= 30.0:
        return "vertical"
    return "horizontal" if from_vertical >= 60.0 else "diagonal"


def grid_confidence(pixels: np.ndarray, probs: np.ndarray, geometry: GridGeometry) -> float:
    """Mean CNN grid confidence of the cells under the skeleton pixels (COLMAP's convention)."""
    cols = np.clip(np.floor((pixels[:, 0] - geometry.origin_px[0]) / geometry.cell_px[0]), 0, geometry.cols - 1)
    rows = np.clip(np.floor((pixels[:, 1] - geometry.origin_px[1]) / geometry.cell_px[1]), 0, geometry.rows - 1)
    return float(np.mean(probs[rows.astype(int), cols.astype(int)]))


def _path_record(strand: Strand) -> dict[str, list]:
    """A strand's polyline (metres and left-image pixels) and widths, as ``cracks.json`` writes a path."""
    return {"polyline_m": np.round(strand.polyline_m, 6).tolist(), "widths_mm": np.round(strand.widths_mm, 4).tolist(),
            "polyline_px": np.round(strand.polyline_px, 2).tolist()}


def crack_record(crack_id: str, strands: list[Strand], confidence: float, surface: Surface, left_name: str,
                 options: PairOptions) -> dict[str, Any]:
    """One ``cracks.json`` entry from the crack's strands (main path first), as
    :func:`projection.measure.crack_record` fills one, in the left camera's frame."""
    main, branches = strands[0], strands[1:]
    pieces = [piece for strand in strands for piece in strand.pieces]
    # Seed 000's length: the sum of the 3-D distances between consecutive skeleton points, over every path,
    # and the bridges across the gaps where a crack's pieces are in line (as the flight pipeline counts them).
    length = float(sum(strand.length_mm for strand in strands))
    bridged = float(sum(strand.bridged_mm for strand in strands))
    measured = [(p, arc_length(p.polyline_m) * 1000.0) for p in pieces if p.has_widths]
    areas = [float(np.sum(np.diff(arc) * (p.widths_mm[1:] + p.widths_mm[:-1]) / 2.0)) for p, arc in measured]
    samples = np.concatenate([p.widths_mm for p, _ in measured]) if measured else np.zeros(1)
    # Each piece on its own: no profile measured a bridge, and a run across one would join two stretches' widths.
    max_width = max((sustained_max_along(arc, p.widths_mm, options.max_width_run_gsd * float(np.median(p.gsd_mm)),
                                   options.max_width_held)
                     for p, arc in measured), default=0.0)
    middle = main.polyline_m[len(main.polyline_m) // 2]
    gsd_mm = float(np.median(np.concatenate([p.gsd_mm for p in pieces])))
    # A width's error: its two edges' pixel error at this distance and the plane's own, relative (a plane off
    # by its residual scales every distance on it by residual / distance), in quadrature.
    uncertainty = math.hypot(math.sqrt(2.0) * EDGE_SIGMA_PX * gsd_mm,
                             max_width * surface.rms_mm / (surface.plane.distance_m * 1000.0))
    below = bool(max_width < gsd_mm)
    widths_length = length - bridged
    return {
        "id": crack_id,
        "length_mm": round(length, 3),
        "max_width_mm": round(max_width, 4),
        "mean_width_mm": round(sum(areas) / widths_length, 4) if widths_length > 0 and areas else round(max_width, 4),
        "median_width_mm": round(float(np.median(samples)), 4),
        "p95_width_mm": round(float(np.percentile(samples, 95)), 4),
        "area_mm2": round(sum(areas), 3),
        "bridged_mm": round(bridged, 3),
        **_path_record(main),
        "branches": [_path_record(strand) for strand in branches],
        "location": {"azimuth_deg": round(math.degrees(math.atan2(middle[0], middle[2])), 4),
                     "height_m": round(float(-middle[1]), 5)},
        "orientation": orientation(main.polyline_m, bool(branches)),
        "images": [left_name],
        "confidence": round(confidence, 3),
        "width_uncertainty_mm": round(uncertainty, 4),
        "below_resolution": below,
        **({"width_upper_bound_mm": round(gsd_mm, 4)} if below else {}),
        "gsd_mm": round(gsd_mm, 4),
        "distance_m": round(float(np.median(np.concatenate([p.polyline_m[:, 2] for p in pieces]))), 5),
    }


def _segment_left(gray: np.ndarray, config: SegmentConfig) -> tuple[np.ndarray, GridGeometry, list[Segment],
                                                                      list[list[WidthPair]]]:
    """The left image segmented as ``towerscan segment`` does: (grid, its geometry, segments, width pairs)."""
    model = None
    if config.mode == "cnn":
        if not Path(config.weights).exists():
            raise UserError(f"{config.weights}: model weights not found")
        model = fuse_for_inference(load_checkpoint(config.weights)[0])
    probs, geometry, _, segments, pairs, _, _ = segment_image(gray, model, config, resolve_device(config.device))
    return probs, geometry, segments, pairs


def pair_surface(left: Path, right: Path, left_gray: np.ndarray, right_gray: np.ndarray, rig: Rig,
                 options: PairOptions) -> tuple[Surface, int]:
    """The surface of the pair ``left``, ``right`` (files, for the messages; their gray pixels): (the surface,
    how many SIFT matches passed the ratio test). No overlap (fewer than ``min_matches`` triangulated matches)
    or fewer than three matches on one plane is a UserError."""
    left_px, right_px = sift_matches(left_gray, right_gray, options)
    points, ideal_left = triangulate(left_px, right_px, rig, options.max_reprojection_px)
    if len(points) < options.min_matches:
        raise UserError(f"{left.name} and {right.name} do not overlap: {len(points)} matches triangulate "
                        f"({len(left_px)} passed the ratio test); need at least {options.min_matches}")
    return fit_surface(points, ideal_left, rig, options), len(left_px)


def _timed(function: Callable[..., Any], *args: Any) -> tuple[Any, float]:
    """``function(*args)`` and its wall time in seconds."""
    started = time.monotonic()
    return function(*args), time.monotonic() - started


def measure_pair(left: Path, right: Path, rig_path: Path, out_dir: Path, options: PairOptions | None = None) -> Path:
    """Measure the cracks of the pair (LEFT, RIGHT) with the rig of ``rig_path``; writes and returns
    ``out_dir/cracks.json``.

    No overlap (fewer than ``min_matches`` triangulated matches), fewer than three matches on one plane,
    unreadable images, images of another size than the rig's, or a rig file of another schema are one-line
    :class:`UserError`s.
    """
    options = options or PairOptions()
    left, right, rig_path = Path(left), Path(right), Path(rig_path)
    started = time.monotonic()
    rig = read_rig(rig_path)
    left_gray = _read_pair_image(left, rig, rig_path)
    right_gray = _read_pair_image(right, rig, rig_path)
    t_read = time.monotonic()
    # The surface (SIFT, triangulation, planes: one core) runs beside the left image's segmentation (the
    # network's threads, then the refinement's one): on two cores the first hides in the second. A pair that
    # does not overlap is refused when both are done.
    with ThreadPoolExecutor(max_workers=1) as pool:
        surface_job = pool.submit(_timed, pair_surface, left, right, left_gray, right_gray, rig, options)
        probs, geometry, segments, pairs = _segment_left(left_gray, options.segment)
        t_segment = time.monotonic()
        (surface, ratio_matches), surface_s = surface_job.result()
    cracks = []
    cracks = []
    paths = [measure_path(segment, segment_pairs, surface, rig, options)
             for segment, segment_pairs in zip(segments, pairs, strict=True)]
    for number, strands in enumerate(crack_strands(segments, paths, options.gaps), start=1):
        confidence = (grid_confidence(np.concatenate([s.polyline_px for s in strands]), probs, geometry)
                      if options.segment.mode == "cnn" else 1.0)
        cracks.append(crack_record(f"C-{number:03d}", strands, confidence, surface, left.name, options))
    plane = surface.plane
    document = {
        "schema": CRACKS_SCHEMA,
        "frame": "camera",
        "gsd_mm": round(plane.distance_m / float(rig.left.matrix[0, 0]) * 1000.0, 4),
        "images": {"left": left.name, "right": right.name},
        "image_size": list(rig.image_size),
        "rig": {"path": str(rig_path), "baseline_m": round(rig.baseline_m, 6), "rms_px": rig.rms_px},
        "surface": {
            "normal": np.round(plane.normal, 6).tolist(),
            "distance_m": round(plane.distance_m, 5),
            "axis_distance_m": round(plane.distance_m / abs(float(plane.normal[2])), 5),
            "tilt_deg": round(math.degrees(math.acos(min(1.0, abs(float(plane.normal[2]))))), 3),
            "rms_mm": round(surface.rms_mm, 4),
            "inliers": int(surface.inliers.sum()),
            "matches": int(len(surface.points)),
            "ratio_matches": ratio_matches,
            "local_planes": options.local_planes,
        },
        "cracks": cracks,
        # The surface's time overlaps the segmentation's (they run at once): the total is not their sum.
        "timings_s": {"read": round(t_read - started, 3), "surface": round(surface_s, 3),
                      "segmentation": round(t_segment - t_read, 3), "total": round(time.monotonic() - started, 3)},
    }
    return write_json_atomic(Path(out_dir) / CRACKS_JSON, document)

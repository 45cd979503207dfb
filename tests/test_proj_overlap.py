"""projection.overlap: the exact overlap through the mesh against analytic truth, and a homography's parallax.

Scenes: the reconstruction tests' textured cylinder (r = 1.75 m) seen at 0.7 m standoff
(close range, where a homography cannot hold), and a flat wall, where it must.
"""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import pycolmap
import pytest

from geometry.optics import Intrinsics, Pose, pose_from_attitude
from projection import surf
from projection.matching import estimate_overlap, overlap_polygon, warp_points
from projection.overlap import (
    exact_overlap,
    grid_pixels,
    homography_disagreement,
    polygon_mask,
    region_hausdorff_px,
    transfer,
)
from projection.raycast import MeshCaster, PosedCamera
from tests.test_proj_raycast import cylinder_t
from tests.test_recon_synth import RADIUS, intrinsics, render, texture, tower_pose

STRIDE = 4


def posed(intr: Intrinsics, pose: Pose) -> PosedCamera:
    camera = pycolmap.Camera(model=intr.model, width=intr.width, height=intr.height, params=intr.colmap_params())
    return PosedCamera(camera, np.column_stack([pose.rotation, pose.translation]))


@pytest.fixture(scope="module")
def tower() -> MeshCaster:
    """The textured cylinder as a mesh, 0-3 m high, 4000 facets (chords within 6e-7 m of the circle)."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=RADIUS, height=3.0, resolution=4000, split=6)
    mesh.translate([0.0, 0.0, 1.5])
    return MeshCaster(np.asarray(mesh.vertices), np.asarray(mesh.triangles))


def truth_mask(this: PosedCamera, neighbour: PosedCamera, limit_deg: float) -> np.ndarray:
    """Analytic overlap on this image's grid: circle hit, inside the neighbour's frame, facing it within the limit."""
    xy, shape = grid_pixels(this.size, STRIDE)
    d = this.ray_directions(xy)
    points = this.centre + cylinder_t(this.centre, d, RADIUS)[:, None] * d
    normals = np.column_stack([points[:, :2] / RADIUS, np.zeros(len(points))])
    seen_here = np.einsum("ij,ij->i", normals, -d) > np.cos(np.radians(limit_deg))
    to_neighbour = neighbour.centre - points
    cos = np.einsum("ij,ij->i", normals, to_neighbour) / np.linalg.norm(to_neighbour, axis=1)
    uv, depth = neighbour.project(points)
    w, h = neighbour.size
    framed = (depth > 0) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] <= w) & (uv[:, 1] <= h)
    return (seen_here & framed & (cos > np.cos(np.radians(limit_deg)))).reshape(shape)


@pytest.mark.parametrize(("azimuth", "height"), [(12.0, 1.5), (0.0, 1.75), (20.0, 1.6)])
def test_exact_overlap_matches_the_analytic_one(tower, azimuth, height):
    intr = intrinsics((320, 240))
    this, neighbour = posed(intr, tower_pose(0.0, 1.5)), posed(intr, tower_pose(azimuth, height))
    exact = exact_overlap(this, neighbour, tower, stride=STRIDE)
    truth = truth_mask(this, neighbour, tower.grazing_limit_deg)
    assert 0.2 < exact.fraction < 0.9
    assert (exact.mask != truth).sum() <= 3  # cells whose centre is within mesh faceting of the frame's edge
    # contains() reads the same cells for any pixel, and nothing outside the image.
    xy, _ = grid_pixels(this.size, STRIDE)
    assert np.array_equal(exact.contains(xy + 1.3), exact.mask.ravel())
    assert not exact.contains(np.array([[-1.0, 10.0], [330.0, 10.0], [np.nan, 5.0]])).any()
    outline = exact.outline()
    assert len(outline) >= 4 and (outline >= 0).all() and (outline[:, 0] <= 320).all()


def test_homography_leaves_parallax_on_the_curved_tower(tower):
    intr = intrinsics((320, 240))
    tex = texture(0)
    this_pose, neighbour_pose = tower_pose(0.0, 1.5), tower_pose(12.0, 1.5)
    this, neighbour = posed(intr, this_pose), posed(intr, neighbour_pose)
    a = surf.detect_and_describe(render(tex, this_pose, intr))
    b = surf.detect_and_describe(render(tex, neighbour_pose, intr))
    estimate = estimate_overlap(a, b, this.size, neighbour.size)
    assert estimate.fit is not None and estimate.fit.count >= 30
    exact = exact_overlap(this, neighbour, tower, stride=STRIDE)
    disagreement = homography_disagreement(estimate.fit.matrix, exact, this, neighbour, tower)
    truth = truth_mask(this, neighbour, tower.grazing_limit_deg)
    predicted = polygon_mask(estimate.polygon, this.size, STRIDE)
    # The homography's overlap is close but not exact; the mesh's is (previous test).
    assert 0.8 < disagreement.iou < 0.99
    assert (predicted != truth).sum() > 10 * max((exact.mask != truth).sum(), 1)
    # At 0.7 m from a 1.75 m cylinder, 12 degrees apart, the parallax left is pixels, not a fraction.
    assert 2.0 < disagreement.transfer_max_px < 60.0  # measured 3.9 px max, 1.1 px mean
    assert disagreement.transfer_mean_px < disagreement.transfer_max_px
    assert disagreement.boundary_max_px >= STRIDE


def wall_scene() -> tuple[MeshCaster, PosedCamera, PosedCamera, np.ndarray]:
    """A wall y = 0 seen from 2 m by two pinhole cameras, and the exact homography its plane induces."""
    wall = MeshCaster(np.array([[-10.0, 0, -10], [10, 0, -10], [10, 0, 10], [-10, 0, 10]]),
                      np.array([[0, 1, 2], [0, 2, 3]]))
    intr = Intrinsics(320, 240, 300.0, 300.0, 160.0, 120.0)
    this = posed(intr, pose_from_attitude(np.array([0.0, -2.0, 0.0]), 0.0, 0.0))
    neighbour = posed(intr, pose_from_attitude(np.array([1.0, -2.2, 0.3]), 5.0, -5.0))
    # Analytic: neighbour pixel -> ray -> plane y = 0 -> this pixel, at four points.
    corners = np.array([[10.0, 10.0], [310.0, 10.0], [310.0, 230.0], [10.0, 230.0]])
    d = neighbour.ray_directions(corners)
    points = neighbour.centre + (-neighbour.centre[1] / d[:, 1])[:, None] * d
    matrix = cv2.getPerspectiveTransform(corners.astype(np.float32), this.project(points)[0].astype(np.float32))
    return wall, this, neighbour, matrix.astype(float)


def test_on_a_wall_the_plane_homography_agrees_with_the_exact_overlap():
    wall, this, neighbour, matrix = wall_scene()
    exact = exact_overlap(this, neighbour, wall, stride=STRIDE)
    disagreement = homography_disagreement(matrix, exact, this, neighbour, wall)
    assert 0.3 < exact.fraction < 0.95
    assert disagreement.transfer_max_px < 1e-3  # float32 corners in getPerspectiveTransform
    assert disagreement.iou > 0.995
    assert disagreement.boundary_max_px <= STRIDE
    # Both directions of transfer agree: out and back lands where it started.
    xy = np.array([[60.0, 100.0], [120.0, 200.0]])
    there = transfer(neighbour, this, wall, xy)
    back = transfer(this, neighbour, wall, there.xy)
    assert there.valid.all() and back.valid.all()
    assert np.abs(back.xy - xy).max() < 1e-6
    assert np.abs(warp_points(matrix, xy) - there.xy).max() < 1e-3


def test_a_neighbour_that_sees_no_mesh_has_no_overlap(tower):
    intr = intrinsics((320, 240))
    this = posed(intr, tower_pose(0.0, 1.5))
    away = posed(intr, pose_from_attitude(tower_pose(0.0, 1.5).centre, 0.0, 0.0))  # looks north, away from the axis
    exact = exact_overlap(this, away, tower, stride=8)
    assert exact.fraction == 0.0 and exact.outline().shape == (0, 2)
    assert not transfer(away, this, tower, np.array([[160.0, 120.0]])).valid.any()
    disagreement = homography_disagreement(np.eye(3), exact, this, away, tower)
    assert disagreement.iou == 0.0 and np.isnan(disagreement.transfer_max_px)
    assert region_hausdorff_px(np.zeros((3, 3), bool), np.zeros((3, 3), bool), 4) == 0.0


def test_overlap_polygon_rasterises_on_the_grid():
    polygon = overlap_polygon(np.eye(3), (40, 24), (40, 24))
    assert polygon_mask(polygon, (40, 24), 4).all()
    half = overlap_polygon(np.array([[1.0, 0, 20], [0, 1, 0], [0, 0, 1]]), (40, 24), (40, 24))
    mask = polygon_mask(half, (40, 24), 4)
    assert mask[:, 5:].all() and not mask[:, :5].any()
    assert region_hausdorff_px(mask, np.ones_like(mask), 4) == pytest.approx(20.0)

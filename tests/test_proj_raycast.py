"""projection.raycast against analytic ray-cylinder and ray-plane intersections, flags and COLMAP cameras."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pycolmap
import pytest

from projection import raycast
from projection.pieces import _pair_widths_mm
from projection.raycast import MeshCaster, PosedCamera

RADIUS = 2.5
BASE_Z = 0.0
TOP_Z = 80.0


def look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """cam_from_world (3, 4) of a camera at ``centre`` looking at ``target``, image up = world +z."""
    forward = (target - centre) / np.linalg.norm(target - centre)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    rotation = np.stack([right, down, forward])
    return np.column_stack([rotation, -rotation @ centre])


@pytest.fixture(scope="module")
def tower() -> MeshCaster:
    """An 80 m tall cylinder with 20000 facets: its chords stray < 4e-8 m from the true circle."""
    mesh = o3d.geometry.TriangleMesh.create_cylinder(radius=RADIUS, height=TOP_Z - BASE_Z, resolution=20000, split=4)
    mesh.translate([0.0, 0.0, (TOP_Z + BASE_Z) / 2])
    return MeshCaster(np.asarray(mesh.vertices), np.asarray(mesh.triangles))


def radial_camera(width: int = 96, height: int = 72, k1: float = -0.04) -> pycolmap.Camera:
    return pycolmap.Camera(model="SIMPLE_RADIAL", width=width, height=height, params=[160.0, width / 2, height / 2, k1])


def cylinder_t(origin: np.ndarray, directions: np.ndarray, radius: float = RADIUS) -> np.ndarray:
    """Analytic nearest t of rays origin + t d (from outside) on the infinite cylinder x^2 + y^2 = r^2 (NaN: none)."""
    a = directions[:, 0] ** 2 + directions[:, 1] ** 2
    b = 2 * (origin[0] * directions[:, 0] + origin[1] * directions[:, 1])
    c = origin[0] ** 2 + origin[1] ** 2 - radius**2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore"):
        return np.where(disc >= 0, (-b - np.sqrt(disc)) / (2 * a), np.nan)


def tower_view(azimuth_deg: float = 30.0, height: float = 60.0, standoff: float = 3.0) -> PosedCamera:
    a = np.radians(azimuth_deg)
    axis_point = np.array([0.0, 0.0, height])
    centre = axis_point + (RADIUS + standoff) * np.array([np.sin(a), np.cos(a), 0.0])
    return PosedCamera(radial_camera(), look_at(centre, axis_point))


def pixel_grid(width: int, height: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    return np.column_stack([u.ravel(), v.ravel()])


def test_camera_rays_hit_the_cylinder_where_the_analytic_intersection_is(tower):
    view = tower_view()
    xy = pixel_grid(96, 72)
    hits = tower.cast_pixels(view, xy)
    assert not hits.miss.any()
    expected_t = cylinder_t(view.centre, view.ray_directions(xy))
    # The chords stray 3e-8 m from the circle; float32 Embree alone is off by 6.6e-7 m here.
    assert np.abs(hits.distances - expected_t).max() < 1e-7
    expected = view.centre + expected_t[:, None] * view.ray_directions(xy)
    assert np.abs(hits.points - expected).max() < 1e-6
    assert np.abs(np.hypot(hits.points[:, 0], hits.points[:, 1]) - RADIUS).max() < 1e-6
    # Normals are the outward radial direction; the hit projects back onto its own pixel.
    radial = hits.points[:, :2] / np.linalg.norm(hits.points[:, :2], axis=1, keepdims=True)
    assert np.abs(hits.normals[:, :2] - radial).max() < 1e-3
    back, depth = view.project(hits.points)
    assert (depth > 0).all()
    assert np.abs(back - xy).max() < 1e-6


def test_ray_plane_intersection_is_exact_far_from_the_origin():
    # A tilted 40 m square 1 km east and 50 m up: far from the origin, where float32 fails.
    rng = np.random.default_rng(1)
    centre = np.array([1000.0, -20.0, 50.0])
    normal = np.array([0.3, -0.9, 0.2])
    normal /= np.linalg.norm(normal)
    e1 = np.cross(normal, [0.0, 0.0, 1.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(normal, e1)
    corners = centre + 20.0 * np.array([-e1 - e2, e1 - e2, e1 + e2, -e1 + e2])
    caster = MeshCaster(corners, np.array([[0, 1, 2], [0, 2, 3]]))
    origins = centre + normal * rng.uniform(1.0, 5.0, (500, 1)) + rng.uniform(-3, 3, (500, 3))
    targets = centre + rng.uniform(-15, 15, (500, 1)) * e1 + rng.uniform(-15, 15, (500, 1)) * e2
    directions = (targets - origins) / np.linalg.norm(targets - origins, axis=1, keepdims=True)
    hits = caster.cast(origins, directions)
    t = ((centre - origins) @ normal) / (directions @ normal)
    assert not hits.miss.any()
    assert np.abs(hits.distances - t).max() < 1e-9
    assert np.abs(hits.points - (origins + t[:, None] * directions)).max() < 1e-9
    incidence = np.degrees(np.arccos(np.abs(directions @ normal)))
    assert np.abs(np.degrees(np.arccos(np.abs(hits.cosines))) - incidence).max() < 1e-7
    assert np.array_equal(hits.grazing, incidence > caster.grazing_limit_deg)
    assert np.allclose(np.abs(hits.normals @ normal), 1.0)


@pytest.mark.parametrize(("angle_deg", "grazing"), [(60.0, False), (74.0, False), (76.0, True), (88.0, True)])
def test_grazing_hits_are_flagged_not_dropped(angle_deg, grazing):
    plane = MeshCaster(np.array([[-50.0, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0]]),
                       np.array([[0, 1, 2], [0, 2, 3]]), grazing_limit_deg=75.0)
    a = np.radians(angle_deg)
    hits = plane.cast(np.array([0.0, 0.0, 1.0]), np.array([[np.sin(a), 0.0, -np.cos(a)]]))
    assert not hits.miss[0]
    assert np.degrees(np.arccos(abs(hits.cosines[0]))) == pytest.approx(angle_deg, abs=1e-9)
    assert hits.grazing[0] == grazing
    assert hits.ok[0] == (not grazing)
    assert hits.points[0] == pytest.approx([np.tan(a), 0.0, 0.0], abs=1e-9)


def test_misses_are_flagged_with_nan_and_minus_one(tower):
    origin = np.array([0.0, 10.0, 40.0])
    directions = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [np.nan, np.nan, np.nan]])
    hits = tower.cast(origin, directions)
    assert hits.miss.tolist() == [True, False, True, True]
    assert hits.triangles[[0, 2, 3]].tolist() == [-1, -1, -1]
    assert np.isinf(hits.distances[[0, 2, 3]]).all() and np.isnan(hits.points[[0, 2, 3]]).all()
    assert np.isnan(hits.normals[[0, 2, 3]]).all() and np.isnan(hits.cosines[[0, 2, 3]]).all()
    assert not hits.grazing.any()
    assert hits.distances[1] == pytest.approx(10.0 - RADIUS, abs=1e-9)


def test_a_camera_that_sees_no_mesh_returns_all_misses(tower):
    centre = np.array([0.0, RADIUS + 3.0, 60.0])
    view = PosedCamera(radial_camera(), look_at(centre, centre + [0.0, 1.0, 0.0]))
    hits = tower.cast_pixels(view, pixel_grid(96, 72))
    assert hits.miss.all() and not hits.ok.any()
    assert tower.cast_pixels(view, np.zeros((0, 2))).points.shape == (0, 3)


def test_pixels_that_cannot_be_undistorted_are_misses(tower):
    # k1 = -2 folds the corners back (r (1 + k1 r^2) peaks at r_d = 0.27 < 0.37): COLMAP
    # cannot invert them; the centre still hits.
    view = PosedCamera(radial_camera(k1=-2.0), tower_view().cam_from_world)
    hits = tower.cast_pixels(view, np.array([[0.5, 0.5], [48.0, 36.0]]))
    assert hits.miss.tolist() == [True, False]


def test_visibility_hides_the_far_side_of_the_tower_and_grazing_points(tower):
    view = tower_view(azimuth_deg=0.0, standoff=3.0)
    azimuths = np.radians(np.arange(0, 360, 2.5) + 1.0)
    points = np.column_stack([RADIUS * np.sin(azimuths), RADIUS * np.cos(azimuths), np.full(len(azimuths), 60.0)])
    # On a convex cylinder a point is seen iff its outward normal faces the camera, and
    # usable iff it does so within the grazing limit.
    to_camera = view.centre - points
    cos = np.einsum("ij,ij->i", points / RADIUS, to_camera) / np.linalg.norm(to_camera, axis=1)
    incidence = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    decided = np.abs(incidence - tower.grazing_limit_deg) > 0.5
    visible = tower.visible_from(view, points)
    assert np.array_equal(visible[decided], (incidence < tower.grazing_limit_deg)[decided])
    assert 0 < visible.sum() < (cos > 0).sum()
    behind = PosedCamera(view.camera, look_at(view.centre, view.centre + [0.0, 1.0, 0.0]))
    assert not tower.visible_from(behind, points).any()


def test_chunked_casting_equals_one_call(tower, monkeypatch):
    view = tower_view()
    xy = pixel_grid(96, 72)
    whole = tower.cast_pixels(view, xy)
    monkeypatch.setattr(raycast, "CHUNK_RAYS", 1000)
    chunked = tower.cast_pixels(view, xy)
    assert np.array_equal(whole.triangles, chunked.triangles)
    assert np.array_equal(whole.points, chunked.points)


def test_a_pose_must_be_three_by_four():
    with pytest.raises(ValueError, match="3x4"):
        PosedCamera(radial_camera(), np.eye(4))


# Cameras for the undistortion test, on a 320 x 240 image with the normalised field of view of
# bench_raycast.py's 2000 x 1000 px, f = 1400 px camera (corners at r = 0.8).
REALISTIC = [
    ("SIMPLE_PINHOLE", [224.0, 160.0, 120.0]),
    ("PINHOLE", [224.0, 226.0, 160.0, 120.0]),
    ("SIMPLE_RADIAL", [224.0, 160.0, 120.0, -0.08]),
    ("RADIAL", [224.0, 160.0, 120.0, -0.08, 0.01]),
    ("OPENCV", [224.0, 226.0, 160.0, 120.0, -0.08, 0.01, 0.0, 0.0]),
    ("OPENCV", [224.0, 226.0, 160.0, 120.0, -0.08, 0.01, 1e-3, -5e-4]),
]
STRONG = [
    ("SIMPLE_RADIAL", [224.0, 160.0, 120.0, 0.3]),                # pincushion
    ("SIMPLE_RADIAL", [224.0, 160.0, 120.0, -0.25]),              # corners past the fold: COLMAP fails
    ("RADIAL", [224.0, 160.0, 120.0, -0.3, 0.1]),
    ("RADIAL", [224.0, 160.0, 120.0, 0.2, -0.15]),
    ("OPENCV", [224.0, 226.0, 160.0, 120.0, -0.3, 0.1, 0.01, -0.01]),
    ("FULL_OPENCV", [224.0, 226.0, 160.0, 120.0, -0.08, 0.01, 1e-3, -5e-4, 0.001, 0.0, 0.0, 0.0]),  # pycolmap's
]


@pytest.mark.parametrize(("model", "params"), REALISTIC + STRONG, ids=lambda x: x if isinstance(x, str) else "")
def test_ray_directions_match_pycolmap_over_the_whole_image(model, params):
    camera = pycolmap.Camera(model=model, width=320, height=240, params=params)
    # Every pixel corner and centre, edges and corners of the image included.
    u, v = np.meshgrid(np.arange(0.0, 320.5, 0.5), np.arange(0.0, 240.5, 0.5))
    xy = np.column_stack([u.ravel(), v.ravel()])
    view = PosedCamera(camera, np.column_stack([np.eye(3), np.zeros(3)]))   # world = camera frame
    directions = view.ray_directions(xy)
    reference = np.column_stack([camera.cam_from_img(xy), np.ones(len(xy))])
    reference /= np.linalg.norm(reference, axis=1, keepdims=True)
    # NaN exactly where COLMAP cannot undistort (past the fold of k1 = -0.25 here).
    failed = np.isnan(reference).any(axis=1)
    assert np.array_equal(np.isnan(directions).any(axis=1), failed)
    assert failed.any() == (model == "SIMPLE_RADIAL" and params[3] == -0.25)
    # COLMAP stops its Newton iteration once a step is under 1e-5 (|step|^2 < 1e-10), which
    # leaves it up to ~|g''/2g'| 1e-10 off the root (2.5e-10 measured on these cameras); the
    # vectorised iteration runs on to float64's resolution. Hence 1e-9 against pycolmap ...
    assert np.abs(directions[~failed] - reference[~failed]).max() < 1e-9
    undistortion = raycast.Undistortion.of(camera)
    if undistortion is None:
        assert model == "FULL_OPENCV"                       # not vectorised: pycolmap does all
        assert np.abs(directions[~failed] - reference[~failed]).max() < 1e-15
        return
    unsettled = undistortion.normalised(xy[:, 0], xy[:, 1])[2]
    # ... and, where the vectorised iteration answered, the exact inverse of COLMAP's own
    # projection: back onto the pixel to 1e-9 px (pycolmap's answers come back to ~1e-8 px on
    # the strong cameras). The other pixels (near or past a fold) are pycolmap's own answers.
    vectorised = ~unsettled & ~failed
    assert np.abs(camera.img_from_cam(directions[vectorised]) - xy[vectorised]).max() < 1e-9
    assert np.abs(directions[unsettled & ~failed] - reference[unsettled & ~failed]).max(initial=0.0) < 1e-15
    if [model, params] in [list(c) for c in REALISTIC]:
        # A realistic lens never needs pycolmap: every pixel settles within a few iterations.
        assert not unsettled.any()
        assert undistortion.iterations <= 5
    else:
        assert vectorised.mean() > 0.85


def test_undistortion_does_not_depend_on_the_other_pixels_of_a_call():
    # A fixed iteration count per camera: a pixel's ray is the same alone or in a full grid.
    camera = pycolmap.Camera(model="SIMPLE_RADIAL", width=320, height=240, params=[224.0, 160.0, 120.0, -0.25])
    view = PosedCamera(camera, tower_view().cam_from_world)
    xy = pixel_grid(320, 240)
    whole = view.ray_directions(xy)
    alone = np.vstack([view.ray_directions(xy[i:i + 1]) for i in range(0, len(xy), 997)])
    assert np.array_equal(whole[::997], alone, equal_nan=True)


def test_a_width_pair_seen_obliquely_measures_the_width_across_the_crack_not_the_whole_step():
    """A vertical wall (plane y = 0) seen from 2 m at 60 degrees off its normal, turned about the vertical, and a
    crack running 45 degrees from the vertical on it: a profile normal to the crack in the image is oblique to
    it on the wall, so the 3-D step between its edge hits is 1.17 times the 2 mm across the crack (at 40
    degrees 1.03); the width is the step's part along the surface normal x the crack's 3-D tangent."""
    wall = o3d.geometry.TriangleMesh.create_box(10.0, 0.01, 10.0)
    wall.translate([-5.0, -0.01, -5.0])  # the camera sees its face y = 0
    caster = MeshCaster(np.asarray(wall.vertices), np.asarray(wall.triangles))
    camera = pycolmap.Camera(model="SIMPLE_PINHOLE", width=1000, height=800, params=[1500.0, 500.0, 400.0])
    off = np.radians(60.0)
    centre = np.array([2.0 * np.sin(off), 2.0 * np.cos(off), 0.0])
    view = PosedCamera(camera, look_at(centre, np.zeros(3)))
    along = np.array([np.sin(np.radians(45.0)), 0.0, np.cos(np.radians(45.0))])  # the crack's direction on the wall
    across = np.cross([0.0, 1.0, 0.0], along)
    points = np.array([[0.0, 0.0, 0.0], along * 0.01, across * 0.001, -across * 0.001])

    def to_px(p: np.ndarray) -> np.ndarray:
        cam = view.cam_from_world[:, :3] @ p.T + view.cam_from_world[:, 3:]
        return (np.array([[1500.0, 0.0, 500.0], [0.0, 1500.0, 400.0]]) @ (cam / cam[2])).T

    skeleton, ahead = to_px(points[:2])
    tangent_px = (ahead - skeleton) / np.linalg.norm(ahead - skeleton)
    normal_px = np.array([-tangent_px[1], tangent_px[0]])
    # The image profile crosses the crack's two lips (the lines +-1 mm across it) where it meets them.
    lip_px = to_px(np.array([across * 0.001, across * 0.001 + along * 0.01]))

    def crossing(lip: np.ndarray) -> np.ndarray:
        d = lip[1] - lip[0]
        t = np.linalg.solve(np.column_stack([normal_px, -d]), lip[0] - skeleton)
        return skeleton + t[0] * normal_px
    edge_a = crossing(lip_px)
    edge_b = 2 * skeleton - edge_a  # symmetric on an affine patch
    pair = {"skeleton_px": skeleton.tolist(), "edge_px": [edge_a.tolist(), edge_b.tolist()]}
    hits = caster.cast_pixels(view, np.array([edge_a, edge_b]))
    whole_step_mm = np.linalg.norm(hits.points[1] - hits.points[0]) * 1000.0
    assert whole_step_mm == pytest.approx(2.0 * 1.166, rel=0.02)
    _, widths = _pair_widths_mm(view, caster, [pair])
    assert widths[0] == pytest.approx(2.0, rel=0.01)

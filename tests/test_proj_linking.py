"""projection.linking: flight order, covisibility from shared SfM points, and SURF homographies at the working size."""

from __future__ import annotations

from collections import Counter
from itertools import combinations

import cv2
import numpy as np
import pycolmap
import pytest

from geometry.optics import Intrinsics, pose_from_attitude
from projection.linking import (
    Linker,
    LinkSettings,
    covisible_earlier,
    flight_order,
    shared_point_counts,
    unplaceable,
)
from projection.matching import SurfMatcher, warp_points, working_image
from projection.pieces import RAYS_PER_PAIR, project_incrementally, skeleton_pixels
from projection.raycast import MeshCaster, PosedCamera
from tests.test_proj_matching import TRUE_H, frame_corners, neighbour_and_this


def test_flight_order_is_capture_time_then_name():
    times = {"b.jpg": "2025-06-01T09:00:02", "a.jpg": "2025-06-01T09:00:03", "c.jpg": "2025-06-01T09:00:02"}
    assert flight_order(["a.jpg", "b.jpg", "c.jpg", "z.jpg", "y.jpg"], times) == [
        "y.jpg", "z.jpg", "b.jpg", "c.jpg", "a.jpg"]
    assert flight_order(["b.jpg", "a.jpg"]) == ["a.jpg", "b.jpg"]


def test_shared_points_are_counted_per_pair_of_images():
    rng = np.random.default_rng(4)
    tracks = [rng.choice(7, size=rng.integers(2, 6), replace=False) for _ in range(300)]
    point_ids = np.concatenate([[k] * len(track) for k, track in enumerate(tracks)])
    image_index = np.concatenate(tracks)
    order = rng.permutation(len(point_ids))  # observations in any order
    counts = shared_point_counts(point_ids[order], image_index[order])
    brute: Counter = Counter()
    for track in tracks:
        brute.update((int(min(a, b)), int(max(a, b))) for a, b in combinations(track, 2))
    assert counts == brute


def test_covisible_earlier_images_are_the_most_shared_never_later_ones():
    order = ["1", "2", "3", "4", "5"]
    counts = {("1", "5"): 40, ("4", "5"): 90, ("2", "5"): 10, ("3", "5"): 60, ("1", "2"): 30, ("2", "4"): 5}
    earlier = covisible_earlier(order, counts, LinkSettings("mesh", 3.0, neighbours=2, min_shared_points=15))
    assert earlier["5"] == ["4", "3"]  # the two sharing most; 2 shares too few
    assert earlier["2"] == ["1"] and earlier["1"] == [] and earlier["4"] == []


@pytest.mark.parametrize("max_side_px", [0, 256])
def test_a_homography_is_recovered_from_an_image_pair_to_a_pixel(tmp_path, max_side_px):
    """SURF at the working resolution (full size; the default 256 px), mutual ratio matches and USAC: the known
    map of a pair of views of a plane, back at full size, to within a working pixel at the frame's corners."""
    neighbour, this = neighbour_and_this()
    for name, image in (("neighbour.jpg", neighbour), ("this.jpg", this)):
        cv2.imwrite(str(tmp_path / name), image, [cv2.IMWRITE_JPEG_QUALITY, 95])
    size = (neighbour.shape[1], neighbour.shape[0])
    settings = LinkSettings("surf", 3.0, surf_max_side_px=max_side_px)
    matcher = SurfMatcher({name: tmp_path / name for name in ("neighbour.jpg", "this.jpg")},
                          dict.fromkeys(("neighbour.jpg", "this.jpg"), size), ["neighbour.jpg", "this.jpg"],
                          {"this.jpg": ["neighbour.jpg"]}, settings.surf_max_side_px, settings.surf)
    try:
        matrix, rms_px = matcher.homographies("this.jpg")["neighbour.jpg"]
    finally:
        matcher.close()
    working_px = 1.0 / working_image(tmp_path / "this.jpg", size, max_side_px)[1][0]
    corners = frame_corners(size)
    error = np.linalg.norm(warp_points(matrix, corners) - warp_points(TRUE_H, corners), axis=1).max()
    assert error <= working_px
    assert rms_px < 2.0 * working_px
    if max_side_px == 0:
        assert error <= 1.0 and working_px == 1.0


def test_the_working_image_is_the_jpegs_reduced_decoding(tmp_path):
    image = np.random.default_rng(0).integers(0, 255, (750, 1000), dtype=np.uint8)
    cv2.imwrite(str(tmp_path / "a.jpg"), image)
    reduced, factors = working_image(tmp_path / "a.jpg", (1000, 750), 300)
    assert reduced.shape == (188, 250) and factors == pytest.approx([0.25, 188 / 750])
    small, factors = working_image(tmp_path / "a.jpg", (1000, 750), 100)
    assert max(small.shape) == 100 and factors[0] == pytest.approx(0.1)
    assert working_image(tmp_path / "a.jpg", (1000, 750), 0)[0].shape == (750, 1000)
    assert working_image(tmp_path / "missing.jpg", (1000, 750), 300) is None


def _wall_views() -> tuple[MeshCaster, dict[str, PosedCamera]]:
    """A wall y = 0 and two cameras 2 m from it, looking north, the second 0.4 m to the east of the first."""
    wall = MeshCaster(np.array([[-10.0, 0, -10], [10, 0, -10], [10, 0, 10], [-10, 0, 10]]),
                      np.array([[0, 1, 2], [0, 2, 3]]))
    intr = Intrinsics(640, 480, 600.0, 600.0, 320.0, 240.0)
    views = {}
    for name, east in (("0001.jpg", 0.0), ("0002.jpg", 0.4)):
        pose = pose_from_attitude(np.array([east, -2.0, 0.0]), 0.0, 0.0)
        camera = pycolmap.Camera(model=intr.model, width=intr.width, height=intr.height,
                                 params=intr.colmap_params())
        views[name] = PosedCamera(camera, np.column_stack([pose.rotation, pose.translation]))
    return wall, views


def _features_of_crack(name: str, view: PosedCamera, points: np.ndarray, half_width_m: float) -> dict:
    """One segment: the crack's points as the view sees them, a width pair at every point."""
    skeleton = view.project(points)[0]
    up, down = view.project(points + [0, 0, half_width_m])[0], view.project(points - [0, 0, half_width_m])[0]
    pairs = [{"skeleton_px": s.tolist(), "edge_px": [a.tolist(), b.tolist()]}
             for s, a, b in zip(skeleton, up, down, strict=True)]
    return {"image": name, "segments": [{"id": 1, "skeleton_px": skeleton.tolist(), "pairs": pairs}]}


def test_a_segment_seen_in_two_images_is_linked_once():
    """The crack lies in both frames: the first image casts it, the second links every pixel to those points
    (not cast again, its width pairs neither), and it is placed once."""
    wall, views = _wall_views()
    crack = np.column_stack([np.linspace(0.05, 0.35, 200), np.zeros(200), np.linspace(-0.1, 0.05, 200)])
    features = {name: _features_of_crack(name, view, crack, 0.0005) for name, view in views.items()}
    order = flight_order(views)
    settings = LinkSettings("mesh", 3.0)
    linker = Linker(settings, order, covisible_earlier(order, {("0001.jpg", "0002.jpg"): 100}, settings), wall)
    pieces, counts, sightings = project_incrementally(views, features, wall, 0.0015, linker)
    assert counts["rays_full"] == 2 * (200 + RAYS_PER_PAIR * 200)
    assert counts["linked_points"] == 200 and counts["linked_segments"] == counts["matched_segments"] == 1
    # Each image probes the corners of the frame cells its crack lies in; the first casts its crack, the second
    # only the sight lines of its candidates, sampled: every 8th of 200.
    probes = [unplaceable(view, skeleton_pixels(features[name]), wall) for name, view in views.items()]
    assert not any(skipped.any() for skipped, _ in probes)
    assert counts["rays"] == 200 + RAYS_PER_PAIR * 200 + 25 + sum(rays for _, rays in probes)
    assert sum(rays for _, rays in probes) < 40
    assert [piece.image for piece in pieces] == ["0001.jpg"] and len(pieces[0].points) == 200
    assert np.abs(pieces[0].points - crack).max() < 1e-6
    assert len(sightings["0002.jpg"]) == 200  # it found the crack, though it placed nothing new
    off = Linker(LinkSettings("off", 3.0), order, {}, wall)
    pieces_off, counts_off, _ = project_incrementally(views, features, wall, 0.0015, off)
    assert counts_off["rays"] == counts_off["rays_full"] == counts["rays_full"]
    assert sum(len(p.points) for p in pieces_off) == 200  # the 3-D tolerance dropped the second image's


def test_pixels_off_the_mesh_or_too_oblique_are_not_cast():
    """A camera that sees the wall's edge: crack pixels beyond it (sky) and on a face seen at 80 degrees are
    skipped by their cells' corners; those on the wall, seen head-on, are kept."""
    _, views = _wall_views()
    view = views["0001.jpg"]
    on_wall = view.project(np.column_stack([np.linspace(-0.3, 0.3, 50), np.zeros(50), np.zeros(50)]))[0]
    edge_wall = MeshCaster(np.array([[-10.0, 0, -10], [0.0, 0, -10], [0.0, 0, 10], [-10, 0, 10]]),
                           np.array([[0, 1, 2], [0, 2, 3]]), grazing_limit_deg=40.0)
    beyond = view.project(np.column_stack([np.linspace(0.5, 0.9, 50), np.zeros(50), np.zeros(50)]))[0]
    skipped, rays = unplaceable(view, np.vstack([on_wall, beyond]), edge_wall)
    assert not skipped[:25].any()  # west of the edge, on the wall
    assert skipped[-25:].all()  # east of it, sky
    assert 0 < rays < 40
    grazing = MeshCaster(np.array([[-10.0, 0, -10], [10, 0, -10], [10, 0, 10], [-10, 0, 10]]),
                         np.array([[0, 1, 2], [0, 2, 3]]), grazing_limit_deg=5.0)
    far = view.project(np.column_stack([np.linspace(0.4, 0.8, 50), np.zeros(50), np.zeros(50)]))[0]
    assert unplaceable(view, far, grazing)[0].all()  # 11-22 degrees off axis: beyond a 5-degree limit

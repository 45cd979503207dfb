"""projection.linking: flight order, covisibility from shared SfM points, and SURF homographies at the working size."""

from __future__ import annotations

from collections import Counter
from itertools import combinations

import cv2
import numpy as np
import pytest

from projection.linking import LinkSettings, covisible_earlier, flight_order, shared_point_counts
from projection.matching import SurfMatcher, warp_points, working_image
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

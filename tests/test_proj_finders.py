"""Which images found a crack: the sightings the incremental projection does not keep as pieces."""

from __future__ import annotations

import numpy as np

from projection.pieces import FOUND_MIN_POINTS, finders


def line(start: tuple[float, float, float], end: tuple[float, float, float], count: int) -> np.ndarray:
    return np.linspace(start, end, count)


def test_an_image_found_a_crack_it_saw_over_ten_points():
    gsd = 0.001
    crack = line((0, 0, 0), (0.2, 0, 0), 200)  # 200 mm along x
    crossing = line((0.1, -0.1, 0), (0.1, 0.1, 0), 200)  # at right angles, through its middle
    sightings = {
        "again.jpg": line((0.05, 0.001, 0), (0.08, 0.001, 0), 30),  # 30 mm of it again, 1 mm off
        "glimpse.jpg": line((0.0, 0.0, 0), (0.004, 0.0, 0), FOUND_MIN_POINTS - 1),  # too little of it
        "other.jpg": crossing,  # the crossing crack, 1 point per mm: about 6 within 3 mm
        "far.jpg": line((0, 0.05, 0), (0.2, 0.05, 0), 100),  # a parallel crack 50 mm away
        "none.jpg": np.zeros((0, 3)),
    }
    found_crack, found_crossing = finders([crack, crossing], sightings, radius_m=3 * gsd)
    assert found_crack == ["again.jpg"]
    assert found_crossing == ["other.jpg"]
    assert finders([crack], {}, 0.003) == [[]]

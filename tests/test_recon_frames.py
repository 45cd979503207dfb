"""Sharpness (the sharp shot of a burst wins, blurred stops are rejected) and keyframe decisions."""

from __future__ import annotations

import csv
import logging
from datetime import datetime, timedelta

import numpy as np

from reconstruction.frames import FramesOptions, select_images
from reconstruction.keyframes import KeyframeOptions, KeyframeSelector
from reconstruction.sharpness import Shot, group_bursts, laplacian_variance, select_sharpest, thumbnail, view_change
from tests.test_recon_synth import intrinsics, render, texture, tower_pose, write_jpeg

LOG = logging.getLogger("test")


def test_sharpest_shot_of_each_burst_is_kept_and_a_blurred_stop_rejected(tmp_path):
    """Five stops of three shots named ``<stop>_<shot>.jpg``; stop 3 is blurred in every shot."""
    tex, intr = texture(3), intrinsics()
    blur = {(1, 1): 7, (1, 3): 4, (2, 2): 9, (3, 1): 9, (3, 2): 11, (3, 3): 13, (4, 1): 5, (5, 3): 6}
    for stop in range(1, 6):
        pose = tower_pose(8.0 * stop, 1.5)
        for shot in (1, 2, 3):
            image = render(tex, pose, intr, blur_px=blur.get((stop, shot), 0.0))
            write_jpeg(tmp_path / "images" / f"{stop:04d}_{shot}.jpg", image)
    (tmp_path / "out").mkdir()
    frames, stats = select_images([tmp_path / "images"], tmp_path / "out", FramesOptions(), None, None, LOG)
    assert [f.name for f in frames] == ["0001_2.jpg", "0002_1.jpg", "0004_2.jpg", "0005_1.jpg"]
    assert stats["bursts"] == 5 and stats["blurred"] == 1
    rows = list(csv.DictReader((tmp_path / "out" / "sharpness.csv").read_text().splitlines()))
    assert len(rows) == 15 and all(r["reason"] for r in rows)
    assert next(r for r in rows if r["image"] == "0003_1.jpg")["reason"].startswith("blurred")


def test_blur_lowers_the_laplacian_variance():
    image = render(texture(3), tower_pose(20.0, 1.5), intrinsics())
    sharp = laplacian_variance(image)
    assert laplacian_variance(render(texture(3), tower_pose(20.0, 1.5), intrinsics(), blur_px=5)) < 0.5 * sharp


def test_bursts_come_from_time_and_position_before_names():
    t0 = datetime(2025, 1, 1)
    here, there = np.zeros(3), np.array([0.5, 0.0, 0.0])
    shots = [Shot("a.jpg", t0, here), Shot("b.jpg", t0 + timedelta(seconds=0.7), here),
             Shot("c.jpg", t0 + timedelta(seconds=1.4), there),  # moved: a new stop although close in time
             Shot("d.jpg", t0 + timedelta(seconds=9), there)]  # same place, much later: a new stop
    assert group_bursts(shots) == [[0, 1], [2], [3]]
    by_name = [Shot("DJI_0001.JPG"), Shot("DJI_0002.JPG"), Shot("s07_1.jpg"), Shot("s07_2.jpg")]
    assert group_bursts(by_name) == [[0], [1], [2, 3]]
    selection = select_sharpest([5.0, 9.0, 1.0], [[0, 1], [2]])
    assert selection.keep == [False, True, True]  # two bursts only: no neighbours to call one blurred


def test_stops_close_in_time_and_place_are_told_apart_by_their_views():
    """A close-range column: stops 1.8 s and 12 cm apart, the upper half of every frame sky that does not move
    as the drone climbs. Time and position alone call it one burst; the views say four stops, and a stop's
    second shot, motion-blurred, stays in its stop's burst."""
    tex, intr = texture(3), intrinsics()
    t0 = datetime(2025, 1, 1)
    images = []
    for stop in range(4):
        image = render(tex, tower_pose(20.0, 1.5 + 0.03 * stop), intr).copy()
        image[: image.shape[0] // 2] = 170  # sky: the same in every frame
        images.append(image)
    blurred = render(tex, tower_pose(20.0, 1.5), intr, blur_px=9).copy()
    blurred[: blurred.shape[0] // 2] = 170
    frames = [images[0], blurred, *images[1:]]
    shots = [Shot(f"s{k}.jpg", t0 + timedelta(seconds=0.7 * min(k, 1) + 1.8 * max(k - 1, 0)),
                  np.array([0.0, 0.0, 0.12 * max(k - 1, 0)]), thumbnail(image)) for k, image in enumerate(frames)]
    assert view_change(shots[0].thumbnail, shots[1].thumbnail) < 0.2  # blur barely changes the view
    assert view_change(shots[0].thumbnail, shots[2].thumbnail) > 0.8  # a quarter of a frame up: all new
    assert group_bursts(shots) == [[0, 1], [2], [3], [4]]
    # Without the views, time and the 15 cm against each burst's first shot merge neighbouring stops.
    assert group_bursts([Shot(s.name, s.time, s.position) for s in shots]) == [[0, 1, 2], [3, 4]]


def test_keyframes_follow_motion_skip_the_hover_and_stay_connected():
    """A pass along the tower (0.5 deg per frame), a hover of ten frames, then a cut to another surface."""
    tex, intr = texture(4), intrinsics()
    rng = np.random.default_rng(0)
    frames = [render(tex, tower_pose(5.0 + 0.5 * k, 1.5), intr) for k in range(40)]
    hover = [np.clip(frames[-1] + rng.normal(0, 2, frames[-1].shape), 0, 255).astype(np.uint8) for _ in range(10)]
    cut = [render(texture(5), tower_pose(30.0 + 0.5 * k, 1.5), intr) for k in range(4)]
    selector = KeyframeSelector(KeyframeOptions(min_interval=2, max_interval=30))
    for index, gray in enumerate([*frames, *hover, *cut]):
        selector.add(index, gray)
    keyframes = selector.keyframes
    decisions = {d.frame: d for d in selector.decisions}
    assert keyframes[0] == 0 and decisions[0].reason == "first frame"
    assert all(d.reason for d in selector.decisions)
    moving = [k for k in keyframes if 0 < k < 40]
    assert 3 <= len(moving) <= 15  # keyframes while moving, far fewer than the 40 frames
    gaps = np.diff([0, *moving])
    assert gaps.min() >= 2  # the minimum interval holds
    assert not any(40 <= k < 49 for k in keyframes)  # hovering adds nothing: ratio stays high, no parallax
    assert any("ratio" in decisions[k].reason for k in range(41, 49))
    # The cut loses tracking: the frame before it is kept so the chain stays connected, the cut starts anew.
    assert decisions[49].keyframe and decisions[49].reason.startswith("kept to stay connected")
    assert decisions[50].keyframe and decisions[50].reason.startswith("tracking lost")

"""What a user meets: too few images, images that do not overlap, several disconnected models."""

from __future__ import annotations

import json

import pytest

from core.errors import UserError
from pipeline.commands import reconstruct
from tests.test_recon_synth import View, grid_views, intrinsics, render, texture, tower_pose, write_views

CAMERA = {"sensor_width_mm": 4.8, "sensor_height_mm": 3.6, "width_px": 320, "height_px": 240, "focal_mm": 4.2}


def alien_view(seed: int) -> View:
    """A view of a different surface: nothing in it matches the tower's texture."""
    pose = tower_pose(30.0, 1.5)
    return View(render(texture(seed), pose, intrinsics()), pose)


def test_fewer_than_three_usable_images_is_one_clear_error(tmp_path):
    paths = write_views(tmp_path / "images", grid_views([10, 20], [1.5]))
    (tmp_path / "images" / "broken.jpg").write_bytes(paths[0].read_bytes()[:1500])
    with pytest.raises(UserError, match=r"2 usable image\(s\) of 3, SfM needs at least 3 \(skipped broken.jpg"):
        reconstruct(tmp_path / "images", tmp_path / "work", camera=CAMERA, until="sfm")
    manifest = json.loads((tmp_path / "work" / "manifest.json").read_text())
    assert manifest["stages"]["frames"]["state"] == "failed"


def test_images_that_never_overlap_are_one_clear_error(tmp_path):
    write_views(tmp_path / "images", [alien_view(seed) for seed in (11, 12, 13)], gps_sigma_m=None)
    with pytest.raises(UserError, match="no two of the 3 images overlap enough"):
        reconstruct(tmp_path / "images", tmp_path / "work", camera=CAMERA, until="sfm")


def test_two_disconnected_groups_keep_the_largest_and_list_the_rest(tmp_path):
    """Six views on the left, three far to the right (no overlap between the groups), one alien view."""
    left = grid_views([5, 12, 19], [1.3, 1.7], seed=2)
    right = grid_views([50, 56, 62], [1.5], seed=2)
    write_views(tmp_path / "images", [*left, *right, alien_view(14)], gps_sigma_m=0.02)
    reconstruct(tmp_path / "images", tmp_path / "work", camera=CAMERA, until="sfm")
    stats = json.loads((tmp_path / "work" / "sfm" / "stats.json").read_text())
    assert stats["registered"] == 6 and stats["models"] == 2 and stats["other_models"] == [3]
    assert stats["unregistered"] == ["img006.jpg", "img007.jpg", "img008.jpg", "img009.jpg"]
    # Without the structure, 2 cm GPS over six close views is no metric model (FINDINGS.md).
    assert stats["georegistration"]["method"] == "gps" and stats["georegistration"]["metric"] is False

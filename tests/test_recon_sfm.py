"""End to end on small rendered views: frames -> sfm -> georegistered model, stats to the contract.

Real pycolmap runs (no mocks), 320 x 240 views of a textured tower section with
known poses; one run covers mixed resolutions, a 16-bit TIFF, a PNG and a corrupt file.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pycolmap
import pytest

from geometry.geodesy import enu_to_wgs84
from geometry.optics import project
from pipeline.commands import reconstruct
from reconstruction.similarity import rotation_angle_deg
from tests.contracts import assert_conforms
from tests.test_recon_synth import REFERENCE, grid_views, intrinsics, write_views

STRUCTURE = {"type": "cylinder", "base_radius_m": 1.75, "height_m": 3.0, "reference": REFERENCE}
CAMERA = {"sensor_width_mm": 4.8, "sensor_height_mm": 3.6, "width_px": 320, "height_px": 240, "focal_mm": 4.2}


def write_gcp_list(path, views):
    """ODM ``gcp_list.txt`` (EPSG:4326: lon lat alt) of three marks on the surface, seen in the 320 x 240 views."""
    lines = ["EPSG:4326"]
    for k, (azimuth, height) in enumerate([(20.0, 1.4), (30.0, 1.6), (25.0, 1.3)]):
        a = np.radians(azimuth)
        point = np.array([[1.75 * np.sin(a), 1.75 * np.cos(a), height]])
        lat, lon, alt = enu_to_wgs84(REFERENCE, point[0])
        for index, view in enumerate(views):
            if index in (3, 5, 7, 8):  # the TIFF, the PNG and the 400 x 300 views
                continue
            pixels, depth = project(intrinsics(), view.pose, point)
            u, v = pixels[0]
            if depth[0] > 0 and 0 <= u < 320 and 0 <= v < 240:
                lines.append(f"{lon:.10f} {lat:.10f} {alt:.4f} {u:.2f} {v:.2f} img{index:03d}.jpg gcp{k}")
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """Twelve views (two at 400 x 300, one as 16-bit TIFF, one PNG) plus a corrupt JPEG, and three GCPs."""
    root = tmp_path_factory.mktemp("sfm")
    views = grid_views([10, 20, 30, 40], [1.2, 1.5, 1.8], seed=1)
    paths = write_views(root / "images", views, gps_sigma_m=0.02)
    big = grid_views([20, 30], [1.8], seed=1, size=(400, 300))  # the views of index 5 and 8
    for k, view in zip((5, 8), big, strict=True):
        write_views(root / "tmp", [view], gps_sigma_m=0.02, prefix=f"big{k}_", seed=k)
        paths[k].unlink()
        (root / "tmp" / f"big{k}_000.jpg").rename(paths[k])
    cv2.imwrite(str(root / "images" / "img003.tif"), views[3].image.astype(np.uint16) * 200 + 1000)
    paths[3].unlink()
    cv2.imwrite(str(root / "images" / "img007.png"), views[7].image)
    paths[7].unlink()
    (root / "images" / "broken.jpg").write_bytes(paths[0].read_bytes()[:2000])
    manifest = reconstruct(root / "images", root / "work", structure=STRUCTURE, camera=CAMERA,
                           gcp=write_gcp_list(root / "gcp_list.txt", views), stages={"sfm": {"gps_sigma_m": 0.02}},
                           until="sfm")
    return root, views, manifest


def test_every_usable_image_is_registered_and_the_corrupt_one_is_listed(run):
    root, views, manifest = run
    assert manifest["stages"]["sfm"]["state"] == "done"
    stats = json.loads((root / "work" / "sfm" / "stats.json").read_text())
    assert_conforms(root / "work" / "sfm" / "stats.json")
    assert stats["images_in"] == 13 and stats["images_used"] == 12 and stats["registered"] == 12
    assert stats["unregistered"] == [] and stats["models"] == 1
    assert stats["cameras"] == 2  # mixed resolutions: one camera per physical camera
    assert stats["mean_reprojection_error_px"] < 1.0
    frames = json.loads((root / "work" / "frames" / "stats.json").read_text())
    assert [s["file"] for s in frames["skipped"]] == ["broken.jpg"]
    assert "img003.png" in (root / "work" / "frames" / "selected.csv").read_text()


def test_the_model_is_metric_in_enu(run):
    root, views, _ = run
    stats = json.loads((root / "work" / "sfm" / "stats.json").read_text())
    geo = stats["georegistration"]
    assert geo["method"] == "gps+gcp+structure" and geo["metric"] is True
    assert geo["gcp_residual_rms_m"] < 0.01
    model = pycolmap.Reconstruction(root / "work" / "sfm" / "model")
    names = [f"img{k:03d}.{'png' if k in (3, 7) else 'jpg'}" for k in range(12)]
    worst_centre = worst_angle = 0.0
    for name, view in zip(names, views, strict=True):
        image = model.find_image_with_name(name)
        worst_centre = max(worst_centre, float(np.linalg.norm(image.projection_center() - view.pose.centre)))
        rotation = image.cam_from_world().rotation.matrix()
        worst_angle = max(worst_angle, rotation_angle_deg(rotation @ view.pose.rotation.T))
    assert worst_centre < 0.03 and worst_angle < 0.3
    assert geo["scale_uncertainty"] < 0.003


def test_a_second_run_is_up_to_date(run):
    root, _, _ = run
    manifest = reconstruct(root / "images", root / "work", structure=STRUCTURE, camera=CAMERA,
                           stages={"sfm": {"gps_sigma_m": 0.02}}, until="sfm")
    assert manifest["stages"]["sfm"]["state"] == "done"


def test_single_threaded_sfm_is_repeatable(run, tmp_path):
    root, _, _ = run
    models = []
    for attempt in range(2):
        work = tmp_path / f"work{attempt}"
        reconstruct(root / "images", work, structure=STRUCTURE, camera=CAMERA,
                    stages={"sfm": {"gps_sigma_m": 0.02, "num_threads": 1}}, until="sfm")
        model = pycolmap.Reconstruction(work / "sfm" / "model")
        models.append({image.name: image.cam_from_world().matrix() for image in model.images.values()})
    assert models[0].keys() == models[1].keys()
    assert all(np.array_equal(models[0][name], models[1][name]) for name in models[0])

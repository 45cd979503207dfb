"""The simulator's truth agrees with its images: crack reprojection, true cameras, ground_truth.json."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from core.documents import FLIGHT_LOG_COLUMNS
from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from geometry.geodesy import wgs84_to_enu
from geometry.optics import Intrinsics, Pose, project
from simulator.exif import read_gps
from simulator.simulate import simulate
from tests.contracts import assert_conforms
from tests.fixtures import TOWER


def _plan_near(tmp: Path, azimuth_deg: float, height_m: float, count: int) -> Path:
    """The tower plan cut to its ``count`` stops nearest (azimuth, height), one shot each."""
    plan = make_plan(load_inspection_spec(TOWER))
    target = np.array([np.sin(np.radians(azimuth_deg)), np.cos(np.radians(azimuth_deg)), height_m])

    def distance(wp) -> float:
        return float(np.linalg.norm(np.array([wp.x, wp.y, wp.z]) / [2.45, 2.45, 1.0] - target))

    stops = sorted((wp for wp in plan.waypoints if wp.shots), key=distance)[:count]
    plan = replace(plan, waypoints=[replace(wp, shots=1) for wp in sorted(stops, key=lambda wp: wp.id)])
    return write_plan(plan, tmp / "plan.json")


def _scene(tmp: Path, extra: str) -> Path:
    path = tmp / "scene.yaml"
    path.write_text(TOWER.read_text() + extra)
    return path


def _model(folder: Path) -> tuple[Intrinsics, dict[str, Pose]]:
    """The true cameras, read back through pycolmap (so the text model is checked too)."""
    rec = pycolmap.Reconstruction(str(folder))
    camera = next(iter(rec.cameras.values()))
    params = camera.params
    if camera.model.name == "PINHOLE":
        intr = Intrinsics(camera.width, camera.height, params[0], params[1], params[2], params[3])
    elif camera.model.name == "SIMPLE_RADIAL":
        intr = Intrinsics(camera.width, camera.height, params[0], params[0], params[1], params[2], params[3])
    else:
        assert camera.model.name == "OPENCV" and not params[5:].any()
        intr = Intrinsics(camera.width, camera.height, *params[:5])
    poses = {}
    for image in rec.images.values():
        rigid = image.cam_from_world() if callable(image.cam_from_world) else image.cam_from_world
        matrix = rigid.matrix()
        rotation, t = matrix[:, :3], matrix[:, 3]
        poses[image.name] = Pose(rotation=rotation, centre=-rotation.T @ t)
    return intr, poses


def _crack_centre_offsets(gray: np.ndarray, uv: np.ndarray, tangent: np.ndarray, half_px: float = 5.0) -> np.ndarray:
    """Offset (px) from each projected truth point to the darkness centroid across the crack there."""
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=-1)
    steps = np.arange(-half_px, half_px + 1e-9, 0.25)
    # Pixel (col, row) has its centre at (col + 0.5, row + 0.5): remap samples at integer centres.
    x = (uv[:, None, 0] - 0.5 + steps[None, :] * normal[:, None, 0]).astype(np.float32)
    y = (uv[:, None, 1] - 0.5 + steps[None, :] * normal[:, None, 1]).astype(np.float32)
    profile = cv2.remap(gray.astype(np.float32), x, y, cv2.INTER_LINEAR)
    outer = np.abs(steps) > half_px - 1.5
    background = np.median(profile[:, outer], axis=1, keepdims=True)
    darkness = np.clip(background - profile, 0.0, None)
    darkness[:, np.abs(steps) > half_px - 1.5] = 0.0
    return (darkness * steps).sum(axis=1) / np.maximum(darkness.sum(axis=1), 1e-9)


@pytest.mark.parametrize("k1", [0.0, -0.08])
def test_truth_cracks_project_onto_dark_pixels(tmp_path: Path, k1: float) -> None:
    plan = _plan_near(tmp_path, 50.0, 1.35, 3)
    scene = _scene(tmp_path, f"simulation: {{distortion_k1: {k1}, gps_sigma_m: 0.02}}\n")
    out = simulate(plan, scene, tmp_path / "data", scale=0.5, masks=True)
    truth = json.loads((out / "ground_truth.json").read_text())
    crack = next(c for c in truth["cracks"] if c["id"] == "C")
    intr, poses = _model(out / "truth")
    assert intr.k1 == pytest.approx(k1)
    points = np.array(crack["polyline_m"])
    widths = np.array(crack["widths_mm"])
    offsets = []
    for name in crack["images"]:
        gray = cv2.imread(str(out / "images" / name), cv2.IMREAD_GRAYSCALE)
        uv, depth = project(intr, poses[name], points)
        tangent = np.gradient(uv, axis=0)
        tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
        inside = (depth > 0) & np.all((uv > 10) & (uv < [intr.width - 10, intr.height - 10]), axis=1)
        # Points where the crack is at least 0.8 px wide, so there is a dark core to find.
        visible = inside & (widths >= 0.8 * truth["gsd_mm"])
        offsets.append(_crack_centre_offsets(gray, uv[visible][::5], tangent[visible][::5]))
    offsets = np.concatenate(offsets)
    assert len(offsets) > 200
    assert np.median(np.abs(offsets)) <= 0.5


def test_outputs_follow_the_contracts(tmp_path: Path) -> None:
    plan = _plan_near(tmp_path, 30.0, 1.5, 2)
    out = simulate(plan, TOWER, tmp_path / "data", scale=0.15, masks=True)
    assert_conforms(out / "ground_truth.json")
    rows = list(csv.reader((out / "flight_log.csv").open()))
    assert tuple(rows[0]) == FLIGHT_LOG_COLUMNS
    names = sorted(p.name for p in (out / "images").iterdir())
    assert len(names) == 2 and [r[0] for r in rows[1:]] == names
    for row in rows[1:]:
        lat, lon, alt = read_gps((out / "images" / row[0]).read_bytes())
        assert lat == pytest.approx(float(row[2]), abs=1e-8)
        assert lon == pytest.approx(float(row[3]), abs=1e-8)
        assert alt == pytest.approx(float(row[4]), abs=1e-3)
        mask = cv2.imread(str(out / "truth" / "masks" / row[0].replace(".jpg", ".png")), cv2.IMREAD_GRAYSCALE)
        assert mask.shape == (225, 300) and set(np.unique(mask)) <= {0, 255}
    _, poses = _model(out / "truth")
    assert sorted(poses) == names
    # GPS in the log is the true camera centre plus RTK-class noise (sigma 0.02 m per axis).
    reference = json.loads((out / "ground_truth.json").read_text())["origin"]
    fixes = np.array([[float(r[2]), float(r[3]), float(r[4])] for r in rows[1:]])
    errors = wgs84_to_enu(reference, fixes) - np.array([poses[r[0]].centre for r in rows[1:]])
    assert np.abs(errors).max() < 0.1 and np.abs(errors).max() > 1e-4
    assert (out / "truth" / "structure.ply").stat().st_size > 1000

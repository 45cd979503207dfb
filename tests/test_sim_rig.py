"""The rig simulator: where the cameras stand, what they see, the calibration boards, rig.yaml and the truth."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from cli.main import main
from core.errors import UserError
from flightplan.spec import BoardSpec
from geometry.optics import intrinsics_from_camera
from simulator.raycast import RayCaster
from simulator.rig import board_corners, board_poses, render_board, rig_document, rig_geometry, simulate_rig
from simulator.scene import read_scene
from tests.contracts import assert_conforms
from tests.fixtures import SCENES

RIG_WALL = SCENES / "rig_wall.yaml"
SCALE = 640 / 2592
"""The example's 5 MP camera at 640 x 480, which renders in a few seconds."""

TOWER_RIG = """structure: {type: frustum, base_radius_m: 2.0, top_radius_m: 1.6, height_m: 6.0}
cracks:
  - {id: T1, points: [[30, 2.9], [31, 3.1]], width_mm: 1.0}
rig:
  baseline_m: 0.25
  toe_in_deg: 3.0
  distance_m: 1.5
  tilt_deg: -20.0
  camera: mv_em120m_16mm
  target: [30, 3.0]
"""


def _geometry(scene: Path):
    spec, chart, _ = read_scene(scene)
    full = intrinsics_from_camera(spec.rig.camera.to_camera(), spec.simulation.distortion_k1)
    intr = full.resized(round(full.width * SCALE), round(full.height * SCALE))
    return spec, chart, rig_geometry(spec.rig, chart, intr)


def _scene(tmp: Path, text: str) -> Path:
    path = tmp / "scene.yaml"
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def rig_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The example rig scene through the command line, at 640 x 480."""
    out = tmp_path_factory.mktemp("rig") / "data"
    assert main(["simulate-rig", str(RIG_WALL), "-o", str(out), "--scale", str(SCALE)]) == 0
    return out


@pytest.mark.parametrize("which", ["box", "frustum"])
def test_left_axis_meets_the_target_at_the_distance_turned_by_the_tilt(tmp_path: Path, which: str) -> None:
    from geometry.mesh import structure_mesh

    scene = RIG_WALL if which == "box" else _scene(tmp_path, TOWER_RIG)
    spec, chart, geometry = _geometry(scene)
    axis = geometry.left.rotation[2]
    t, triangles = RayCaster(*structure_mesh(spec.structure)[:2]).cast(geometry.left.centre, axis[:, None])
    assert triangles[0] >= 0
    assert float(t[0]) == pytest.approx(spec.rig.distance_m, abs=2e-4)  # a frustum's facets sag by < 0.1 mm
    hit = geometry.left.centre + float(t[0]) * axis
    target_id, c1, c2 = chart.parse(spec.rig.target)
    assert np.linalg.norm(hit - chart.point(target_id, np.array(c1), np.array(c2))) < 2e-4
    # The axis is turned by the tilt from the inward normal, about the vertical: clockwise seen from above.
    inward = -geometry.normal
    turned = math.degrees(math.atan2(axis[0], axis[1]) - math.atan2(inward[0], inward[1]))
    assert (turned + 180.0) % 360.0 - 180.0 == pytest.approx(spec.rig.tilt_deg, abs=1e-9)
    assert axis[2] == pytest.approx(inward[2], abs=1e-12)
    assert math.degrees(math.acos(float(axis @ inward))) == pytest.approx(abs(spec.rig.tilt_deg), abs=0.5)
    assert geometry.left.rotation[0][2] == pytest.approx(0.0, abs=1e-12)  # no roll: the x axis stays level


def test_right_camera_is_the_baseline_to_the_right_toed_in() -> None:
    spec, _, geometry = _geometry(RIG_WALL)
    left, right = geometry.left, geometry.right
    offset = right.centre - left.centre
    assert np.linalg.norm(offset) == pytest.approx(spec.rig.baseline_m, abs=1e-12)
    assert offset @ left.rotation[0] == pytest.approx(spec.rig.baseline_m, abs=1e-12)
    forward_left, forward_right = left.rotation[2], right.rotation[2]
    assert math.degrees(math.acos(float(forward_left @ forward_right))) == pytest.approx(spec.rig.toe_in_deg)
    assert forward_right @ left.rotation[0] < 0  # turned towards the left camera: the axes converge
    # R and t carry world points from the left camera's frame into the right's.
    points = np.random.default_rng(0).normal(size=(5, 3)) + geometry.target_m
    in_left = (points - left.centre) @ left.rotation.T
    in_right = (points - right.centre) @ right.rotation.T
    np.testing.assert_allclose(in_left @ geometry.rotation.T + geometry.translation, in_right, atol=1e-12)


def _rig_file(data: Path) -> dict:
    return yaml.safe_load((data / "rig.yaml").read_text())


def _rig_camera(intr) -> tuple[np.ndarray, np.ndarray]:
    """K and dist of the left camera as rig.yaml writes them for these intrinsics."""
    _, _, geometry = _geometry(RIG_WALL)
    left = yaml.safe_load(rig_document(replace(geometry, intrinsics=intr), intr.k1, BoardSpec()))["left"]
    return np.array(left["K"]), np.array(left["dist"])


def test_rig_yaml_is_the_true_calibration(rig_data: Path) -> None:
    spec, _, geometry = _geometry(RIG_WALL)
    rig = _rig_file(rig_data)
    assert list(rig) == ["schema", "image_size", "left", "right", "R", "t", "rms_px", "pairs_used", "board"]
    assert rig["schema"] == "towerscan.rig/1" and rig["image_size"] == [640, 480]
    intr = geometry.intrinsics
    for side in ("left", "right"):
        # OpenCV's principal point: the top-left pixel's centre is (0, 0), not COLMAP's (0.5, 0.5).
        np.testing.assert_allclose(rig[side]["K"], [[intr.fx, 0, intr.cx - 0.5], [0, intr.fy, intr.cy - 0.5],
                                                    [0, 0, 1]])
        assert rig[side]["dist"] == [0.0] * 5
    np.testing.assert_allclose(rig["R"], geometry.rotation, atol=1e-11)
    np.testing.assert_allclose(rig["t"], geometry.translation, atol=1e-11)
    assert np.linalg.norm(rig["t"]) == pytest.approx(spec.rig.baseline_m)
    assert rig["rms_px"] is None and rig["pairs_used"] is None
    assert rig["board"] == {"cols": 9, "rows": 6, "square_mm": 25.0}
    assert yaml.safe_load((rig_data / "calibration" / "board.yaml").read_text()) == rig["board"]


def test_ground_truth_is_in_the_left_camera_frame(rig_data: Path) -> None:
    spec, chart, geometry = _geometry(RIG_WALL)
    truth = json.loads((rig_data / "ground_truth.json").read_text())
    assert truth["frame"] == "camera" and truth["distance_m"] == spec.rig.distance_m
    np.testing.assert_allclose(truth["plane"]["point_m"], [0.0, 0.0, spec.rig.distance_m], atol=1e-6)
    normal = np.array(truth["plane"]["normal"])
    assert math.degrees(math.acos(-normal[2])) == pytest.approx(spec.rig.tilt_deg, abs=1e-6)
    assert [c["id"] for c in truth["cracks"]] == [c.id for c in spec.cracks]
    for crack in truth["cracks"]:
        assert crack["images"] == ["left/pair_000.jpg", "right/pair_000.jpg"]
        points = np.array(crack["polyline_m"])
        # On the face's plane, and as long in the camera frame as on the structure.
        np.testing.assert_allclose((points - truth["plane"]["point_m"]) @ normal, 0.0, atol=2e-6)
        length_mm = np.linalg.norm(np.diff(points, axis=0), axis=1).sum() * 1000.0
        assert length_mm == pytest.approx(crack["length_mm"], rel=1e-5)
    assert len(truth["distractors"]) == len(spec.surface.marks)
    # Apart from its frame, the document is the contract's towerscan.cracks/1 (whose schema says "ENU" only).
    as_enu = rig_data.parent / "as_enu.json"
    as_enu.write_text(json.dumps({**truth, "frame": "ENU"}))
    assert_conforms(as_enu)


def _gray(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_GRAYSCALE).astype(np.float32)


def test_crack_points_project_onto_dark_pixels_in_both_images(rig_data: Path) -> None:
    rig = _rig_file(rig_data)
    truth = json.loads((rig_data / "ground_truth.json").read_text())
    widest = max(truth["cracks"], key=lambda c: c["max_width_mm"])
    widths = np.array(widest["widths_mm"])
    points = np.array(widest["polyline_m"])[widths > 1.5 * truth["gsd_mm"]]  # 1.5 pixels wide or more
    assert len(points) > 50
    for side, (rotation, translation) in (("left", (np.eye(3), np.zeros(3))),
                                          ("right", (np.array(rig["R"]), np.array(rig["t"])))):
        uv, _ = cv2.projectPoints(points, cv2.Rodrigues(rotation)[0], translation, np.array(rig[side]["K"]),
                                  np.array(rig[side]["dist"]))
        uv = uv.reshape(-1, 2).astype(np.float32)
        image = _gray(rig_data / side / "pair_000.jpg")
        assert np.all((uv >= 0) & (uv < [640, 480]))
        on_crack = cv2.remap(image, uv[:, 0], uv[:, 1], cv2.INTER_LINEAR)
        beside = cv2.remap(image, uv[:, 0] + 8.0, uv[:, 1], cv2.INTER_LINEAR)  # the crack runs up and down
        assert np.median(on_crack) < 0.75 * np.median(beside), side


def test_chessboard_corners_are_found_where_the_board_is(rig_data: Path) -> None:
    spec, _, geometry = _geometry(RIG_WALL)
    board = spec.rig.board
    poses = board_poses(geometry, board, spec.rig.board_poses, spec.simulation.seed)
    names = sorted(p.name for p in (rig_data / "calibration" / "left").iterdir())
    assert names == sorted(p.name for p in (rig_data / "calibration" / "right").iterdir())
    assert len(names) == len(poses) >= 15
    rig = _rig_file(rig_data)
    corners = board_corners(board)
    found, errors = 0, []
    for name, (rotation, origin) in zip(names, poses, strict=True):
        for side, (to_r, to_t) in (("left", (np.eye(3), np.zeros(3))),
                                   ("right", (np.array(rig["R"]), np.array(rig["t"])))):
            gray = cv2.imread(str(rig_data / "calibration" / side / name), cv2.IMREAD_GRAYSCALE)
            ok, detected = cv2.findChessboardCorners(gray, (board.cols, board.rows))
            if not ok:
                continue
            found += 1
            detected = cv2.cornerSubPix(gray, detected, (5, 5), (-1, -1),
                                        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)).reshape(-1, 2)
            true, _ = cv2.projectPoints(corners, cv2.Rodrigues(to_r @ rotation)[0], to_r @ origin + to_t,
                                        np.array(rig[side]["K"]), np.array(rig[side]["dist"]))
            true = true.reshape(-1, 2)
            # OpenCV may list the corners from either end of the board.
            errors.append(min(np.abs(detected - true).max(), np.abs(detected[::-1] - true).max()))
    assert found >= 0.8 * 2 * len(poses)
    assert max(errors) < 0.5, errors


@pytest.mark.parametrize(("old", "new", "expected", "at"), [
    ("distance_m: 1.0 ", "distance_m: -1.0 ", "rig.distance_m: Input should be greater than 0", "distance_m"),
    ("target: [south, 1.0, 1.5]", "target: [south, 2.5, 1.5]", "rig.target: u 2.5 m is off the south face", "target"),
    ("target: [south, 1.0, 1.5]", "target: [30, 1.5]", "rig.target: [30.0, 1.5] is not [face, u_m, h_m]", "target"),
    ("target: [south, 1.0, 1.5]", "target: [south, 1.0, 4.5]", "rig.target: height 4.5 m is off the structure",
     "target"),
    ("tilt_deg: 15.0", "tilt_deg: 95.0", "rig.tilt_deg: Input should be less than 80", "tilt_deg"),
    ("baseline_m: 0.2", "baseline_m: 3.0", "rig: the right camera's view of the target is outside its image", "rig"),
    ("square_mm: 25.0", "square_mm: 5.0", "rig: the cameras do not both see the whole 9x6 board", "board"),
])
def test_bad_rig_blocks_are_one_line_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str], old: str, new: str,
                                            expected: str, at: str) -> None:
    text = RIG_WALL.read_text()
    assert old in text
    scene = _scene(tmp_path, text.replace(old, new))
    line = next(number for number, row in enumerate(scene.read_text().splitlines(), start=1)
                if row.strip().startswith(f"{at}:"))
    with pytest.raises(UserError, match=f"^{scene}:{line}: .*{expected}".replace("[", r"\[")):
        simulate_rig(scene, tmp_path / "out")
    assert main(["simulate-rig", str(scene), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and expected in err
    assert not (tmp_path / "out").exists()


def test_a_scene_without_a_rig_is_refused(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="no rig block"):
        simulate_rig(SCENES / "pier_face.yaml", tmp_path / "out")


def test_a_distorted_board_matches_opencvs_model_of_the_rig_yaml_distortion() -> None:
    spec, _, geometry = _geometry(RIG_WALL)
    board = spec.rig.board
    intr = replace(geometry.intrinsics, k1=-0.12)
    rotation, origin = board_poses(geometry, board, 1, seed=5)[0]
    radiance = render_board(intr, rotation, origin, board)
    gray = np.round(np.power(radiance / radiance.max(), 1 / 2.2) * 255).astype(np.uint8)
    ok, detected = cv2.findChessboardCorners(gray, (board.cols, board.rows))
    assert ok
    detected = cv2.cornerSubPix(gray, detected, (5, 5), (-1, -1),
                                (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)).reshape(-1, 2)
    camera = _rig_camera(intr)
    true, _ = cv2.projectPoints(board_corners(board), cv2.Rodrigues(rotation)[0], origin, *camera)
    assert np.abs(detected - true.reshape(-1, 2)).max() < 0.3

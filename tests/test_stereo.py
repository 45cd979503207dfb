"""The binocular rig (issue 23): calibration from chessboard pairs, and a pair's cracks measured on the surface's
plane, on pairs rendered in two cameras of known intrinsics, distortion and pose (tests/rig_scenes.py)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import jsonschema
import numpy as np
import pytest

from cli.main import main
from core.errors import UserError
from segmentation.skeleton import Segment
from segmentation.widths import WidthPair
from stereo.calibration import board_pairs, parse_board
from stereo.pair import (
    PairOptions,
    Plane,
    Surface,
    central_projection,
    fit_surface,
    local_planes,
    measure_pair,
    measure_path,
    sustained_max_along,
)
from stereo.rig import RIG_SCHEMA, Rig, RigCamera, read_rig
from stereo.strands import GapRule, MeasuredPath, crack_strands
from tests.fixtures import CONTRACTS
from tests.rig_scenes import board_views, line_scene, true_rig


def rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation taking ``a`` to ``b``."""
    return math.degrees(np.linalg.norm(cv2.Rodrigues(a @ b.T)[0]))


@pytest.fixture(scope="module")
def boards(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return board_views(tmp_path_factory.mktemp("boards"), true_rig(), pairs=12)


@pytest.fixture(scope="module")
def measured(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """A 3-mm × 300-mm line on a plane 1 m away turned 20°, measured by ``towerscan pair``."""
    folder = tmp_path_factory.mktemp("pair")
    scene = line_scene(folder / "data")
    out = folder / "out"
    assert main(["pair", str(scene.left), str(scene.right), "--rig", str(scene.rig), "-o", str(out)]) == 0
    return scene, json.loads((out / "cracks.json").read_text()), out


def test_calibration_recovers_the_rig(boards: Path, tmp_path: Path) -> None:
    truth = true_rig()
    rig_yaml = tmp_path / "rig.yaml"
    assert main(["calibrate-rig", str(boards), "--board", "9x6", "--square-mm", "25", "-o", str(rig_yaml)]) == 0
    rig = read_rig(rig_yaml)
    assert rig.rms_px is not None and rig.rms_px <= 0.3
    assert rig.pairs_used == 12 and rig.board is not None and rig.board.cols == 9
    assert tuple(rig.image_size) == truth.size
    assert rotation_deg(rig.rotation, truth.rotation) < 0.1
    assert np.linalg.norm(rig.translation - truth.translation) < 0.01 * np.linalg.norm(truth.translation)
    for camera, matrix in ((rig.left, truth.k_left), (rig.right, truth.k_right)):
        assert np.allclose(camera.matrix, matrix, rtol=0.01, atol=2.0)
    assert rig_yaml.read_text().startswith(f"schema: {RIG_SCHEMA}\nimage_size: [1024, 768]\nleft:  {{K: [[")


def test_calibration_refuses_too_few_boards(boards: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    few = tmp_path / "few"
    for side in ("left", "right"):
        (few / side).mkdir(parents=True)
        for path in sorted((boards / side).iterdir())[:3]:
            shutil.copy(path, few / side / path.name)
    blank = np.full((768, 1024), 128, np.uint8)  # a pair without a board
    for side in ("left", "right"):
        cv2.imwrite(str(few / side / "empty.png"), blank)
    assert main(["calibrate-rig", str(few), "--board", "9x6", "--square-mm", "25", "-o", str(tmp_path / "r.yaml")]) == 2
    line = capsys.readouterr().err.strip()
    assert "found in both images of 3 of 4 pairs; need at least 5" in line and "\n" not in line


def test_calibration_refuses_unpaired_and_mixed_sizes(boards: Path, tmp_path: Path) -> None:
    odd = tmp_path / "odd"
    shutil.copytree(boards, odd)
    (odd / "right" / "board_00.png").rename(odd / "right" / "other.png")
    with pytest.raises(UserError, match="without a partner of the same stem"):
        board_pairs(odd)
    (odd / "right" / "other.png").rename(odd / "right" / "board_00.png")
    cv2.imwrite(str(odd / "right" / "board_01.png"), np.zeros((600, 800), np.uint8))
    code = main(["calibrate-rig", str(odd), "--board", "9x6", "--square-mm", "25", "-o", str(tmp_path / "r.yaml")])
    assert code == 2
    with pytest.raises(UserError, match="COLSxROWS"):
        parse_board("9by6")


def test_pair_measures_a_line_on_a_tilted_plane(measured: tuple) -> None:
    scene, document, out = measured
    assert document["frame"] == "camera" and document["schema"] == "towerscan.cracks/1"
    surface = document["surface"]
    assert abs(surface["distance_m"] - scene.plane_distance_m) < 0.005 * scene.plane_distance_m
    assert abs(surface["tilt_deg"] - 20.0) < 0.5
    assert surface["rms_mm"] < 2.0
    crack = max(document["cracks"], key=lambda c: c["length_mm"])
    assert abs(crack["length_mm"] - scene.length_mm) < 0.02 * scene.length_mm
    assert abs(crack["median_width_mm"] - scene.width_mm) < 0.05 * scene.width_mm  # 3.05 mm on 2026-12-22
    assert abs(crack["mean_width_mm"] - scene.width_mm) < 0.10 * scene.width_mm  # 3.08 mm
    ends = np.array(crack["polyline_m"])[[0, -1]]
    truth = np.array([scene.start_m, scene.end_m])
    if np.linalg.norm(ends[0] - truth[0]) > np.linalg.norm(ends[0] - truth[1]):
        truth = truth[::-1]
    assert np.linalg.norm(ends - truth, axis=1).max() < 0.01  # ends within 1 cm (the skeleton's trimmed tips)
    assert crack["orientation"] == "vertical"  # 70° from the plane's horizontal
    assert len(crack["polyline_m"]) == len(crack["widths_mm"]) == len(crack["polyline_px"])
    schema = json.loads((CONTRACTS / "cracks-v1.schema.json").read_text())
    for record in document["cracks"]:
        jsonschema.validate(record, schema["properties"]["cracks"]["items"])
    pdf = out / "pair.pdf"
    assert pdf.read_bytes().startswith(b"%PDF") and pdf.stat().st_size > 20_000


def test_pair_measures_a_two_pixel_line(tmp_path: Path) -> None:
    """2.2 mm at 1 m with a 1000-px focal length: about 2.1 px across in the image."""
    scene = line_scene(tmp_path / "data", width_mm=2.2, seed=2)
    document = json.loads(measure_pair(scene.left, scene.right, scene.rig, tmp_path / "out").read_text())
    crack = max(document["cracks"], key=lambda c: c["length_mm"])
    assert abs(crack["length_mm"] - scene.length_mm) < 0.02 * scene.length_mm
    assert abs(crack["median_width_mm"] - scene.width_mm) < 0.10 * scene.width_mm
    assert abs(crack["mean_width_mm"] - scene.width_mm) < 0.10 * scene.width_mm


def test_local_planes_follow_a_curved_surface() -> None:
    """Matches on a tower (radius 2 m, axis vertical, 1 m away): projected onto local planes, points along a
    horizontal line of the image land within 1.5 mm of the surface; the global plane is off by a centimetre."""
    rig = plain_rig(focal_px=1000.0)
    radius, axis_z = 2.0, 3.0
    angles = np.radians(np.linspace(-9, 9, 80))
    heights = np.linspace(-0.2, 0.2, 30)
    a, h = np.meshgrid(angles, heights)
    points = np.stack([radius * np.sin(a), h, axis_z - radius * np.cos(a)], axis=-1).reshape(-1, 3)
    pixels = points[:, :2] / points[:, 2:] * 1000.0 + 500.0
    thresholds = np.full(len(points), 0.002)
    global_plane = Plane.fit(points)
    surface = Surface(global_plane, points, pixels, np.ones(len(points), bool), thresholds)
    query = np.stack([np.linspace(250, 750, 50), np.full(50, 500.0)], axis=1)
    options = PairOptions(min_local_matches=12)
    planes = local_planes(surface, query, rig, options)
    # All fitted at once, each is the plane Plane.fit gives the matches near its pixel (those on it, refitted).
    near = np.linalg.norm(pixels - query[10], axis=1) <= options.local_radius * 1000.0
    by_hand = Plane.fit(points[near])
    by_hand = Plane.fit(points[near & (by_hand.residuals(points) < thresholds)])
    assert np.allclose(planes[10].normal, by_hand.normal, atol=1e-9)
    assert planes[10].distance_m == pytest.approx(by_hand.distance_m, abs=1e-9)
    projected = central_projection(query, rig.left, planes)
    off_surface = np.abs(np.hypot(projected[:, 0], projected[:, 2] - axis_z) - radius)
    assert off_surface.max() < 0.0015
    flat = central_projection(query, rig.left, [global_plane] * len(query))
    assert np.abs(np.hypot(flat[:, 0], flat[:, 2] - axis_z) - radius).max() > 0.006


def plain_rig(focal_px: float) -> Rig:
    """A distortion-free rig of 1000 × 1000 px (the plane tests need only its left camera and focal length)."""
    camera = RigCamera(K=[[focal_px, 0, 500.0], [0, focal_px, 500.0], [0, 0, 1]], dist=[0, 0, 0, 0, 0])
    return Rig(image_size=(1000, 1000), left=camera, right=camera, R=np.eye(3).tolist(), t=[-0.2, 0, 0])


def test_fewer_than_three_matches_on_a_plane_is_refused() -> None:
    rig = plain_rig(1000.0)
    points = np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 1.0]])
    with pytest.raises(UserError, match="fewer than 3 matches on the surface"):
        fit_surface(points, np.zeros((2, 2)), rig, PairOptions())


def test_pair_bad_inputs(measured: tuple, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    scene = measured[0]
    out = str(tmp_path / "out")
    noise = np.random.default_rng(5).integers(0, 255, (768, 1024), dtype=np.uint8)
    unrelated = tmp_path / "unrelated.png"
    cv2.imwrite(str(unrelated), cv2.GaussianBlur(noise, (0, 0), 3))
    broken = tmp_path / "broken.png"
    broken.write_bytes(b"not an image")
    small = tmp_path / "small.png"
    cv2.imwrite(str(small), np.zeros((480, 640), np.uint8))
    wrong_schema = tmp_path / "wrong.yaml"
    wrong_schema.write_text(scene.rig.read_text().replace(RIG_SCHEMA, "towerscan.rig/9"))
    cases = [
        ([str(scene.left), str(unrelated), "--rig", str(scene.rig)], "do not overlap"),
        ([str(scene.left), str(broken), "--rig", str(scene.rig)], "broken.png"),
        ([str(small), str(scene.right), "--rig", str(scene.rig)], "is for a 1024x768 camera"),
        ([str(scene.left), str(scene.right), "--rig", str(wrong_schema)], "expected 'towerscan.rig/1'"),
    ]
    for args, expected in cases:
        assert main(["pair", *args, "-o", out]) == 2, expected
        line = capsys.readouterr().err.strip()
        assert expected in line and "\n" not in line, line
    assert not (tmp_path / "out" / "cracks.json").exists()


def test_max_width_is_a_sustained_stretch_not_a_spike() -> None:
    """A run of 5 mm (10 GSD at 0.5 mm) on a 1-mm crack: one 5-mm sample and a 2-mm spot 3.5 mm long (70 % of
    the run) leave the max at 1 mm; a 1.8-mm stretch 8 mm long sets it, one 0.5-mm dropout in it or not."""
    arc = np.concatenate([[0.0], np.cumsum(np.tile([0.5, 0.7], 40))])  # straight and diagonal skeleton steps
    widths = np.ones(len(arc))
    widths[20] = 5.0
    widths[(arc > 30.0) & (arc < 33.5)] = 2.0
    assert sustained_max_along(arc, widths, 5.0, held=0.8) == pytest.approx(1.0)
    widths[(arc > 10.0) & (arc < 18.0)] = 1.8
    assert sustained_max_along(arc, widths, 5.0, held=0.8) == pytest.approx(1.8)
    widths[np.argmin(np.abs(arc - 14.0))] = 0.5
    assert sustained_max_along(arc, widths, 5.0, held=0.8) == pytest.approx(1.8)
    assert sustained_max_along(arc[:5], widths[:5], 5.0, held=0.8) == pytest.approx(1.0)  # shorter than the run


def straight_piece(start_px: tuple[float, float], end_px: tuple[float, float]) -> tuple[Segment, MeasuredPath]:
    """A skeleton segment from ``start_px`` to ``end_px`` (x, y) with free ends, measured on a plane 1 m away at
    1 mm a pixel, 0.5 mm wide."""
    count = int(np.hypot(end_px[0] - start_px[0], end_px[1] - start_px[1])) + 1
    xy = np.linspace(start_px, end_px, count)
    segment = Segment(np.round(xy[:, ::-1]).astype(int), True, True)
    polyline_m = np.column_stack([xy / 1000.0, np.ones(count)])
    return segment, MeasuredPath(polyline_m, np.full(count, 0.5), xy, np.ones(count), True)


def test_pieces_in_line_across_a_gap_are_one_crack() -> None:
    """Three pieces of one crack with gaps of 30 and 20 px, the middle one drawn backwards, and a parallel crack
    40 px beside them: one crack of three pieces whose length counts the bridges, and the parallel one apart."""
    pieces = [straight_piece((0, 0), (100, 10)), straight_piece((230, 23), (130, 13)),
              straight_piece((250, 25), (400, 40)), straight_piece((0, 40), (200, 60))]
    segments, paths = [s for s, _ in pieces], [p for _, p in pieces]
    cracks = crack_strands(segments, paths, GapRule())
    assert len(cracks) == 2
    crack = cracks[0]
    assert len(crack) == 1 and len(crack[0].pieces) == 3
    assert crack[0].bridged_mm == pytest.approx(math.hypot(30, 3) + math.hypot(20, 2), rel=1e-6)
    assert crack[0].length_mm == pytest.approx(math.hypot(400, 40), rel=1e-6)
    assert np.all(np.diff(crack[0].polyline_px[:, 0]) > 0)  # chained in order, the middle piece turned round
    assert len(cracks[1][0].pieces) == 1
    assert len(crack_strands(segments, paths, None)) == 4  # junctions only
    assert len(crack_strands(segments, paths, GapRule(gap_gsd=15.0))) == 4  # gaps longer than the rule


def test_width_is_across_the_crack_not_along_an_oblique_profile() -> None:
    """A vertical crack 2 px wide on a plane 1 m away (1 mm a pixel), its profiles 30° off its normal: the
    edge-to-edge step is 2.31 mm, the width across the crack 2 mm."""
    rig = plain_rig(1000.0)
    rows = np.arange(100, 400)
    segment = Segment(np.column_stack([rows, np.full(len(rows), 499)]), True, True)
    skew = math.tan(math.radians(30.0))
    pairs = [WidthPair((499.5, row + 0.5), ((498.5, row + 0.5 - skew), (500.5, row + 0.5 + skew)), 2.31, True)
             for row in rows[::5]]
    plane = Plane(np.array([0.0, 0.0, 1.0]), 1.0)
    surface = Surface(plane, np.zeros((0, 3)), np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0))
    path = measure_path(segment, pairs, surface, rig, PairOptions(local_planes=False))
    assert np.allclose(path.widths_mm, 2.0, atol=1e-6)
    assert path.length_mm == pytest.approx(299.0, rel=1e-6)

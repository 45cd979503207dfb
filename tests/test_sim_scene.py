"""Scenes: the examples load and simulate; bad cracks and mismatched structures are user errors."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.errors import UserError
from flightplan.plan import Waypoint, write_plan
from flightplan.planner import make_plan
from flightplan.spec import BranchSpec, CrackSpec, load_inspection_spec
from geometry.chart import chart_for
from simulator.cracks import Area, build_crack, random_crack_specs
from simulator.scene import load_scene
from simulator.simulate import simulate
from simulator.truth import crack_truth
from tests.contracts import assert_conforms
from tests.fixtures import SCENES


def _first_stops(scene: Path, tmp: Path, count: int) -> Path:
    plan = make_plan(load_inspection_spec(scene))
    return write_plan(replace(plan, waypoints=plan.waypoints[:count]), tmp / "plan.json")


@pytest.mark.parametrize("name", ["tower_section.yaml", "pier_face.yaml"])
def test_example_scenes_simulate(tmp_path: Path, name: str) -> None:
    scene = SCENES / name
    out = simulate(_first_stops(scene, tmp_path, 2), scene, tmp_path / "data", scale=0.1)
    truth = json.loads((out / "ground_truth.json").read_text())
    spec = load_inspection_spec(scene)
    assert [c["id"] for c in truth["cracks"]] == [c.id for c in spec.cracks]
    assert_conforms(out / "ground_truth.json")
    assert len(list((out / "images").iterdir())) == sum(wp.shots for wp in make_plan(spec).waypoints[:2])


def _bad_scene(tmp: Path, base: str, old: str, new: str) -> Path:
    text = (SCENES / base).read_text()
    assert old in text
    path = tmp / "bad.yaml"
    path.write_text(text.replace(old, new))
    return path


@pytest.mark.parametrize(("base", "old", "new", "expected"), [
    ("tower_section.yaml", "[13, 1.95]", "[13, 3.4]", ["crack A", "point 5", "height 3.4 m is off the structure"]),
    ("tower_section.yaml", "width_mm: 0.5", "width_mm: 0.0", ["crack B", "width_mm must be > 0"]),
    ("tower_section.yaml", "width_mm: 0.5", "width_mm: -0.2", ["crack B", "width_mm must be > 0"]),
    ("tower_section.yaml", "[1.5, 1.2, 0.9, 0.4]", "[1.5, 1.2, 0.9]", ["crack C", "3 values for 4 points"]),
    ("pier_face.yaml", "[east, 0.6, 1.1]", "[up, 0.6, 1.1]", ["crack P2", "unknown face 'up'"]),
    ("pier_face.yaml", "[east, 1.0, 1.05]", "[east, 1.3, 1.05]", ["crack P2", "u 1.3 m is off the east face"]),
    ("pier_face.yaml", "[east, 1.0, 1.05]", "[north, 1.0, 1.05]", ["crack P2", "different faces"]),
    ("tower_section.yaml", "[8, 1.0]", "[south, 8, 1.0]", ["crack A", "point 1", "not [azimuth_deg, h_m]"]),
])
def test_bad_cracks_are_rejected_with_id_and_reason(tmp_path: Path, base: str, old: str, new: str,
                                                    expected: list[str]) -> None:
    path = _bad_scene(tmp_path, base, old, new)
    with pytest.raises(UserError) as caught:
        load_scene(path)
    message = str(caught.value)
    assert message.startswith(f"{path}:") and "\n" not in message
    for part in expected:
        assert part in message


def test_a_scene_of_another_structure_is_rejected(tmp_path: Path) -> None:
    plan = _first_stops(SCENES / "tower_section.yaml", tmp_path, 1)
    scene = _bad_scene(tmp_path, "tower_section.yaml", "base_radius_m: 1.75", "base_radius_m: 1.8")
    with pytest.raises(UserError, match="structure differs from the plan's.*base_radius_m 1.8 in the scene"):
        simulate(plan, scene, tmp_path / "data")


def test_random_cracks_are_reproducible_and_on_the_structure() -> None:
    spec = load_inspection_spec(SCENES / "pier_face.yaml")
    chart = chart_for(spec.structure)
    areas = [Area(chart=2, c1=(0.0, 2.0), c2=(0.5, 2.5)), Area(chart=1, c1=(0.0, 1.2), c2=(0.5, 2.5))]
    first, again = random_crack_specs(chart, areas, 12, seed=4), random_crack_specs(chart, areas, 12, seed=4)
    assert first == again and len({c.id for c in first}) == 12
    kinds = set()
    for spec_crack in first:
        crack = build_crack(spec_crack, chart, 4)
        for path in crack.paths:
            assert all(chart.problem(path.chart, a, b) is None for a, b in zip(path.c1, path.c2, strict=True))
            assert (path.widths_m > 0).all()
        kinds.add(bool(crack.branches))
    assert kinds == {True, False}


def test_video_mode_writes_a_frame_per_log_row(tmp_path: Path) -> None:
    scene = SCENES / "tower_section.yaml"
    plan = make_plan(load_inspection_spec(scene))
    a = plan.waypoints[0]
    b = Waypoint(id=2, x=a.x + 0.1, y=a.y, z=a.z, heading_deg=a.heading_deg + 4.0, gimbal_pitch_deg=0.0, shots=0)
    path = write_plan(replace(plan, waypoints=[replace(a, shots=1), b]), tmp_path / "plan.json")
    out = simulate(path, scene, tmp_path / "data", video=True, scale=0.1)
    rows = list(csv.DictReader((out / "flight_log.csv").open()))
    # 1 s hover + one 0.7 s shot interval, then 0.1 m at 2 m/s: 1.75 s of flight at 30 fps.
    assert len(rows) == 53 and rows[0]["image"] == "frame_000000.jpg"
    capture = cv2.VideoCapture(str(out / "video.mp4"))
    frames = 0
    while True:
        ok, frame = capture.read()
        if not ok:
            break
        frames += 1
        assert frame.shape == (72, 96, 3)
    assert frames == len(rows)
    # The last frame (t = 52/30 s) is two thirds along the leg, where the heading turns from 180 to 184.
    assert float(rows[-1]["yaw_deg"]) == pytest.approx(180.0 + 4.0 * (52 / 30 - 1.7) / 0.05, abs=1e-3)


def test_training_mode_cuts_labelled_patches(tmp_path: Path) -> None:
    scene = SCENES / "pier_face.yaml"
    out = simulate(_first_stops(scene, tmp_path, 2), scene, tmp_path / "data", scale=0.3, training=True,
                   masks=True, random_cracks=6)
    truth = json.loads((out / "ground_truth.json").read_text())
    assert len(truth["cracks"]) == 2 + 6
    patches = sorted((out / "train" / "images").iterdir())
    # A 600 x 450 image gives 2 x 2 patches of 341 x 227 (padded).
    assert len(patches) == 2 * 4
    for patch in patches:
        image = cv2.imread(str(patch), cv2.IMREAD_GRAYSCALE)
        mask = cv2.imread(str(out / "train" / "masks" / patch.name), cv2.IMREAD_GRAYSCALE)
        labels = cv2.imread(str(out / "train" / "labels" / patch.name), cv2.IMREAD_GRAYSCALE)
        assert image.shape == mask.shape == (227, 341) and labels.shape == (19, 31)
        assert (labels.max() > 0) == (mask.max() > 0)
    masks = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in (out / "truth" / "masks").iterdir()]
    assert sum(int(np.count_nonzero(m)) for m in masks) > 0


def test_meander_and_branches_are_part_of_the_truth() -> None:
    spec = load_inspection_spec(SCENES / "tower_section.yaml")
    chart = chart_for(spec.structure)
    straight = CrackSpec(id="S", points=[[20.0, 1.0], [20.0, 1.6]], width_mm=0.5)
    wavy = CrackSpec(id="S", points=[[20.0, 1.0], [20.0, 1.6]], width_mm=0.5, tortuosity_mm=2.0,
                     branches=[BranchSpec(points=[[20.0, 1.3], [23.0, 1.4]], width_mm=[0.3, 0.1])])
    plain, meander = (crack_truth(chart, build_crack(c, chart, 7), [], 0.48) for c in (straight, wavy))
    assert plain["length_mm"] == pytest.approx(600.0, abs=0.01) and plain["orientation"] == "vertical"
    assert meander["orientation"] == "branched" and len(meander["branches"]) == 1
    main = np.array(meander["polyline_m"])
    # The meander moves the path across itself (RMS 2 mm) and keeps the tips (to the 1 um of the JSON).
    across = np.degrees(np.arctan2(main[:, 0], main[:, 1])) - 20.0
    lateral_mm = np.radians(across) * 1750.0
    assert 1.0 < lateral_mm.std() < 3.0 and abs(lateral_mm[0]) < 1e-3 and abs(lateral_mm[-1]) < 1e-3
    branch_mm = np.linalg.norm(np.diff(np.array(meander["branches"][0]["polyline_m"]), axis=0), axis=1).sum() * 1000
    assert meander["length_mm"] == pytest.approx(
        np.linalg.norm(np.diff(main, axis=0), axis=1).sum() * 1000 + branch_mm, rel=1e-4)
    assert meander["length_mm"] > plain["length_mm"] + branch_mm

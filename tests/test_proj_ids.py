"""Crack ids from where a crack is, kept across reruns and inspections (projection.ids, issue 21)."""

from __future__ import annotations

import copy
import json
import random

import numpy as np
import pytest

from geometry.specs import BoxSpec, CylinderSpec
from geometry.structures import face_point
from projection.ids import LOCATION_ID, PREVIOUS_INSPECTION, RERUN, EarlierCracks, assign_ids, location_prefix
from projection.measure import crack_record
from projection.merge import MergedCrack
from projection.stage import ProjectionOptions
from tests.contracts import assert_conforms

CYLINDER = CylinderSpec(type="cylinder", base_radius_m=2.0, height_m=20.0)
BOX = BoxSpec(type="box", width_m=3.0, depth_m=2.0, height_m=20.0, rotation_deg=20.0)
TOLERANCE_MM = ProjectionOptions().id_tolerance_mm
MIN_OVERLAP = ProjectionOptions().id_min_overlap


def _on_cylinder(azimuth_deg: float, h0: float, h1: float, radius: float = 2.0) -> np.ndarray:
    """A vertical crack on the cylinder at ``azimuth_deg``, from ``h0`` to ``h1`` m, a vertex every cm."""
    a = np.radians(azimuth_deg)
    heights = np.linspace(h0, h1, max(2, int(round(abs(h1 - h0) / 0.01)) + 1))
    return np.column_stack([np.full_like(heights, radius * np.sin(a)), np.full_like(heights, radius * np.cos(a)),
                            heights])


def _record(points: np.ndarray, structure: CylinderSpec | BoxSpec = CYLINDER) -> dict:
    """A cracks.json record of a 0.4 mm crack along ``points``, measured as the stage measures it."""
    crack = MergedCrack(main=points, main_widths_mm=np.full(len(points), 0.4), images=["IMG_0001.jpg"])
    return crack_record("", crack, structure, 0.5, ["IMG_0001.jpg"])


def _ids(records: list[dict], earlier: list[EarlierCracks] = ()) -> list[str]:
    records = copy.deepcopy(records)
    assign_ids(records, list(earlier), TOLERANCE_MM, MIN_OVERLAP)
    return [r["id"] for r in records]


def _rerun(records: list[dict], previous: list[dict]) -> list[dict]:
    records = copy.deepcopy(records)
    assign_ids(records, [EarlierCracks(RERUN, previous)], TOLERANCE_MM, MIN_OVERLAP)
    return records


def _scene() -> list[dict]:
    """Four cracks: two in the south sector's 12 m band, one in the north's, one north-east at 3 m."""
    return [_record(_on_cylinder(180.0, 12.10, 12.50)), _record(_on_cylinder(175.0, 12.05, 12.60)),
            _record(_on_cylinder(2.0, 12.20, 12.80)), _record(_on_cylinder(44.0, 3.30, 3.40))]


def test_ids_say_where_the_crack_is():
    ids = _ids(_scene())
    # The two in one band numbered by the height of their middle (12.30 m, 12.325 m), then azimuth.
    assert ids == ["C-S-012-01", "C-S-012-02", "C-N-012-01", "C-NE-003-01"]
    assert all(LOCATION_ID.match(i) for i in ids)
    assert location_prefix({"azimuth_deg": 337.6, "height_m": -0.2}) == "C-N-000"
    assert location_prefix({"azimuth_deg": 337.4, "height_m": 101.9}) == "C-NW-101"


def test_box_faces_name_their_ids(tmp_path):
    spec = BOX
    south = np.array([face_point(spec, "south", 1.0, h) for h in np.linspace(5.2, 5.6, 41)])
    east = np.array([face_point(spec, "east", 0.5, h) for h in np.linspace(7.1, 7.3, 21)])
    records = [_record(south, spec), _record(east, spec)]
    assign_ids(records, [], TOLERANCE_MM, MIN_OVERLAP)
    assert [r["id"] for r in records] == ["C-S-005-01", "C-E-007-01"]
    document = {"schema": "towerscan.cracks/1", "frame": "ENU", "gsd_mm": 0.5, "cracks": records}
    (tmp_path / "cracks.json").write_text(json.dumps(document))
    assert_conforms(tmp_path / "cracks.json")


def test_the_order_of_the_cracks_does_not_change_the_ids():
    scene = _scene()
    expected = dict(zip((r["polyline_m"][0][2] for r in scene), _ids(scene), strict=True))
    previous = _rerun(scene[:2], [])
    for seed in range(5):
        shuffled = scene[:]
        random.Random(seed).shuffle(shuffled)
        assert dict(zip((r["polyline_m"][0][2] for r in shuffled), _ids(shuffled), strict=True)) == expected
        again = _rerun(shuffled, random.Random(seed).sample(previous, len(previous)))
        assert {r["polyline_m"][0][2]: r["id"] for r in again} == {r["polyline_m"][0][2]: i
                                                                   for r, i in zip(scene, _ids(scene), strict=True)}


def test_a_rerun_keeps_the_ids():
    first = _rerun(_scene(), [])
    second = _rerun(_scene(), first)
    assert [r["id"] for r in second] == [r["id"] for r in first]
    assert second == first  # unchanged cracks: the rerun writes what the first run wrote, no id_match


def test_a_missing_crack_keeps_the_others_ids_and_its_id_is_not_reused():
    first = _rerun(_scene(), [])
    # The upper south crack (C-S-012-02) is not found again; a new one appears in its band.
    scene = [_record(_on_cylinder(180.0, 12.10, 12.50)), _record(_on_cylinder(2.0, 12.20, 12.80)),
             _record(_on_cylinder(44.0, 3.30, 3.40)), _record(_on_cylinder(200.0, 12.70, 12.90))]
    second = _rerun(scene, first)
    assert [r["id"] for r in second] == ["C-S-012-01", "C-N-012-01", "C-NE-003-01", "C-S-012-03"]
    assert "id_match" not in second[3]


def test_a_crack_moved_within_the_tolerance_keeps_its_id_one_moved_far_does_not():
    first = _rerun(_scene(), [])
    # 5 mm off the surface's old place (radius) and 3 mm up: the same crack; 15 cm round the tower: another.
    moved = [_record(_on_cylinder(180.0, 12.103, 12.503, radius=2.005)), _record(_on_cylinder(175.0, 12.05, 12.60)),
             _record(_on_cylinder(6.3, 12.20, 12.80)), _record(_on_cylinder(44.0, 3.30, 3.40))]
    second = _rerun(moved, first)
    assert second[0]["id"] == first[0]["id"] and "id_match" not in second[0]  # kept, unchanged
    assert second[2]["id"] == "C-N-012-02" and "id_match" not in second[2]
    # Grown by 10 cm at its top: still the crack, kept, but its geometry changed (a review of it is flagged).
    grown = _rerun([_record(_on_cylinder(180.0, 12.10, 12.60))], first)
    assert grown[0]["id"] == first[0]["id"]
    assert grown[0]["id_match"]["geometry_changed"] is True
    assert grown[0]["id_match"]["length_change_mm"] == pytest.approx(100.0, abs=1.0)


def test_a_previous_inspections_id_is_kept_the_replaced_files_first():
    inspection = _rerun([_record(_on_cylinder(180.0, 12.10, 12.50)), _record(_on_cylinder(90.0, 8.0, 8.3))], [])
    inspection[0]["id"], inspection[1]["id"] = "C001", "C002"  # an inspection made before this scheme
    # The replaced file holds the first crack as C-S-012-07, and knows of a C002 (another crack, since gone).
    replaced = [{**_rerun([_record(_on_cylinder(180.0, 12.10, 12.50))], [])[0], "id": "C-S-012-07"},
                {**_record(_on_cylinder(300.0, 1.0, 1.2)), "id": "C002"}]
    scene = [_record(_on_cylinder(180.0, 12.10, 12.50)), _record(_on_cylinder(90.0, 8.0, 8.3)),
             _record(_on_cylinder(90.0, 15.0, 15.3))]
    records = copy.deepcopy(scene)
    assign_ids(records, [EarlierCracks(RERUN, replaced), EarlierCracks(PREVIOUS_INSPECTION, inspection)],
               TOLERANCE_MM, MIN_OVERLAP)
    assert records[0]["id"] == "C-S-012-07" and "id_match" not in records[0]  # kept from the rerun, unchanged
    # The inspection's C002 is the replaced file's name of another crack: not handed on.
    assert records[1]["id"] == "C-E-008-01" and "id_match" not in records[1]
    assert records[2]["id"] == "C-E-015-01"
    records = copy.deepcopy(scene)
    assign_ids(records, [EarlierCracks(PREVIOUS_INSPECTION, inspection)], TOLERANCE_MM, MIN_OVERLAP)
    assert [r["id"] for r in records] == ["C001", "C002", "C-E-015-01"]
    assert records[1]["id_match"]["source"] == PREVIOUS_INSPECTION

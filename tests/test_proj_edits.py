"""projection.edits: the inspector's merges and splits, measured anew by projection.measure."""

from __future__ import annotations

import json

import numpy as np
import pytest

from core.errors import UserError
from geometry.polylines import arc_length
from geometry.specs import CylinderSpec
from geometry.structures import round_point
from projection.edits import apply_review_edits
from projection.measure import crack_record
from projection.merge import MergedCrack
from reports.review import ReviewEdit, ReviewSpec
from tests.contracts import assert_conforms

TOWER = CylinderSpec(type="cylinder", base_radius_m=2.0, height_m=10.0)
GSD_MM = 0.1


def _vertical(crack_id: str, azimuth_deg: float, bottom_m: float, top_m: float, width_mm: float, images: list[str],
              reverse: bool = False) -> dict:
    """A measured record of a plumb crack on the tower, its polyline every 10 mm (top first if ``reverse``)."""
    heights = np.linspace(bottom_m, top_m, int(round((top_m - bottom_m) / 0.01)) + 1)
    main = round_point(TOWER, azimuth_deg, heights[::-1] if reverse else heights)
    crack = MergedCrack(main=main, main_widths_mm=np.full(len(main), width_mm), images=images,
                        pieces=[(image, 1) for image in images], width_spread_mm=0.02)
    return crack_record(crack_id, crack, TOWER, GSD_MM, seen_in=[*images, "IMG_9.jpg"])


def _document(*cracks: dict) -> dict:
    return {"schema": "towerscan.cracks/1", "frame": "ENU", "gsd_mm": GSD_MM, "width_floor_mm": GSD_MM,
            "cracks": list(cracks)}


def _edits(*edits: dict) -> ReviewSpec:
    return ReviewSpec(edits=[ReviewEdit.model_validate(edit) for edit in edits])


def _length_mm(points: list) -> float:
    return float(arc_length(np.asarray(points))[-1] * 1000.0)


def test_merge_joins_the_nearest_ends_across_a_bridge(tmp_path):
    lower = _vertical("C1", 30.0, 1.0, 1.2, 0.3, ["IMG_1.jpg", "IMG_2.jpg"])
    upper = _vertical("C2", 30.0, 1.25, 1.55, 0.5, ["IMG_2.jpg", "IMG_3.jpg"], reverse=True)
    other = _vertical("C3", 200.0, 4.0, 4.5, 0.2, ["IMG_4.jpg"])
    doc = apply_review_edits(_document(lower, other, upper), _edits({"merge": ["C1", "C2"]}), TOWER)

    assert [c["id"] for c in doc["cracks"]] == ["C1", "C3"]
    merged, kept = doc["cracks"]
    assert kept == other
    assert merged["merged_from"] == ["C1", "C2"]
    assert merged["length_mm"] == pytest.approx(lower["length_mm"] + upper["length_mm"] + 50.0, abs=0.01)
    assert merged["bridged_mm"] == pytest.approx(50.0, abs=0.01)
    # The polyline runs bottom to top: the upper crack, written top first, was reversed.
    heights = np.asarray(merged["polyline_m"])[:, 2]
    assert np.all(np.diff(heights) > 0)
    assert merged["images"] == ["IMG_1.jpg", "IMG_2.jpg", "IMG_3.jpg"]
    assert merged["seen_in"] == ["IMG_1.jpg", "IMG_2.jpg", "IMG_3.jpg", "IMG_9.jpg"]
    assert len(merged["segments"]) == 4
    # No width on the bridge: the mean is the length-weighted mean of the two cracks' widths.
    assert merged["mean_width_mm"] == pytest.approx((0.3 * 200 + 0.5 * 300) / 500, abs=1e-3)
    assert merged["max_width_mm"] == pytest.approx(0.5)
    assert merged["location"]["height_m"] == pytest.approx(1.275, abs=0.03)
    path = tmp_path / "cracks.json"
    path.write_text(json.dumps(doc))
    assert_conforms(path)


def test_split_cuts_at_the_nearest_point_and_the_lengths_add_up():
    crack = _vertical("C7", 120.0, 2.0, 2.5, 0.4, ["IMG_1.jpg"])
    crack["branches"] = [{"polyline_m": round_point(TOWER, [120.0, 121.0], [2.45, 2.6]).tolist(),
                          "widths_mm": [0.2, 0.2]}]
    # 3 cm off the surface, between two vertices: cut at 2.123 m.
    at = round_point(TOWER, 120.0, 2.123) * [1.015, 1.015, 1.0]
    doc = apply_review_edits(_document(crack), _edits({"split": "C7", "at_m": at.tolist()}), TOWER)

    low, high = doc["cracks"]
    assert (low["id"], high["id"]) == ("C7.1", "C7.2")
    assert low["split_from"] == high["split_from"] == "C7"
    assert low["polyline_m"][-1] == high["polyline_m"][0]
    assert low["polyline_m"][-1][2] == pytest.approx(2.123, abs=1e-6)
    assert _length_mm(low["polyline_m"]) + _length_mm(high["polyline_m"]) == pytest.approx(
        _length_mm(crack["polyline_m"]), abs=1e-3)
    assert low["length_mm"] == pytest.approx(123.0, abs=0.01)
    branch_mm = _length_mm(crack["branches"][0]["polyline_m"])  # added after the record was measured
    assert high["length_mm"] + low["length_mm"] == pytest.approx(crack["length_mm"] + branch_mm, abs=0.01)
    assert (low["branches"], len(high["branches"])) == ([], 1)
    assert low["seen_in"] == high["seen_in"] == crack["seen_in"]


def test_a_split_of_a_merged_crack_keeps_its_bridge():
    lower = _vertical("C1", 30.0, 1.0, 1.2, 0.3, ["IMG_1.jpg"])
    upper = _vertical("C2", 30.0, 1.26, 1.5, 0.3, ["IMG_2.jpg"])
    spec = _edits({"merge": ["C1", "C2"]},
                  {"split": "C1", "at_m": round_point(TOWER, 30.0, 1.23).tolist()})
    low, high = apply_review_edits(_document(lower, upper), spec, TOWER)["cracks"]
    assert (low["id"], high["id"]) == ("C1.1", "C1.2")
    assert (low["bridged_mm"], high["bridged_mm"]) == pytest.approx((30.0, 30.0), abs=0.01)
    assert low["length_mm"] + high["length_mm"] == pytest.approx(200.0 + 60.0 + 240.0, abs=0.01)


@pytest.mark.parametrize(("edit", "message"), [
    ({"merge": ["C1", "C9"]}, r"^review.yaml: merge C1, C9: no crack 'C9' at this edit"),
    ({"split": "C9", "at_m": [0, 0, 0]}, r"^review.yaml: split C9: no crack 'C9'"),
    ({"split": "C1", "at_m": [0.0, 0.0, 1.1]}, r"^review.yaml: split C1: at_m is 2\.00 m from the crack's polyline"),
    ({"split": "C1", "at_m": None}, r"^review.yaml: split C1: at_m is at an end of the crack"),
])
def test_edit_mistakes_are_one_line_errors(edit, message):
    crack = _vertical("C1", 0.0, 1.0, 1.2, 0.3, ["IMG_1.jpg"])
    if edit.get("split") == "C1" and edit["at_m"] is None:
        edit = {**edit, "at_m": (np.asarray(crack["polyline_m"][-1]) + [0.0, 0.0, 0.01]).tolist()}
    with pytest.raises(UserError, match=message) as caught:
        apply_review_edits(_document(crack), _edits(edit), TOWER)
    assert "\n" not in str(caught.value)

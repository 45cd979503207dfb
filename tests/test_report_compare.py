"""Comparison with a previous inspection: new, grown, unchanged, not found again, with tolerances."""

from __future__ import annotations

import copy
import json

import numpy as np

from pipeline.commands import report_workspace
from reports.compare import GROWN, NEW, NOT_FOUND, UNCHANGED, Tolerances, compare
from tests.test_report_pdf import pdf_text
from tests.test_report_workspace import CYLINDER, crack_entry, cracks_document, make_workspace


def _previous(current: list[dict]) -> list[dict]:
    before = copy.deepcopy(current)
    by_id = {c["id"]: c for c in before}
    # C001 a year ago: 0.3 m shorter (a different, shorter polyline at the same place).
    by_id["C001"] = crack_entry("P001", CYLINDER, (40.0, 1.0), (43.4, 2.7), (1.2, 1.5), [])
    by_id["C002"]["max_width_mm"] -= 0.2  # narrower then: grown in width
    by_id["C003"]["length_mm"] -= 5.0  # within the length tolerance
    by_id["C003"]["max_width_mm"] -= 0.04  # within the width tolerance
    del by_id["C004"]  # not seen before: new
    by_id["P009"] = crack_entry("P009", CYLINDER, (300.0, 1.0), (301.0, 2.0), (0.3, 0.3), [])  # healed / gone
    # C005 20 cm higher: beyond the 5 cm pairing distance, so one new and one not found again.
    by_id["C005"]["polyline_m"] = (np.asarray(by_id["C005"]["polyline_m"]) + [0, 0, 0.2]).tolist()
    by_id["C005"]["id"] = "P005"
    return list(by_id.values())


def test_comparison_classes(tmp_path):
    work = make_workspace(tmp_path, images=0, mesh=False, plan=False, stats=False)
    current = json.loads((work / "projection" / "cracks.json").read_text())["cracks"]
    changes = compare(current, _previous(current), Tolerances())
    status = {(c.current or {}).get("id") or c.previous["id"]: c.status for c in changes}
    assert status == {"C001": GROWN, "C002": GROWN, "C003": UNCHANGED, "C004": NEW, "C005": NEW,
                      "P009": NOT_FOUND, "P005": NOT_FOUND}
    c001 = next(c for c in changes if c.current and c.current["id"] == "C001")
    assert c001.previous["id"] == "P001" and c001.length_change_mm > 250


def test_width_growth_within_twice_the_uncertainty_is_unchanged():
    now = crack_entry("A", CYLINDER, (10.0, 1.0), (12.0, 2.0), (0.5, 0.5), [])
    before = copy.deepcopy(now)
    before["max_width_mm"] -= 0.08  # 2 * hypot(0.03, 0.03) = 0.085 > 0.08
    assert compare([now], [before])[0].status == UNCHANGED
    before["max_width_mm"] -= 0.01
    assert compare([now], [before])[0].status == GROWN


def test_comparison_section_in_the_report(tmp_path):
    work = make_workspace(tmp_path, images=0, mesh=False, plan=False, stats=False,
                          report={"previous": str(tmp_path / "previous.json")})
    current = json.loads((work / "projection" / "cracks.json").read_text())["cracks"]
    (tmp_path / "previous.json").write_text(json.dumps(cracks_document(_previous(current))))
    report_workspace(work)
    text = pdf_text(work / "report" / "report.pdf")
    assert "Comparison with the previous inspection" in text
    assert "2 new, 2 grown, 1 unchanged, 2 not found again" in text
    assert "P009" in text


def test_cracks_pair_by_id_before_place(tmp_path):
    """The projection kept the previous inspection's id: that pairs the crack with its earlier self even 20 cm
    off (a georegistration that moved) and before a nearer crack of another id."""
    work = make_workspace(tmp_path, images=0, mesh=False, plan=False, stats=False)
    current = json.loads((work / "projection" / "cracks.json").read_text())["cracks"]
    before = copy.deepcopy(current)
    moved = next(c for c in before if c["id"] == "C005")
    moved["polyline_m"] = (np.asarray(moved["polyline_m"]) + [0, 0, 0.2]).tolist()
    changes = compare(current, before, Tolerances())
    assert all(c.status == UNCHANGED and c.current["id"] == c.previous["id"] for c in changes)
    c005 = next(c for c in changes if c.current["id"] == "C005")
    assert c005.distance_m > 0.15
    # Ids swapped between two cracks: each pairs with the crack of its id, wherever it lies.
    swapped = copy.deepcopy(current)
    swapped[0]["id"], swapped[1]["id"] = swapped[1]["id"], swapped[0]["id"]
    pairs = {c.current["id"]: c.previous for c in compare(current, swapped, Tolerances())}
    assert pairs[current[0]["id"]]["polyline_m"] == current[1]["polyline_m"]

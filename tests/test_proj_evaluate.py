"""`towerscan evaluate`: matching by surface proximity, duplicates, length, width and position errors."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from projection.evaluate import Polyline, evaluate, resolved_length_m
from tests.contracts import assert_conforms


def helix(azimuth0, azimuth1, h0, h1, radius=1.75, count=60):
    a = np.radians(np.linspace(azimuth0, azimuth1, count))
    h = np.linspace(h0, h1, count)
    return np.stack([radius * np.sin(a), radius * np.cos(a), h], axis=1)


def crack(crack_id, points, widths):
    points = np.asarray(points)
    widths = np.broadcast_to(np.asarray(widths, dtype=float), (len(points),))
    length = float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum()) * 1000
    return {"id": crack_id, "length_mm": length, "max_width_mm": float(widths.max()),
            "mean_width_mm": float(widths.mean()), "polyline_m": points.tolist(), "widths_mm": widths.tolist(),
            "location": {"azimuth_deg": 0.0, "height_m": float(points[0, 2])}, "orientation": "diagonal"}


def doc(*cracks):
    return {"schema": "towerscan.cracks/1", "frame": "ENU", "origin": {"lat": 0, "lon": 0, "alt_m": 0},
            "gsd_mm": 0.5, "cracks": list(cracks)}


TRUTH = doc(crack("A", helix(8, 13, 1.0, 1.9), 0.8), crack("C", helix(45, 55, 1.1, 1.6), 1.5))


def test_identical_cracks_score_perfectly():
    result = evaluate(TRUTH, TRUTH)
    assert result["recall"] == 1.0 and result["precision"] == 1.0 and result["duplicates"] == 0
    assert result["length_rel_err_mean"] == pytest.approx(0.0, abs=1e-6)
    assert result["width_rel_err_mean"] == pytest.approx(0.0, abs=1e-9)
    assert result["localization_mm_mean"] == pytest.approx(0.0, abs=1e-6)


def test_split_crack_is_one_duplicate_and_far_detection_a_false_positive():
    points = helix(8, 13, 1.0, 1.9)
    found = doc(crack("d1", points[:30], 0.8), crack("d2", points[29:], 0.8), crack("C", helix(45, 55, 1.1, 1.6), 1.5),
                crack("ghost", helix(80, 90, 2.0, 2.0), 0.4))
    result = evaluate(found, TRUTH)
    assert result["duplicates"] == 1 and result["duplicates_resolvable"] == 1  # A: 0.8 mm at GSD 0.5 mm
    assert result["false_positives"] == ["ghost"]
    assert result["precision"] == pytest.approx(0.75)
    assert result["recall"] == 1.0
    # The two halves together have the true length: counted once, the length is right.
    assert result["cracks"][0]["length_rel_err"] == pytest.approx(0.0, abs=1e-6)


def test_a_crack_below_resolution_found_twice_is_no_resolvable_duplicate():
    points = helix(8, 13, 1.0, 1.9)
    fine = doc(crack("A", points, 0.3), crack("C", helix(45, 55, 1.1, 1.6), 1.5))
    found = doc(crack("d1", points[:25], 0.3), crack("d2", points[35:], 0.3), crack("C", helix(45, 55, 1.1, 1.6), 1.5))
    result = evaluate(found, fine)
    assert result["duplicates"] == 1 and result["duplicates_resolvable"] == 0
    assert result["recall"] == 1.0 and not result["cracks"][0]["resolvable"]


def test_offset_and_width_errors_are_measured():
    horizontal = helix(20, 40, 1.5, 1.5)
    shifted = horizontal + np.array([0.0, 0.0, 0.002])  # 2 mm up, across the crack
    result = evaluate(doc(crack("H", shifted, 1.32)), doc(crack("T", horizontal, 1.2), *TRUTH["cracks"]))
    row = result["cracks"][0]
    assert row["localization_mm"] == pytest.approx(2.0, abs=0.01)
    assert row["width_rel_err"] == pytest.approx(0.1, abs=1e-6)
    assert result["recall"] == pytest.approx(1 / 3) and result["recall_all"] == pytest.approx(1 / 3)


def test_tapering_crack_length_counts_the_resolved_part():
    points = helix(20, 30, 1.0, 1.5)
    widths = np.linspace(1.0, 0.1, len(points))  # 2 GSD down to 0.2 GSD
    visible = widths >= 0.5
    line = Polyline(points, widths)
    # Widths fall linearly from 1.0 to 0.1 mm: the part at least 0.5 mm wide is 0.5 / 0.9 of the length.
    assert resolved_length_m(line, 0.5) == pytest.approx(line.length_m * 0.5 / 0.9, rel=0.01)
    result = evaluate(doc(crack("t", points[visible], widths[visible])), doc(crack("T", points, widths)))
    assert result["cracks"][0]["length_rel_err"] < 0.03


def test_cli_writes_a_conforming_evaluation(tmp_path):
    truth, found = tmp_path / "truth.json", tmp_path / "cracks.json"
    truth.write_text(json.dumps(TRUTH))
    found.write_text(json.dumps(doc(TRUTH["cracks"][0])))
    result = subprocess.run([sys.executable, "-m", "cli", "evaluate", str(found), "--truth", str(truth)],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert_conforms(tmp_path / "evaluation.json")
    assert json.loads((tmp_path / "evaluation.json").read_text())["recall"] == 0.5
    bad = subprocess.run([sys.executable, "-m", "cli", "evaluate", str(tmp_path / "none.json"), "--truth",
                          str(truth)], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "none.json: cannot read cracks" in bad.stderr


def test_found_fraction_is_the_share_of_the_true_length_near_a_detection():
    points = helix(8, 13, 1.0, 1.9)
    # The first 30 of 59 segments found, and a long false line elsewhere that must not make up for the rest.
    found = doc(crack("part", points[:31], 0.8), crack("C", helix(45, 55, 1.1, 1.6), 1.5))
    rows = {row["truth_id"]: row for row in evaluate(found, TRUTH)["cracks"]}
    assert rows["A"]["found_fraction"] == pytest.approx(30 / 59, abs=0.03)
    assert rows["C"]["found_fraction"] == pytest.approx(1.0)
    missing = {row["truth_id"]: row for row in evaluate(doc(), TRUTH)["cracks"]}
    assert missing["A"]["found_fraction"] == 0.0


def test_a_false_crack_on_a_distractor_is_named_as_such():
    truth = TRUTH | {"distractors": [{"kind": "cable", "polyline_m": helix(80, 80.1, 0.5, 2.5, count=2).tolist(),
                                      "widths_mm": [20.0, 20.0]}]}
    on_cable = crack("cable?", helix(80.2, 80.2, 1.0, 1.5), 2.0)  # 6 mm off the cable's axis, within its band
    elsewhere = crack("ghost", helix(120, 125, 2.0, 2.0), 0.4)
    result = evaluate(doc(*TRUTH["cracks"], on_cable, elsewhere), truth)
    assert sorted(result["false_positives"]) == ["cable?", "ghost"]
    assert result["false_positives_on_distractors"] == ["cable?"]
    assert evaluate(doc(*TRUTH["cracks"], on_cable), TRUTH)["false_positives_on_distractors"] == []


def test_width_errors_compare_each_crack_as_the_report_gives_it():
    wider = doc(crack("A", helix(8, 13, 1.0, 1.9), 1.6), crack("C", helix(45, 55, 1.1, 1.6), 1.5))
    rows = {row["truth_id"]: row for row in evaluate(wider, TRUTH)["cracks"]}
    assert rows["A"]["max_width_rel_err"] == pytest.approx(1.0)
    assert rows["A"]["mean_width_rel_err"] == pytest.approx(1.0)
    assert rows["C"]["max_width_rel_err"] == pytest.approx(0.0) and rows["C"]["detected_max_width_mm"] == 1.5

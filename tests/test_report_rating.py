"""Width classes, the condition rating, and how widths below resolution are printed."""

from __future__ import annotations

import pytest

from geometry.imaging import gsd_mm as gsd_at
from geometry.imaging import standoff_for_gsd_m
from reports.rating import classify, crack_class, fmt_width, resolution_statement, severity_key, width_classes


def test_default_classes_and_boundaries():
    classes = width_classes()
    assert [c.label for c in classes] == ["< 0.2 mm", "0.2 – 0.3 mm", "0.3 – 1 mm", "≥ 1 mm"]
    assert [classify(w, classes).number for w in (0.1, 0.2, 0.29, 0.3, 0.99, 1.0, 3.0)] == [1, 2, 2, 3, 3, 4, 4]
    assert classes[0].name == "minor" and classes[-1].name == "severe"
    assert all(c.recommendation for c in classes)


@pytest.mark.parametrize("bounds", [[0.5], [0.1, 0.2, 0.3, 0.5, 1.0]])
def test_other_class_counts_run_minor_to_severe(bounds):
    classes = width_classes(bounds)
    assert len(classes) == len(bounds) + 1
    assert classes[0].name == "minor" and classes[-1].name == "severe"


def test_below_resolution_is_shown_as_a_bound_and_rated_by_it():
    crack = {"id": "X", "max_width_mm": 0.05, "mean_width_mm": 0.04, "length_mm": 100.0,
             "width_uncertainty_mm": 0.02, "below_resolution": True}
    assert fmt_width(crack, "max_width_mm", 0.25) == "< 0.25 mm (below resolution)"
    assert crack_class(crack, width_classes(), 0.25).number == 2  # the 0.25 mm bound, not the 0.05 mm figure
    resolved = {**crack, "below_resolution": False}
    assert fmt_width(resolved, "max_width_mm", 0.25) == "0.05 ± 0.02 mm"


def test_severity_order():
    classes = width_classes()
    cracks = [{"id": "a", "max_width_mm": 0.25, "length_mm": 10.0}, {"id": "b", "max_width_mm": 1.5, "length_mm": 1.0},
              {"id": "c", "max_width_mm": 0.25, "length_mm": 90.0}]
    assert [c["id"] for c in sorted(cracks, key=lambda c: severity_key(c, classes, None))] == ["b", "c", "a"]


def test_a_crack_under_the_methods_floor_is_rated_by_its_stated_bound():
    crack = {"id": "X", "max_width_mm": 0.12, "mean_width_mm": 0.1, "length_mm": 100.0,
             "width_uncertainty_mm": 0.05, "below_resolution": True, "width_upper_bound_mm": 0.21}
    assert fmt_width(crack, "max_width_mm", 0.42) == "< 0.21 mm (below resolution)"  # the bound, not the GSD
    assert crack_class(crack, width_classes(), 0.42).number == 2


def test_the_resolution_statement_names_the_classes_not_told_apart_and_the_standoff_that_would():
    classes = width_classes()
    pitch_mm, focal_mm, standoff_m = 0.00155, 4.5, 2.5
    gsd = gsd_at(pitch_mm, standoff_m, focal_mm)  # 0.86 mm at 2.5 m
    text = resolution_statement(classes, gsd, gsd, standoff_m)  # a floor of one pixel
    assert "0.2, 0.3 mm lie below it" in text and "classes 1, 2 and 3 are not told apart" in text
    assert "(told apart: 1 mm)" in text
    # The planner's formula: one pixel across 0.2 mm is a GSD of 0.2 mm, at the standoff that gives it.
    assert f"standoff of {standoff_for_gsd_m(0.2, pitch_mm, focal_mm):.2f} m or less" in text
    assert "now 2.50 m" in text
    assert "a GSD of 0.200 mm or finer" in resolution_statement(classes, gsd, gsd)
    assert resolution_statement(classes, 0.15, 0.3).endswith("the classes are told apart.")

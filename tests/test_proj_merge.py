"""projection.merge's gap linking on synthetic pieces: collinear pieces join across a short gap, others do not.

Units as the projection stage uses them (ProjectionOptions defaults): a GSD of 1 mm, pieces
linked within 6 GSD, gaps bridged up to 30 GSD, a 30 degree cone. Cracks run in the plane
y = 0 (x across, z up), one skeleton point per GSD, as the projected pieces are.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from geometry.gaps import cone_distance
from projection.joints import JointFilter, is_joint
from projection.measure import (
    EDGE_FLOOR_PX,
    RESOLVED_MAX_ERROR,
    calibrated_width_error,
    crack_record,
    resolution_floor_px,
)
from projection.merge import CollinearRule, MergedCrack, cluster_pieces, join_collinear, merge_pieces
from projection.pieces import Piece, PlacedPoints
from projection.stage import ProjectionOptions, _merge

GSD = 1e-3
LINK = 6 * GSD
GAP = 30 * GSD


def piece(start_xz: tuple[float, float], end_xz: tuple[float, float], name: str = "img.jpg",
          segment: int = 0) -> Piece:
    """A straight skeleton from ``start_xz`` to ``end_xz`` (metres, in the x-z plane), a point per GSD."""
    start, end = np.array([start_xz[0], 0.0, start_xz[1]]), np.array([end_xz[0], 0.0, end_xz[1]])
    count = max(int(round(np.linalg.norm(end - start) / GSD)) + 1, 2)
    points = start + np.linspace(0.0, 1.0, count)[:, None] * (end - start)
    return Piece(name, segment, points, np.full(count, 0.8), np.ones(count, bool))


def groups_of(pieces: list[Piece]) -> list[list[int]]:
    return sorted(sorted(int(i) for i in group) for group in cluster_pieces(pieces, LINK, GAP))


def test_collinear_pieces_join_across_a_gap_of_a_few_gsd():
    # A vertical crack broken for 10 GSD: the gap runs exactly along both pieces.
    assert groups_of([piece((0, 0), (0, 0.1)), piece((0, 0.11), (0, 0.2), segment=1)]) == [[0, 1]]


def test_a_short_gap_with_a_sideways_step_joins():
    # The demo's case: across 8 GSD the crack steps 6 GSD sideways (a meander, or two images
    # placing the two ends): 37 degrees off both tangents, yet the upper end lies 1.2 GSD from
    # the lower piece's 30 degree cone, well within the link distance.
    lower, upper = piece((0, 0), (0, 0.1)), piece((0.006, 0.108), (0.006, 0.2), segment=1)
    gap = upper.points[0] - lower.points[-1]
    assert np.degrees(np.arccos(gap[2] / np.linalg.norm(gap))) > 30
    assert groups_of([lower, upper]) == [[0, 1]]


def test_a_sideways_crumb_at_an_end_does_not_hide_the_end():
    # Another image added 4 points beside the lower piece's top (as image 0012_3 did on the
    # demo's crack A). They are the extreme of the lower group along its axis, but the
    # pieces' own ends still face each other across the gap.
    lower, upper = piece((0, 0), (0.02, 0.1)), piece((0.018, 0.114), (0.03, 0.2), segment=1)
    crumb = piece((0.024, 0.099), (0.027, 0.099), name="other.jpg")
    assert groups_of([lower, crumb]) == [[0, 1]]       # the crumb is part of the lower crack
    assert groups_of([lower, upper, crumb]) == [[0, 1, 2]]


def test_parallel_offset_cracks_stay_apart():
    # Two vertical cracks 15 GSD apart, the second starting 5 GSD above the end of the first:
    # the gap (16 GSD) is short, but it runs across the cracks, not along them.
    assert groups_of([piece((0, 0), (0, 0.1)), piece((0.015, 0.105), (0.015, 0.2), segment=1)]) == [[0], [1]]
    # Side by side, 10 GSD apart and overlapping by 10 GSD: the near ends are 14 GSD apart,
    # but each lies behind the other's end.
    assert groups_of([piece((0, 0), (0, 0.1)), piece((0.01, 0.09), (0.01, 0.19), segment=1)]) == [[0], [1]]


def test_distant_collinear_pieces_stay_apart():
    # 40 GSD apart, in line: farther than the gap a crack is bridged across.
    assert groups_of([piece((0, 0), (0, 0.1)), piece((0, 0.14), (0, 0.2), segment=1)]) == [[0], [1]]


def test_merged_crack_runs_across_the_bridged_gap():
    lower, upper = piece((0, 0), (0, 0.1)), piece((0.006, 0.108), (0.006, 0.2), segment=1)
    cracks = merge_pieces([lower, upper], spacing_m=1.5 * GSD, link_m=LINK, min_branch_m=0.02, gap_m=GAP)
    assert len(cracks) == 1
    main = cracks[0].main
    assert sorted([main[0][2], main[-1][2]]) == pytest.approx([0.0, 0.2], abs=1.5e-3)
    assert sorted(cracks[0].pieces) == [("img.jpg", 0), ("img.jpg", 1)]


COLLINEAR = CollinearRule(gap_ratio=0.5, max_gap_m=300 * GSD, max_angle_deg=15.0, link_m=LINK)


def merged(pieces: list[Piece]):
    return merge_pieces(pieces, spacing_m=1.5 * GSD, link_m=LINK, min_branch_m=0.02, gap_m=GAP, collinear=COLLINEAR)


def test_long_cracks_in_line_join_across_a_long_gap_which_counts_in_length_not_width():
    # Two 200 mm pieces of one slightly slanted crack, 80 mm apart (well past the 30 GSD gap
    # rule) and 6 mm sideways across it: one crack; the bridge is 80 mm of its length.
    lower, upper = piece((0, 0), (0.02, 0.2)), piece((0.034, 0.28), (0.054, 0.48), segment=1)
    upper.widths_mm[:] = 1.6
    cracks = merged([upper, lower])
    assert len(cracks) == 1 and len(cracks[0].bridges) == 1
    main = cracks[0].main
    assert sorted([main[0][2], main[-1][2]]) == pytest.approx([0.0, 0.48], abs=1.5e-3)
    record = crack_record("C001", cracks[0], None, 1.0, [])
    gap_mm = 1000 * np.hypot(0.014, 0.08)
    assert record["bridged_mm"] == pytest.approx(gap_mm, rel=0.02)
    assert record["length_mm"] == pytest.approx(2 * 1000 * np.hypot(0.02, 0.2) + gap_mm, rel=0.02)
    # Widths and area come from the two pieces only: half the seen length at 0.8 mm, half at 1.6.
    seen_mm = record["length_mm"] - record["bridged_mm"]
    assert record["area_mm2"] == pytest.approx(seen_mm * 1.2, rel=0.03)
    assert record["mean_width_mm"] == pytest.approx(1.2, rel=0.03)
    assert record["median_width_mm"] in (pytest.approx(0.8, abs=1e-3), pytest.approx(1.6, abs=1e-3))


@pytest.mark.parametrize(("second", "why"), [
    (((0.03, 0.28), (0.03, 0.48)), "side by side: 30 mm across the first crack's line"),
    (((0.0, 0.28), (0.0, 0.32)), "the shorter is 40 mm long: an 80 mm gap is more than half of it"),
    (((0.0, 0.55), (0.0, 0.95)), "350 GSD apart: longer than any bridge"),
    (((0.0, 0.28), (0.2, 0.3)), "in line with the first, but running across it"),
])
def test_cracks_not_in_line_or_too_far_stay_apart(second, why):
    cracks = merged([piece((0, 0), (0, 0.2)), piece(*second, segment=1)])
    assert len(cracks) == 2, why
    assert all(not c.bridges for c in cracks)


def test_a_short_gap_between_cracks_takes_the_gap_rule_cone():
    # The half-size pier's P1: two cracks 29 mm apart (under the 30 GSD gap rule here), the gap
    # 37 degrees off the lower one's direction. The 15-degree cone of the long bridges misses it;
    # across a gap the gap rule would bridge, the cracks' own polylines get its 30-degree cone.
    def crack(start, end):
        line = np.linspace(np.array([start[0], 0.0, start[1]]), np.array([end[0], 0.0, end[1]]), 100)
        return MergedCrack(main=line, main_widths_mm=np.full(100, 0.8))
    turn = np.radians(37.0)
    lower = crack((0.0, 0.0), (0.0, 0.3))
    start = (0.029 * np.sin(turn), 0.3 + 0.029 * np.cos(turn))
    upper = crack(start, (start[0] + 0.05, start[1] + 0.25))
    long_only = CollinearRule(gap_ratio=0.5, max_gap_m=300 * GSD, max_angle_deg=15.0, link_m=LINK)
    assert len(join_collinear([lower, upper], long_only)) == 2
    with_short = CollinearRule(gap_ratio=0.5, max_gap_m=300 * GSD, max_angle_deg=15.0, link_m=LINK,
                               short_gap_m=GAP)
    joined = join_collinear([lower, upper], with_short)
    assert len(joined) == 1 and joined[0].bridges == [99]


def test_a_chain_of_three_joins_end_to_end():
    parts = [piece((0, 0), (0, 0.2)), piece((0, 0.28), (0, 0.48), segment=1), piece((0, 0.56), (0, 0.76), segment=2)]
    cracks = merged(parts[::-1])
    assert len(cracks) == 1 and len(cracks[0].bridges) == 2
    heights = cracks[0].main[:, 2]
    assert np.all(np.diff(heights) > 0) or np.all(np.diff(heights) < 0)   # one ordered polyline


@pytest.mark.parametrize(("offset", "expected"), [
    ((0.0, 0.0, 5.0), 0.0),                                    # on the axis
    ((2.0, 0.0, 5.0), 0.0),                                    # inside: 21.8 degrees < 30
    ((5.0, 0.0, 5.0), 5.0 * np.cos(np.pi / 6) - 5.0 * 0.5),    # outside: l cos t - a sin t
    ((3.0, 0.0, 0.0), 3.0 * np.cos(np.pi / 6)),                # abeam of the apex
    ((1.0, 0.0, -4.0), np.hypot(1.0, 4.0)),                    # behind: the apex is nearest
])
def test_cone_distance(offset, expected):
    assert cone_distance(np.array(offset), np.array([0.0, 0.0, 1.0]), 30.0) == pytest.approx(expected, abs=1e-12)


def test_placed_points_answer_as_one_tree_over_all_of_them():
    """The incremental projection's index (PlacedPoints) gives the single k-d tree's answers, in few trees."""
    rng = np.random.default_rng(3)
    placed = PlacedPoints()
    every: list[np.ndarray] = []
    for size in rng.integers(0, 400, 60):
        queries = rng.uniform(0, 1, (200, 3))
        if every:
            union = np.concatenate(every)
            expected = np.isfinite(cKDTree(union).query(queries, distance_upper_bound=0.03)[0])
        else:
            expected = np.zeros(len(queries), bool)
        assert np.array_equal(placed.near(queries, 0.03), expected)
        batch = rng.uniform(0, 1, (size, 3))
        placed.add(batch)
        every.append(batch)
    assert len(placed) == sum(len(b) for b in every)
    assert placed.tree_count <= int(np.log2(len(placed))) + 1


def test_the_maximum_width_is_the_widest_sustained_stretch_not_one_spike():
    # 300 mm of 0.5 mm crack, nodes every 1.5 mm, one node of 10 mm (a junction's blob, a bad profile).
    heights = np.arange(0.0, 0.3, 0.0015)
    main = np.stack([np.zeros_like(heights), np.full_like(heights, 1.75), heights], axis=1)
    widths = np.full(len(heights), 0.5)
    widths[100] = 10.0
    record = crack_record("C001", MergedCrack(main=main, main_widths_mm=widths), None, 1.0, [])
    assert record["max_width_mm"] == pytest.approx(0.5)
    # A 30 mm stretch (30 GSD) at 1.2 mm is sustained: it is the maximum.
    widths[150:170] = 1.2
    record = crack_record("C001", MergedCrack(main=main, main_widths_mm=widths), None, 1.0, [])
    assert record["max_width_mm"] == pytest.approx(1.2)
    # At a GSD of 3 mm the run is 30 mm: the same stretch only just holds it along four fifths of the run.
    assert crack_record("C001", MergedCrack(main=main, main_widths_mm=widths), None, 3.0, [])[
        "max_width_mm"] == pytest.approx(1.2, rel=0.01)


def test_below_resolution_follows_the_width_methods_floor_and_states_its_bound():
    """At 1 mm GSD and a floor of 0.5 mm a 0.7 mm crack is resolved, at a floor of 1 mm it is not, and
    carries the floor as its upper bound. The uncertainty is the calibrated error at its width in pixels,
    with the spread between images."""
    heights = np.arange(0.0, 0.3, 0.0015)
    main = np.stack([np.zeros_like(heights), np.full_like(heights, 1.75), heights], axis=1)
    crack = MergedCrack(main=main, main_widths_mm=np.full(len(heights), 0.7), width_spread_mm=0.1)
    resolved = crack_record("C001", crack, None, 1.0, [], floor_mm=0.5)
    assert not resolved["below_resolution"] and "width_upper_bound_mm" not in resolved
    assert resolved["width_uncertainty_mm"] == pytest.approx(math.hypot(0.1, calibrated_width_error(0.7) * 0.7),
                                                             abs=1e-4)
    record = crack_record("C001", crack, None, 1.0, [], floor_mm=1.0)
    assert record["below_resolution"] and record["width_upper_bound_mm"] == pytest.approx(1.0)


def test_the_resolution_floor_follows_the_calibration():
    assert resolution_floor_px({"edge"}) == EDGE_FLOOR_PX
    floor = resolution_floor_px({"edge", "integral"})
    assert calibrated_width_error(floor) >= RESOLVED_MAX_ERROR > calibrated_width_error(floor * 1.01)


def test_a_crack_crossing_a_joint_stays_when_the_joint_goes():
    """Merged with the joint it crosses, a crack is two branches off the joint's line. The joint is dropped,
    the crack kept, one crack across the joint: before, the whole was kept as a crack as long as the joint
    (or, had it been dropped, the crack would have gone with it)."""
    joint = piece((0.0, 1.0), (1.0, 1.0), "a.jpg", 0)
    below, above = piece((0.5, 0.8), (0.5, 0.996), "a.jpg", 1), piece((0.5, 1.004), (0.5, 1.2), "a.jpg", 2)
    limits = JointFilter(min_length_m=0.1, max_rms_m=GSD)
    merged, kept, dropped = _merge([joint, below, above], None, lambda main: is_joint(main, None, limits),
                                   ProjectionOptions(), GSD)
    assert len(dropped["lines"]) == 1 and dropped["lines"][0].length_m > 0.9
    assert len(kept) == 1
    assert kept[0].length_m == pytest.approx(0.4, abs=0.02)
    assert np.ptp(kept[0].main[:, 0]) < 0.005  # along the crack, not the joint

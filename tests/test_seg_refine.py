"""Each refinement step of seed 002 on synthetic grids and images."""

from __future__ import annotations

import cv2
import numpy as np

from segmentation.refine import (
    RefineConfig,
    cut_lines,
    filter_grid,
    joint_lines,
    line_filter,
    otsu_in_aoi,
    pixel_filter,
    refine,
    speckle_filter,
)
from segmentation.tiling import GridGeometry, image_grid

CONFIG = RefineConfig()


def meander(rows: int = 30, cols: int = 40) -> np.ndarray:
    """A crack-like chain of cells: a sine wave across the grid."""
    grid = np.zeros((rows, cols), np.uint8)
    pts = np.array([[c, round(rows / 2 + 8 * np.sin(c / 4))] for c in range(2, cols - 2)], np.int32)
    cv2.polylines(grid, [pts], False, 1, 1)
    return grid.astype(bool)


def test_speckle_filter_drops_short_components_only():
    grid = meander()
    grid[2, 2] = True  # a lone cell
    out = speckle_filter(grid, min_length_cells=2.0)
    assert not out[2, 2] and out.sum() == meander().sum()


def test_hysteresis_extends_strong_cells_only():
    probs = np.zeros((10, 12))
    probs[5, 1:5] = [0.9, 0.35, 0.35, 0.35]  # strong start, weak continuation
    probs[6, 5] = 0.35  # diagonal neighbour: 8-connected, joins too
    probs[2, 8:12] = 0.45  # weak everywhere: not a crack
    aoi = filter_grid(probs, CONFIG)
    assert aoi[5, 1:5].all() and aoi[6, 5]
    assert not aoi[2].any()


def test_line_filter_removes_a_joint_and_keeps_a_crack():
    grid = meander()
    grid[26:28, :] = True  # a horizontal joint, two cells thick, across the image
    out = line_filter(grid, CONFIG)
    assert not out[26:28].any()
    assert (out == meander()).all()


def test_line_filter_keeps_a_short_straight_piece():
    grid = np.zeros((20, 20), bool)
    grid[10, 5:10] = True  # 5 cells: too small to be a joint
    assert line_filter(grid, CONFIG).sum() == 5


def test_line_filter_keeps_a_straight_crack_that_ends_in_the_frame():
    """A straight level crack 28 cells long on a 62-cell-wide grid (under half the frame) and a plumb one
    of 20 cells on 46 rows are cracks; the same lines across the frame are joints or formwork lines
    (``line_min_span``), and with the span test off (seed 002's filter) all four go."""
    grid = np.zeros((46, 62), bool)
    grid[20, 10:38] = True
    grid[5:25, 50] = True
    assert (line_filter(grid, CONFIG) == grid).all()
    for across in (np.s_[30, 2:60], np.s_[:, 56]):
        line = np.zeros_like(grid)
        line[across] = True
        assert not line_filter(line, CONFIG).any()
    assert not line_filter(grid, RefineConfig(line_min_span=0.0)).any()


def test_otsu_in_aoi_finds_the_crack_and_ignores_outside():
    rng = np.random.default_rng(0)
    gray = np.clip(0.6 + rng.normal(0, 0.02, (120, 160)), 0, 1).astype(np.float32)
    cv2.line(gray, (10, 60), (70, 50), 0.25, 3)  # crack inside the AOI
    cv2.circle(gray, (130, 30), 6, 0.2, -1)  # dark blob outside it
    aoi = np.zeros(gray.shape, bool)
    aoi[30:90, 0:90] = True
    mask, thresholds = otsu_in_aoi(gray, aoi, CONFIG)
    assert len(thresholds) == 1
    assert mask[55, 40] and not mask[30, 130]
    assert not mask[~aoi].any()


def test_otsu_on_a_flat_aoi_finds_nothing():
    mask, thresholds = otsu_in_aoi(np.full((50, 50), 0.5, np.float32), np.ones((50, 50), bool), CONFIG)
    assert not mask.any() and thresholds == []


def test_pixel_filter_drops_blobs_keeps_lines():
    mask = np.zeros((100, 100), bool)
    mask[50, 10:90] = mask[51, 10:90] = True  # elongated: a crack
    yy, xx = np.mgrid[:100, :100]
    mask |= (yy - 20) ** 2 + (xx - 20) ** 2 < 36  # solid disc: a stain
    mask[80, 80] = True  # speck
    out = pixel_filter(mask, CONFIG)
    assert out[50, 50] and not out[20, 20] and not out[80, 80]


def test_refine_end_to_end_drops_a_joint():
    rng = np.random.default_rng(1)
    geometry = GridGeometry(rows=20, cols=30, cell_px=(16.0, 16.0))
    gray = np.clip(0.6 + rng.normal(0, 0.02, (320, 480)), 0, 1).astype(np.float32)
    pts = np.array([[x, 100 + 30 * np.sin(x / 40)] for x in range(20, 460, 4)], np.int32)
    cv2.polylines(gray, [pts], False, 0.3, 2)
    gray[250:253, :] = 0.3  # a joint
    probs = np.zeros((20, 30))
    probs[geometry.labels_from_mask(cv2.dilate((gray < 0.45).astype(np.uint8), np.ones((3, 3))) > 0)] = 0.9
    mask, stats, _ = refine(gray, probs, geometry, CONFIG)
    assert stats["aoi_cells"] < probs.astype(bool).sum()  # the joint's cells are gone
    assert not mask[245:258].any()
    crack = gray < 0.45
    crack[245:258] = False
    assert (mask & crack).sum() > 0.8 * crack.sum()
    assert filter_grid(probs, CONFIG)[15].sum() == 0


def _joint_scene(height: int = 400, width: int = 800) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Gray surface with a 9-px horizontal joint across the frame, a crack following it 25 px above,
    a meandering crack crossing it, and a short stretch of the joint itself; and their masks."""
    rng = np.random.default_rng(5)
    gray = np.full((height, width), 0.7, np.float32) + rng.normal(0, 0.01, (height, width)).astype(np.float32)
    joint_row = 200
    gray[joint_row - 4:joint_row + 5, :] = 0.35
    masks = {name: np.zeros((height, width), np.uint8) for name in ("along", "crossing", "on_joint")}
    x = np.arange(100, 700)
    along = np.column_stack([x, joint_row - 25 + 6 * np.sin(x / 40.0)]).astype(np.int32)
    cv2.polylines(masks["along"], [along], False, 1, thickness=2)
    y = np.arange(40, 360)
    crossing = np.column_stack([400 + 30 * np.sin(y / 30.0), y]).astype(np.int32)
    cv2.polylines(masks["crossing"], [crossing], False, 1, thickness=2)
    masks["on_joint"][joint_row - 3:joint_row + 4, 520:640] = 1
    for name in ("along", "crossing"):
        gray[masks[name] > 0] = 0.3
    return gray, {name: m.astype(bool) for name, m in masks.items()}


def test_joint_lines_find_the_band_across_the_frame_not_the_cracks():
    gray, masks = _joint_scene()
    lines = joint_lines(gray, RefineConfig())
    assert lines[196:205, 50:750].mean() > 0.95  # the joint
    assert lines[masks["along"]].mean() < 0.05  # a crack 25 px beside it is not on it
    crossing_off_joint = masks["crossing"].copy()
    crossing_off_joint[185:216] = False
    assert lines[crossing_off_joint].mean() < 0.05


def test_components_on_a_joint_line_are_dropped_the_rest_kept():
    gray, masks = _joint_scene()
    lines = joint_lines(gray, RefineConfig())
    mask = masks["along"] | masks["crossing"] | masks["on_joint"]
    kept, dropped = cut_lines(mask, lines, 0.5)
    assert dropped == 1
    assert not kept[masks["on_joint"] & ~masks["crossing"]].any()
    assert kept[masks["along"]].all() and kept[masks["crossing"] & ~lines].all()


def test_a_crack_joined_to_the_joint_keeps_both_sides():
    # As Otsu gives it when a crack crosses a joint: one component, crack and joint band
    # together, most of it on the joint. The joint goes, the crack above and below stays.
    gray, masks = _joint_scene()
    lines = joint_lines(gray, RefineConfig())
    joint = np.zeros_like(lines)
    joint[196:205, :] = True
    mask = masks["crossing"] | joint
    assert cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)[0] == 2
    kept, _ = cut_lines(mask, lines, 0.5)
    assert not kept[joint].any()
    crossing = masks["crossing"] & ~lines
    assert kept[crossing].all() and crossing[:185].any() and crossing[216:].any()


def test_joint_filter_can_be_turned_off():
    gray, masks = _joint_scene()
    probs = np.ones((19, 31), np.float32)
    geometry = image_grid(gray.shape[1], gray.shape[0], (gray.shape[1], gray.shape[0]), (31, 19))
    mask_on, _, lines_on = refine(gray, probs, geometry, RefineConfig())
    mask_off, stats_off, lines_off = refine(gray, probs, geometry, RefineConfig(joint_run_fraction=None))
    assert stats_off["joint_components_dropped"] == 0
    assert mask_off[198:203].mean() > 0.9       # the joint's band, found by Otsu
    assert not mask_on[198:203].any()          # left out with the filter on
    # ... and named as a line: one band, its centre on the joint's row 200 across the frame, 9 px thick.
    assert not lines_off and len(lines_on) == 1
    centre = lines_on[0].points_px
    assert np.ptp(centre[:, 0]) > 0.95 * gray.shape[1] and np.all(np.abs(centre[:, 1] - 200.5) < 1.0)
    assert 4.5 <= lines_on[0].half_width_px <= 8.0


def test_a_faint_crack_beside_a_joint_is_found_not_the_grain_around_it():
    # A crack 25 px above a joint, faint (a third of the joint's darkness) but for a dark stretch,
    # in one AOI with the joint. Otsu over the whole AOI puts the threshold between the surface and
    # the joint: only the dark stretch passes. Without the joint's pixels, the faint rest passes too
    # where it is connected to that stretch; the surface's grain around it does not.
    gray, masks = _joint_scene()
    gray[masks["along"] | masks["crossing"]] = 0.7
    faint = masks["along"]
    gray[faint] = 0.6
    dark_stretch = faint.copy()
    dark_stretch[:, :350] = False
    dark_stretch[:, 450:] = False
    gray[dark_stretch] = 0.35
    aoi = np.ones(gray.shape, bool)
    lines = joint_lines(gray, CONFIG)
    alone, _ = otsu_in_aoi(gray, aoi, CONFIG)
    beside, _ = otsu_in_aoi(gray, aoi, CONFIG, lines)
    assert (alone & faint).sum() < 0.4 * faint.sum()
    assert (beside & faint).sum() > 0.9 * faint.sum()
    assert not (beside & lines).any()
    surface = ~cv2.dilate(faint.astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool) & ~lines
    assert (beside & surface).sum() < 0.02 * faint.sum()


def _grainy_surface(height: int, width: int, seed: int) -> np.ndarray:
    """Concrete-like gray: noise and dark pores, whose black-hat outweighs a faint line's."""
    rng = np.random.default_rng(seed)
    gray = np.full((height, width), 0.6, np.float32) + rng.normal(0, 0.015, (height, width)).astype(np.float32)
    for row, col in zip(rng.integers(0, height, 1500), rng.integers(0, width, 1500), strict=True):
        cv2.circle(gray, (int(col), int(row)), int(rng.integers(1, 3)), 0.35, -1)
    return gray


def test_joint_lines_find_a_faint_curved_formwork_line_not_a_crack():
    # A formwork line 0.05 darker than the concrete (its pores: 0.25), 3 px wide and sagging 8 px across the
    # frame (a level line seen off-centre on a tower), on grain whose pores are far darker.
    height, width = 600, 800
    gray = _grainy_surface(height, width, 3)
    x = np.arange(width)
    line = np.zeros((height, width), np.uint8)
    cv2.polylines(line, [np.column_stack([x, 300 + 8 * ((x - 400) / 400.0) ** 2]).astype(np.int32)], False, 1, 3)
    gray[line > 0] -= 0.05
    crack = np.zeros((height, width), np.uint8)
    y = np.arange(50, 550)
    cv2.polylines(crack, [np.column_stack([150 + 40 * np.sin(y / 50.0), y]).astype(np.int32)], False, 1, 2)
    gray[crack > 0] = 0.3
    lines = joint_lines(gray, CONFIG)
    on_line = line.astype(bool)
    on_line[:, 130:200] = False  # where the crack crosses it
    assert lines[on_line].mean() > 0.9
    crack_off_line = crack.astype(bool)
    crack_off_line[285:320] = False
    assert lines[crack_off_line].mean() < 0.05
    assert lines.mean() < 0.03


def test_an_aoi_along_a_joint_and_down_a_faint_crack_keeps_the_crack():
    # One AOI: cells along a joint and down a faint crack that leaves it. With the joint in the
    # histogram Otsu splits joint from the rest and the crack went; away from the joint's zone
    # the crack is thresholded without the joint's pixels.
    gray, _ = _joint_scene()
    crack = np.zeros(gray.shape, np.uint8)
    y = np.arange(205, 390)
    cv2.polylines(crack, [np.column_stack([300 + 15 * np.sin(y / 25.0), y]).astype(np.int32)], False, 1, 2)
    gray[crack > 0] = 0.6
    aoi = cv2.dilate(crack, np.ones((33, 33), np.uint8)).astype(bool)
    aoi[186:215, :360] = True  # along the joint, clear of the scene's other cracks
    lines = joint_lines(gray, CONFIG)
    mask, _ = otsu_in_aoi(gray, aoi, CONFIG, lines)
    far = crack.astype(bool)
    far[:200 + CONFIG.joint_band_px + 5] = False
    assert far.any() and (mask & far).sum() > 0.9 * far.sum()
    assert not (mask & lines).any()
    surface = aoi & ~cv2.dilate(crack, np.ones((9, 9), np.uint8)).astype(bool) & ~lines
    assert (mask & surface).sum() < 0.05 * crack.sum()


def test_a_straight_level_crack_over_two_thirds_of_the_frame_is_no_line():
    """A joint runs through the frame; a straight level crack beside it ends in it.

    A random pier's crack 1.6 mm wide, 15 mm below a joint and over 66 % of the frame: the faint-line
    evidence, averaged along the line, ran on past its ends to 69 %, the track to the frame's edges,
    and the crack was taken for a formwork line. Its own evidence covers too little of the frame.
    """
    height, width = 600, 1000
    gray = _grainy_surface(height, width, 4)
    gray[296:305, :] = 0.3  # the joint, 9 px
    crack = np.zeros((height, width), np.uint8)
    x = np.arange(335, width)
    cv2.polylines(crack, [np.column_stack([x, 318 + 1.5 * np.sin(x / 90.0)]).astype(np.int32)], False, 1, 2)
    gray[crack > 0] = 0.4
    lines = joint_lines(gray, CONFIG)
    assert lines[296:305, 20:980].mean() > 0.95
    assert lines[crack.astype(bool)].mean() < 0.05


def test_a_level_crack_a_joint_width_beside_the_joint_is_kept_its_edge_crumbs_are_not():
    """What hugs a joint band's blurred edge is the band's; a crack 10 px beyond the joint is a crack.

    With a 10-px halo, a random pier's level crack 10 mm from its joint's edge (1.1 mm GSD) was cut
    from every view, the must-show case of issue 22 (0.5 mm, 10 mm above a joint).
    """
    gray, _ = _joint_scene()
    lines = joint_lines(gray, RefineConfig())
    below = np.flatnonzero(lines[:, 400])
    edge = int(below[below > 200].max())  # the band's last row under the joint
    crack = np.zeros(gray.shape, bool)
    crack[214:216, 150:650] = True  # 10 px below the joint's 9-px band
    crumb = np.zeros(gray.shape, bool)
    crumb[edge + 1:edge + 3, 100:300] = True
    kept, dropped = cut_lines(crack | crumb, lines, 0.5)
    assert kept[crack].all() and not kept[crumb].any() and dropped == 1

"""From grid confidences to a pixel crack mask (seed 002, "Fine segmentation", Figure 5).

Each step is a function of its own:
1. :func:`grid_components` — 8-connected components of the thresholded grid (hysteresis:
   strong cells start a component, weaker connected ones extend it; the seed's
   seed-filling labelling; OpenCV's two-pass labelling gives the same components);
2. :func:`speckle_filter` — drop components shorter than a length threshold;
3. :func:`line_filter` — least-squares line fit of each component's cells; long, thin,
   near-perfect straight lines (large area, small SSE) are joints or formwork edges;
4. :func:`otsu_in_aoi` — Otsu threshold (Otsu 1979) on the gray values inside each AOI
   component, where the histogram is bimodal (dark crack vs. surface);
5. :func:`pixel_filter` — pixel components: drop small ones, then keep only elongated
   ones by PCA of their pixel coordinates (Wang and Hu 2017, as seed 002 cites);
6. :func:`joint_lines` and :func:`cut_lines` — the whole image's long horizontal and
   vertical dark bands (joints between segments, formwork lines) are cut out of the mask,
   and what lies mostly along one is its edge, found by the CNN over a stretch too short
   for step 3; a crack crossing a joint keeps its two sides (the bands are also left out
   of step 4's histograms, where a joint's dark pixels would set the threshold);
7. :func:`segmentation.valley.drop_steps` — a component darker than the surface on one
   side only is a step (a silhouette edge against the background), not a crack.
The seed's equations did not survive extraction; the criteria are re-derived here and
say so where they are defined.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from skimage.filters import threshold_otsu

from core.stats import mad_sigma
from segmentation.tiling import GridGeometry
from segmentation.valley import drop_steps


class RefineConfig(BaseModel):
    """Thresholds of the refinement chain; lengths in grid cells or pixels as named."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    grid_threshold: Annotated[float, Field(gt=0, lt=1)] = 0.5
    """Cell confidence at or above which a cell starts an AOI component (seed: 0.5)."""
    grid_low_threshold: float = 0.3
    """Hysteresis (as Canny's): cells at or above this join the AOI when connected to a starting cell.
    The network's confidence drops along a crack's faint stretches and on unseen surfaces (focal
    loss with α = 0.25 also biases it low); on the simulator validation split 0.5/0.3 scored pixel
    F1 0.683 against 0.656 for 0.5 alone, and it held up best off that domain (see MODEL_CARD.md)."""
    min_length_cells: float = 2.0
    """Speckle filter: components whose bounding-box diagonal is shorter are dropped."""
    line_min_cells: int = 12
    """Line filter: only components of at least this many cells can be a joint."""
    line_max_mse_cells2: float = 0.3
    """Line filter: mean squared orthogonal residual (SSE / area) below which a component is a straight line."""
    line_max_angle_deg: float | None = 10.0
    """Line filter: only lines within this angle of horizontal/vertical (joints, formwork); None = any angle."""
    line_min_span: Annotated[float, Field(ge=0, le=1)] = 0.7
    """Line filter: ... and only lines crossing at least this share of the grid's width (height, for a plumb
    line): a joint or a formwork line runs through the frame, a straight crack ends in it. Without it, a
    random scene's level crack 15 mm above a joint (0.63 mm, 1.6 px) and a plumb one (0.31 mm), each
    crossing under half the frame, were erased from every view. 0: any length (seed 002's filter)."""
    smoothing_px: float = 2.0
    """Gaussian σ before the black-hat: averages out surface grain so a crack stays one valley.
    On CrackForest (odd ids, oracle AOI dilated by one cell) σ 0 / 1 / 2 gave tolerant F1 0.52 / 0.72 / 0.78."""
    background_px: int = 15
    """Black-hat kernel size; 0 thresholds the raw gray (seed). Removes shading before Otsu."""
    min_component_px: int = 60
    """Pixel filter: smaller components are noise."""
    min_elongation: float = 3.0
    """Pixel filter: sqrt(λ1/λ2) of the coordinate covariance at least this for a crack."""
    max_fill: float = 0.3
    """Pixel filter: a compact-looking component still passes when it fills at most this share of
    its PCA ellipse (a crack network, e.g. alligator cracking, is sparse, a stain is solid)."""
    joint_run_fraction: float | None = 0.2
    """Joint lines: dark runs at least this share of the image's width (horizontal) or height
    (vertical) are joints or formwork lines; None turns the filter off (a surface without joints).
    On 24 simulated tower images (scale 1) false cracks on the joint per 10 images went from 23.3 to
    0.42 and tolerant pixel F1 from 0.737 to 0.891; 0.15 gave 0.0 and 0.893. On CrackForest's roads,
    which have no joints, straight cracks go too: tolerant F1 0.685 -> 0.670 (0.661 at 0.15)."""
    joint_band_px: int = 41
    """Joint lines: black-hat kernel (px at up to 1500 px of image width), wider than a joint."""
    joint_max_share: float = 0.5
    """Joint lines: a component with more of its pixels than this along a joint line's edge is the line's."""
    min_valley_symmetry: float | None = 0.5
    """Valley test (:mod:`segmentation.valley`): a component whose two sides rise from it less evenly
    than this (median min/max of the two rises) is a step, e.g. a pier's silhouette against the ground,
    not a crack; None turns the test off. On the simulated pier, the silhouette components scored
    0.08-0.45 and the crack's 0.59-0.85."""
    valley_margin_px: float = 3.0
    """Valley test: the sides are sampled this far beyond the component's local half-width."""


def grid_components(aoi: np.ndarray) -> tuple[int, np.ndarray]:
    """(count incl. background, labels) of the 8-connected components of a boolean grid."""
    return cv2.connectedComponents(aoi.astype(np.uint8), connectivity=8)


def speckle_filter(aoi: np.ndarray, min_length_cells: float) -> np.ndarray:
    """Keep the components whose length (bounding-box diagonal, in cells) reaches ``min_length_cells``.

    A crack is a curve of some length (seed 002); an isolated cell or a small clump is a
    speckle. A single cell has diagonal √2.
    """
    n, labels, stats, _ = cv2.connectedComponentsWithStats(aoi.astype(np.uint8), connectivity=8)
    diag = np.hypot(stats[:, cv2.CC_STAT_WIDTH], stats[:, cv2.CC_STAT_HEIGHT])
    keep = diag >= min_length_cells
    keep[0] = False
    return keep[labels]


def line_fit(rows: np.ndarray, cols: np.ndarray) -> tuple[float, float]:
    """Total least-squares line through points: (SSE of orthogonal residuals, angle in degrees from horizontal).

    The best line passes through the centroid along the main eigenvector of the
    covariance; its SSE is n·λ_min (re-derived: the seed fits a line by least squares
    and filters on area and SSE; orthogonal residuals make the fit independent of the
    line's direction, which ordinary y-on-x regression is not).
    """
    pts = np.stack([cols, rows], axis=1).astype(float)
    if len(pts) < 3:
        return 0.0, 0.0
    cov = np.cov(pts, rowvar=False, bias=True)
    evals, evecs = np.linalg.eigh(cov)
    major = evecs[:, 1]
    angle = float(np.degrees(np.arctan2(major[1], major[0])) % 180.0)
    return float(len(pts) * max(evals[0], 0.0)), angle


def line_filter(aoi: np.ndarray, config: RefineConfig) -> np.ndarray:
    """Drop components that are long straight lines: area ≥ ``line_min_cells`` and SSE/area ≤ ``line_max_mse_cells2``.

    Joints between tower segments and formwork edges give exactly this (a band one or
    two cells thick); cracks meander, so their residuals grow with their length. A joint is
    told from a straight crack by its own evidence: it crosses the frame (``line_min_span``).
    """
    n, labels = grid_components(aoi)
    out = aoi.copy()
    for k in range(1, n):
        rows, cols = np.nonzero(labels == k)
        if len(rows) < config.line_min_cells:
            continue
        sse, angle = line_fit(rows, cols)
        off_axis = min(angle % 90.0, 90.0 - angle % 90.0)
        axis_ok = config.line_max_angle_deg is None or off_axis <= config.line_max_angle_deg
        level = min(angle % 180.0, 180.0 - angle % 180.0) <= 45.0
        span = np.ptp(cols) + 1 if level else np.ptp(rows) + 1
        crosses = span >= config.line_min_span * (aoi.shape[1] if level else aoi.shape[0])
        if sse / len(rows) <= config.line_max_mse_cells2 and axis_ok and crosses:
            out[labels == k] = False
    return out


def filter_grid(probs: np.ndarray, config: RefineConfig) -> np.ndarray:
    """Hysteresis threshold → speckle filter → line filter: the AOI cells (seed 002, "Grid level filtering")."""
    probs = np.asarray(probs)
    n, labels = grid_components(probs >= min(config.grid_low_threshold, config.grid_threshold))
    strong = np.zeros(n, bool)
    strong[labels[probs >= config.grid_threshold]] = True
    strong[0] = False
    aoi = speckle_filter(strong[labels], config.min_length_cells)
    return line_filter(aoi, config)


def darkness(gray: np.ndarray, background_px: int, smoothing_px: float = 0.0) -> np.ndarray:
    """How much darker each pixel is than its surroundings (black-hat: closing − image); raw inversion when 0.

    Cracks are thin dark valleys; smoothing first keeps grain (asphalt, aggregate) from
    splitting one into many; the closing with a kernel wider than the crack fills
    them, so the difference keeps the crack and drops slow shading, which would
    otherwise split an AOI's histogram by illumination instead of by crack.
    """
    if smoothing_px > 0:
        gray = cv2.GaussianBlur(gray.astype(np.float32), (0, 0), smoothing_px)
    if background_px <= 0:
        return 1.0 - gray
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (background_px, background_px))
    return cv2.morphologyEx(gray.astype(np.float32), cv2.MORPH_BLACKHAT, kernel)


LINE_EDGE_PX = 3
"""A joint band's blurred edges: never crack pixels, like the band (:func:`otsu_in_aoi`); what lies
mostly within them runs along the band (:func:`cut_lines`)."""


def line_edges(lines: np.ndarray, reach_px: int = LINE_EDGE_PX) -> np.ndarray:
    """``lines`` and the pixels within ``reach_px`` of them."""
    size = 2 * reach_px + 1
    return cv2.dilate(lines.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))).astype(bool)


def _edges_in_box(lines: np.ndarray, box: tuple[slice, slice], reach_px: int) -> np.ndarray:
    """:func:`line_edges` of ``lines`` inside ``box`` only (the lines within ``reach_px`` of it count): the
    83-px dilation of a whole 20-MP frame took 0.7 s, and only the AOIs that hold a band need it."""
    rows, cols = box
    top, left = max(rows.start - reach_px, 0), max(cols.start - reach_px, 0)
    around = line_edges(lines[top:rows.stop + reach_px, left:cols.stop + reach_px], reach_px)
    return around[rows.start - top:rows.stop - top, cols.start - left:cols.stop - left]


def otsu_in_aoi(gray: np.ndarray, aoi_px: np.ndarray, config: RefineConfig,
                lines: np.ndarray | None = None) -> tuple[np.ndarray, list[float]]:
    """Crack pixels: per AOI component, Otsu on the darkness values inside it (seed 002, "Adaptive threshold").

    Returns (mask, thresholds). A component whose values are all equal has no crack. The
    bands of ``lines`` (joints) and their edges are never crack pixels. A component that holds
    a band is thresholded by Otsu without the band's pixels (the joint's far darker pixels set
    the threshold above a faint crack), but within ``joint_band_px`` of the band as a
    hysteresis: a pixel above that threshold is kept when connected to one above Otsu with the
    band's pixels or to one beyond the zone (on its own the lower threshold picks the grain of
    the surface beside the joint).
    """
    dark = darkness(gray, config.background_px, config.smoothing_px)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(aoi_px.astype(np.uint8), connectivity=8)
    mask = np.zeros(gray.shape, bool)
    band = None
    if lines is not None and lines.any():
        band = line_edges(lines, LINE_EDGE_PX)
    thresholds = []
    for k in range(1, n):
        # Within the component's bounding box: a whole 20-MP frame per component cost 0.3 s each.
        x, y, w, h = stats[k, :4]
        box = (slice(y, y + h), slice(x, x + w))
        inside, box_dark = labels[box] == k, dark[box]
        values = box_dark[inside]
        if values.max() <= values.min():
            continue
        t = float(threshold_otsu(values))
        thresholds.append(t)
        box_band = band[box] if band is not None else None
        if box_band is None or not box_band[inside].any():
            mask[box] |= inside & (box_dark > t)
            continue
        off_band = inside & ~box_band
        rest = box_dark[off_band]
        if len(rest) == 0 or rest.max() <= rest.min():
            continue
        above_rest = off_band & (box_dark > float(threshold_otsu(rest)))
        # Away from the band, the band's pixels have no say: an AOI that runs along a joint and on down
        # a faint crack had the crack thresholded by the joint's Otsu (a sub-GSD crack kept 74 of 2,190 px).
        near = _edges_in_box(lines, box, config.joint_band_px)
        strong = (off_band & (box_dark > t)) | (above_rest & ~near)
        candidates = strong | (above_rest & near)
        parts, part_labels = cv2.connectedComponents(candidates.astype(np.uint8), connectivity=8)
        seeded = np.zeros(parts, bool)
        seeded[part_labels[strong]] = True
        seeded[0] = False
        mask[box] |= seeded[part_labels]
    return mask, thresholds


def pca_shape(rows: np.ndarray, cols: np.ndarray) -> tuple[float, float]:
    """(elongation sqrt(λ1/λ2), fill = area / area of the 2σ PCA ellipse) of a pixel set.

    For a straight band of length L and width w, λ1 = L²/12 and λ2 = w²/12, so the
    elongation is L/w; the ellipse with semi-axes 2√λ covers a solid blob about once,
    a thin curve or a sparse network much less (re-derived; the seed gives no formula).
    """
    pts = np.stack([cols, rows], axis=1).astype(float)
    cov = np.cov(pts, rowvar=False, bias=True) + np.eye(2) / 12.0  # + pixel footprint: no zero eigenvalue
    evals = np.linalg.eigvalsh(cov)
    elongation = float(np.sqrt(evals[1] / evals[0]))
    ellipse = np.pi * 4.0 * float(np.sqrt(evals[0] * evals[1]))
    return elongation, len(pts) / ellipse


def pixel_filter(mask: np.ndarray, config: RefineConfig) -> np.ndarray:
    """Drop small pixel components, then the compact ones (not elongated and not sparse)."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    for k in range(1, n):
        if stats[k, cv2.CC_STAT_AREA] < config.min_component_px:
            continue
        rows, cols = np.nonzero(
            labels[stats[k, 1] : stats[k, 1] + stats[k, 3], stats[k, 0] : stats[k, 0] + stats[k, 2]] == k
        )
        elongation, fill = pca_shape(rows, cols)
        keep[k] = elongation >= config.min_elongation or fill <= config.max_fill
    return keep[labels]


def joint_lines(gray: np.ndarray, config: RefineConfig) -> np.ndarray:
    """Pixels of long horizontal or vertical dark bands: the image's joints and formwork lines.

    A joint crosses the frame as a band darker than its surroundings (black-hat with a
    kernel wider than the band); an opening of that dark mask with a horizontal (vertical)
    line ``joint_run_fraction`` of the width (height) long keeps only straight runs at
    least that long, which a crack, meandering, does not have; a crack that follows a
    joint at a few pixels' distance is not on its band. Each such stretch is followed to
    the image's edges (:func:`_band_across`). Done at most 1500 px wide: the lines are
    long, the detail is not needed.
    """
    height, width = gray.shape
    factor = min(1.0, 1500.0 / width)
    small = cv2.resize(gray.astype(np.float32), None, fx=factor, fy=factor, interpolation=cv2.INTER_AREA)
    band = max(3, int(config.joint_band_px) | 1)
    small = cv2.GaussianBlur(small, (0, 0), 1.0)
    dark = cv2.morphologyEx(small, cv2.MORPH_BLACKHAT,
                            cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (band, band)))
    if float(dark.max()) <= float(dark.min()):
        return np.zeros(gray.shape, bool)
    dark_mask = (dark > threshold_otsu(dark)).astype(np.uint8)
    lines = np.zeros_like(dark_mask)
    for axis, length in ((1, small.shape[1]), (0, small.shape[0])):
        run = max(3, int(round(config.joint_run_fraction * length)))
        evidence = line_evidence(small, axis, run // 2)
        # Joints are tracked through the black-hat's mask, faint (formwork) lines through their own
        # evidence: mixed, the grain's specks in the one pulled the other's track off its line.
        faint_seeds = (evidence > FAINT_LINE_Z).astype(np.uint8)
        faint_track = (evidence > FAINT_TRACK_Z).astype(np.uint8)
        for seeds, track, max_rms, smear in ((dark_mask, dark_mask, None, 0),
                                             (faint_seeds, faint_track, FAINT_MAX_RMS_PX, run // 2)):
            lines |= _straight_bands(seeds, track, axis, run, band, max_rms, smear)
    lines = cv2.dilate(lines, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3)))
    return cv2.resize(lines, (width, height), interpolation=cv2.INTER_NEAREST).astype(bool)


RIDGE_OFFSET_PX = 3
"""Faint lines (:func:`line_evidence`): a pixel's ridge is its mean with the pixels this far on either
side across the line, less its own value; at up to 1500 px of image width a formwork line is 2-4 px."""
FAINT_LINE_Z, FAINT_TRACK_Z = 3.0, 2.0
"""Faint lines: robust z-scores of the averaged ridge that start a line's run and that it is tracked
through. On the demo's frames (1000 × 750 px) its formwork lines, 12 % darker than the concrete over
2.5 mm, score 5-12 along their whole length; the concrete's grain exceeds 3 on 0.8 % of the pixels,
in specks, not in runs."""
FAINT_MAX_RMS_PX = 1.0
"""Faint lines: a track straighter than this (RMS off its cubic, px at up to 1500 px) is a formwork line.
The evidence is wider than the line, and so is the band the black-hat's tracks are allowed; formwork
lines tracked 0.0-0.8 px on the simulated towers, the meandering road cracks of CrackForest that the
evidence followed across the frame 1.2-2.2 (its straight slab joints 0.3-0.5)."""
FAINT_MAX_SLOPE = 0.105
"""Faint lines: the ridge is averaged along lines up to this slope (6°) off the axis, the steepest kept.
Seen off-centre, a level line on a tower curves in the image (a conic: 0.03 at the demo's frame edges);
averaged along the axis alone, it faded to z 2 there and the track was lost."""


EVIDENCE_SHRINK = 2
"""Faint lines: the ridge is averaged along the line on this many times fewer columns (rows, vertical):
half the time (0.4 s for both axes at 1500 × 1125 px, on a busy machine). At 4 the evidence of a
crack meandering 6 px beside a joint came out smooth enough to be tracked as a straight line."""


def _line_kernel(length_px: int, slope: float) -> np.ndarray:
    """Averaging kernel along a line of ``slope`` (rows per column) through its centre, ``length_px`` columns long."""
    half_rows = int(np.ceil(abs(slope) * length_px / 2))
    kernel = np.zeros((2 * half_rows + 1, length_px), np.float32)
    rows = half_rows + slope * (np.arange(length_px) - (length_px - 1) / 2)
    below = np.floor(rows).astype(int)
    share = (rows - below).astype(np.float32)  # linear interpolation between the two rows it passes
    np.add.at(kernel, (below, np.arange(length_px)), 1 - share)
    np.add.at(kernel, (np.minimum(below + 1, 2 * half_rows), np.arange(length_px)), share)
    return kernel / length_px


def line_evidence(gray: np.ndarray, axis: int, length_px: int) -> np.ndarray:
    """Robust z-score of a faint straight line along ``axis`` (1: horizontal, 0: vertical) at each pixel.

    A formwork line is a few per cent darker than the concrete over a few pixels: too faint for the
    black-hat's Otsu, whose threshold the pores and the aggregate set. Along the line, though, it goes
    on across the frame while the grain does not: the ridge (the mean of the pixels ``RIDGE_OFFSET_PX``
    either side across the line, less the pixel; slow shading cancels) averaged over ``length_px``
    along it (the best of the slopes up to ``FAINT_MAX_SLOPE``) keeps the line and averages the grain
    down. The z-score takes the median and the MAD of the whole image (most of it is no line).
    """
    across = gray if axis == 1 else gray.T
    offset = RIDGE_OFFSET_PX
    ridge = np.zeros_like(across, dtype=np.float32)
    ridge[offset:-offset] = (across[: -2 * offset] + across[2 * offset :]) / 2 - across[offset:-offset]
    # Averaged along the line anyway: done on EVIDENCE_SHRINK times fewer columns, the rows (across) kept.
    columns = max(1, ridge.shape[1] // EVIDENCE_SHRINK)
    shrunk = cv2.resize(ridge, (columns, ridge.shape[0]), interpolation=cv2.INTER_AREA)
    factor = ridge.shape[1] / columns
    length = max(3, int(round(length_px / factor)))
    step = 1.5 / length  # the kernel's ends move 0.75 px from one slope to the next
    averaged = None
    for slope in np.arange(-FAINT_MAX_SLOPE * factor, FAINT_MAX_SLOPE * factor + step / 2, step):
        along = cv2.filter2D(shrunk, -1, _line_kernel(length, float(slope)), borderType=cv2.BORDER_REFLECT)
        averaged = along if averaged is None else np.maximum(averaged, along)
    averaged = cv2.resize(averaged, (ridge.shape[1], ridge.shape[0]), interpolation=cv2.INTER_LINEAR)
    median = float(np.median(averaged))
    spread = mad_sigma(averaged - median)
    z = (averaged - median) / max(spread, 1e-9)
    return z if axis == 1 else z.T


def _straight_bands(seeds: np.ndarray, track: np.ndarray, axis: int, run: int, band: int,
                    max_rms_px: float | None = None, smear_px: int = 0) -> np.ndarray:
    """The bands of the runs of ``seeds`` at least ``run`` long along ``axis``, each tracked through ``track``
    (:func:`_band_across`, ``max_rms_px`` its straightness).

    ``smear_px``: how far the seeds run on past a line's ends (the faint evidence is averaged along the
    line: half its kernel at each end). A band is kept only where its own seeds, less that, cover
    ``SPAN_FRACTION`` of the frame: a joint or a formwork line runs through. Without it a random pier's
    straight level crack 1.6 mm wide over 66 % of the frame, its evidence smeared to 69 % and tracked on
    to the edges, was taken for a line and erased.
    """
    element = cv2.getStructuringElement(cv2.MORPH_RECT, (run, 1) if axis == 1 else (1, run))
    opened = cv2.morphologyEx(seeds, cv2.MORPH_OPEN, element)
    lines = np.zeros_like(seeds)
    # A band, not a dark region: dense texture (asphalt, a stain) also holds long straight runs,
    # but as a blob far thicker than the kernel's band.
    n, labels, stats, _ = cv2.connectedComponentsWithStats(opened, connectivity=8)
    for k in range(1, n):
        extent = stats[k, cv2.CC_STAT_WIDTH if axis == 1 else cv2.CC_STAT_HEIGHT]
        if stats[k, cv2.CC_STAT_AREA] > 0.5 * band * extent:
            continue
        found = _band_across(labels == k, track, axis, stats[k, cv2.CC_STAT_AREA] / extent, max_rms_px)
        covered = np.count_nonzero((found & seeds).any(axis=0 if axis == 1 else 1))
        if covered - smear_px >= SPAN_FRACTION * seeds.shape[axis]:
            lines |= found
    return lines


SPAN_FRACTION = 0.7
"""Share of the image's width (height) a tracked joint must cross."""


def _track_band(centre: dict[int, float], dark: np.ndarray, half: float, window: int) -> None:
    """Extend ``centre`` (column -> band centre row) from its first and last column, column by column, through
    the ``dark`` mask: the next centre is predicted from the local slope and taken as the mean of the dark
    pixels within ``half`` of it; a track ends after ``window`` columns without any."""
    height, width = dark.shape
    first, last = min(centre), max(centre)
    for step, start in ((1, last + 1), (-1, first - 1)):
        misses, column = 0, start
        while 0 <= column < width and misses < window:
            known = [c for c in range(column - step * window, column, step) if c in centre][-window:]
            if len(known) >= 2:
                # The least-squares slope, closed form (np.polyfit's SVD, per column, was a third of the cost).
                xs = np.asarray(known, float) - np.mean(known)
                slope = float(xs @ np.asarray([centre[c] for c in known])) / float(xs @ xs)
                predicted = centre[known[-1]] + slope * (column - known[-1])
            else:
                predicted = centre[known[-1]] if known else centre[first if step < 0 else last]
            low, high = int(np.floor(predicted - half)), int(np.ceil(predicted + half)) + 1
            hits = np.nonzero(dark[max(low, 0):max(min(high, height), 0), column])[0] + max(low, 0)
            if len(hits):
                centre[column], misses = float(hits.mean()), 0
            else:
                misses += 1
            column += step


def _band_across(seed: np.ndarray, dark: np.ndarray, axis: int, thickness_px: float,
                 max_rms_px: float | None = None) -> np.ndarray:
    """The band a straight stretch ``seed`` of a joint belongs to, followed to the image's edges.

    Seen off-centre, a horizontal joint on a tower is a conic in the image, not a line: the
    opening finds its flattest stretch only. From each end of that stretch the band is
    tracked column by column (rows, for ``axis`` 0) through the ``dark`` mask: the next
    centre is predicted from the local slope and taken as the mean of the dark pixels
    within half a band of it; the track ends after a band's length without any. A track that
    crosses less than ``SPAN_FRACTION`` of the image, or strays from a smooth cubic by more
    than ``max_rms_px`` (RMS; None: half a band, at least 1.5 px), is not a joint's (nothing is
    returned).
    """
    if axis == 0:  # vertical: the same on the transposed image
        return _band_across(seed.T, dark.T, 1, thickness_px, max_rms_px).T
    rows, cols = np.nonzero(seed)
    centre = {int(c): float(rows[cols == c].mean()) for c in np.unique(cols)}
    half = thickness_px / 2 + 1.0
    height, width = dark.shape
    _track_band(centre, dark, half, max(5, int(round(4 * thickness_px))))
    band = np.zeros(dark.shape, np.uint8)
    columns = np.array(sorted(centre), dtype=float)
    path = np.array([centre[int(c)] for c in columns])
    # A joint crosses the frame on a smooth curve (a conic: a cubic fits it to a pixel); a crack the
    # tracker followed ends inside the frame or meanders off any smooth curve.
    if len(columns) <= 4:
        return band
    curve = np.polynomial.Polynomial.fit(columns, path, 3)
    residual = path - curve(columns)
    max_rms_px = max(1.5, half) if max_rms_px is None else max_rms_px
    if np.ptp(columns) < SPAN_FRACTION * (width - 1) or float(np.sqrt(np.mean(residual**2))) > max_rms_px:
        return band
    # The band runs on where the tracker lost it for a few columns (a crack crossing, a light patch)
    # and on to the frame's edges: left there, the joint's stretches were taken for cracks. Between
    # tracked columns it follows the cubic; past the ends, the cubic's end tangents.
    slope = curve.deriv()
    every = np.arange(width)
    first, last = int(columns[0]), int(columns[-1])
    rows = np.where(every < first, curve(first) + slope(first) * (every - first),
                    np.where(every > last, curve(last) + slope(last) * (every - last), curve(every)))
    for column, row in centre.items():
        rows[column] = row
    for column, row in enumerate(rows):
        band[max(int(row - half), 0):max(int(np.ceil(row + half)) + 1, 0), column] = 1
    return band


def cut_lines(mask: np.ndarray, lines: np.ndarray, max_share: float) -> tuple[np.ndarray, int]:
    """``mask`` less the ``lines`` pixels and less the components then left with more than ``max_share``
    of their pixels within ``LINE_EDGE_PX`` of a line (its blurred edge); and how many components went
    (wholly on a line, or along one).

    Cutting, not dropping what touches a line: a crack crossing a joint is one component with the
    joint's pixels, most of them on the joint, and it was lost with them (on an unseen tower three
    cracks crossing or following a joint lost 0.4 m each). What is left beside a band is the band's
    edge unless most of it lies away from the band.
    """
    if not lines.any():
        return mask, 0
    cut = mask & ~lines
    before, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    vanished = before - len(np.unique(labels[cut])) - 1  # components all on a line
    n, labels = cv2.connectedComponents(cut.astype(np.uint8), connectivity=8)
    if n <= 1:
        return cut, vanished
    # The edge, not a wider halo: 10 px beyond it erased a random pier's level crack 10 mm from its
    # joint's edge (1.1 mm GSD) in every view; the band and its edge are already cut out of Otsu.
    near = line_edges(lines, LINE_EDGE_PX)
    total = np.bincount(labels.ravel(), minlength=n)
    along = np.bincount(labels[near], minlength=n)
    drop = along > max_share * np.maximum(total, 1)
    drop[0] = False
    return cut & ~drop[labels], vanished + int(drop.sum())


LINE_SAMPLE_PX = 8
"""A joint line's centre is written every this many columns (rows, for a plumb line): its band is
straight or gently curved, and the projection only asks whether a point lies on it."""


@dataclass(frozen=True)
class JointLine:
    """A band :func:`joint_lines` took for a joint or formwork line: its centre and half-width, in pixels."""

    points_px: np.ndarray
    """(n, 2) centre points (x, y), COLMAP's pixel convention (pixel centre at +0.5), along the band."""
    half_width_px: float

    def to_json(self) -> dict:
        """The ``lines`` entry of ``features.json``: the centre and how far the band and its blurred edge
        (``LINE_EDGE_PX``, never crack pixels) reach from it."""
        return {"points_px": [[round(float(x), 2), round(float(y), 2)] for x, y in self.points_px],
                "reach_px": round(self.half_width_px + LINE_EDGE_PX, 2)}


def line_centres(lines: np.ndarray) -> list[JointLine]:
    """The bands of a :func:`joint_lines` mask as centre lines: each band's centre row in every
    ``LINE_SAMPLE_PX``-th column it covers (centre column per row, for a band taller than wide)."""
    out = []
    n, labels, stats, _ = cv2.connectedComponentsWithStats(lines.astype(np.uint8), connectivity=8)
    for k in range(1, n):
        x, y, w, h = stats[k, :4]
        rows, cols = np.nonzero(labels[y:y + h, x:x + w] == k)
        along, across = (cols, rows) if w >= h else (rows, cols)
        counts, sums = np.bincount(along), np.bincount(along, weights=across)
        steps = np.arange(0, len(counts), LINE_SAMPLE_PX)
        steps = steps[counts[steps] > 0]
        points = np.stack([steps, sums[steps] / counts[steps]], axis=1) + 0.5
        points = points + [x, y] if w >= h else points[:, ::-1] + [x, y]
        half = 0.5 * len(rows) / max(float(np.ptp(along)) + 1.0, 1.0)
        out.append(JointLine(points, half))
    return out


def refine(
    gray: np.ndarray, probs: np.ndarray, geometry: GridGeometry, config: RefineConfig
) -> tuple[np.ndarray, dict, list[JointLine]]:
    """The whole chain: grid probabilities → pixel crack mask. Returns (mask, stats for ``stats.json``, the
    joint and formwork lines found, which the projection's joint test asks whether a line runs on)."""
    aoi_cells = filter_grid(probs, config)
    lines = joint_lines(gray, config) if config.joint_run_fraction and aoi_cells.any() else None
    aoi_px = geometry.to_pixels(aoi_cells, *gray.shape)
    raw, thresholds = otsu_in_aoi(gray, aoi_px, config, lines)
    mask = pixel_filter(raw, config)
    on_joints = 0
    if lines is not None and mask.any():
        # Otsu left the bands out, so nothing is cut here: what goes is what runs along a band.
        mask, on_joints = cut_lines(mask, lines, config.joint_max_share)
    steps = 0
    if config.min_valley_symmetry is not None and mask.any():
        mask, steps = drop_steps(gray, mask, config.min_valley_symmetry, config.valley_margin_px)
    stats = {"aoi_cells": int(aoi_cells.sum()), "otsu_thresholds": thresholds, "crack_px": int(mask.sum()),
             "joint_components_dropped": on_joints, "step_components_dropped": steps}
    return mask, stats, line_centres(lines) if lines is not None else []

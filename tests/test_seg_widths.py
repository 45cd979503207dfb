"""Skeletons (Zhang–Suen, spur pruning, trimming) and width feature pairs, on drawn cracks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage.filters import threshold_otsu

from segmentation.skeleton import prune_spurs, skeleton_segments, thin, trace, trim_border
from segmentation.widths import (
    WidthConfig,
    _segment_profiles,
    image_blur_sigma,
    image_interior_ratio,
    tangents,
    width_pairs,
)

SUPERSAMPLE = 8


def draw_crack(width_px: float, shape=(200, 240), seed: int = 0, curve: float = 15.0,
               blur_sigma_px: float = 0.0) -> np.ndarray:
    """Gray image (float32) of a dark, anti-aliased, curved crack of ``width_px`` on a noisy surface.

    Drawn 8× larger and area-averaged, so edge pixels carry their coverage (linear light);
    optionally blurred by a Gaussian lens PSF; then gamma-encoded with 1/2.2 as a camera
    stores it. OpenCV draws a line of thickness t as t + 1 pixels, hence the − 1.
    """
    rng = np.random.default_rng(seed)
    h, w = shape
    big = np.zeros((h * SUPERSAMPLE, w * SUPERSAMPLE), np.uint8)
    x = np.linspace(20, w - 20, 200)
    y = h / 2 + curve * np.sin(x / 25) + (x - w / 2) * 0.3
    pts = np.round(np.stack([x, y], 1) * SUPERSAMPLE).astype(np.int32)
    cv2.polylines(big, [pts], False, 255, thickness=int(round(width_px * SUPERSAMPLE)) - 1)
    coverage = cv2.resize(big.astype(np.float32) / 255, (w, h), interpolation=cv2.INTER_AREA)
    linear = 0.5 - 0.4 * coverage
    if blur_sigma_px:
        linear = cv2.GaussianBlur(linear, (0, 0), blur_sigma_px)
    linear = np.clip(linear + rng.normal(0, 0.01, (h, w)), 0, 1)
    return (linear ** (1 / 2.2)).astype(np.float32)


def pairs_of(gray: np.ndarray, config: WidthConfig | None = None):
    mask = gray < threshold_otsu(gray)
    segments = skeleton_segments(mask, border_px=20)
    return segments, [p for ps in width_pairs(gray, mask, segments, config or WidthConfig()).pairs for p in ps]


@pytest.mark.parametrize("width", [2, 3, 4, 5, 6, 8, 10])
def test_subpixel_width_on_drawn_cracks(width):
    segments, pairs = pairs_of(draw_crack(width, seed=width))
    assert len(segments) == 1  # one crack, one segment after pruning
    errors = np.abs(np.array([p.width_px for p in pairs]) - width)
    assert len(pairs) > 150
    assert np.median(errors) <= 0.3, np.median(errors)


def test_profiles_on_encoded_gray_come_out_narrow():
    """Why the gray is decoded: on the camera's encoded values the half-contrast edges of a crack that
    the lens has blurred sit too far in (here by 0.4 px of 10)."""
    gray = draw_crack(10, seed=10, blur_sigma_px=0.8)
    _, decoded = pairs_of(gray)
    _, encoded = pairs_of(gray, WidthConfig(decode_gamma=1.0))
    decoded_median = np.median([p.width_px for p in decoded])
    encoded_median = np.median([p.width_px for p in encoded])
    assert abs(decoded_median - 10) <= 0.2
    assert encoded_median < 10 - 0.3


def test_edge_points_in_colmap_coordinates():
    # A vertical band over pixel columns 29, 30, 31: skeleton at u = 30.5, edges at u = 29 and 32.
    gray = np.full((80, 60), 0.8, np.float32)
    gray[:, 29:32] = 0.2
    segments, pairs = pairs_of(gray)
    middle = [p for p in pairs if 30 < p.skeleton_px[1] < 50]
    assert middle
    for p in middle:
        assert p.skeleton_px[0] == pytest.approx(30.5)
        us = sorted(e[0] for e in p.edge_px)
        assert us == pytest.approx([29.0, 32.0], abs=0.05)
        assert p.from_profile and p.width_px == pytest.approx(3.0, abs=0.05)


def test_spur_is_pruned_branch_is_kept():
    mask = np.zeros((120, 200), bool)
    mask[58:63, 10:190] = True  # main crack, 5 px wide
    mask[40:58, 100:103] = True  # 18 px spur
    mask[63:115, 50:53] = True  # 52 px branch
    skel = prune_spurs(thin(mask), min_spur_px=25.0)
    assert not skel[40:52, 95:108].any()
    assert skel[80:110, 48:55].any()
    assert len(trace(skel)) == 3  # the branch splits the main crack at its junction


def test_fork_at_a_crack_end_keeps_the_straight_on_arm():
    # The full-size pier's P1 in one frame: the mask broke just past a fork at the crack's end,
    # leaving a short arm straight on (towards the crack's next piece) and a longer side hook.
    mask = np.zeros((120, 80), bool)
    mask[40:110, 38:43] = True  # the crack, 5 px wide, ending at row 40
    cv2.line(mask.view(np.uint8), (40, 42), (40, 33), 1, 3)  # straight on: a 3-px arm once thinned
    cv2.line(mask.view(np.uint8), (40, 42), (26, 26), 1, 3)  # side hook: an 11-px arm
    skel = prune_spurs(thin(mask), min_spur_px=10.0)
    assert skel[33:37, 39:42].any()  # the straight-on arm is kept although shorter than 10 px
    assert skel[30:34, 30:34].any()  # the hook is kept too: it is longer than a spur
    alone = mask.copy()
    alone[:, :36] = False  # without the hook the short arm is just the crack's end
    assert prune_spurs(thin(alone), min_spur_px=10.0)[34:37, 38:43].any()
    side = np.zeros((120, 80), bool)
    side[10:110, 38:43] = True
    cv2.line(side.view(np.uint8), (40, 60), (26, 52), 1, 3)  # a side spur mid-crack still goes
    assert not prune_spurs(thin(side), min_spur_px=20.0)[50:58, 24:34].any()


def test_trace_orders_pixels_and_handles_loops():
    skel = np.zeros((50, 50), bool)
    cv2.circle(skel.view(np.uint8), (25, 25), 15, 1, 1)
    skel = thin(skel)
    segments = trace(skel)
    assert len(segments) == 1 and not segments[0].start_is_end
    steps = np.abs(np.diff(segments[0].pixels, axis=0)).max(axis=1)
    assert (steps == 1).all()  # consecutive pixels are neighbours
    assert segments[0].length_px == pytest.approx(2 * np.pi * 15, rel=0.1)


def test_border_trimming():
    skel = np.ones((60, 60), bool)
    out = trim_border(skel, 20)
    assert out.sum() == 20 * 20 and out[20:40, 20:40].all()


def test_a_mask_over_flat_gray_measures_no_width():
    # The image removes no light where the mask says "crack": the photometric width is nil, not the mask's 5 px.
    mask = np.zeros((80, 60), bool)
    mask[:, 28:33] = True
    segments = skeleton_segments(mask, border_px=20)
    pairs = [p for ps in width_pairs(np.full(mask.shape, 0.5), mask, segments, WidthConfig()).pairs for p in ps]
    assert pairs and all(p.method == "integral" for p in pairs)
    assert max(p.width_px for p in pairs) == pytest.approx(0.0, abs=1e-9)
    assert all(abs(p.edge_px[0][0] - p.skeleton_px[0]) < 1e-9 for p in pairs)  # centred on the skeleton


def test_tangents_follow_the_path():
    t = np.linspace(0, 1, 50)
    diagonal = np.stack([np.round(10 + 30 * t), np.round(5 + 30 * t)], 1).astype(int)
    tang = tangents(diagonal, 4)
    assert np.allclose(np.abs(tang), np.sqrt(0.5), atol=0.05)
    assert np.allclose(np.linalg.norm(tang, axis=1), 1.0)
    single = tangents(np.array([[3, 4]]), 4)
    assert np.isfinite(single).all()


def test_thinning_component_by_component_is_the_whole_masks_thinning():
    rng = np.random.default_rng(0)
    for _ in range(10):
        mask = np.zeros((200, 300), np.uint8)
        for _ in range(15):  # crossing, touching and separate strokes of 1-5 px, some at the border
            start, stop = rng.integers(0, 300, 2), rng.integers(0, 200, 2)
            cv2.line(mask, (int(start[0]), int(stop[0])), (int(start[1]), int(stop[1])), 1, int(rng.integers(1, 6)))
        mask[0, :] |= rng.integers(0, 2, 300).astype(np.uint8)
        whole = cv2.ximgproc.thinning(mask * 255, thinningType=cv2.ximgproc.THINNING_ZHANGSUEN) > 0
        assert (thin(mask.astype(bool)) == whole).all()


def two_cracks(width_px: float, blur_sigma_px: float, seed: int, wide_px: float = 8.0,
               shape=(200, 240), wide_ratio: float = 0.2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gray image with a thin crack of ``width_px`` (rows 60-ish) and a wide one of ``wide_px`` (rows 140-ish),
    interior 0.1 on a 0.5 surface (ratio 0.2; the wide one's ``wide_ratio``), blurred, noisy, gamma-encoded;
    and masks of each, 5 px wider than the crack (as a grid CNN and its refinement mark a hairline)."""
    rng = np.random.default_rng(seed)
    h, w = shape
    x = np.linspace(20, w - 20, 100)
    lines = [np.stack([x, 60 + 8 * np.sin(x / 30)], 1), np.stack([x, 140 + 0.1 * (x - w / 2)], 1)]
    big = np.zeros((h * SUPERSAMPLE, w * SUPERSAMPLE), np.float32)
    masks = []
    for line, width, ratio in zip(lines, (width_px, wide_px), (0.2, wide_ratio), strict=True):
        # A band of exactly ``width`` px, area-averaged below: fillPoly also fills the pixels its outline
        # passes through, one supersample (1/8 px) in all, so the outline runs that much inside.
        tangent = np.gradient(line, axis=0)
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1) / np.linalg.norm(tangent, axis=1)[:, None]
        half = (width - 1.0 / SUPERSAMPLE) / 2
        outline = np.concatenate([line + normal * half, (line - normal * half)[::-1]])
        cv2.fillPoly(big, [np.round(outline * SUPERSAMPLE).astype(np.int32)], 1.0 - ratio)
        mask = np.zeros((h, w), np.uint8)
        cv2.polylines(mask, [np.round(line).astype(np.int32)], False, 1, thickness=int(np.ceil(width)) + 5)
        masks.append(mask.astype(bool))
    coverage = cv2.resize(big, (w, h), interpolation=cv2.INTER_AREA)
    linear = cv2.GaussianBlur(0.5 - 0.5 * coverage, (0, 0), blur_sigma_px)  # coverage weighted by depth
    linear = np.clip(linear + rng.normal(0, 0.005, (h, w)), 0, 1)
    return (linear ** (1 / 2.2)).astype(np.float32), masks[0], masks[1]


@pytest.mark.parametrize("width", [0.2, 0.3, 0.5, 0.8, 1.0, 1.5, 2.0, 3.0])
def test_integral_width_of_cracks_narrower_than_the_blur(width):
    gray, thin_mask, wide_mask = two_cracks(width, blur_sigma_px=1.2, seed=int(width * 10))
    segments = skeleton_segments(thin_mask | wide_mask, border_px=20)
    pairs = width_pairs(gray, thin_mask | wide_mask, segments, WidthConfig()).pairs
    thin = [p for seg, ps in zip(segments, pairs, strict=True) if np.median(seg.pixels[:, 0]) < 100 for p in ps]
    wide = [p for seg, ps in zip(segments, pairs, strict=True) if np.median(seg.pixels[:, 0]) > 100 for p in ps]
    assert len(thin) > 100 and len(wide) > 100
    measured = np.median([p.width_px for p in thin])
    assert measured == pytest.approx(width, rel=0.10), measured
    assert np.median([p.width_px for p in wide]) == pytest.approx(8.0, rel=0.05)
    assert np.mean([p.method == "edge" for p in wide]) > 0.9
    if width <= 2.0:  # at sigma 1.2 px a crack reaches 0.9 of the interior's depth from about 4 px
        assert np.mean([p.method == "integral" for p in thin]) > 0.9


def test_the_interior_ratio_is_measured_on_plateaus_and_the_prior_used_without():
    gray, thin_mask, wide_mask = two_cracks(0.5, blur_sigma_px=1.0, seed=3)
    config = WidthConfig()
    linear = gray.astype(np.float64) ** config.decode_gamma
    distance = cv2.distanceTransform(wide_mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    profiles = [_segment_profiles(linear, wide_mask, distance, seg, config)
                for seg in skeleton_segments(wide_mask, border_px=20)]
    assert image_interior_ratio(profiles, config) == pytest.approx(0.2, abs=0.02)
    distance = cv2.distanceTransform(thin_mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    profiles = [_segment_profiles(linear, thin_mask, distance, seg, config)
                for seg in skeleton_segments(thin_mask, border_px=20)]
    assert image_interior_ratio(profiles, config) is None  # no plateau: the prior is used
    # Thin cracks alone, on the prior (0.15 for a true 0.2): off by (1 - 0.15) / (1 - 0.2), about 6 %.
    segments = skeleton_segments(thin_mask, border_px=20)
    alone = [p.width_px for ps in width_pairs(gray, thin_mask, segments, config).pairs for p in ps]
    assert np.median(alone) == pytest.approx(0.5 * 0.8 / 0.85, rel=0.08)


def _image_profiles(gray: np.ndarray, mask: np.ndarray, config: WidthConfig) -> list:
    linear = gray.astype(np.float64) ** config.decode_gamma
    distance = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    return [_segment_profiles(linear, mask, distance, seg, config) for seg in skeleton_segments(mask, border_px=20)]


def test_a_plateau_brighter_than_a_slot_does_not_set_the_interior_ratio():
    """A joint's or a groove's plateau (ratio 0.35: a slot's floor that bright is less than 1.5 widths deep)
    is not a crack's interior: the image keeps the prior, and the thin crack's width is right to the prior's
    6 %, where the joint's 0.35 would make it 1 - 0.2 over 1 - 0.35, 23 % too wide."""
    config = WidthConfig()
    gray, thin_mask, wide_mask = two_cracks(0.8, blur_sigma_px=1.0, seed=4, wide_ratio=0.35)
    assert image_interior_ratio(_image_profiles(gray, wide_mask, config), config) is None  # the prior
    loose = WidthConfig(interior_ratio_max=0.5)
    assert image_interior_ratio(_image_profiles(gray, wide_mask, loose), loose) == pytest.approx(0.35, abs=0.03)
    segments = skeleton_segments(thin_mask | wide_mask, border_px=20)
    pairs = width_pairs(gray, thin_mask | wide_mask, segments, config).pairs
    thin = [p.width_px for seg, ps in zip(segments, pairs, strict=True) if np.median(seg.pixels[:, 0]) < 100
            for p in ps]
    assert np.median(thin) == pytest.approx(0.8 * 0.8 / 0.85, rel=0.08)


@pytest.mark.parametrize("sigma", [0.8, 1.2, 1.6])
def test_the_blur_is_measured_on_hairlines(sigma):
    """A hairline's half-contrast width is its blur's (the lens's Gaussian and the pixel's box, 1/12 px²): the
    image's sigma comes back within 10 %; without hairlines, the prior."""
    config = WidthConfig()
    gray, thin_mask, wide_mask = two_cracks(0.4, blur_sigma_px=sigma, seed=6)
    measured = image_blur_sigma(_image_profiles(gray, thin_mask | wide_mask, config), 0.2, config)
    assert measured == pytest.approx(np.sqrt(sigma**2 + 1 / 12), rel=0.10)
    assert image_blur_sigma(_image_profiles(gray, wide_mask, config), 0.2, config) is None  # the prior


def test_the_edge_method_alone_measures_the_blur_of_a_hairline():
    # Why the integral: at 1.2 px of blur the half-contrast crossings of a 0.5 px crack are about 3 px apart.
    gray, thin_mask, _ = two_cracks(0.5, blur_sigma_px=1.2, seed=5)
    segments = skeleton_segments(thin_mask, border_px=20)
    edge = [p for ps in width_pairs(gray, thin_mask, segments, WidthConfig(method="edge")).pairs for p in ps]
    assert all(p.method == "edge" for p in edge) and np.median([p.width_px for p in edge]) > 2.0


@pytest.mark.parametrize("width", [0.5, 0.8, 1.2])
def test_integral_width_keeps_the_grain_beside_a_hairline_out(width):
    """Pores and grain (3 % of the pixels darker by up to 60 %, linear) around a crack narrower than the blur,
    in a mask 5 px wider than it: integrated over the mask's run plus 3 px the grain beside it counted as
    crack (0.5 px came out 1.21-1.25 times too wide); over the profile's own half-contrast crossings plus
    2 px, within 12 %."""
    for seed in (1, 2):
        gray, thin_mask, wide_mask = two_cracks(width, blur_sigma_px=1.2, seed=seed)
        rng = np.random.default_rng(100 + seed)
        pores = (rng.random(gray.shape) < 0.03).astype(np.float32)
        grain = np.clip(cv2.GaussianBlur(pores, (0, 0), 0.8) * 0.6 + rng.normal(0, 0.02, gray.shape), -0.3, 0.9)
        gritty = ((gray.astype(np.float64) ** 2.2 * (1.0 - grain)) ** (1 / 2.2)).astype(np.float32)
        segments = skeleton_segments(thin_mask | wide_mask, border_px=20)
        pairs = width_pairs(gritty, thin_mask | wide_mask, segments, WidthConfig()).pairs
        thin = [p.width_px for seg, ps in zip(segments, pairs, strict=True) if np.median(seg.pixels[:, 0]) < 100
                for p in ps]
        assert np.median(thin) == pytest.approx(width, rel=0.12), (seed, np.median(thin))

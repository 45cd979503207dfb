"""Crack width feature pairs (seed 002, "Parameter calculation"; seeds 000 and 001 for the width itself).

For every skeleton point: the local tangent (principal direction of the skeleton
points within ±``tangent_half_window`` along the segment), the normal to it, and the
gray profile along that normal, sampled bilinearly every ``step_px``. The two edge
points are where the profile crosses half-way between the crack's darkest value and
the surrounding surface, interpolated linearly between samples — a sub-pixel edge,
which a binary mask cannot give (seed 001's 2·min(τ)+1 is quantised to whole pixels).
Where the profile has too little contrast the mask's own boundary along the normal
is used instead. The profile is taken on linear intensity: cameras store gamma-encoded
values (sRGB, about 1/2.2), and the half-contrast crossing of an encoded profile sits
nearer the dark core, so widths came out 14.5 % narrow on the simulator's images (whose
sensor model encodes with 1/2.2); decoding first removed the bias (median error over
2–10 px cracks 0.49 px → 0.13 px, measured on true masks). Width = distance between the
two edge points (seed 000: distance of the two edge points belonging to a skeleton point).

A crack narrower than the blur (the optics' and the demosaicing's point spread) never
reaches its interior's darkness, and its half-contrast crossings measure the blur, not
the crack (issue 19: a 0.3 mm hairline came out 12.6 mm at its "max"). It still removes
a measurable amount of light: in linear intensity, the integral of the deficit across
the profile, ∫(I_s − I(s)) ds, is the crack's width times the depth of its interior,
I_s·(1 − ρ), whatever the blur (the blur moves light, it does not remove it). So each
profile chooses (``method``): where the crack is resolved the edges are its width
(``edge``); elsewhere the width is the deficit integral over the interior's depth
(``integral``), centred on the deficit's centroid. The choice is made on the integral
width itself: resolved is a crack wide enough to reach ``resolved_depth`` of its
interior's darkness under this image's blur (3.3 σ at 0.9), not a profile whose darkest
sample does — on a hairline, grain and pores beside it reach that depth often enough
that the edges (the blur's width, 2–8 times the crack's) set its maximum: on random
calibration images, of the profiles of cracks 0.5–1 px wide 18 % took the edges that
way, 5 % now. The interior ratio ρ (crack interior over surface) is
measured per image on the profiles of cracks wide enough to show a plateau, the blur σ
on those of hairlines (their half-contrast width is the blur's); with too few such
profiles the priors ``interior_ratio`` and ``blur_sigma_px`` are used.

All coordinates returned are COLMAP pixel coordinates: the centre of pixel (col, row)
is (col + 0.5, row + 0.5).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.ndimage import map_coordinates
from scipy.special import erfinv

from segmentation.skeleton import Segment


class WidthConfig(BaseModel):
    """Options of the width measurement."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    tangent_half_window: int = 4
    """Skeleton points on each side used for the tangent."""
    step_px: float = 0.125
    """Sampling step along the normal."""
    max_half_width_px: float = 40.0
    """Longest half-profile searched for an edge."""
    min_contrast: float = 0.03
    """Surface minus crack gray (0–1) below which the mask boundary is used instead of the profile."""
    pair_every: int = 1
    """Keep one pair per this many skeleton points."""
    decode_gamma: float = 2.2
    """Exponent that turns the image's stored gray (0–1) into linear intensity (1.0: already linear)."""
    method: Literal["auto", "edge"] = "auto"
    """``auto``: per profile, the edges where it is resolved and the integral elsewhere; ``edge``: the edges
    (or the mask's boundary) everywhere, as before issue 19, kept to compare against. Both sample the same
    profiles, ``integral_margin_px`` longer than before, so ``edge`` is the old method on a slightly wider
    surface sample, not the old numbers bit for bit."""
    interior_ratio: float = Field(0.15, ge=0.0, lt=1.0)
    """Prior of a crack interior's linear intensity over the surface's, where an image has no plateau to
    measure it on. A crack is a slot whose walls take light only through its opening; at the depth-to-width
    ratios of structural cracks (above 5) the bottom gets a few percent of the surface's irradiance and the
    walls' interreflections add about as much again: 0.1-0.2 for concrete; 0.15 splits the range, an error
    of at most 6 % in the integral width at either end."""
    interior_ratio_max: float = Field(0.25, gt=0.0, lt=1.0)
    """Plateau profiles brighter inside than this are not a crack's interior: a joint, a groove, a stain or a
    streak. The floor of a slot sees the sky through its opening: a slot twice as deep as it is wide gets
    sin(atan(1/4)) = 0.24 of the surface's irradiance, five times as deep 0.10 (plus interreflections of the
    walls), so 0.25 admits every slot at least twice as deep as it is wide. On random calibration scenes
    without it a joint's plateaus (0.25-0.35) set the ratio of images that hold one, and every integral
    width there 1.3 times too large."""
    blur_sigma_px: float = Field(1.0, gt=0.0)
    """Prior of the image's blur (Gaussian sigma of the optics, demosaicing and the profile's own bilinear
    sampling, px) where an image has too few hairline profiles to measure it on: about 1 px for a
    demosaiced Bayer camera focused on the surface."""
    resolved_depth: float = Field(0.9, gt=0.0, lt=1.0)
    """A crack is resolved (edge method) where its integral width is one that reaches this fraction of the
    interior's depth under the image's blur: for a Gaussian blur of sigma σ a crack reaches 0.9 of the depth
    at a width of 2·√2·erfinv(0.9)·σ = 3.3 σ; below that its half-contrast crossings are set by the blur."""
    plateau_min_px: float = Field(5.0, gt=0.0)
    """Edge-to-edge width from which a profile's core is taken as the interior (its plateau): at most 1.5 px
    of blur sigma keeps the core's middle half within 1 % of the interior."""
    plateau_min_profiles: int = Field(20, ge=1)
    """Plateau profiles an image needs before its measured interior ratio replaces the prior, and hairline
    profiles before its measured blur does."""
    integral_margin_px: float = Field(2.0, gt=0.0)
    """The deficit is integrated this far beyond the profile's half-contrast crossings on each side, against
    the surface level beyond that. A crack narrower than the blur crosses half contrast 1.18 σ from its
    centre (the Gaussian's half maximum), so 2 px more hold its light to 3 σ for σ up to 1.1 px and to
    2.8 σ (99.5 %) at 1.2 px; every pixel more adds grain to the integral."""


@dataclass(frozen=True)
class WidthPair:
    """One width feature pair: skeleton point, the two edge points across the tangent, the width (all px)."""

    skeleton_px: tuple[float, float]
    edge_px: tuple[tuple[float, float], tuple[float, float]]
    width_px: float
    from_profile: bool
    """True when the edges came from the gray profile (sub-pixel), False for the mask fallback."""
    method: str = "edge"
    """``edge`` (half-contrast crossings, or the mask's boundary) or ``integral`` (the light the crack removes)."""

    def to_json(self) -> dict:
        """The ``pairs`` item of ``features.json``."""
        r = 3  # 1/1000 px is far below any edge accuracy
        return {
            "skeleton_px": [round(v, r) for v in self.skeleton_px],
            "edge_px": [[round(v, r) for v in p] for p in self.edge_px],
            "width_px": round(self.width_px, r),
            "subpixel": self.from_profile,
            "method": self.method,
        }


def tangents(pixels: np.ndarray, half_window: int) -> np.ndarray:
    """Unit tangent (drow, dcol) at each point of an ordered path: main axis of its ±half_window neighbours.

    The 2×2 covariance of every window comes from running sums, and its main axis from
    the closed form θ = ½·atan2(2·c_rc, c_rr − c_cc), so no per-point eigen-solve is needed.
    """
    p = pixels.astype(float)
    n = len(p)
    lo = np.clip(np.arange(n) - half_window, 0, n)
    hi = np.clip(np.arange(n) + half_window + 1, 0, n)
    count = (hi - lo).astype(float)

    def window_mean(v: np.ndarray) -> np.ndarray:
        c = np.concatenate([[0.0], np.cumsum(v)])
        return (c[hi] - c[lo]) / count

    mr, mc = window_mean(p[:, 0]), window_mean(p[:, 1])
    c_rr = window_mean(p[:, 0] ** 2) - mr**2
    c_cc = window_mean(p[:, 1] ** 2) - mc**2
    c_rc = window_mean(p[:, 0] * p[:, 1]) - mr * mc
    theta = 0.5 * np.arctan2(2 * c_rc, c_rr - c_cc)
    return np.stack([np.cos(theta), np.sin(theta)], axis=1)


def _interpolated(prof: np.ndarray, level: np.ndarray, above: np.ndarray, below: np.ndarray) -> np.ndarray:
    """Sub-sample position where the profile passes ``level`` between sample ``above`` (> level) and ``below``."""
    rows = np.arange(len(prof))
    a, b = prof[rows, above], prof[rows, below]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(b != a, (level - a) / (b - a), 0.0)
    return above + (below - above) * t


def _profiles(gray: np.ndarray, mask: np.ndarray, r: np.ndarray, c: np.ndarray, normal: np.ndarray,
              s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Darkness (1 - gray, bilinear) and the mask (nearest) sampled at offsets ``s`` along each normal;
    (n, len(s)) each."""
    n, n_s = len(r), len(s)
    rows = r[:, None] + s[None, :] * normal[:, :1]  # array index coordinates of pixel centres
    cols = c[:, None] + s[None, :] * normal[:, 1:]
    coords = [rows.ravel(), cols.ravel()]
    prof = 1.0 - map_coordinates(gray, coords, order=1, mode="nearest").reshape(n, n_s)  # darkness
    inside = map_coordinates(mask.astype(np.float32), coords, order=0, mode="constant").reshape(n, n_s) > 0.5
    return prof, inside


@dataclass(frozen=True)
class _Edges:
    """Per profile of a segment: the mask's run (sample indices), the two edge offsets (px), whether they came
    from the profile, the surface's darkness and the darkest point's contrast above it."""

    lo: np.ndarray
    hi: np.ndarray
    e_lo: np.ndarray
    e_hi: np.ndarray
    ok: np.ndarray
    background: np.ndarray
    contrast: np.ndarray


def _half_contrast_edges(prof: np.ndarray, inside: np.ndarray, s: np.ndarray, step: float,
                         min_contrast: float) -> _Edges:
    """Per profile, the offsets of the two edges and whether they came from the profile (else the mask).

    The run of mask samples around the centre, the surface level (median of the samples beyond that run
    + 1 px), the darkest sample within the run, and the half-contrast crossings on either side of it."""
    n, n_s = prof.shape
    centre = n_s // 2

    def run(side: np.ndarray) -> np.ndarray:  # inside samples in a row from the centre outwards
        return np.where(side.all(1), side.shape[1], np.argmax(~side, axis=1))

    lo = centre - np.maximum(run(inside[:, centre::-1]) - 1, 0)
    hi = centre + np.maximum(run(inside[:, centre:]) - 1, 0)
    j = np.arange(n_s)[None, :]
    margin = int(round(1.0 / step))
    outside = ~inside & ((j < (lo - margin)[:, None]) | (j > (hi + margin)[:, None]))
    with warnings.catch_warnings():  # a row with nothing outside the crack has no surface level: NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        background = np.nanmedian(np.where(outside, prof, np.nan), axis=1)
    window = (j >= (lo - 1)[:, None]) & (j <= (hi + 1)[:, None])
    peak = np.argmax(np.where(window, prof, -np.inf), axis=1)
    contrast = prof[np.arange(n), peak] - background
    level = background + contrast / 2
    below = prof <= level[:, None]
    left, right = below & (j < peak[:, None]), below & (j > peak[:, None])
    a = n_s - 1 - np.argmax(left[:, ::-1], axis=1)  # nearest sample below the level, left of the peak
    b = np.argmax(right, axis=1)  # and right of it
    ok = np.isfinite(background) & (contrast >= min_contrast) & left.any(1) & right.any(1)
    a_pos = _interpolated(prof, level, np.minimum(a + 1, n_s - 1), a)
    b_pos = _interpolated(prof, level, np.maximum(b - 1, 0), b)
    # Fallback: the mask boundary, half a step beyond the last inside sample.
    e_lo = np.where(ok, s[0] + a_pos * step, s[lo] - step / 2)
    e_hi = np.where(ok, s[0] + b_pos * step, s[hi] + step / 2)
    return _Edges(lo, hi, e_lo, e_hi, ok, background, contrast)


def _deficits(prof: np.ndarray, edges: _Edges, s: np.ndarray, step: float,
              margin_px: float) -> tuple[np.ndarray, ...]:
    """Per profile: the light the crack removes (px × linear intensity), its centroid (sample index) and the
    surface's linear intensity, measured beyond the window (NaN where nothing is).

    The window is the profile's own half-contrast crossings plus ``margin_px`` on each side (the mask's run
    where the profile has none): not the mask's run, which Otsu draws wider than a crack narrower than the
    blur, and along the darkest grain beside it. On a random scene's 0.7 px crack, integrated over the
    mask's run plus 3 px, the widths came out 1.53 times the truth (1.24 on a mask drawn along the true
    line); over the crossings plus 2 px, 1.27 (1.19)."""
    n, n_s = prof.shape
    j = np.arange(n_s)[None, :]
    run_lo, run_hi = s[edges.lo] - step / 2.0, s[edges.hi] + step / 2.0
    lo = np.where(edges.ok, edges.e_lo, run_lo) - margin_px
    hi = np.where(edges.ok, edges.e_hi, run_hi) + margin_px
    window = (s[None, :] >= lo[:, None]) & (s[None, :] <= hi[:, None])
    with warnings.catch_warnings():  # a profile with nothing beyond the window has no surface level: NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        surface_dark = np.nanmedian(np.where(~window, prof, np.nan), axis=1)
    excess = np.where(window, prof - surface_dark[:, None], 0.0)
    deficit = excess.sum(axis=1) * step
    weights = np.clip(excess, 0.0, None)
    total = weights.sum(axis=1)
    # Nothing removed: centre on the skeleton point (the profile's middle sample).
    centroid = np.where(total > 0, (weights * j).sum(axis=1) / np.maximum(total, 1e-12), n_s // 2)
    return deficit, centroid, 1.0 - surface_dark


def interior_ratio(prof: np.ndarray, edges: _Edges, s: np.ndarray, config: WidthConfig) -> np.ndarray:
    """Interior over surface intensity on each plateau profile (edges from the profile, at least
    ``plateau_min_px`` apart): the mean of the middle half between the edges over the surface level."""
    plateau = edges.ok & (edges.e_hi - edges.e_lo >= config.plateau_min_px)
    if not plateau.any():
        return np.empty(0)
    quarter = (edges.e_hi - edges.e_lo)[plateau, None] / 4.0
    core = (s[None, :] >= edges.e_lo[plateau, None] + quarter) & (s[None, :] <= edges.e_hi[plateau, None] - quarter)
    interior = 1.0 - (prof[plateau] * core).sum(axis=1) / np.maximum(core.sum(axis=1), 1)
    return interior / np.maximum(1.0 - edges.background[plateau], 1e-6)


@dataclass(frozen=True)
class _SegmentProfiles:
    """One segment's profiles, sampled and edged: what the per-image interior ratio and the widths need."""

    r: np.ndarray
    c: np.ndarray
    normal: np.ndarray
    s: np.ndarray
    prof: np.ndarray
    edges: _Edges
    deficit: np.ndarray
    """The light the crack removes (px × linear intensity), :func:`_deficits`."""
    centroid: np.ndarray
    """The deficit's centroid (sample index)."""
    surface: np.ndarray
    """The surface's linear intensity beyond the window."""


def _segment_profiles(gray: np.ndarray, mask: np.ndarray, distance: np.ndarray, segment: Segment,
                      config: WidthConfig) -> _SegmentProfiles | None:
    """The profiles across one skeleton segment, all sampled at once (None: no point to measure).

    Points closer to a free end than the local half-width are skipped: there the
    skeleton runs into the crack tip's cusp (seed 000's "end trimming") and the normal
    no longer crosses the crack. The edges of each profile: :func:`_half_contrast_edges`.
    """
    px = segment.pixels
    tang = tangents(px, config.tangent_half_window)
    dist = distance[px[:, 0], px[:, 1]]
    skip = int(np.ceil(np.median(dist)))
    idx = np.arange(skip if segment.start_is_end else 0, len(px) - (skip if segment.stop_is_end else 0))
    idx = idx[:: config.pair_every]
    if len(idx) == 0:
        return None
    r, c = px[idx, 0].astype(float), px[idx, 1].astype(float)
    normal = np.stack([-tang[idx, 1], tang[idx, 0]], axis=1)  # (drow, dcol) ⟂ tangent
    step = config.step_px
    reach = min(config.max_half_width_px, 3.0 * max(float(dist[idx].max()), 1.0) + 3.0 + config.integral_margin_px)
    s = np.arange(-reach, reach + step / 2, step)
    prof, inside = _profiles(gray, mask, r, c, normal, s)
    edges = _half_contrast_edges(prof, inside, s, step, config.min_contrast)
    deficit, centroid, surface = _deficits(prof, edges, s, step, config.integral_margin_px)
    return _SegmentProfiles(r, c, normal, s, prof, edges, deficit, centroid, surface)


def blur_sigmas(profiles: _SegmentProfiles, ratio: float) -> np.ndarray:
    """The blur sigma (px) on each hairline profile of a segment: one whose half-contrast width is more than
    twice its integral width, so the blur sets it. A box of width w under a Gaussian of sigma σ has the
    variance σ² + w²/12 and, while w is small against σ, the half-maximum width 2·√(2 ln 2) of its sigma.

    Not from a plateau's edges: a crack's lips are rounded and spalled over a share of its width (the
    simulator's over half of it), so a wide crack's edge slope measures its lips, not the lens: on random
    calibration scenes plateau edges gave 0.9-1.2 px where the hairlines of the same images gave 0.6-0.7."""
    edges = profiles.edges
    width = integral_widths(profiles, ratio)
    half_contrast = edges.e_hi - edges.e_lo
    hairline = edges.ok & np.isfinite(width) & (width > 0) & (half_contrast > 2.0 * width)
    fwhm_per_sigma = 2.0 * math.sqrt(2.0 * math.log(2.0))
    variance = (half_contrast[hairline] / fwhm_per_sigma) ** 2 - width[hairline] ** 2 / 12.0
    return np.sqrt(np.clip(variance, 0.0, None))


def integral_widths(profiles: _SegmentProfiles, ratio: float) -> np.ndarray:
    """The light each profile's crack removes over the interior's depth below the surface (px; NaN where the
    profile has no surface level or the interior no depth)."""
    depth = profiles.surface * (1.0 - ratio)  # the interior's darkness below the surface, linear
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(depth > 0, np.clip(profiles.deficit, 0.0, None) / depth, np.nan)


def resolved_width_px(blur_sigma_px: float, config: WidthConfig) -> float:
    """The narrowest crack that reaches ``resolved_depth`` of its interior's depth under a Gaussian blur of
    ``blur_sigma_px``: erf(w / (2·√2·σ)) = depth fraction."""
    return 2.0 * math.sqrt(2.0) * float(erfinv(config.resolved_depth)) * blur_sigma_px


def _segment_pairs(profiles: _SegmentProfiles, ratio: float, blur_sigma_px: float,
                   config: WidthConfig) -> list[WidthPair]:
    """Width pairs of one segment: the edge method where the crack is resolved, the integral elsewhere."""
    edges, s, step = profiles.edges, profiles.s, config.step_px
    light = integral_widths(profiles, ratio)
    resolved = edges.ok & (light >= resolved_width_px(blur_sigma_px, config))
    integral = ~resolved & np.isfinite(light) & (config.method == "auto")
    width = np.where(integral, light, edges.e_hi - edges.e_lo)
    centre = s[0] + profiles.centroid * step
    e_lo = np.where(integral, centre - width / 2.0, edges.e_lo)
    e_hi = np.where(integral, centre + width / 2.0, edges.e_hi)
    pairs = []
    for k in range(len(profiles.r)):
        u, v = profiles.c[k] + 0.5, profiles.r[k] + 0.5
        normal = profiles.normal[k]
        e0 = (u + e_lo[k] * normal[1], v + e_lo[k] * normal[0])
        e1 = (u + e_hi[k] * normal[1], v + e_hi[k] * normal[0])
        pairs.append(WidthPair((u, v), (e0, e1), float(width[k]), bool(edges.ok[k] or integral[k]),
                               "integral" if integral[k] else "edge"))
    return pairs


@dataclass(frozen=True)
class ImageWidths:
    """An image's width pairs per segment and the two levels they were measured with."""

    pairs: list[list[WidthPair]]
    interior_ratio: float
    interior_ratio_measured: bool
    """False: too few plateau profiles, the prior ``interior_ratio``."""
    blur_sigma_px: float
    blur_measured: bool
    """False: too few hairline profiles, the prior ``blur_sigma_px``."""

    def stats(self) -> dict:
        """The levels for the image's ``per_image`` row of ``segmentation/stats.json``."""
        return {"interior_ratio": round(self.interior_ratio, 4),
                "interior_ratio_measured": self.interior_ratio_measured,
                "blur_sigma_px": round(self.blur_sigma_px, 3), "blur_measured": self.blur_measured}


def width_pairs(gray: np.ndarray, mask: np.ndarray, segments: list[Segment], config: WidthConfig) -> ImageWidths:
    """Pairs for every segment (same order as ``segments``); the interior ratio and the blur are measured over
    the image, the priors taken where it has too few profiles to measure them on."""
    distance = cv2.distanceTransform(mask.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    linear = np.clip(gray.astype(np.float64, copy=False), 0.0, 1.0) ** config.decode_gamma
    profiles = [_segment_profiles(linear, mask, distance, seg, config) for seg in segments]
    measured = [p for p in profiles if p is not None]
    ratio = image_interior_ratio(measured, config)
    ratio_used = config.interior_ratio if ratio is None else ratio
    blur = image_blur_sigma(measured, ratio_used, config)
    blur_used = config.blur_sigma_px if blur is None else blur
    pairs = [_segment_pairs(p, ratio_used, blur_used, config) if p is not None else [] for p in profiles]
    return ImageWidths(pairs, ratio_used, ratio is not None, blur_used, blur is not None)


def image_interior_ratio(profiles: list[_SegmentProfiles], config: WidthConfig) -> float | None:
    """The median interior ratio over an image's plateau profiles that a slot can have (at most
    ``interior_ratio_max``); None with fewer than ``plateau_min_profiles`` of them."""
    ratios = np.concatenate([interior_ratio(p.prof, p.edges, p.s, config) for p in profiles] or [np.empty(0)])
    ratios = ratios[np.isfinite(ratios) & (ratios <= config.interior_ratio_max)]
    if len(ratios) < config.plateau_min_profiles:
        return None
    return float(np.clip(np.median(ratios), 0.0, config.interior_ratio_max))


def image_blur_sigma(profiles: list[_SegmentProfiles], ratio: float, config: WidthConfig) -> float | None:
    """The median blur sigma (px) over an image's hairline profiles (:func:`blur_sigmas`); None with fewer
    than ``plateau_min_profiles`` of them."""
    sigmas = np.concatenate([blur_sigmas(p, ratio) for p in profiles] or [np.empty(0)])
    if len(sigmas) < config.plateau_min_profiles:
        return None
    return float(np.median(sigmas))

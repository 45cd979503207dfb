"""Procedural concrete: albedo as a function of the analytic surface coordinates of each pixel.

Built to give SfM texture to match at every scale and to give a naive crack detector
things to be fooled by (seed 002's point: joints, formwork marks and stains are what
drowns fine cracks on a tower):
- tone: eight octaves of value noise from 1.6 m to 0.9 mm (log-albedo, so it never goes
  negative), each faded out below the pixel footprint;
- aggregate: light and dark grains (thresholded 8 mm noise) and pores (rare dark dots of
  about 2 mm: thresholded 2.2 mm noise);
- formwork: a tone step per panel and faint lines at the panel edges;
- joints from the scene: dark straight bands, box-filtered exactly (``coverage``);
- stains (dirt run-off) and efflorescence (white deposits) streaking downwards.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightplan.spec import SurfaceSpec
from simulator.coverage import band_coverage
from simulator.noise import Octave, seam_blend

TONE_OCTAVES = ((1.6, 0.07), (0.55, 0.06), (0.18, 0.05), (0.06, 0.045), (0.02, 0.04),
                (0.007, 0.045), (0.0025, 0.05), (0.0009, 0.045))
"""(cell size m, standard deviation of log-albedo) per octave: a slowly falling spectrum."""
AGGREGATE_CELL_M, AGGREGATE_CONTRAST = 0.008, 0.14
PORE_CELL_M, PORE_DARKNESS = 0.0022, 0.55
PORE_THRESHOLD = (2.1, 2.5)
"""Smoothstep edges in standard deviations: about 1.5 % of the surface is pore."""
JOINT_DARKNESS, JOINT_SOFTNESS_M = 0.7, 0.0015
FORMWORK_LINE_M, FORMWORK_SOFTNESS_M, FORMWORK_DARKNESS, FORMWORK_TONE = 0.0025, 0.0015, 0.12, 0.035
SEAM_FADE_M = 0.05
STAIN_NOISE_CELL_M = 0.06
"""The tone octave that also breaks up the edges of stains."""


@dataclass
class SurfaceImage:
    """Per-pixel surface quantities of one view, as (H, W, ...) arrays (misses: ``hit`` False)."""

    hit: np.ndarray
    chart: np.ndarray
    c1: np.ndarray
    c2: np.ndarray
    scale: np.ndarray
    """(2, H, W) metres per unit of c1, c2."""
    du: np.ndarray
    dv: np.ndarray
    """Texture coordinates minus ``origin``, float32 metres."""
    origin: tuple[float, float]
    jacobian: np.ndarray
    """(2, 2, H, W): [a, b] is metres on the surface along e_a per pixel along axis b (x, y)."""
    footprint: np.ndarray
    """(H, W) float32: the longer side of the pixel's footprint, metres."""
    normal: np.ndarray
    """(3, H, W) outward unit normal."""


@dataclass(frozen=True)
class Stain:
    """A run-off streak whose top is at texture (u, v); it widens as it runs down ``length_m``."""

    u: float
    v: float
    sigma_m: float
    length_m: float
    strength: float
    efflorescence: bool


def _smoothstep(a: float, b: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - a) / (b - a), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def _gaussian_mean(function) -> float:
    """E[function(X)] for X ~ N(0, 1), by the rectangle rule on [-6, 6] (exact to 1e-9 here)."""
    x = np.linspace(-6.0, 6.0, 4801)
    return float(np.sum(function(x) * np.exp(-0.5 * x * x)) * (x[1] - x[0]) / math.sqrt(2.0 * math.pi))


def _aggregate(n: np.ndarray) -> np.ndarray:
    return AGGREGATE_CONTRAST * (_smoothstep(1.0, 1.5, n) - 0.8 * _smoothstep(1.0, 1.5, -n))


def _pores(n: np.ndarray) -> np.ndarray:
    return _smoothstep(*PORE_THRESHOLD, n)


def _panel_hash(i: np.ndarray, j: np.ndarray, seed: int) -> np.ndarray:
    """Uniform [-1, 1) per integer pair: a multiplicative (Knuth) hash of a coordinate mix."""
    h = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663) ^ (seed * 83492791)
    return ((h * 2654435761) % (1 << 32)).astype(np.float64) / float(1 << 31) - 1.0


class Concrete:
    """The albedo of one scene's concrete; deterministic in ``surface.seed``."""

    def __init__(self, surface: SurfaceSpec, seam_m: float, stain_area: tuple[float, float, float, float]) -> None:
        """``seam_m``: texture period round the structure; ``stain_area``: (u0, u1, v0, v1) for stains."""
        self.surface = surface
        self.seam_m = seam_m
        rng = np.random.default_rng(surface.seed)
        self.tone = [(Octave(cell, rng), amplitude) for cell, amplitude in TONE_OCTAVES]
        self.aggregate = Octave(AGGREGATE_CELL_M, rng)
        self.pores = Octave(PORE_CELL_M, rng)
        self._aggregate_mean = _gaussian_mean(_aggregate)
        self._pore_mean = _gaussian_mean(_pores)
        self.stains = [self._draw_stain(rng, stain_area, index) for index in range(surface.stains)]
        if surface.formwork_m is not None:
            height, width = surface.formwork_m
            # A whole number of panels round the structure, so the pattern closes on itself.
            self.panel_m = (height, seam_m / max(1, round(seam_m / width)))

    @staticmethod
    def _draw_stain(rng: np.random.Generator, area: tuple[float, float, float, float], index: int) -> Stain:
        u0, u1, v0, v1 = area
        return Stain(u=float(rng.uniform(u0, u1)), v=float(rng.uniform((v0 + v1) / 2.0, v1 + 0.3)),
                     sigma_m=float(rng.uniform(0.03, 0.1)), length_m=float(rng.uniform(0.4, 1.2)),
                     strength=float(rng.uniform(0.15, 0.35)), efflorescence=index % 2 == 1)

    def _seam_weights(self, img: SurfaceImage) -> np.ndarray | None:
        """Per-pixel weight of the wrapped texture copy, or None where the view does not reach the seam."""
        if img.origin[0] + float(img.du.max()) < self.seam_m - SEAM_FADE_M:
            return None
        blend = np.where(img.hit, seam_blend(self.seam_m, SEAM_FADE_M, img.du + np.float32(img.origin[0])), 0.0)
        return blend.astype(np.float32) if blend.max() > 0.0 else None

    def _noise(self, octave: Octave, img: SurfaceImage, blend: np.ndarray | None) -> np.ndarray:
        """An octave's noise, blended across the texture seam (``blend``) where the view reaches it."""
        value = octave.sample(img.du, img.dv, img.origin)
        if blend is not None:
            wrapped = octave.sample(img.du, img.dv, (img.origin[0] - self.seam_m, img.origin[1]))
            # Dividing by the norm of the weights keeps the blend at unit variance.
            value = ((1.0 - blend) * value + blend * wrapped) / np.sqrt((1.0 - blend) ** 2 + blend**2)
        return value

    def albedo(self, img: SurfaceImage) -> np.ndarray:
        """Albedo (H, W) float32 of the hit pixels."""
        log_albedo = np.zeros(img.hit.shape, np.float32)
        stain_noise = None
        blend = self._seam_weights(img)
        for octave, amplitude in self.tone:
            fade = octave.fade(img.footprint)
            if fade.max() == 0.0:
                continue
            value = self._noise(octave, img, blend)
            log_albedo += np.float32(amplitude) * fade * value
            if octave.cell_m == STAIN_NOISE_CELL_M:
                stain_noise = value
        # Grains and pores are features of about two cells; below that they fade to their mean
        # darkening, so the tone seen from afar matches the tone seen close up.
        fade = self.aggregate.fade(img.footprint / 2.0)
        log_albedo += fade * _aggregate(self._noise(self.aggregate, img, blend)) + (1.0 - fade) * np.float32(
            self._aggregate_mean)
        fade = self.pores.fade(img.footprint / 2.0)
        pores = fade * _pores(self._noise(self.pores, img, blend)) + (1.0 - fade) * np.float32(self._pore_mean)
        albedo = np.float32(self.surface.albedo) * np.exp(log_albedo) * (1.0 - np.float32(PORE_DARKNESS) * pores)
        if self.surface.formwork_m is not None:
            albedo *= self._formwork(img)
        for joint in self.surface.joints:
            albedo *= self._joint(img, joint.height_m, joint.width_mm / 1000.0)
        if stain_noise is None:
            stain_noise = np.zeros_like(albedo)
        for stain in self.stains:
            self._apply_stain(albedo, img, stain, stain_noise)
        return albedo.astype(np.float32)

    def _lines(self, img: SurfaceImage, d: np.ndarray, axis: int, width_m: float, softness_m: float) -> np.ndarray:
        """Coverage (H, W) of straight bands at signed distances ``d`` along surface ``axis``."""
        coverage = np.zeros(img.hit.shape, np.float32)
        near = img.hit & (np.abs(d) < width_m + softness_m + 2.0 * img.footprint)
        g = img.jacobian[axis][:, near].T
        coverage[near] = band_coverage(d[near].astype(np.float64), np.full(near.sum(), width_m),
                                       np.full(near.sum(), softness_m), g.astype(np.float64))
        return coverage

    def _joint(self, img: SurfaceImage, height_m: float, width_m: float) -> np.ndarray:
        d = np.where(img.hit, (img.c2 - height_m) * img.scale[1], np.inf)
        return 1.0 - JOINT_DARKNESS * self._lines(img, d, 1, width_m, JOINT_SOFTNESS_M)

    def _formwork(self, img: SurfaceImage) -> np.ndarray:
        height, width = self.panel_m
        # Local float32 coordinates plus the origin's whole periods: exact panel indices, fast arithmetic.
        (u_periods, u_phase), (v_periods, v_phase) = (divmod(img.origin[0], width), divmod(img.origin[1], height))
        u, v = img.du + np.float32(u_phase), img.dv + np.float32(v_phase)
        row = np.floor(v / np.float32(height)) + v_periods
        col = (np.floor(u / np.float32(width)) + u_periods) % round(self.seam_m / width)
        tone = np.exp(FORMWORK_TONE * _panel_hash(row, col, self.surface.seed)).astype(np.float32)
        d_h = np.where(img.hit, v - np.round(v / np.float32(height)) * np.float32(height), np.inf)
        d_v = np.where(img.hit, u - np.round(u / np.float32(width)) * np.float32(width), np.inf)
        lines = np.maximum(self._lines(img, d_h, 1, FORMWORK_LINE_M, FORMWORK_SOFTNESS_M),
                           self._lines(img, d_v, 0, FORMWORK_LINE_M, FORMWORK_SOFTNESS_M))
        return tone * (1.0 - np.float32(FORMWORK_DARKNESS) * lines)

    def _apply_stain(self, albedo: np.ndarray, img: SurfaceImage, stain: Stain, noise: np.ndarray) -> None:
        offset_u = (stain.u - img.origin[0] + self.seam_m / 2.0) % self.seam_m - self.seam_m / 2.0
        reach = 6.0 * stain.sigma_m * 1.8
        if (offset_u + reach < img.du.min() or offset_u - reach > img.du.max()
                or stain.v - img.origin[1] + 0.05 < img.dv.min()):
            return  # the streak is wholly outside this view
        du = (img.du - np.float32(offset_u) + np.float32(self.seam_m / 2.0)) % np.float32(self.seam_m) - np.float32(
            self.seam_m / 2.0)
        below = np.float32(stain.v - img.origin[1]) - img.dv
        near = img.hit & (np.abs(du) < 6.0 * stain.sigma_m) & (below > -0.05) & (below < stain.length_m)
        if not near.any():
            return
        below = below[near]
        sigma = stain.sigma_m * (1.0 + 0.8 * below / stain.length_m)
        across = np.exp(-0.5 * (du[near] / sigma) ** 2)
        along = _smoothstep(-stain.length_m, -0.5 * stain.length_m, -below) * _smoothstep(-0.05, 0.02, below)
        mask = stain.strength * across * along * np.clip(0.7 + 0.5 * noise[near], 0.0, 1.5)
        if stain.efflorescence:
            albedo[near] += (0.9 - albedo[near]) * mask
        else:
            albedo[near] *= 1.0 - mask

"""The torch depth backend: fronto-parallel plane sweep with windowed NCC over a few source views.

Collins' plane sweep (1996) re-derived: for a depth hypothesis d the reference pixel's ray
point ``X = d K^-1 (u, v, 1)`` is projected into each source view and the source image is
sampled there (one ``grid_sample`` per plane and view); zero-mean NCC over a small window
scores the match. Per pixel and plane the best ``top_k`` source scores are averaged, so a
view that is occluded or out of frame does not veto the depth. Planes are uniform in
inverse depth with at most ``step_px`` of disparity between neighbours in the widest
source, and the winning plane is refined to sub-plane precision by a parabola through its
neighbours' scores. Coarse to fine: the full sweep runs on a half-size pyramid level and each
finer level searches only a few inverse depths around the coarser answer (a per-pixel
sweep that follows the surface, so its windows are no longer fronto-parallel), which cuts
the work about eightfold. Runs on CUDA when torch has it.

Pixel convention: COLMAP's fusion back-projects the map entry (row, col) through the pixel
coordinate (col, row) (FINDINGS.md), so the sweep is computed for exactly those rays; the
reference image is resampled half a pixel to match.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Annotated

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field

from reconstruction.dense.filters import box_mean


class SweepOptions(BaseModel):
    """Settings of the plane sweep (part of ``stages.dense``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    window: Annotated[int, Field(ge=3, le=15)] = 7
    """NCC window side, px (odd)."""
    step_px: Annotated[float, Field(gt=0)] = 1.0
    """Largest disparity between neighbouring planes of the full sweep, px at its level."""
    max_planes: Annotated[int, Field(ge=2)] = 192
    levels: Annotated[int, Field(ge=1, le=4)] = 2
    """Pyramid levels: 1 sweeps at full size, 2 sweeps at half size and refines at full size."""
    refine_planes: Annotated[int, Field(ge=2)] = 9
    """Hypotheses per pixel at each finer level, spanning two coarse plane steps."""
    top_k: Annotated[int, Field(ge=1)] = 2
    """Best source scores averaged per pixel and plane (of the sources that see it)."""
    min_ncc: Annotated[float, Field(ge=-1, le=1)] = 0.5
    """Pixels whose best aggregated NCC is lower get no depth."""
    min_texture: Annotated[float, Field(ge=0)] = 0.008
    """Pixels whose window's intensity std (0-1 scale) is lower get no depth: NCC is undefined there."""
    chunk: Annotated[int, Field(ge=1)] = 8
    """Planes evaluated together (memory vs speed)."""


@dataclass(frozen=True)
class View:
    """One undistorted image with its pinhole camera and pose (world -> camera)."""

    gray: torch.Tensor
    """(H, W) float32 in [0, 1]."""
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray

    def half(self) -> View:
        """The next pyramid level: 2x2 mean, intrinsics scaled about the image corner (COLMAP convention)."""
        gray = F.avg_pool2d(self.gray[None, None], 2, ceil_mode=True)[0, 0]
        return View(gray, np.diag([0.5, 0.5, 1.0]) @ self.K, self.R, self.t)


@dataclass(frozen=True)
class SweepResult:
    depth: torch.Tensor
    """(H, W) camera z, metres; 0 where no depth."""
    score: torch.Tensor
    """(H, W) aggregated NCC of the chosen depth."""
    textured: torch.Tensor
    """(H, W) bool, the window has enough texture for NCC."""
    inverse_step: float
    """Spacing of the last hypotheses in 1/depth (the refinement's resolution before the parabola)."""


def _sample_at(image: torch.Tensor, x: torch.Tensor, y: torch.Tensor, padding: str = "zeros") -> torch.Tensor:
    """Bilinear samples of (N, 1, H, W) ``image`` at COLMAP pixel coordinates (N, h, w) (centre of (0, 0) is 0.5)."""
    height, width = image.shape[-2:]
    grid = torch.stack([2.0 * x / width - 1.0, 2.0 * y / height - 1.0], dim=-1)
    return F.grid_sample(image, grid, mode="bilinear", padding_mode=padding, align_corners=False)


def _plane_count(ref: View, sources: list[View], near: float, far: float, options: SweepOptions) -> int:
    """As many planes as keep the disparity step at the image centre under ``step_px`` in every source."""
    height, width = ref.gray.shape
    ray = np.linalg.solve(ref.K, [width / 2.0, height / 2.0, 1.0])
    span = 0.0
    for src in sources:
        rotation = src.R @ ref.R.T
        translation = src.t - rotation @ ref.t
        ends = []
        for depth in (near, far):
            cam = rotation @ (depth * ray) + translation
            ends.append((src.K @ (cam / cam[2]))[:2])
        span = max(span, float(np.linalg.norm(ends[0] - ends[1])))
    return int(np.clip(math.ceil(span / options.step_px) + 1, 3, options.max_planes))


class _Level:
    """One pyramid level of a reference view and its sources, ready to score depth hypotheses."""

    def __init__(self, ref: View, sources: list[View], options: SweepOptions) -> None:
        self.options, self.sources = options, sources
        device = ref.gray.device
        self.height, self.width = height, width = ref.gray.shape
        rows, cols = torch.meshgrid(torch.arange(height, device=device, dtype=torch.float32),
                                    torch.arange(width, device=device, dtype=torch.float32), indexing="ij")
        self.reference = _sample_at(ref.gray[None, None], cols[None], rows[None], padding="border")
        self.mean_r = box_mean(self.reference, options.window)
        self.var_r = (box_mean(self.reference ** 2, options.window) - self.mean_r ** 2).clamp_min(0.0)
        # Windows that reach the border (and the undistorter's blank last row and column) are not matched.
        margin = options.window // 2 + 1
        interior = torch.zeros((height, width), dtype=torch.bool, device=device)
        interior[margin:height - margin, margin:width - margin] = True
        self.textured = (self.var_r[0, 0].sqrt() >= options.min_texture) & interior
        k_inv = torch.tensor(np.linalg.inv(ref.K), dtype=torch.float32, device=device)
        rays = k_inv @ torch.stack([cols.flatten(), rows.flatten(), torch.ones_like(cols.flatten())])
        self.geometry = []
        for src in sources:
            rotation = src.R @ ref.R.T
            rel_t = torch.tensor(src.t - rotation @ ref.t, dtype=torch.float32, device=device)
            turned = torch.tensor(rotation, dtype=torch.float32, device=device) @ rays
            self.geometry.append((src, turned, rel_t))

    def _ncc(self, src: View, turned: torch.Tensor, rel_t: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
        """NCC of the reference windows with ``src`` warped through ``depth`` (n, H, W); -1 where not fully seen."""
        window = self.options.window
        count = depth.shape[0]
        cam = depth.reshape(count, 1, -1) * turned[None] + rel_t[None, :, None]
        z = cam[:, 2].clamp_min(1e-6)
        x = (src.K[0, 0] * cam[:, 0] / z + src.K[0, 2]).view(count, self.height, self.width)
        y = (src.K[1, 1] * cam[:, 1] / z + src.K[1, 2]).view(count, self.height, self.width)
        src_h, src_w = src.gray.shape
        # One pixel in from the edges: COLMAP's undistorter leaves the last row and column blank.
        inside = (cam[:, 2].view_as(x) > 0) & (x >= 1) & (x <= src_w - 1) & (y >= 1) & (y <= src_h - 1)
        warped = _sample_at(src.gray[None, None].expand(count, 1, src_h, src_w), x, y)
        mean_s = box_mean(warped, window)
        var_s = (box_mean(warped * warped, window) - mean_s ** 2).clamp_min(0.0)
        ncc = (box_mean(warped * self.reference, window) - mean_s * self.mean_r) / (var_s * self.var_r + 1e-10).sqrt()
        whole = box_mean(inside[:, None].float(), window) > 0.999
        return torch.where(whole & (var_s > 1e-8), ncc, -1.0)[:, 0]

    def volume(self, inverse: torch.Tensor) -> torch.Tensor:
        """Aggregated scores (D, H, W) of the inverse-depth hypotheses ``inverse`` (D, H, W) or (D, 1, 1)."""
        top_k = min(self.options.top_k, len(self.sources))
        scores = torch.empty((inverse.shape[0], self.height, self.width), device=inverse.device)
        for start in range(0, inverse.shape[0], self.options.chunk):
            depth = 1.0 / inverse[start:start + self.options.chunk].expand(-1, self.height, self.width)
            per_source = torch.stack([self._ncc(src, turned, rel_t, depth) for src, turned, rel_t in self.geometry])
            best = per_source.topk(top_k, dim=0).values
            # Sources that do not see the pixel (-1) are left out of the mean, so the fringe of a mission
            # seen by one source still scores; the consistency filter then checks it against that source.
            seen = best > -1.0
            mean = (best * seen).sum(dim=0) / seen.sum(dim=0).clamp_min(1)
            scores[start:start + depth.shape[0]] = torch.where(seen.any(dim=0), mean, -1.0)
        return scores


def sweep(ref: View, sources: list[View], near: float, far: float, options: SweepOptions) -> SweepResult:
    """Best depth per reference pixel between ``near`` and ``far`` (see the module docstring)."""
    if options.levels > 1:
        coarse = sweep(ref.half(), [s.half() for s in sources], near, far,
                       options.model_copy(update={"levels": options.levels - 1}))
        return _refine_level(_Level(ref, sources, options), coarse, near, far)
    level = _Level(ref, sources, options)
    count = _plane_count(ref, sources, near, far, options)
    inverse = torch.linspace(1.0 / near, 1.0 / far, count, device=ref.gray.device)
    step = float(inverse[1] - inverse[0])
    start = torch.full((level.height, level.width), float(inverse[0]), device=ref.gray.device)
    return _winner(level.volume(inverse[:, None, None]), start, step, level.textured, options, near, far)


def _fill_holes(inverse: torch.Tensor, valid: torch.Tensor, window: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Fill pixels without depth by the mean of valid neighbours within ``window`` (a guess the finer level checks)."""
    weight = box_mean(valid.float()[None, None], window)[0, 0]
    mean = box_mean((inverse * valid)[None, None], window)[0, 0] / weight.clamp_min(1e-6)
    return torch.where(valid, inverse, mean), valid | (weight > 0)


def _refine_level(level: _Level, coarse: SweepResult, near: float, far: float) -> SweepResult:
    """Search ``refine_planes`` inverse depths spanning two coarse steps around the upsampled coarse depth."""
    options = level.options
    inverse, known = _fill_holes(torch.where(coarse.depth > 0, 1.0 / coarse.depth.clamp_min(1e-6), 0.0),
                                 coarse.depth > 0, 4 * options.window + 1)
    size = (level.height, level.width)
    centre = F.interpolate(inverse[None, None], size=size, mode="bilinear", align_corners=False)[0, 0]
    known = F.interpolate(known.float()[None, None], size=size, mode="nearest")[0, 0] > 0
    step = 2.0 * abs(coarse.inverse_step) / (options.refine_planes - 1)
    offsets = (torch.arange(options.refine_planes, device=centre.device) - (options.refine_planes - 1) / 2) * step
    start = centre - (options.refine_planes - 1) / 2 * step
    result = _winner(level.volume(centre[None] + offsets[:, None, None]), start, step, level.textured & known,
                     options, near, far)
    return replace(result, textured=level.textured)


def _winner(volume: torch.Tensor, start: torch.Tensor, step: float, usable: torch.Tensor, options: SweepOptions,
            near: float, far: float) -> SweepResult:
    """Best hypothesis per pixel, refined by a parabola through its neighbours' scores (uniform in 1/d)."""
    count = volume.shape[0]
    best_score, best = volume.max(dim=0)
    inner = best.clamp(1, count - 2)
    before = volume.gather(0, (inner - 1)[None])[0]
    centre = volume.gather(0, inner[None])[0]
    after = volume.gather(0, (inner + 1)[None])[0]
    curvature = before - 2.0 * centre + after
    offset = torch.where(curvature < -1e-6, 0.5 * (before - after) / curvature.clamp(max=-1e-6), 0.0)
    inverse = start + (inner.float() + offset.clamp(-0.5, 0.5)) * step
    depth = 1.0 / inverse.clamp_min(1e-6)
    keep = (usable & (best_score >= options.min_ncc) & (best > 0) & (best < count - 1)
            & (depth >= near) & (depth <= far))
    return SweepResult(torch.where(keep, depth, 0.0), best_score, usable, step)

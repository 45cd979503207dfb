"""Georegistration: bring an SfM model into the job's ENU frame and say whether it is metric.

Pure numpy, no I/O (the stage gathers the inputs). Three sources, used in turn:

1. GPS / flight-log camera positions: a RANSAC similarity (3-point samples, Umeyama
   refit, :mod:`reconstruction.similarity`); outliers are listed by image name.
2. Ground control points (ODM ``gcp_list.txt``), triangulated in the model by the
   stage: added to the same weighted fit with their own, much smaller sigma.
3. The structure's design dimensions: its surface (axis vertical, radius or width
   known) fitted to the sparse points fixes scale and tilt
   (:mod:`reconstruction.shapefit`); the turn about the axis and the translation are
   then refitted to the GPS and GCPs with the scale held.

FINDINGS.md: GPS alone over a 1.8 x 1.2 m section gave 0.24-1.4 % scale errors, so the
predicted scale uncertainty decides ``metric``, and a plain GPS never passes the bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from reconstruction.shapefit import ShapeFit, StructureSpec, fit_structure
from reconstruction.similarity import Similarity, bootstrap_spread, ransac_similarity, umeyama, yaw_translation


class GeoOptions(BaseModel):
    """Bounds and noise levels of the georegistration (part of ``stages.sfm``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    gps_sigma_m: Annotated[float, Field(gt=0)] | None = None
    """Stated 1-sigma of the GPS fixes per axis; None: taken from the fit's residuals (with a 1 cm floor)."""
    gcp_sigma_m: Annotated[float, Field(gt=0)] = 0.01
    """1-sigma of a triangulated ground control point."""
    max_scale_uncertainty: Annotated[float, Field(gt=0)] = 0.003
    """``metric`` needs the predicted 1-sigma relative scale uncertainty at or below this (0.3 %)."""
    max_residual_m: Annotated[float, Field(gt=0)] = 0.10
    """... and the RMS of the position residuals at or below this."""
    pin_axis: bool = True
    """The structure's reference is its base centre (CONTRACTS.md), so the fitted axis is held on
    the ENU origin and the cameras' azimuths about it give the yaw (a lever arm of radius plus
    standoff instead of the cameras' own spread). Turn off when the reference is only approximate."""
    seed: int = 0


@dataclass(frozen=True)
class ControlPoint:
    """A ground control point: its ENU position and, when triangulated, its model position."""

    name: str
    world: np.ndarray
    model: np.ndarray


@dataclass
class Georegistration:
    """The model -> ENU similarity and its report (``georegistration`` of ``sfm/stats.json``)."""

    transform: Similarity
    method: str
    metric: bool
    inliers: int = 0
    outliers: list[str] = field(default_factory=list)
    residual_rms_m: float | None = None
    scale_uncertainty: float | None = None
    rotation_uncertainty_deg: float | None = None
    gcp_residual_rms_m: float | None = None
    structure_fit: dict[str, Any] | None = None
    reason: str = ""

    def to_stats(self) -> dict[str, Any]:
        """The JSON fields of the contract (``method, scale, residual_rms_m, inliers, metric,
        scale_uncertainty``) and the extra detail."""
        out: dict[str, Any] = {"method": self.method, "metric": self.metric, "scale": self.transform.scale,
                               "inliers": self.inliers, "outliers": self.outliers, "reason": self.reason}
        for key in ("residual_rms_m", "scale_uncertainty", "rotation_uncertainty_deg", "gcp_residual_rms_m",
                    "structure_fit"):
            value = getattr(self, key)
            if value is not None:
                out[key] = value
        return out


def triangulate(centres: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """The point nearest (least squares) to rays ``centres[i] + t directions[i]`` (n >= 2, not parallel).

    Minimising sum |(I - d d^T)(X - c)|^2 over X gives (sum P_i) X = sum P_i c_i with the
    projector P_i = I - d_i d_i^T onto the plane normal to each unit direction.
    """
    d = np.asarray(directions, dtype=float)
    d = d / np.linalg.norm(d, axis=1, keepdims=True)
    projectors = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    return np.linalg.solve(projectors.sum(axis=0), np.einsum("nij,nj->i", projectors, np.asarray(centres, float)))


def _rms(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(np.atleast_2d(values) ** 2, axis=-1)))) if len(values) else 0.0


def _gps_inliers(source: np.ndarray, target: np.ndarray, options: GeoOptions) -> tuple[np.ndarray, float]:
    """Step 1, GPS: the fixes a RANSAC similarity keeps, and their 1-sigma (stated, else from the fit).

    The inlier threshold is 3 sigma of a 3D Gaussian (about 3.4 sigma in norm)."""
    if len(source) < 3:
        return np.zeros(len(source), dtype=bool), options.gps_sigma_m or 1.0
    if options.gps_sigma_m is not None:
        threshold = 3.4 * options.gps_sigma_m
    else:
        # No stated accuracy: three times the median residual of a least-median-like first guess.
        first = umeyama(source, target)
        threshold = max(3.0 * float(np.median(np.linalg.norm(first.apply(source) - target, axis=1))), 0.03)
    fit = ransac_similarity(source, target, threshold, seed=options.seed)
    return fit.inliers, options.gps_sigma_m or max(fit.rms_m / math.sqrt(3.0), 0.01)


def _with_structure(structure: StructureSpec, transform: Similarity, points: np.ndarray, src: np.ndarray,
                    dst: np.ndarray, sigma: np.ndarray, scale_sigma: float, rotation_sigma: float,
                    options: GeoOptions) -> tuple[Similarity, float, float, dict[str, Any]]:
    """Step 3, the structure: scale and tilt from the design surface, then yaw (round) and translation refitted
    to the fixes. Returns the transform, its scale and rotation 1-sigma, and the fit's report."""
    # The fixes' weighted centroid and its 1-sigma: where and how well the fixes place the model.
    weights = 1.0 / sigma ** 2
    position_sigma = 1.0 / math.sqrt(float(weights.sum()))
    fixes_centroid = weights @ transform.apply(src) / weights.sum()
    shape = fit_structure(structure, transform.apply(points), scale_sigma, rotation_sigma,
                          prior_position_sigma_m=position_sigma, seed=options.seed, pivot=fixes_centroid)
    transform = transform.then(shape.correction)
    refit, lever = yaw_translation(transform.apply(src), dst, weights, with_yaw=not shape.fits_yaw,
                                   axis_fixed=options.pin_axis)
    # Yaw from n fixes at a lever arm L: sigma / (L sqrt(n)) per tangential axis (weighted n).
    effective_n = float(weights.sum() * np.min(sigma) ** 2)
    yaw_sigma = 0.0 if shape.fits_yaw else math.degrees(float(np.min(sigma)) / (lever * math.sqrt(effective_n)))
    return (transform.then(refit), shape.scale_sigma, math.hypot(shape.tilt_sigma_deg, yaw_sigma),
            _shape_report(structure, shape))


def georegister(centres: dict[str, np.ndarray], gps: dict[str, np.ndarray], points: np.ndarray,
                structure: StructureSpec | None = None, control: list[ControlPoint] | None = None,
                options: GeoOptions | None = None) -> Georegistration:
    """Align a model to ENU from camera centres vs GPS, control points and the structure.

    ``centres``: image name -> model camera centre; ``gps``: image name -> ENU position;
    ``points``: sparse model points (n, 3) for the structure fit.
    """
    options = options or GeoOptions()
    control = control or []
    names = sorted(set(centres) & set(gps))
    if len(names) + len(control) < 3:
        return Georegistration(Similarity.identity(), "none", False,
                               reason=f"{len(names)} registered images with GPS and {len(control)} control "
                                      "points: a similarity needs 3")
    source = np.array([centres[n] for n in names]).reshape(-1, 3)
    target = np.array([gps[n] for n in names]).reshape(-1, 3)
    inliers, gps_sigma = _gps_inliers(source, target, options)
    outliers = [n for n, keep in zip(names, inliers, strict=True) if not keep]
    # 2. Control points join the fit with their own weight.
    src = np.concatenate([source[inliers], np.array([c.model for c in control]).reshape(-1, 3)])
    dst = np.concatenate([target[inliers], np.array([c.world for c in control]).reshape(-1, 3)])
    sigma = np.concatenate([np.full(int(inliers.sum()), gps_sigma), np.full(len(control), options.gcp_sigma_m)])
    transform = umeyama(src, dst, 1.0 / sigma ** 2)
    scale_sigma, rotation_sigma = bootstrap_spread(src, dst, sigma, seed=options.seed)
    method = "gps" if inliers.any() else ""
    if control:
        method = f"{method}+gcp" if method else "gcp"
    structure_fit: dict[str, Any] | None = None
    if structure is not None and len(points) >= 50:
        transform, scale_sigma, rotation_sigma, structure_fit = _with_structure(
            structure, transform, points, src, dst, sigma, scale_sigma, rotation_sigma, options)
        method += "+structure"
    n_gps = int(inliers.sum())
    residual = _rms(transform.apply(source[inliers]) - target[inliers]) if n_gps else None
    gcp_residual = (_rms(transform.apply(src[n_gps:]) - dst[n_gps:]) if control else None)
    worst = max(r for r in (residual, gcp_residual) if r is not None)
    metric = scale_sigma <= options.max_scale_uncertainty and worst <= options.max_residual_m
    reason = (f"predicted scale uncertainty {100 * scale_sigma:.3f} % "
              f"({'within' if scale_sigma <= options.max_scale_uncertainty else 'above'} the "
              f"{100 * options.max_scale_uncertainty:.2f} % bound), residual RMS {worst:.3f} m")
    return Georegistration(transform, method, bool(metric), inliers=n_gps + len(control), outliers=outliers,
                           residual_rms_m=residual, scale_uncertainty=scale_sigma,
                           rotation_uncertainty_deg=rotation_sigma, gcp_residual_rms_m=gcp_residual,
                           structure_fit=structure_fit, reason=reason)


def _shape_report(structure: StructureSpec, shape: ShapeFit) -> dict[str, Any]:
    return {"type": structure.type, "scale_correction": shape.correction.scale,
            "residual_rms_m": shape.residual_rms_m, "inliers": shape.inliers,
            "scale_sigma": shape.scale_sigma, "tilt_sigma_deg": shape.tilt_sigma_deg}

"""What SfM is given and what a mapped model must pass: camera priors, the options, COLMAP's incremental
mapper settings, and the model's validation. Used by the whole-set mapping (:mod:`reconstruction.sfm`) and
the chunked one (:mod:`reconstruction.chunks`) alike."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

import numpy as np
import pycolmap
from pydantic import BaseModel, ConfigDict, Field

Matching = Literal["auto", "exhaustive", "sequential", "spatial", "spatial+sequential"]


@dataclass(frozen=True)
class CameraPrior:
    """Intrinsics known for one physical camera before SfM."""

    width: int
    height: int
    fx: float
    fy: float
    calibrated: bool
    """True when the numbers come from a calibrated camera spec (kept fixed), False for EXIF guesses."""

    def colmap_camera(self) -> pycolmap.Camera:
        """SIMPLE_RADIAL for square pixels, OPENCV when fx != fy; principal point at the centre."""
        cx, cy = self.width / 2.0, self.height / 2.0
        if abs(self.fx - self.fy) <= 1e-6 * self.fx:
            camera = pycolmap.Camera(model="SIMPLE_RADIAL", width=self.width, height=self.height,
                                     params=[self.fx, cx, cy, 0.0])
        else:
            camera = pycolmap.Camera(model="OPENCV", width=self.width, height=self.height,
                                     params=[self.fx, self.fy, cx, cy, 0.0, 0.0, 0.0, 0.0])
        camera.has_prior_focal_length = True
        return camera


class SfmOptions(BaseModel):
    """How to match and map; the defaults suit a UAV inspection on a 2-core machine (``stages.sfm``)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    matching: Matching = "auto"
    """auto: exhaustive up to ``exhaustive_max_images``, else spatial with positions (and sequential too
    for video), else sequential."""
    mapper: Literal["incremental", "global"] = "incremental"
    """global (GLOMAP) is validated and falls back to incremental (FINDINGS.md)."""
    exhaustive_max_images: Annotated[int, Field(ge=3)] = 40
    sequential_overlap: Annotated[int, Field(ge=1)] = 10
    spatial_neighbours: Annotated[int, Field(ge=2)] = 20
    max_image_size: Annotated[int, Field(ge=100)] = 2000
    max_features: Annotated[int, Field(ge=100)] = 8192
    min_model_size: Annotated[int, Field(ge=2)] = 3
    refine_distortion: bool | None = None
    """None: refine the radial/tangential terms only for cameras without a calibrated spec. On the
    near-planar views of an inspection they trade against the focal length, hence the scale: on
    the simulated tower, refining them with the focal fixed cost 0.2 % of scale (0.05 % without)."""
    num_threads: int = -1
    """COLMAP's threads (-1: all cores). 1 makes SfM repeatable run for run, as a batch that must give
    identical results on two executors needs; threads make COLMAP's result depend on their timing."""
    seed: int = 0
    chunk_height_m: Annotated[float, Field(gt=0)] | None = None
    """Map vertical bands of this height (ENU up of the image positions) separately and merge them;
    None maps all images at once (docs/scale-out.md). A span below one band is mapped at once anyway."""
    chunk_overlap_m: Annotated[float, Field(ge=0)] = 1.0
    """Height shared by consecutive bands: the shared images tie the bands together, so it should hold
    two or three rows of stops (a row is 40 % of the vertical footprint at 60 % vertical overlap)."""
    chunk_workers: Annotated[int, Field(ge=1)] = 2
    """Bands mapped at once outside Ray (processes); on the Ray executor every band is a Ray task."""


def incremental_options(options: SfmOptions, refine_focal: bool, refine_distortion: bool,
                        num_threads: int | None = None,
                        image_names: list[str] | None = None) -> pycolmap.IncrementalPipelineOptions:
    """COLMAP's incremental pipeline options for ``options``; ``image_names`` restricts mapping to those images.

    Shared by the single run, the chunks and the merge, so that a chunk is mapped (and the merged
    model adjusted) exactly as the whole set would be.
    """
    pipeline = pycolmap.IncrementalPipelineOptions(
        min_model_size=options.min_model_size,
        num_threads=options.num_threads if num_threads is None else num_threads, random_seed=options.seed,
        ba_refine_focal_length=refine_focal, ba_refine_principal_point=False,
        ba_refine_extra_params=refine_distortion, multiple_models=True, extract_colors=False)
    pipeline.mapper.abs_pose_refine_focal_length = refine_focal
    pipeline.mapper.abs_pose_refine_extra_params = refine_distortion
    if image_names:
        pipeline.image_names = list(image_names)
    return pipeline


def validate_model(reconstruction: pycolmap.Reconstruction, cameras: dict[str, CameraPrior],
                   max_focal_change: float = 0.3, max_image_error_px: float = 2.0) -> list[str]:
    """Problems that make a model untrustworthy (empty when it is fine).

    The FINDINGS.md failure of global mapping: a negative or wildly changed focal length,
    or single images whose own reprojection error is far above the rest.
    """
    problems = []
    for camera_id, camera in reconstruction.cameras.items():
        names = [img.name for img in reconstruction.images.values() if img.camera_id == camera_id]
        prior = cameras.get(names[0]) if names else None
        focal = float(camera.mean_focal_length())
        if focal <= 0 or not np.all(np.isfinite(camera.params)):
            problems.append(f"camera {camera_id}: focal length {focal:.1f} px")
        elif prior is not None and abs(focal / ((prior.fx + prior.fy) / 2) - 1.0) > max_focal_change:
            problems.append(f"camera {camera_id}: focal length {focal:.1f} px, prior {prior.fx:.1f} px")
    for image in reconstruction.images.values():
        if not image.has_pose:
            continue
        errors = [reconstruction.points3D[p.point3D_id].error for p in image.points2D if p.has_point3D()]
        if errors and float(np.mean(errors)) > max_image_error_px:
            problems.append(f"{image.name}: mean reprojection error {np.mean(errors):.2f} px")
    return problems


def model_gsd_m(model: pycolmap.Reconstruction) -> float | None:
    """Median ground sample distance of the images from their sparse points' depths (m/px); None without points."""
    values = []
    for image in model.images.values():
        ids = [p.point3D_id for p in image.points2D if p.has_point3D()]
        if not image.has_pose or not ids:
            continue
        pose = image.cam_from_world()
        depth = np.median([(pose * model.points3D[i].xyz)[2] for i in ids])
        values.append(depth / model.cameras[image.camera_id].mean_focal_length())
    return float(np.median(values)) if values else None

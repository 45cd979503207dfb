"""The ``segmentation`` stage of the chain: the images the frames stage selected, segmented.

Only the selected images (the sharpest shot of each burst, the keyframes of a video)
are segmented (CONTRACTS.md); the outputs are the per-image files of
:func:`segmentation.segment.segment` in ``segmentation/``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from pipeline.stages import Stage, StageContext, register
from reconstruction.frames import read_selected
from segmentation.segment import DEFAULT_WEIGHTS, SegmentConfig, segment
from segmentation.tiling import FLIP_AVERAGE_ABOVE


class SegmentationOptions(BaseModel):
    """Options of the segmentation stage (``stages.segmentation`` in the job YAML)."""

    model_config = ConfigDict(extra="forbid")

    mode: Literal["cnn", "otsu"] = "cnn"
    """``cnn``: the grid CNN and the refinement of seed 002; ``otsu``: the baseline without the network."""
    weights: Path | None = None
    """A checkpoint of ``towerscan train``; default the shipped CPU model."""
    device: str = "auto"
    batch_size: int = Field(8, ge=1)
    flip_average_above: float | None = Field(FLIP_AVERAGE_ABOVE, ge=0)
    """Patches whose CNN grid reaches this confidence get the mean grid of the patch and its three flips,
    a steadier confidence (the quay-wall test tiles: grid AP 0.780 → 0.805); null: never, 0: every patch."""
    grid_threshold: float = Field(0.5, gt=0, lt=1)
    """Cell confidence that starts a region of interest (seed 002: 0.5)."""
    images_per_task: int = Field(16, ge=1)
    """On the Ray executor, images per Ray task (each loads the model once; a GPU node takes one where
    the cluster has GPUs). The outputs do not depend on it."""

    def config(self) -> SegmentConfig:
        """The segmentation settings these options stand for."""
        base = SegmentConfig(mode=self.mode, weights=self.weights or DEFAULT_WEIGHTS, device=self.device,
                             batch_size=self.batch_size, flip_average_above=self.flip_average_above,
                             overwrite=True)
        return replace(base, refine=replace(base.refine, grid_threshold=self.grid_threshold,
                                            grid_low_threshold=min(base.refine.grid_low_threshold,
                                                                   self.grid_threshold)))


def run(ctx: StageContext) -> list[Path]:
    """Segment the frames stage's selection into the stage folder."""
    frames_dir = ctx.upstream("frames")
    images = [frames_dir / "images" / frame.name for frame in read_selected(frames_dir / "selected.csv")]
    segment(images, ctx.out_dir, ctx.options.config(), images_per_task=ctx.options.images_per_task)
    return sorted(p for p in ctx.out_dir.iterdir() if p.is_file())


SEGMENTATION_STAGE = register(Stage("segmentation", SegmentationOptions, run, reads_inputs=False,
                                    needs=("frames",)))

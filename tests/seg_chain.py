"""A two-stage chain for the resume tests: a stand-in ``frames`` stage that selects every input image as it is,
then the shipped ``segmentation`` stage. ``python -m tests.seg_chain JOB WORK`` runs a job with it (in a process
of its own, for a test to kill)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

from pydantic import BaseModel, ConfigDict

from core.workspace import FRAME_IMAGES, SELECTED_CSV, StageName, Workspace
from pipeline import stages
from pipeline.chain import STAGES
from pipeline.job import load_job
from pipeline.runner import run_job
from pipeline.stages import Stage, StageContext
from reconstruction.frames import Frame, write_rows


class EveryImageOptions(BaseModel):
    """The stand-in frames stage has no options."""

    model_config = ConfigDict(extra="forbid")


def select_every_image(ctx: StageContext) -> list[Path]:
    """Copy the job's images into ``frames/images`` and list them all in ``selected.csv`` (no sizes, no poses:
    the segmentation reads neither)."""
    images = ctx.out_dir / FRAME_IMAGES
    images.mkdir()
    rows = []
    for source in sorted(p for folder in ctx.job.inputs.image_dirs() for p in folder.iterdir()):
        rows.append(Frame(source.name, 0, 0, "camera", None))
        shutil.copyfile(source, images / source.name)
    return [write_rows(ctx.out_dir / SELECTED_CSV, rows), *sorted(images.iterdir())]


def registry() -> dict[str, Stage]:
    """The chain: the stand-in frames stage, then the shipped segmentation stage."""
    return {StageName.FRAMES: Stage(StageName.FRAMES, EveryImageOptions, select_every_image),
            StageName.SEGMENTATION: STAGES[StageName.SEGMENTATION]}


def main(job: str, work: str) -> None:
    """Run ``job`` in ``work`` through :func:`registry`'s chain."""
    stages._REGISTRY.clear()
    stages._REGISTRY.update(registry())
    run_job(load_job(Path(job)), Workspace(Path(work)))


if __name__ == "__main__":
    main(*sys.argv[1:])

"""The job YAML (CONTRACTS.md, "Job YAML"): one structure, its inputs, per-stage options, report fields.

Paths inside the YAML are relative to the YAML file and are resolved (and checked to
exist) on load, so a missing folder is reported with its file and line before any
stage runs. Stage options are validated by the stage's own options model.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from pydantic import Field, ValidationInfo, field_validator, model_validator

from core.models import Strict, existing_path
from core.workspace import STAGE_NAMES
from core.yamlio import load_model, read_yaml
from geometry.specs import CameraField, StructureSpec
from reports.spec import ReportSpec


class Inputs(Strict):
    """What was flown: image folders or a video, and the optional sidecars."""

    images: Path | list[Path] | None = None
    video: Path | None = None
    flight_log: Path | None = None
    srt: Path | None = None
    gcp: Path | None = None

    @field_validator("images", mode="after")
    @classmethod
    def _images_exist(cls, value: Path | list[Path] | None, info: ValidationInfo) -> Path | list[Path] | None:
        if value is None:
            return None
        if isinstance(value, list):
            return [existing_path(item, info) for item in value]
        return existing_path(value, info)

    @field_validator("video", "flight_log", "srt", "gcp", mode="after")
    @classmethod
    def _file_exists(cls, value: Path | None, info: ValidationInfo) -> Path | None:
        return None if value is None else existing_path(value, info)

    @model_validator(mode="after")
    def _something_to_process(self) -> Inputs:
        if self.images is None and self.video is None:
            raise ValueError("give images (a folder or a list of folders) or video")
        if self.images is not None and self.video is not None:
            raise ValueError("give images or video, not both")
        return self

    def image_dirs(self) -> list[Path]:
        """The image folders as a list (empty for a video job)."""
        if self.images is None:
            return []
        return self.images if isinstance(self.images, list) else [self.images]


class JobSpec(Strict):
    """A whole job: ``name`` defaults to the YAML file's stem."""

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")] | None = None
    structure: StructureSpec | None = None
    camera: CameraField | None = None
    inputs: Inputs
    stages: dict[str, dict[str, Any]] = Field(default_factory=dict)
    report: ReportSpec = Field(default_factory=ReportSpec)

    @field_validator("stages")
    @classmethod
    def _known_stages(cls, value: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        for name in value:
            if name not in STAGE_NAMES:
                raise ValueError(f"unknown stage {name!r} (stages: {', '.join(STAGE_NAMES)})")
        return value


def load_job(path: Path) -> JobSpec:
    """Read and validate a job YAML; the name defaults to the file stem."""
    path = Path(path)
    data, index = read_yaml(path)
    job = load_model(path, JobSpec, data, index)
    if job.name is None:
        job = job.model_copy(update={"name": path.stem})
    return job

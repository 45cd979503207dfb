"""What a report needs of its job: the ``report:`` section of the job YAML, and the job's other facts.

The pipeline builds a :class:`ReportJob` from the job it runs, so this package needs no job model.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from pydantic import Field, ValidationInfo, field_validator

from core.models import Strict, existing_path
from geometry.specs import StructureSpec


class ReportSpec(Strict):
    """Fields printed on the report's cover and the width classes of the condition rating."""

    site: str | None = None
    inspector: str | None = None
    client: str | None = None
    width_classes_mm: Annotated[list[Annotated[float, Field(gt=0)]], Field(min_length=1)] = [0.2, 0.3, 1.0]
    previous: Path | None = None

    @field_validator("width_classes_mm")
    @classmethod
    def _increasing(cls, value: list[float]) -> list[float]:
        if any(b <= a for a, b in zip(value, value[1:], strict=False)):
            raise ValueError("width classes must increase")
        return value

    @field_validator("previous", mode="after")
    @classmethod
    def _previous_exists(cls, value: Path | None, info: ValidationInfo) -> Path | None:
        return None if value is None else existing_path(value, info)


@dataclass(frozen=True)
class ReportJob:
    """The job's facts a report prints or reads: its name, structure, ``report:`` section, image folders
    (for the detail crops) and flight log (for the inspection date)."""

    name: str
    structure: StructureSpec | None = None
    report: ReportSpec = ReportSpec()
    image_dirs: tuple[Path, ...] = ()
    flight_log: Path | None = None

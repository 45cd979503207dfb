"""The stage chain: each stage registers its name, options model and run function here.

A stage is a plain function of a :class:`StageContext` that writes into
``context.out_dir`` (a temporary folder the runner renames into place on success) and
returns the paths it wrote. Stages that do not exist yet are simply not registered, so
they are absent from the chain.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from pydantic import BaseModel

from core.workspace import STAGE_NAMES, Workspace
from pipeline.job import JobSpec


@dataclass(frozen=True)
class StageContext:
    """What a stage run sees: the job, its options, the workspace and where to write."""

    job: JobSpec
    options: BaseModel
    workspace: Workspace
    out_dir: Path
    log: logging.Logger

    def upstream(self, stage: str) -> Path:
        """The finished output folder of an earlier stage."""
        return self.workspace.stage_dir(stage)


@dataclass(frozen=True)
class Stage:
    """A registered stage. ``reads_inputs``: its input hash covers the job's input files;
    ``needs``: the earlier stages whose outputs it reads (it is absent from the chain until they exist);
    ``job_fields``: the job's sections besides structure and camera that its outputs depend on;
    ``reads_files``: the files besides the job's inputs and the stage folders that it reads, given the job,
    the workspace and its options (their contents are in its input hash; one that does not exist counts too)."""

    name: str
    options_model: type[BaseModel]
    run: Callable[[StageContext], list[Path]]
    reads_inputs: bool = True
    needs: tuple[str, ...] = ()
    job_fields: tuple[str, ...] = ()
    reads_files: Callable[[JobSpec, Workspace, BaseModel], list[Path]] | None = None


_REGISTRY: dict[str, Stage] = {}


def register(stage: Stage) -> Stage:
    """Add a stage to the chain (its name must be one of the contract's stage names)."""
    if stage.name not in STAGE_NAMES:
        raise ValueError(f"unknown stage name {stage.name!r}")
    _REGISTRY[stage.name] = stage
    return stage


def unregister(name: str) -> None:
    """Remove a stage from the chain (used by tests that register stages of their own)."""
    _REGISTRY.pop(name, None)


def chain() -> list[Stage]:
    """The registered stages in contract order, less those whose needed stages are not in the chain."""
    present: list[Stage] = []
    for name in STAGE_NAMES:
        stage = _REGISTRY.get(name)
        if stage is not None and all(need in [s.name for s in present] for need in stage.needs):
            present.append(stage)
    return present

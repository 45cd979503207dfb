"""The stage commands on a workspace that need no job file of their own: ``reconstruct`` and ``report``, and
the report's inputs as the review page reads them."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from core.errors import UserError
from core.workspace import StageName, Workspace
from pipeline.chain import STAGES, report_job, report_views
from pipeline.job import JobSpec, load_job
from pipeline.runner import run_job, stage_options
from projection.edits import apply_review_edits
from reports.inputs import ReportInputs
from reports.stage import ReportOptions, report, report_inputs

RECONSTRUCTION_STAGES = (StageName.FRAMES, StageName.SFM, StageName.DENSE, StageName.MESH)


def reconstruct(images: Path | list[Path], workspace_dir: Path, structure: dict | None = None,
                camera: dict | str | None = None, flight_log: Path | None = None, srt: Path | None = None,
                gcp: Path | None = None, stages: dict[str, dict] | None = None,
                until: str | None = None) -> dict[str, Any]:
    """``towerscan reconstruct IMAGES/ -w WORK/``: frames -> mesh, as a job made from the arguments.

    ``images``: a folder, a list of folders or a video file; ``structure`` / ``camera``:
    as in the job YAML (a dict, or a preset name for the camera). Returns the manifest.
    """
    sources = images if isinstance(images, list) else [images]
    video = len(sources) == 1 and Path(sources[0]).is_file()
    inputs: dict[str, Any] = {"video": str(sources[0])} if video else {"images": [str(p) for p in sources]}
    for key, value in (("flight_log", flight_log), ("srt", srt), ("gcp", gcp)):
        if value:
            inputs[key] = str(value)
    name = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(workspace_dir).resolve().name).lstrip("_.-") or "job"
    document = {"name": name, "inputs": inputs, "stages": stages or {}}
    if structure is not None:
        document["structure"] = structure
    if camera is not None:
        document["camera"] = camera
    try:
        job = JobSpec.model_validate(document, context={"base_dir": Path.cwd()})
    except ValidationError as err:
        first = err.errors()[0]
        raise UserError(f"reconstruct: {'.'.join(map(str, first['loc']))}: {first['msg']}") from err
    return run_job(job, Workspace(Path(workspace_dir)), until=until or RECONSTRUCTION_STAGES[-1])


def _report_job_and_options(workspace: Workspace, job: JobSpec | None,
                             options: ReportOptions | None) -> tuple[JobSpec | None, ReportOptions]:
    if job is None and workspace.job_yaml.is_file():
        job = load_job(workspace.job_yaml)
    if options is None:
        options = stage_options(job, STAGES[StageName.REPORT]) if job is not None else ReportOptions()
    return job, options


def report_workspace(workspace_dir: Path, out_dir: Path | None = None, job: JobSpec | None = None,
                     options: ReportOptions | None = None) -> list[Path]:
    """``towerscan report -w WORK/``: the report of a workspace; return the paths written.

    ``out_dir`` defaults to ``WORK/report/`` and is replaced whole (never left half-written);
    ``job`` to ``WORK/job.yaml`` (none: the report says so); ``options`` to the job's ``stages.report``.
    """
    workspace = Workspace(Path(workspace_dir))
    job, options = _report_job_and_options(workspace, job, options)
    return report(workspace.root, report_job(job) if job is not None else None, options, out_dir=out_dir,
                  views=report_views(workspace), edit_cracks=apply_review_edits)


def review_inputs(workspace_dir: Path) -> ReportInputs:
    """What the report of a workspace would read now, the review's edits applied (the review page's data)."""
    workspace = Workspace(Path(workspace_dir))
    job, options = _report_job_and_options(workspace, None, None)
    return report_inputs(workspace.root, report_job(job) if job is not None else None, options, apply_review_edits)

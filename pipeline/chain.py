"""The stage chain as shipped: each stage's adapter from the runner's context to its domain function.

Importing this module registers every stage. The domain packages export plain functions and one
options model per stage; only this module knows the job and the workspace, and hands each function
the paths and facts it reads.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from core.workspace import FRAME_IMAGES, SELECTED_CSV, SFM_MODEL, StageName, Workspace
from pipeline.job import JobSpec, load_job
from pipeline.runner import run_job
from pipeline.stages import Stage, StageContext, register
from projection.edits import apply_review_edits
from projection.raycast import PosedCamera
from projection.stage import ProjectionOptions, load_views, mesh_file, project_cracks
from reconstruction.dense_stage import DenseOptions, MeshOptions, dense_stage, mesh_stage
from reconstruction.frames import FramesOptions, read_selected
from reconstruction.stage import SfmStageOptions, map_frames, select_frames
from reports.spec import ReportJob
from reports.stage import ReportOptions, report, report_reads
from segmentation.segment import segment
from segmentation.stage import SegmentationOptions


def _frames(ctx: StageContext) -> list[Path]:
    job = ctx.job
    reference = job.structure.reference.model_dump() if job.structure and job.structure.reference else None
    return select_frames(ctx.out_dir, ctx.options, job.inputs.image_dirs(), job.inputs.video, job.inputs.flight_log,
                         job.inputs.srt, reference, ctx.log)


def _sfm(ctx: StageContext) -> list[Path]:
    return map_frames(ctx.upstream(StageName.FRAMES), ctx.out_dir, ctx.options, ctx.job.camera, ctx.job.structure,
                      ctx.job.inputs.gcp, ctx.log)


def _dense(ctx: StageContext) -> list[Path]:
    return dense_stage(ctx.upstream(StageName.SFM), ctx.upstream(StageName.FRAMES), ctx.out_dir, ctx.options,
                       ctx.log, ctx.workspace.partial_dir(StageName.DENSE))


def _mesh(ctx: StageContext) -> list[Path]:
    return mesh_stage(ctx.upstream(StageName.SFM), ctx.upstream(StageName.DENSE), ctx.out_dir, ctx.job.structure,
                      ctx.options, ctx.log)


def _segmentation(ctx: StageContext) -> list[Path]:
    """Only the frames stage's selection is segmented (the sharpest shot of each burst, the keyframes)."""
    frames_dir = ctx.upstream(StageName.FRAMES)
    images = [frames_dir / FRAME_IMAGES / frame.name for frame in read_selected(frames_dir / SELECTED_CSV)]
    segment(images, ctx.out_dir, ctx.options, images_per_task=ctx.options.images_per_task, overwrite=True,
            partial_dir=ctx.workspace.partial_dir(StageName.SEGMENTATION))
    return sorted(p for p in ctx.out_dir.iterdir() if p.is_file())


def _projection(ctx: StageContext) -> list[Path]:
    """The cracks.json being replaced is still in place (the stage writes into a temporary folder): its cracks,
    and the previous inspection's, lend their ids to the cracks found again."""
    sfm = ctx.workspace.stage(StageName.SFM)
    frames_dir = ctx.upstream(StageName.FRAMES)
    times = {frame.name: frame.time for frame in read_selected(frames_dir / SELECTED_CSV)}
    return project_cracks(sfm.root / SFM_MODEL, mesh_file(ctx.upstream(StageName.MESH)),
                          ctx.upstream(StageName.SEGMENTATION), ctx.out_dir, ctx.job.structure, ctx.options,
                          sfm.read_stats().get("origin"), ctx.workspace.partial_dir(StageName.PROJECTION),
                          previous_path=ctx.workspace.cracks_json, previous_inspection_path=ctx.job.report.previous,
                          image_dir=frames_dir / FRAME_IMAGES, capture_times=times)


def _projection_reads(job: JobSpec, workspace: Workspace, options: ProjectionOptions) -> list[Path]:
    # Not the replaced cracks.json: it is this stage's own output, and reading it must not rerun the stage.
    return [job.report.previous] if job.report.previous is not None else []


def report_job(job: JobSpec) -> ReportJob:
    """What the report needs of a job."""
    return ReportJob(name=job.name or "job", structure=job.structure, report=job.report,
                     image_dirs=tuple(job.inputs.image_dirs()), flight_log=job.inputs.flight_log)


def report_views(workspace: Workspace) -> dict[str, PosedCamera] | None:
    """The registered cameras the report textures model.glb from: the sfm model, where there is one."""
    model_dir = workspace.stage(StageName.SFM).root / SFM_MODEL
    return load_views(model_dir) if model_dir.is_dir() else None


def _report_reads(job: JobSpec, workspace: Workspace, options: ReportOptions) -> list[Path]:
    return report_reads(workspace.root, report_job(job), options)


def _report(ctx: StageContext) -> list[Path]:
    return report(ctx.workspace.root, report_job(ctx.job), ctx.options, out_dir=ctx.out_dir, atomic=False,
                  views=report_views(ctx.workspace), edit_cracks=apply_review_edits)


STAGES: dict[str, Stage] = {stage.name: stage for stage in (
    Stage(StageName.FRAMES, FramesOptions, _frames),
    Stage(StageName.SFM, SfmStageOptions, _sfm, reads_inputs=False),
    Stage(StageName.DENSE, DenseOptions, _dense, reads_inputs=False, needs=(StageName.SFM,)),
    Stage(StageName.MESH, MeshOptions, _mesh, reads_inputs=False, needs=(StageName.DENSE,)),
    Stage(StageName.SEGMENTATION, SegmentationOptions, _segmentation, reads_inputs=False,
          needs=(StageName.FRAMES,)),
    Stage(StageName.PROJECTION, ProjectionOptions, _projection, reads_inputs=False,
          needs=(StageName.FRAMES, StageName.SFM, StageName.MESH, StageName.SEGMENTATION),
          reads_files=_projection_reads),
    # Besides the stage folders the report reads the job's name and report section, review.yaml, the plan and the
    # previous inspection: a change of any of them reruns the report alone.
    Stage(StageName.REPORT, ReportOptions, _report, reads_inputs=False, needs=(StageName.PROJECTION,),
          job_fields=("name", "report"), reads_files=_report_reads),
)}
"""The stage table: name, options model, adapter, and what each reads."""
for _stage in STAGES.values():
    register(_stage)


def run_job_file(job_path: Path, workspace_dir: Path, rerun_from: str | None = None,
                 until: str | None = None) -> dict[str, Any]:
    """Load a job YAML and run it in ``workspace_dir``; return the manifest."""
    return run_job(load_job(job_path), Workspace(Path(workspace_dir)), rerun_from=rerun_from, until=until)

"""Run a job's stage chain in its workspace: skip what is up to date, resume after a crash.

A stage is skipped when its manifest entry is ``done``, its recorded input hash equals
the hash of its inputs now (its options, the job's input files, the hashes of the
stages before it and the software version) and its outputs exist. ``rerun_from``
forces a stage and everything after it. Each stage writes into a temporary folder
that is renamed into place only when it succeeds, so a crash or a kill leaves the
previous output or none, never a half-written one. A run holds an exclusive lock on its
workspace (``logs/run.lock``; the kernel drops it when the process dies, even on SIGKILL)
and, holding it, removes the temporary files a killed run left behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from core import __version__
from core.atomic import atomic_dir, remove_stale_temps, write_text_atomic
from core.errors import StageFailed, UserError
from core.logs import stage_log
from core.threads import cpu_threads
from core.workspace import STAGE_NAMES, Workspace, utc_now
from pipeline.job import JobSpec
from pipeline.stages import Stage, StageContext, chain

log = logging.getLogger("towerscan.runner")


def _walk_files(root: Path) -> Iterator[Path]:
    if root.is_file():
        yield root
        return
    for dirpath, dirnames, filenames in os.walk(root):
        dirnames.sort()
        for name in sorted(filenames):
            yield Path(dirpath) / name


def inputs_fingerprint(job: JobSpec) -> str:
    """Hash of the job's input files by name, size and modification time (cheap on 10^4 images)."""
    digest = hashlib.sha256()
    inputs = job.inputs
    for root in [*inputs.image_dirs(), inputs.video, inputs.flight_log, inputs.srt, inputs.gcp]:
        if root is None:
            continue
        for path in _walk_files(root):
            stat = path.stat()
            digest.update(f"{path}\0{stat.st_size}\0{stat.st_mtime_ns}\n".encode())
    return digest.hexdigest()


def stage_options(job: JobSpec, stage: Stage) -> Any:
    """The stage's options from ``job.stages``, validated by its model (errors name the stage)."""
    try:
        return stage.options_model.model_validate(job.stages.get(stage.name, {}))
    except ValidationError as err:
        first = err.errors()[0]
        field = ".".join(str(p) for p in first["loc"])
        raise UserError(f"job {job.name}: stages.{stage.name}.{field}: {first['msg']}") from err


def _hash(parts: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


def _outputs_exist(workspace: Workspace, outputs: list[str]) -> bool:
    return all((workspace.root / rel).exists() for rel in outputs)


def write_job_yaml(job: JobSpec, workspace: Workspace) -> Path:
    """Record the job as run (absolute input paths), rewriting it only when it changed."""
    text = yaml.safe_dump(job.model_dump(mode="json", exclude_none=True), sort_keys=False)
    if workspace.job_yaml.exists() and workspace.job_yaml.read_text(encoding="utf-8") == text:
        return workspace.job_yaml
    return write_text_atomic(workspace.job_yaml, text)


def _check_stage_name(name: str | None, flag: str, stages: list[Stage]) -> None:
    if name is None:
        return
    if name not in STAGE_NAMES:
        raise UserError(f"{flag} {name}: unknown stage (stages: {', '.join(STAGE_NAMES)})")
    if name not in [s.name for s in stages]:
        raise UserError(f"{flag} {name}: this stage is not available in towerscan {__version__}")


@contextlib.contextmanager
def workspace_lock(workspace: Workspace) -> Iterator[None]:
    """Hold the workspace's exclusive run lock; a second run of the same workspace is a :class:`UserError`.

    ``flock`` rather than a PID file: the kernel releases it when the holder dies, so a
    SIGKILLed run never leaves a stale lock behind.
    """
    workspace.create()
    with open(workspace.logs_dir / "run.lock", "a+b") as handle:
        try:
            fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError as err:
            raise UserError(f"{workspace.root}: another towerscan run is using this workspace") from err
        try:
            yield
        finally:
            fcntl.flock(handle.fileno(), fcntl.LOCK_UN)


def run_job(job: JobSpec, workspace: Workspace, rerun_from: str | None = None,
            until: str | None = None) -> dict[str, Any]:
    """Run (or resume) the chain of ``job`` in ``workspace``; return the final manifest.

    Raises :class:`StageFailed` after recording the failure when a stage raises, and
    :class:`UserError` for bad options or stage names, or when another run holds the workspace.
    """
    stages = chain()
    _check_stage_name(rerun_from, "--rerun-from", stages)
    _check_stage_name(until, "--until", stages)
    for name in job.stages:
        if name not in [s.name for s in stages]:
            raise UserError(f"job {job.name}: stages.{name}: this stage is not available in towerscan {__version__}")
    with workspace_lock(workspace):
        return _run_chain(job, workspace, stages, rerun_from, until)


def _run_chain(job: JobSpec, workspace: Workspace, stages: list[Stage], rerun_from: str | None,
               until: str | None) -> dict[str, Any]:
    for stale in remove_stale_temps(workspace.root):  # left by a killed run; we hold the lock, so none is live
        log.info("removed %s, left by an interrupted run", stale.name)
    write_job_yaml(job, workspace)
    manifest = workspace.load_manifest()
    manifest["job"] = job.name
    records: dict[str, Any] = manifest.setdefault("stages", {})
    workspace.save_manifest(manifest)
    fingerprint = inputs_fingerprint(job)
    previous_hash = ""
    forced = False
    for stage in stages:
        options = stage_options(job, stage)
        input_hash = _hash({"stage": stage.name, "version": __version__, "options": options.model_dump(mode="json"),
                            "upstream": previous_hash, "inputs": fingerprint if stage.reads_inputs else None,
                            "structure": job.structure.model_dump(mode="json") if job.structure else None,
                            "camera": job.camera.model_dump() if job.camera else None})
        previous_hash = input_hash
        forced = forced or stage.name == rerun_from
        record = records.get(stage.name, {})
        if (not forced and record.get("state") == "done" and record.get("input_hash") == input_hash
                and _outputs_exist(workspace, record.get("outputs", []))):
            log.info("%s: up to date, skipped", stage.name)
        else:
            _run_stage(stage, job, options, workspace, manifest, input_hash)
        if stage.name == until:
            break
    return manifest


def _run_stage(stage: Stage, job: JobSpec, options: Any, workspace: Workspace, manifest: dict[str, Any],
               input_hash: str) -> None:
    records = manifest["stages"]
    records[stage.name] = {"state": "pending", "input_hash": input_hash, "outputs": [], "started": utc_now(),
                           "finished": None, "error": None}
    workspace.save_manifest(manifest)
    final_dir = workspace.stage_dir(stage.name)
    begin = time.perf_counter()
    with stage_log(workspace.logs_dir, stage.name) as stage_logger:
        share = cpu_threads(0)
        stage_logger.debug("%s: started%s", stage.name, f" ({share} CPU threads, the batch's share)" if share else "")
        try:
            with atomic_dir(final_dir) as tmp:
                written = stage.run(StageContext(job, options, workspace, tmp, stage_logger))
                outputs = sorted(str(final_dir.relative_to(workspace.root) / Path(p).relative_to(tmp))
                                 for p in written)
        except UserError as err:
            _record_failure(workspace, manifest, stage.name, str(err), begin)
            raise
        except Exception as err:  # a crash in a stage: record it, keep the batch informed, re-raise wrapped
            stage_logger.exception("%s: failed", stage.name)
            message = f"{type(err).__name__}: {err}".splitlines()[0]
            _record_failure(workspace, manifest, stage.name, message, begin)
            raise StageFailed(stage.name, message) from err
        duration = time.perf_counter() - begin
        stage_logger.info("%s: done in %.1f s", stage.name, duration)
    records[stage.name].update(state="done", outputs=outputs, finished=utc_now(), duration_s=round(duration, 3))
    workspace.save_manifest(manifest)


def _record_failure(workspace: Workspace, manifest: dict[str, Any], stage: str, message: str, begin: float) -> None:
    manifest["stages"][stage].update(state="failed", error=message, finished=utc_now(),
                                     duration_s=round(time.perf_counter() - begin, 3))
    workspace.save_manifest(manifest)

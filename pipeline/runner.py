"""Run a job's stage chain in its workspace: skip what is up to date, resume after a crash.

A stage is skipped when its manifest entry is ``done``, its recorded input hash equals
the hash of its inputs now (its options, the job's input files, the outputs of the
stages before it, the job's sections and other files it reads, and the software version)
and its output files are still what it wrote (:mod:`pipeline.outputs`); otherwise it
reruns, and the log says why. ``rerun_from`` forces a stage and everything after it.
Each stage writes into a temporary folder that is renamed into place only when it
succeeds, so a crash or a kill leaves the previous output or none, never a half-written
one. A run holds an exclusive lock on its workspace (``logs/run.lock``; the kernel drops
it when the process dies, even on SIGKILL) and, holding it, removes the temporary files a
killed run left behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import logging
import os
import shutil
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
from pipeline.outputs import files_read_hashes, output_change, outputs_digest, record_outputs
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
            # A dangling link is hashed as the link: the frames stage skips it, saying so.
            stat = path.stat() if path.exists() else path.lstat()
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
    upstream_outputs: dict[str, str] = {}  # each stage run or verified so far: the digest of what it wrote
    forced = False
    for stage in stages:
        options = stage_options(job, stage)
        inputs = _stage_inputs(stage, job, options, workspace, fingerprint, previous_hash, upstream_outputs)
        input_hash = previous_hash = _hash(inputs)
        forced = forced or stage.name == rerun_from
        record = records.get(stage.name, {})
        if forced or record.get("state") != "done":
            _run_stage(stage, job, options, workspace, manifest, inputs, input_hash)
        else:
            reason, refreshed = _stale_reason(record, inputs, input_hash, workspace)
            if reason is None:
                log.info("%s: up to date, skipped", stage.name)
                if refreshed:
                    workspace.save_manifest(manifest)
            else:
                log.info("%s: %s: rerun", stage.name, reason)
                _run_stage(stage, job, options, workspace, manifest, inputs, input_hash)
        upstream_outputs[stage.name] = outputs_digest(records[stage.name]["output_files"])
        if stage.name == until:
            break
    return manifest


def _stage_inputs(stage: Stage, job: JobSpec, options: Any, workspace: Workspace, fingerprint: str,
                  upstream_hash: str, upstream_outputs: dict[str, str]) -> dict[str, Any]:
    """Everything a stage's outputs are a function of; its hash is the stage's ``input_hash``.

    ``upstream_hash``: the previous stage's input hash, so that a change anywhere upstream reruns the
    stages after it (the frames stage's outputs link the job's images, and a link's target path says
    nothing of an image rewritten in place; the input fingerprint does). Every earlier stage's outputs
    count, not only those the stage reads: a stage that reads none of them reruns needlessly now and
    then, one that reads more than its table says never keeps a stale output.
    """
    files_read = stage.reads_files(job, workspace, options) if stage.reads_files is not None else []
    return {"stage": stage.name, "version": __version__, "options": options.model_dump(mode="json"),
            "upstream": upstream_hash, "upstream_outputs": dict(upstream_outputs),
            "inputs": fingerprint if stage.reads_inputs else None,
            "structure": job.structure.model_dump(mode="json") if job.structure else None,
            "camera": job.camera.model_dump() if job.camera else None,
            "job": job.model_dump(mode="json", include=set(stage.job_fields)),
            "files_read": files_read_hashes(files_read)}


def _stale_reason(record: dict[str, Any], inputs: dict[str, Any], input_hash: str,
                  workspace: Workspace) -> tuple[str | None, bool]:
    """Why a finished stage must run again (None: it is up to date), and whether its output records took new stats."""
    if record.get("input_hash") != input_hash:
        return _changed_inputs(record, inputs), False
    files = record.get("output_files")
    if files is None or sorted(files) != sorted(record.get("outputs", [])):
        return "its outputs are not all recorded with their hashes", False
    return output_change(workspace.root, files)


def _changed_inputs(record: dict[str, Any], inputs: dict[str, Any]) -> str:
    """Which of a stage's inputs changed, as far as its record tells (it keeps the upstream and file hashes)."""
    # A record without them (written before they were kept) is compared as if they matched: the generic reason.
    recorded_upstream = record.get("upstream_outputs", inputs["upstream_outputs"])
    upstream = [name for name, digest in inputs["upstream_outputs"].items() if recorded_upstream.get(name) != digest]
    if upstream:
        return f"the output of {', '.join(upstream)} changed"
    recorded_files = record.get("files_read", inputs["files_read"])
    files = sorted({Path(path).name for path in {*inputs["files_read"], *recorded_files}
                    if inputs["files_read"].get(path) != recorded_files.get(path)})
    if files:
        return f"{', '.join(files)} changed"
    return "its options or inputs changed"


def _run_stage(stage: Stage, job: JobSpec, options: Any, workspace: Workspace, manifest: dict[str, Any],
               inputs: dict[str, Any], input_hash: str) -> None:
    records = manifest["stages"]
    records[stage.name] = {"state": "pending", "input_hash": input_hash, "outputs": [], "output_files": {},
                           "upstream_outputs": inputs["upstream_outputs"], "files_read": inputs["files_read"],
                           "started": utc_now(), "finished": None, "error": None}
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
            output_files = record_outputs(workspace.root, outputs)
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
    records[stage.name].update(state="done", outputs=outputs, output_files=output_files, finished=utc_now(),
                               duration_s=round(duration, 3))
    workspace.save_manifest(manifest)
    # The items an interrupted run of the stage kept (core.partial) go only now that the manifest says done: a
    # kill before this line leaves them for the rerun, and it takes them instead of redoing the whole stage.
    shutil.rmtree(workspace.partial_dir(stage.name), ignore_errors=True)


def _record_failure(workspace: Workspace, manifest: dict[str, Any], stage: str, message: str, begin: float) -> None:
    manifest["stages"][stage].update(state="failed", error=message, finished=utc_now(),
                                     duration_s=round(time.perf_counter() - begin, 3))
    workspace.save_manifest(manifest)

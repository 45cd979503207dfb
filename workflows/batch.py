"""``towerscan batch``: many jobs overnight, each in its own workspace under ``BATCH/<job name>/``.

Each job runs in its own process (``towerscan run``), so a crash, an out-of-memory kill
or a SIGKILL takes down that job only; the runner's manifest makes the rerun resume.
A job that fails does not stop the batch. Transient failures (exit code 75, or a
process killed by a signal) are retried with exponential backoff. ``summary.json``
(schema ``towerscan.batch-summary/1``) is rewritten atomically as jobs start and end.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

from core.atomic import write_json_atomic
from core.errors import UserError, is_transient
from core.threads import share_environment
from core.workspace import Workspace
from pipeline.job import JobSpec, load_job

log = logging.getLogger(__name__)

SUMMARY_SCHEMA = "towerscan.batch-summary/1"


@dataclass
class JobResult:
    """One row of the batch summary."""

    job: str
    state: str = "pending"
    last_stage: str | None = None
    timings_s: dict[str, float] = field(default_factory=dict)
    error: str | None = None
    attempts: int = 0
    wall_s: float = 0.0
    workspace: str = ""


def job_progress(workspace: Workspace) -> tuple[str | None, dict[str, float], str | None]:
    """(last stage done or failed, seconds per finished stage, error) from a job's manifest."""
    if not workspace.manifest_path.exists():
        return None, {}, None
    stages = workspace.load_manifest().get("stages", {})
    last = None
    timings: dict[str, float] = {}
    error = None
    for name, record in stages.items():
        if record.get("state") in ("done", "failed"):
            last = name
        if record.get("duration_s") is not None and record.get("state") == "done":
            timings[name] = record["duration_s"]
        if record.get("state") == "failed":
            error = record.get("error")
    return last, timings, error


def load_batch(job_paths: list[Path]) -> list[tuple[JobSpec, Path]]:
    """Validate every job YAML first (a bad one is reported before anything runs); names must be unique."""
    jobs = [(load_job(path), Path(path)) for path in job_paths]
    seen: dict[str, Path] = {}
    for job, path in jobs:
        assert job.name is not None
        if job.name in seen:
            raise UserError(f"{path}: job name {job.name!r} is also the name of {seen[job.name]}; "
                            "job names must be unique in a batch")
        seen[job.name] = path
    return jobs


RunJob = Callable[[Path, Path], tuple[int, str]]
"""Runs one job (YAML, workspace) to the end; returns (exit code, last line of its error output)."""


def run_job_process(job_path: Path, workspace: Path, environment: dict[str, str] | None = None) -> tuple[int, str]:
    """Run ``towerscan run JOB -w WORKSPACE`` in a child process (file names never reach a shell).

    ``environment``: variables to add to the child's (the batch's thread share)."""
    workspace.mkdir(parents=True, exist_ok=True)
    with open(workspace / "logs.batch.txt", "ab") as output:
        process = subprocess.run([sys.executable, "-m", "cli", "run", str(job_path), "-w", str(workspace)],
                                 stdout=output, stderr=subprocess.PIPE, text=True, check=False,
                                 env={**os.environ, **(environment or {})})
        output.write(process.stderr.encode())
    lines = [line for line in process.stderr.strip().splitlines() if line.startswith("towerscan:")]
    return process.returncode, (lines[-1] if lines else process.stderr.strip()[-300:])


class BatchRun:
    """A batch in progress: its results and their summary file."""

    def __init__(self, batch_dir: Path, jobs: list[tuple[JobSpec, Path]]) -> None:
        self.batch_dir = Path(batch_dir)
        self.jobs = jobs
        self.results = {job.name: JobResult(job=job.name, workspace=str(self.batch_dir / job.name))
                        for job, _ in jobs}
        self._lock = threading.Lock()

    @property
    def summary_path(self) -> Path:
        """``BATCH/summary.json``."""
        return self.batch_dir / "summary.json"

    def write_summary(self) -> Path:
        """Rewrite the summary from the current results (atomically, under a lock)."""
        with self._lock:
            document: dict[str, Any] = {"schema": SUMMARY_SCHEMA,
                                        "jobs": [asdict(result) for result in self.results.values()]}
            return write_json_atomic(self.summary_path, document)

    def run_one(self, job: JobSpec, job_path: Path, run_job: RunJob, retries: int, backoff_s: float) -> JobResult:
        """Run one job with retries, keeping the summary current."""
        result = self.results[job.name]
        workspace = Workspace(self.batch_dir / job.name)
        begin = time.perf_counter()
        result.state = "running"
        self.write_summary()
        code, message = 1, ""
        for attempt in range(retries + 1):
            result.attempts = attempt + 1
            code, message = run_job(job_path, workspace.root)
            if code == 0 or not is_transient(code) or attempt == retries:
                break
            delay = backoff_s * 2**attempt
            log.warning("job %s: transient failure (exit %d), retrying in %.3g s", job.name, code, delay)
            time.sleep(delay)
        result.last_stage, result.timings_s, stage_error = job_progress(workspace)
        result.state = "done" if code == 0 else "failed"
        result.error = None if code == 0 else (message or stage_error or f"exit code {code}")
        result.wall_s = round(time.perf_counter() - begin, 3)
        if code != 0:
            log.error("job %s failed: %s", job.name, result.error)
        self.write_summary()
        return result


def run_batch(job_paths: list[Path], batch_dir: Path, max_parallel: int = 1, retries: int = 2,
              backoff_s: float = 2.0, run_job: RunJob | None = None) -> list[JobResult]:
    """Run every job of the batch on this machine, ``max_parallel`` at a time; return the results.

    By default each job is a child process with its share of the cores when jobs run side
    by side (:mod:`core.threads`); ``run_job`` replaces that (the Ray executor's)."""
    if run_job is None:
        environment = share_environment(min(max_parallel, len(job_paths)))
        if environment:
            log.info("batch: %d jobs side by side, %s threads each", min(max_parallel, len(job_paths)),
                     next(iter(environment.values())))
        run_job = partial(run_job_process, environment=environment)
    batch = BatchRun(batch_dir, load_batch(job_paths))
    batch.batch_dir.mkdir(parents=True, exist_ok=True)
    batch.write_summary()
    with ThreadPoolExecutor(max_workers=max(1, max_parallel)) as pool:
        futures = [pool.submit(batch.run_one, job, path, run_job, retries, backoff_s) for job, path in batch.jobs]
        return [future.result() for future in futures]


def summary_rows(results: list[JobResult]) -> list[tuple[str, str, str, str, str]]:
    """Rows (job, state, last stage, time, error) for the table printed at the end."""
    return [(r.job, r.state, r.last_stage or "-", f"{r.wall_s:.1f} s", r.error or "") for r in results]

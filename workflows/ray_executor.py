"""``towerscan batch --executor ray``: the same batch, with each stage of each job a Ray task.

Ray is an existing engine, so this module only maps the batch onto it: every job gets a
driver thread that submits its stages one after the other as Ray tasks (a stage starts
when the one before it has finished, so the chain stays per job while jobs overlap as
the cluster's resources allow). Each task calls the runner with ``until=<its stage>``, so
skipping, resuming and atomic outputs stay the runner's and the workspace holds exactly
what a local run would write. Workspaces, job YAMLs and the jobs' inputs must therefore
be on a filesystem every node sees at the same path (docs/cluster.md).

Retries, backoff and ``summary.json`` are :class:`workflows.batch.BatchRun`'s, and exit codes
:func:`core.errors.exit_status`'s, so the summary has the same schema and meaning on both
executors. A task whose worker or node dies counts as a transient failure (like a local
process killed by a signal) and the job is retried; the rerun resumes from its last finished stage.

A stage task asks for no GPU, even for the stages that use one: their GPU work is fanned out
(:func:`core.fanout.fan_out`) as tasks that each ask for the GPU, and a stage task waiting for
them in ``ray.get`` would hold its GPU meanwhile (Ray hands back only CPUs there): on a cluster
with one GPU they would wait for it forever. COLMAP's PatchMatch, one call over all views, goes out
the same way, as one task that holds a GPU (``reconstruction.dense.colmap_cuda``). Memory is held the same
way, so a chunked SfM's stage task asks for none: its bands ask for theirs (:func:`stage_resources`).
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from core.errors import EXIT_OK, StageFailed, UserError, WorkerLost, exit_status
from core.fanout import ray_resources
from core.workspace import StageName
from pipeline.job import load_job
from workflows.batch import JobResult, load_batch, run_batch

log = logging.getLogger(__name__)

MEMORY_HINTS_BYTES = {StageName.SFM: 4 * 2**30, StageName.DENSE: 4 * 2**30, StageName.MESH: 4 * 2**30}
"""Memory to reserve for the stages that hold a whole model (capped at half of the smallest node)."""


def _require_ray() -> Any:
    try:
        import ray
        import ray.exceptions  # noqa: F401  (used as ray.exceptions below)
        import ray.util  # noqa: F401
    except ImportError as err:
        raise UserError("--executor ray needs Ray: pip install 'towerscan[cluster]'") from err
    return ray


def run_stage(job_path: str, workspace: str, stage: str) -> tuple[int, str]:
    """Run ``job_path``'s chain up to and including ``stage`` in ``workspace`` (the body of one Ray task).

    Returns (exit code, message) with the codes and messages of ``towerscan run``, so a
    stage that fails in a Ray worker reads in the summary as it would from a local process.
    """
    import pipeline.chain  # noqa: F401  (registers every stage in this worker)
    from core.workspace import Workspace
    from pipeline.runner import run_job

    try:
        run_job(load_job(Path(job_path)), Workspace(Path(workspace)), until=stage)
    except (UserError, StageFailed, OSError) as err:
        return exit_status(err)
    return EXIT_OK, ""


def stage_resources(stage: str, cluster: dict[str, float], options: dict[str, Any] | None = None) -> dict[str, Any]:
    """Ray resource options for one stage task, given ``ray.cluster_resources()`` and the job's options of the
    stage (``stages.<stage>``): 1 CPU, no GPU (the module docstring says why), memory where the cluster can meet
    it (:func:`core.fanout.ray_resources`).

    On a real cluster the 4 GiB memory hint is below any node that can run SfM at all. A chunked SfM
    (``chunk_height_m``) asks for none: its bands go out as tasks that ask for their own
    (:func:`reconstruction.chunks.map_chunks`), and Ray hands a waiting task's CPU back but not its memory, so
    a few chunked jobs at once would hold all of it while their bands wait for it.
    """
    memory = MEMORY_HINTS_BYTES.get(stage)
    if stage == StageName.SFM and (options or {}).get("chunk_height_m") is not None:
        memory = None
    return ray_resources(cluster, memory_bytes=memory)


def task_failure(stage: str, err: Exception) -> tuple[int, str]:
    """The exit code and line (:func:`core.errors.exit_status`) of a stage task that Ray could not finish.

    ``err`` is what ``ray.get`` raised: a task that raised (``run_stage`` returns the stage's own errors,
    so an import or pickling bug) fails as its error would; a task lost with its worker or node (out of
    memory, node gone) is transient, so the batch retries the job and the rerun resumes.
    """
    import ray.exceptions

    if isinstance(err, ray.exceptions.RayTaskError):
        failure = StageFailed(stage, f"in its Ray worker: {str(err).splitlines()[0]}")
        failure.__cause__ = err.cause
    else:
        failure = StageFailed(stage, f"Ray task lost ({type(err).__name__})")
        failure.__cause__ = WorkerLost(str(err))
    return exit_status(failure)


def ray_run_job(ray: Any, stages: list[str]) -> Callable[[Path, Path], tuple[int, str]]:
    """A :data:`workflows.batch.RunJob` that runs each stage of a job as a Ray task, in chain order."""
    remote = ray.remote(run_stage)
    cluster = ray.cluster_resources()

    def run(job_path: Path, workspace: Path) -> tuple[int, str]:
        workspace.mkdir(parents=True, exist_ok=True)
        try:  # validated when the batch began (workflows.batch.load_batch), but it may have changed since
            stage_options = load_job(Path(job_path)).stages
        except UserError as err:
            return exit_status(err)
        for stage in stages:
            # max_retries=0: the batch's own retry (with backoff and a summary row) handles lost
            # workers, so a job's attempts are counted in one place on both executors.
            task = remote.options(name=f"{workspace.name}:{stage}", max_retries=0,
                                  **stage_resources(stage, cluster, stage_options.get(stage)))
            try:
                code, message = ray.get(task.remote(str(Path(job_path).resolve()), str(workspace.resolve()), stage))
            except ray.exceptions.RayError as err:
                return task_failure(stage, err)
            if code != EXIT_OK:
                return code, message
        return EXIT_OK, ""

    return run


def run_batch_ray(job_paths: list[Path], batch_dir: Path, address: str | None = None,
                  max_parallel: int | None = None, retries: int = 2, backoff_s: float = 2.0,
                  num_cpus: int | None = None, temp_dir: Path | None = None) -> list[JobResult]:
    """Run the batch on Ray: on the cluster at ``address``, or on a local instance started for it.

    ``max_parallel`` caps the jobs in flight (default: all of them; Ray queues their tasks by
    resources). ``num_cpus`` and ``temp_dir`` apply to a local instance only. A Ray that is
    already initialised in this process is used as it is and left running.
    """
    import pipeline.chain  # noqa: F401  (registers every stage, so the driver knows the chain)
    from pipeline.stages import chain

    job_paths = [Path(p) for p in job_paths]
    load_batch(job_paths)  # a bad YAML is reported before a cluster is started or joined
    if not address and "ray" not in sys.modules:
        # A local instance binds its servers to the node's IP, which Ray takes to be the loopback
        # address only where "clusters" are off (read once, when ray is imported): nothing here need
        # be reachable from other machines, and Ray's APIs have no authentication (docs/cluster.md).
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    ray = _require_ray()
    started = not ray.is_initialized()
    if started:
        # Ray reports usage to its authors by default; a batch on inspection data never should.
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, _temp_dir=str(temp_dir) if temp_dir else None,
                     log_to_driver=False)
    try:
        node_ip = ray.util.get_node_ip_address()
        log.info("Ray: %s, node %s, resources %s", address or "local instance", node_ip, ray.cluster_resources())
        if not address and started and node_ip not in ("127.0.0.1", "::1"):
            log.warning("the local Ray instance listens on %s, not only on 127.0.0.1 (ray was imported before "
                        "towerscan could ask for the loopback address)", node_ip)
        run_job = ray_run_job(ray, [stage.name for stage in chain()])
        parallel = max_parallel or max(1, len(job_paths))
        return run_batch(job_paths, batch_dir, max_parallel=parallel, retries=retries, backoff_s=backoff_s,
                         run_job=run_job)
    finally:
        if started:
            ray.shutdown()

"""Per-item work inside a stage, fanned out where the stage runs.

A stage that has independent work per image (segmentation) or per chunk (chunked SfM)
hands it to :func:`fan_out`. Inside a Ray task (the Ray executor runs each stage as one)
every item becomes a Ray task of its own, so the cluster spreads one stage's images over
its nodes; elsewhere the items run in this process, or in a pool of processes when the
caller asks for workers. The caller gets the results in item order either way, so what
a stage writes does not depend on where it ran.

Functions given here must be importable module-level functions (Ray and the process
pool send them by reference) and must write their outputs themselves, on the shared
filesystem the Ray executor requires (docs/cluster.md); results travel back and should
be small (statistics, paths).
"""

from __future__ import annotations

import logging
import multiprocessing
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

log = logging.getLogger("towerscan.fanout")

Item = TypeVar("Item")
Result = TypeVar("Result")


def in_ray_task() -> bool:
    """True when this process is a Ray worker running a task (never imports Ray itself)."""
    ray = sys.modules.get("ray")
    if ray is None or not ray.is_initialized():
        return False
    return ray.get_runtime_context().worker.mode == ray.WORKER_MODE


def ray_resources(cluster: dict[str, float], num_gpus: float = 0.0,
                  memory_bytes: int | None = None) -> dict[str, Any]:
    """Ray options for a 1-CPU task, given ``ray.cluster_resources()``: ``num_gpus`` (at most 1: a GPU or a share
    of one) asked for where the cluster has GPUs, and never more than it has (a task asking for more GPU than any
    node has would wait forever; without GPUs it runs on a CPU); memory capped at half the cluster's (on one
    machine, a proxy for half of one node's)."""
    options: dict[str, Any] = {"num_cpus": 1}
    gpus = min(num_gpus, cluster.get("GPU", 0.0))
    if gpus > 0:
        options["num_gpus"] = gpus
    if memory_bytes and cluster.get("memory", 0) > 0:
        options["memory"] = int(min(memory_bytes, cluster["memory"] / 2))
    return options


def fan_out(function: Callable[[Item], Result], items: Sequence[Item], *, workers: int = 1,
            num_gpus: float = 0.0, memory_bytes: int | None = None, name: str = "") -> list[Result]:
    """``[function(item) for item in items]``, spread out where that pays (see the module docstring).

    ``workers``: processes to use outside Ray (1: this process). ``num_gpus`` and
    ``memory_bytes``: resource requests of each Ray task, within what the cluster has (:func:`ray_resources`);
    in a Ray task, items that get a GPU always run as Ray tasks of their own, since the caller holds none.
    ``name``: the Ray tasks' name, for Ray's dashboard and logs.
    """
    items = list(items)
    if items and in_ray_task():
        import ray

        options = {**ray_resources(ray.cluster_resources(), num_gpus, memory_bytes), "max_retries": 1,
                   "name": name or function.__name__}
        # Ray hands a task's CPU back while it waits in ray.get below, but not its GPU: a stage task holding one
        # would keep its own GPU tasks waiting forever on a one-GPU cluster. So stage tasks ask for no GPU
        # (workflows.ray_executor), and an item that asks for one goes out even alone, to a task that holds it.
        if len(items) > 1 or "num_gpus" in options:
            remote = ray.remote(function).options(**options)
            log.info("%s: %d Ray tasks", options["name"], len(items))
            return ray.get([remote.remote(item) for item in items])
    if workers > 1 and len(items) > 1:
        # spawn, not fork: the caller may hold threads (torch, COLMAP) that a forked child would inherit dead.
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=min(workers, len(items)), mp_context=context) as pool:
            return list(pool.map(function, items))
    return [function(item) for item in items]

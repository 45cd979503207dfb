"""How many CPU threads a stage's libraries may use: the job's option, else the batch's share of the cores.

COLMAP, Ceres, Open3D and torch each default to every core. Two jobs of a batch side by
side on a 2-core machine then run four busy threads on two cores and finish later than
one after the other (tests/benchmarks/bench_batch.py). The local batch executor therefore
gives each job process its share in ``TOWERSCAN_THREADS`` (and ``OMP_NUM_THREADS``, which
torch reads); a stage option that names a count wins over both.
"""

from __future__ import annotations

import os

THREADS_ENV = "TOWERSCAN_THREADS"


def cpu_threads(requested: int) -> int:
    """``requested`` when it is a count (> 0); else the share set for this process, else ``requested``
    (the library's own default: -1 or 0, every core)."""
    if requested > 0:
        return requested
    share = os.environ.get(THREADS_ENV, "")
    return int(share) if share.isdigit() and int(share) > 0 else requested


def share_environment(parallel: int, cores: int | None = None) -> dict[str, str]:
    """Environment variables giving one of ``parallel`` concurrent jobs its share of the cores
    (none when one job runs alone, or when the user set the variables already)."""
    cores = cores or os.cpu_count() or 1
    if parallel <= 1:
        return {}
    share = str(max(1, cores // parallel))
    return {name: share for name in (THREADS_ENV, "OMP_NUM_THREADS") if name not in os.environ}

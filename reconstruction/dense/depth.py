"""One interface over the two depth backends: COLMAP PatchMatch where it can run, else the torch sweep."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Literal

from reconstruction.dense.colmap_cuda import ColmapUnavailable, colmap_depth_maps_on_gpu
from reconstruction.dense.torch_backend import DepthMaps, TorchDepthOptions, torch_depth_maps
from reconstruction.dense.views import ViewPlan
from reconstruction.dense.workspace import DenseWorkspace

Backend = Literal["auto", "colmap", "torch"]


def compute_depth_maps(workspace: DenseWorkspace, plans: list[ViewPlan], backend: Backend = "auto",
                       options: TorchDepthOptions | None = None, log: logging.Logger | None = None,
                       partial_dir: Path | None = None) -> DepthMaps:
    """Write geometric depth and normal maps for ``plans`` into ``workspace``.

    ``auto`` tries COLMAP's CUDA PatchMatch and falls back to the torch backend (logged);
    ``colmap`` insists on it (raises :class:`ColmapUnavailable`); ``torch`` never tries it.
    ``partial_dir``: where the torch backend saves finished views for a rerun after a kill (COLMAP's
    PatchMatch runs all views in one call, so it has no finished views to save).
    """
    log = log or logging.getLogger("towerscan.dense")
    options = options or TorchDepthOptions()
    if backend in ("auto", "colmap"):
        begin = time.perf_counter()
        names = {i: image.name for i, image in workspace.model().images.items()}
        try:
            written = colmap_depth_maps_on_gpu(workspace, plans, names, num_threads=options.num_threads or -1)
            elapsed = round(time.perf_counter() - begin, 3)
            return DepthMaps("colmap", "cuda", written, timings_s={"patch_match": elapsed})
        except ColmapUnavailable as err:
            if backend == "colmap":
                raise
            log.info("COLMAP PatchMatch unavailable (%s); using the torch backend", err)
    return torch_depth_maps(workspace, plans, options, partial_dir)

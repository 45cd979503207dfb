"""COLMAP's own PatchMatch stereo (Schönberger et al. 2016), used only where pycolmap was built with CUDA.

Kept thin on purpose: we write the source views we chose into ``patch-match.cfg`` and let
COLMAP write its geometric depth and normal maps into the same workspace the torch
backend uses, so fusion and everything after it do not care which backend ran.
"""

from __future__ import annotations

from dataclasses import dataclass

import pycolmap

from core.atomic import write_text_atomic
from core.fanout import fan_out
from reconstruction.dense.views import ViewPlan
from reconstruction.dense.workspace import DenseWorkspace

NO_CUDA = "pycolmap has no CUDA (install pycolmap-cuda12 on a GPU machine)"


class ColmapUnavailable(RuntimeError):
    """This pycolmap cannot run PatchMatch stereo (no CUDA build, or it failed to start)."""


def available() -> bool:
    """True when this pycolmap build has CUDA (``pycolmap-cuda12``)."""
    return bool(getattr(pycolmap, "has_cuda", False))


def colmap_depth_maps(workspace: DenseWorkspace, plans: list[ViewPlan], names: dict[int, str],
                      max_image_size: int = -1, num_threads: int = -1) -> list[str]:
    """Run COLMAP PatchMatch with geometric consistency over ``plans``; return the reference names.

    Raises :class:`ColmapUnavailable` when the build has no CUDA or PatchMatch refuses to run.
    """
    if not available():
        raise ColmapUnavailable(NO_CUDA)
    lines = [f"{plan.name}\n{', '.join(names[s] for s in plan.sources)}\n" for plan in plans]
    write_text_atomic(workspace.stereo_dir / "patch-match.cfg", "".join(lines))
    options = pycolmap.PatchMatchOptions(geom_consistency=True, max_image_size=max_image_size,
                                         num_threads=num_threads)
    try:
        pycolmap.patch_match_stereo(workspace.root, options=options)
    except (ValueError, RuntimeError) as err:  # e.g. "[mvs.cc:51] Dense stereo reconstruction requires CUDA"
        raise ColmapUnavailable(str(err).splitlines()[0]) from err
    return [plan.name for plan in plans]


@dataclass(frozen=True)
class PatchMatchJob:
    """What one PatchMatch run needs: the arguments of :func:`colmap_depth_maps`, sent to a GPU task."""

    workspace: DenseWorkspace
    plans: list[ViewPlan]
    names: dict[int, str]
    num_threads: int = -1


def run_patch_match(job: PatchMatchJob) -> list[str] | str:
    """The body of the GPU task: the reference names written, or the reason PatchMatch could not run (a
    string, so that the reason crosses a Ray task's boundary as it is)."""
    try:
        return colmap_depth_maps(job.workspace, job.plans, job.names, num_threads=job.num_threads)
    except ColmapUnavailable as err:
        return str(err)


def colmap_depth_maps_on_gpu(workspace: DenseWorkspace, plans: list[ViewPlan], names: dict[int, str],
                             num_threads: int = -1) -> list[str]:
    """:func:`colmap_depth_maps` in a task that holds a GPU where the stage runs on Ray (:func:`core.fanout.fan_out`
    sends a lone item that asks for a GPU out as a task of its own), here otherwise. The dense stage task holds no
    GPU (workflows.ray_executor), so PatchMatch, which has no views to fan out, would otherwise run without one.

    Raises :class:`ColmapUnavailable` as :func:`colmap_depth_maps` does; a build without CUDA asks for no GPU."""
    if not available():
        raise ColmapUnavailable(NO_CUDA)
    job = PatchMatchJob(workspace, plans, names, num_threads)
    result = fan_out(run_patch_match, [job], num_gpus=1.0, name="patch_match")[0]
    if isinstance(result, str):
        raise ColmapUnavailable(result)
    return result

"""COLMAP's own PatchMatch stereo (Schönberger et al. 2016), used only where pycolmap was built with CUDA.

Kept thin on purpose: we write the source views we chose into ``patch-match.cfg`` and let
COLMAP write its geometric depth and normal maps into the same workspace the torch
backend uses, so fusion and everything after it do not care which backend ran.
"""

from __future__ import annotations

import pycolmap

from core.atomic import write_text_atomic
from reconstruction.dense.views import ViewPlan
from reconstruction.dense.workspace import DenseWorkspace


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
        raise ColmapUnavailable("pycolmap has no CUDA (install pycolmap-cuda12 on a GPU machine)")
    lines = [f"{plan.name}\n{', '.join(names[s] for s in plan.sources)}\n" for plan in plans]
    write_text_atomic(workspace.stereo_dir / "patch-match.cfg", "".join(lines))
    options = pycolmap.PatchMatchOptions(geom_consistency=True, max_image_size=max_image_size,
                                         num_threads=num_threads)
    try:
        pycolmap.patch_match_stereo(workspace.root, options=options)
    except (ValueError, RuntimeError) as err:  # e.g. "[mvs.cc:51] Dense stereo reconstruction requires CUDA"
        raise ColmapUnavailable(str(err).splitlines()[0]) from err
    return [plan.name for plan in plans]

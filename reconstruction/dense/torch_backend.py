"""The torch depth backend over a dense workspace: sweep every view, cross-check, add normals, write maps.

Given a partial area (:mod:`core.partial`), each view's finished pass (its sweep, its check) is saved there
as a batch of its own (a view takes seconds), keyed by what decides it: its and its sources' undistorted
images, cameras and plan, and for the check the keys of the sweeps it reads. A rerun after a kill copies
the saved maps back instead of computing them again.
"""

from __future__ import annotations

import contextlib
import json
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated

import cv2
import numpy as np
import pycolmap
import torch
from pydantic import Field

from core.fanout import fan_out
from core.images import imread
from core.partial import PartialStore, digest, file_digest, restore
from reconstruction.dense.consistency import PosedDepth, consistent_views
from reconstruction.dense.diagnose import ViewQuality
from reconstruction.dense.mapio import read_map, write_map
from reconstruction.dense.normals import plane_normals
from reconstruction.dense.planesweep import SweepOptions, View, sweep
from reconstruction.dense.views import ViewPlan
from reconstruction.dense.workspace import DenseWorkspace
from reconstruction.sharpness import laplacian_variance


class TorchDepthOptions(SweepOptions):
    """Settings of the torch backend: the sweep's, and the cross-check's and normals' beyond them."""

    max_reproj_px: Annotated[float, Field(gt=0)] = 1.0
    """A source view agrees with a depth when it reprojects within this many pixels ..."""
    max_rel_depth: Annotated[float, Field(gt=0)] = 0.01
    """... at a depth within this fraction of its own."""
    min_consistent: Annotated[int, Field(ge=0)] = 1
    """Source views whose depth maps must agree with a depth (geometric consistency)."""
    normal_window: Annotated[int, Field(ge=3)] = 9
    device: str = "auto"
    """auto: CUDA when torch has it, else the CPU."""
    num_threads: Annotated[int, Field(ge=0)] = 0
    """CPU threads for torch (0: leave torch's default)."""


@dataclass
class DepthMaps:
    """What a depth backend produced."""

    backend: str
    device: str
    written: list[str]
    """Images with depth and normal maps in the workspace."""
    qualities: list[ViewQuality] = field(default_factory=list)
    megapixels: float = 0.0
    timings_s: dict[str, float] = field(default_factory=dict)
    reused: int = 0
    """View passes (sweeps, checks) taken from an interrupted run's partial area."""


def resolve_device(name: str) -> torch.device:
    """``auto`` -> CUDA when available, else CPU."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


@contextlib.contextmanager
def _threads(count: int) -> Iterator[None]:
    previous = torch.get_num_threads()
    if count > 0:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


@dataclass(frozen=True)
class ViewCamera:
    """An undistorted image's name and pinhole camera (world -> camera), read once from the model."""

    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def of(model: pycolmap.Reconstruction, image_id: int) -> ViewCamera:
        """The camera of ``image_id`` in ``model``."""
        image = model.images[image_id]
        pose = image.cam_from_world()
        return ViewCamera(image.name, model.cameras[image.camera_id].calibration_matrix(), pose.rotation.matrix(),
                          np.asarray(pose.translation, dtype=float))


def _view(camera: ViewCamera, workspace: DenseWorkspace, device: torch.device) -> View:
    gray = imread(workspace.images_dir / camera.name, cv2.IMREAD_GRAYSCALE)
    if gray is None:
        raise FileNotFoundError(f"{workspace.images_dir / camera.name}: cannot read the undistorted image")
    return View(torch.from_numpy(gray.astype(np.float32) / 255.0).to(device), camera.K, camera.R, camera.t)


def _posed(camera: ViewCamera, workspace: DenseWorkspace, device: torch.device) -> PosedDepth:
    """A view's photometric depth map, as :func:`sweep_view` left it, with its camera."""
    depth = torch.from_numpy(read_map(workspace.depth_path(camera.name, "photometric"))).to(device)
    return PosedDepth(depth, camera.K, camera.R, camera.t)


OUTCOME_JSON = "outcome.json"
"""A saved pass's outcome (:class:`SweepOutcome`, :class:`CheckOutcome`), beside its maps in the partial area."""


@dataclass(frozen=True)
class ViewResume:
    """Where a view's finished passes are saved (``store``, under the two keys) and, from an interrupted
    run, taken back from (``swept``, ``checked``: the saved items, None where that pass must run)."""

    store: PartialStore
    sweep_key: str
    check_key: str
    swept: Path | None = None
    checked: Path | None = None


@dataclass(frozen=True)
class ViewTask:
    """One view of one pass (:func:`sweep_view`, :func:`check_view`): picklable, for Ray tasks.

    ``cameras`` holds the view's and its sources' cameras, so a task reads no model."""

    workspace: DenseWorkspace
    plan: ViewPlan
    options: TorchDepthOptions
    cameras: dict[int, ViewCamera]
    resume: ViewResume | None = None


@dataclass(frozen=True)
class SweepOutcome:
    """What the sweep of one view measured (its depth map is in the workspace)."""

    textured: float
    sharpness: float
    seconds: float
    reused: bool = False


@dataclass(frozen=True)
class CheckOutcome:
    """What the consistency check of one view kept."""

    valid: float
    megapixels: float
    written: bool
    consistency_s: float
    normals_and_write_s: float
    reused: bool = False


def _save_pass(store: PartialStore, key: str, maps: dict[str, Path], outcome: SweepOutcome | CheckOutcome) -> None:
    """Save a view's finished pass: its maps (``{name in the item: map}``) and its outcome (less ``reused``)."""
    document = {k: v for k, v in asdict(outcome).items() if k != "reused"}
    store.save({key: {**maps, OUTCOME_JSON: json.dumps(document).encode()}})


def _saved_outcome(item: Path) -> dict:
    """A saved pass's outcome, marked as reused."""
    return {**json.loads((item / OUTCOME_JSON).read_text(encoding="utf-8")), "reused": True}


def sweep_view(task: ViewTask) -> SweepOutcome:
    """First pass, one view: the plane sweep against its sources, written as its photometric depth map."""
    device = resolve_device(task.options.device)
    plan, cameras, resume = task.plan, task.cameras, task.resume
    photometric = {"photometric.bin": task.workspace.depth_path(plan.name, "photometric")}
    if resume is not None and resume.swept is not None:
        restore(resume.swept, photometric)
        return SweepOutcome(**_saved_outcome(resume.swept))
    with _threads(task.options.num_threads), torch.no_grad():
        begin = time.perf_counter()
        ref = _view(cameras[plan.image_id], task.workspace, device)
        result = sweep(ref, [_view(cameras[s], task.workspace, device) for s in plan.sources], *plan.depth_range,
                       task.options)
        write_map(photometric["photometric.bin"], result.depth.cpu().numpy())
        # Scored inside a margin: the undistorter's blank last row and column would dominate a flat image's score.
        sharpness = laplacian_variance((ref.gray[4:-4, 4:-4] * 255).byte().cpu().numpy())
        outcome = SweepOutcome(float(result.textured.float().mean()), float(sharpness), time.perf_counter() - begin)
    if resume is not None:
        _save_pass(resume.store, resume.sweep_key, photometric, outcome)
    return outcome


def check_view(task: ViewTask) -> CheckOutcome:
    """Second pass, one view: keep the depths its sources agree with, add normals, write the geometric maps."""
    device = resolve_device(task.options.device)
    plan, options, cameras, resume = task.plan, task.options, task.cameras, task.resume
    # Named apart in the partial area: the depth and the normal map have the same file name in their folders.
    maps = {"depth.bin": task.workspace.depth_path(plan.name), "normal.bin": task.workspace.normal_path(plan.name)}
    if resume is not None and resume.checked is not None:
        outcome = CheckOutcome(**_saved_outcome(resume.checked))
        restore(resume.checked, maps if outcome.written else {})
        return outcome
    with _threads(options.num_threads), torch.no_grad():
        begin = time.perf_counter()
        ref = _posed(cameras[plan.image_id], task.workspace, device)
        sources = [_posed(cameras[s], task.workspace, device) for s in plan.sources
                   if task.workspace.depth_path(cameras[s].name, "photometric").exists()]
        agree = consistent_views(ref, sources, options.max_reproj_px, options.max_rel_depth)
        depth = torch.where(agree >= options.min_consistent, ref.depth, 0.0)
        checked = time.perf_counter()
        points = ref.pixel_rays().view(3, *depth.shape) * depth[None]
        normal, defined = plane_normals(points, depth > 0, options.normal_window)
        depth = torch.where(defined, depth, 0.0)
        valid = float((depth > 0).float().mean())
        if valid > 0:
            write_map(maps["depth.bin"], depth.cpu().numpy())
            write_map(maps["normal.bin"], (normal * defined[..., None]).cpu().numpy())
        outcome = CheckOutcome(valid, depth.numel() / 1e6, valid > 0, checked - begin, time.perf_counter() - checked)
    if resume is not None:
        _save_pass(resume.store, resume.check_key, maps if outcome.written else {}, outcome)
    return outcome


def _camera_json(camera: ViewCamera) -> dict:
    """A camera as exact JSON numbers (an array's ``str`` rounds), for item keys."""
    return {"name": camera.name, "K": camera.K.tolist(), "R": camera.R.tolist(), "t": camera.t.tolist()}


def _resumes(workspace: DenseWorkspace, plans: list[ViewPlan], cameras: dict[int, ViewCamera],
             store: PartialStore) -> dict[int, ViewResume]:
    """Each planned view's keys in ``store`` and what an interrupted run saved of it (module docstring)."""
    images = {i: file_digest(workspace.images_dir / camera.name) for i, camera in cameras.items()}
    sweep_keys = {plan.image_id: digest("sweep", asdict(plan), [(_camera_json(cameras[i]), images[i])
                                                              for i in (plan.image_id, *plan.sources)])
                  for plan in plans}
    saved = store.index()
    resumes = {}
    for plan in plans:
        # A source without a plan has no sweep, and the check reads none for it.
        check_key = digest("check", sweep_keys[plan.image_id], [sweep_keys.get(s) for s in plan.sources])
        resumes[plan.image_id] = ViewResume(store, sweep_keys[plan.image_id], check_key,
                                            saved.get(sweep_keys[plan.image_id]), saved.get(check_key))
    return resumes


def torch_depth_maps(workspace: DenseWorkspace, plans: list[ViewPlan], options: TorchDepthOptions,
                     partial_dir: Path | None = None) -> DepthMaps:
    """Depth and normal maps for every planned view, written as ``<image>.geometric.bin``.

    Two passes, each a view at a time through :func:`core.fanout.fan_out` (Ray tasks on
    the Ray executor, a GPU each where the cluster has them): the sweep of every view, then,
    once every photometric map exists, the consistency check of each against its sources'.
    The photometric maps are removed at the end: fusion reads the geometric ones.
    ``partial_dir``: the partial area each finished pass is saved to and a rerun takes it back from (module
    docstring); the caller removes it once the outputs are in place.
    """
    model = workspace.model()
    needed = sorted({i for plan in plans for i in (plan.image_id, *plan.sources)})
    cameras = {i: ViewCamera.of(model, i) for i in needed}
    resumes: dict[int, ViewResume] = {}
    if partial_dir is not None:  # the device too: CUDA's sums need not match the CPU's
        store = PartialStore.open(partial_dir, options.model_dump(mode="json"), str(resolve_device(options.device)))
        resumes = _resumes(workspace, plans, cameras, store)
    tasks = [ViewTask(workspace, plan, options, {i: cameras[i] for i in (plan.image_id, *plan.sources)},
                      resumes.get(plan.image_id)) for plan in plans]
    swept = fan_out(sweep_view, tasks, num_gpus=1.0, name="depth-sweep")
    checked = fan_out(check_view, tasks, num_gpus=1.0, name="depth-check")
    for plan in plans:
        workspace.depth_path(plan.name, "photometric").unlink(missing_ok=True)
    median_sharpness = float(np.median([outcome.sharpness for outcome in swept])) or 1.0
    report = DepthMaps("torch", str(resolve_device(options.device)), [],
                       reused=sum(outcome.reused for outcome in [*swept, *checked]))
    for plan, sweep_outcome, check in zip(plans, swept, checked, strict=True):
        report.qualities.append(ViewQuality(plan.name, sweep_outcome.textured, check.valid,
                                            sweep_outcome.sharpness / median_sharpness))
        report.megapixels += check.megapixels
        if check.written:
            report.written.append(plan.name)
    report.timings_s = {"sweep": round(sum(o.seconds for o in swept), 3),
                        "consistency": round(sum(o.consistency_s for o in checked), 3),
                        "normals_and_write": round(sum(o.normals_and_write_s for o in checked), 3)}
    return report

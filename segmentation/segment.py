"""The segmentation stage: images → per-image mask, grid and width features, plus ``stats.json``.

``segment(images, out_dir, config) -> out_dir`` runs, per image, the chain of seed 002:
grid CNN over tiles (``tiling``) → grid filters, Otsu in the AOI, pixel filters
(``refine``) → skeleton (``skeleton``) → width feature pairs (``widths``), and writes
the files of CONTRACTS.md "Per-image segmentation outputs" (``io``). ``mode="otsu"`` is
the baseline without the network: Otsu on the whole image, then the same pixel filters.

An input folder is scanned for images; a file that cannot be decoded is listed in
``stats.json`` under ``skipped`` and the others go on. A single explicit file that
cannot be decoded is a :class:`UserError`. Images whose three outputs already exist
are not computed again unless ``overwrite`` (per-item resume, as hloc does). The pipeline
writes into a fresh folder and so overwrites; it resumes from a partial area instead
(:mod:`core.partial`): finished images are saved there a batch at a time, and a rerun after
a kill copies them back instead of segmenting them again.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal

import cv2
import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field
from tqdm import tqdm

from core.atomic import write_json_atomic
from core.errors import UserError
from core.fanout import fan_out, in_ray_task
from core.images import imread
from core.partial import ItemFiles, PartialStore, digest, file_digest, restore
from core.workspace import STATS_JSON
from segmentation.io import FEATURES_SCHEMA, IMAGE_SUFFIXES, read_gray, write_features, write_grid, write_mask
from segmentation.model import STRIDE, GridNet, fuse_for_inference, load_checkpoint, native_input_px, resolve_device
from segmentation.refine import JointLine, RefineConfig, otsu_in_aoi, pixel_filter, refine
from segmentation.skeleton import Segment, skeleton_segments
from segmentation.tiling import DEFAULT_PATCH_PX, FLIP_AVERAGE_ABOVE, GridGeometry, image_grid, predict_grid
from segmentation.widths import WidthConfig, WidthPair, width_pairs

#: The shipped CPU model (see ``segmentation/weights/MODEL_CARD.md``).
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "gridnet_cpu.pt"
STATS_SCHEMA = "towerscan.segmentation-stats/1"
PARTIAL_BATCH = 16
"""Images saved to the partial area at a time: a kill loses at most this many (seconds each with the CNN)."""
ROW_JSON = "row.json"
"""A saved image's ``per_image`` row of ``stats.json``, beside its three outputs in the partial area."""


class SegmentConfig(BaseModel):
    """How images are segmented: the network and its tiling, the refinement, the skeleton and the widths."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: Literal["cnn", "otsu"] = "cnn"
    """``cnn``: the grid CNN and the refinement of seed 002; ``otsu``: the baseline, Otsu over the whole
    image (no network)."""
    weights: Path = DEFAULT_WEIGHTS
    """A checkpoint of ``towerscan train``; default the shipped CPU model."""
    patch_px: tuple[Annotated[int, Field(gt=0)], Annotated[int, Field(gt=0)]] = DEFAULT_PATCH_PX
    batch_size: Annotated[int, Field(ge=1)] = 8
    device: str = "auto"
    flip_average_above: Annotated[float, Field(ge=0)] | None = FLIP_AVERAGE_ABOVE
    """Patches whose CNN grid reaches this confidence get the mean grid of the patch and its three flips,
    a steadier confidence (the quay-wall test tiles: grid AP 0.780 → 0.805; ``tiling.predict_grid``);
    null: never, 0: every patch (4× the network's time)."""
    refine: RefineConfig = RefineConfig()
    widths: WidthConfig = WidthConfig()
    min_spur_px: Annotated[float, Field(ge=0)] = 10.0
    border_px: Annotated[int, Field(ge=0)] = 20
    """Skeleton trimming at the image border (seed 000: 20 px)."""


def collect_images(images: list[Path] | Path) -> tuple[list[Path], bool]:
    """(image files, whether a single file was named explicitly); duplicate stems are an error."""
    if isinstance(images, (str, Path)):
        path = Path(images)
        if path.is_dir():
            files = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise UserError(f"{path}: no image files ({', '.join(IMAGE_SUFFIXES)})")
            explicit = False
        elif path.is_file():
            files, explicit = [path], True
        else:
            raise UserError(f"{path}: no such file or folder")
    else:
        files, explicit = [Path(p) for p in images], False
        for p in files:
            if not p.is_file():
                raise UserError(f"{p}: no such file")
    stems: dict[str, Path] = {}
    for p in files:
        if p.stem in stems:
            raise UserError(f"{p}: same stem {p.stem!r} as {stems[p.stem]} (outputs would collide)")
        stems[p.stem] = p
    return files, explicit


def _require_weights(config: SegmentConfig) -> None:
    """A missing checkpoint is the user's error, reported before any image is read."""
    if config.mode == "cnn" and not Path(config.weights).exists():
        raise UserError(f"{config.weights}: model weights not found")


def _model_info(config: SegmentConfig) -> tuple[GridNet | None, dict]:
    if config.mode == "otsu":
        return None, {"name": "otsu-baseline", "version": "1"}
    _require_weights(config)
    model, meta = load_checkpoint(config.weights)
    digest = hashlib.sha256(Path(config.weights).read_bytes()).hexdigest()[:12]
    c = model.config
    return fuse_for_inference(model), {
        "name": f"gridnet-w{c.width:g}-{c.input_px[0]}x{c.input_px[1]}",
        "version": digest,
        "trained_epoch": meta.get("epoch"),
    }


def features_document(
    image: Path,
    shape: tuple[int, int],
    geometry: GridGeometry,
    model: dict,
    segments: list[Segment],
    pairs: list[list[WidthPair]],
    lines: list[JointLine] | None = None,
) -> dict:
    """The ``towerscan.features/1`` document; pixel coordinates are COLMAP's (pixel centre at +0.5).

    ``lines``: the joint and formwork lines the refinement cut out (the ``lines`` key, beside the contract's:
    where a line runs on, the projection's joint test sees no end)."""
    return {
        "schema": FEATURES_SCHEMA,
        "image": image.name,
        "width_px": int(shape[1]),
        "height_px": int(shape[0]),
        "grid": geometry.to_json(),
        "model": model,
        "segments": [
            {
                "id": i,
                "skeleton_px": [[float(c) + 0.5, float(r) + 0.5] for r, c in seg.pixels],
                "length_px": round(seg.length_px, 3),
                "pairs": [p.to_json() for p in seg_pairs],
            }
            for i, (seg, seg_pairs) in enumerate(zip(segments, pairs, strict=True))
        ],
        "lines": [line.to_json() for line in lines or []],
    }


def segment_image(
    gray: np.ndarray, model: GridNet | None, config: SegmentConfig, device: str | torch.device = "cpu"
) -> tuple[np.ndarray, GridGeometry, np.ndarray, list[Segment], list[list[WidthPair]], dict, list[JointLine]]:
    """One image → (probabilities per cell, geometry, mask, segments, pairs, per-image stats, joint lines)."""
    if model is None:
        # Baseline: the AOI is the whole image; the grid (native cells) just reports where the mask fell.
        cols, rows = (v // STRIDE for v in native_input_px(config.patch_px))
        geometry = image_grid(gray.shape[1], gray.shape[0], config.patch_px, (cols, rows))
        raw, thresholds = otsu_in_aoi(gray, np.ones(gray.shape, bool), config.refine)
        mask = pixel_filter(raw, config.refine)
        probs = geometry.labels_from_mask(mask).astype(np.float32)
        stats = {"otsu_thresholds": thresholds, "crack_px": int(mask.sum())}
        lines = []
    else:
        probs, geometry = predict_grid(model, gray, config.patch_px, config.batch_size, device,
                                     config.flip_average_above)
        mask, stats, lines = refine(gray, probs, geometry, config.refine)
    segments = skeleton_segments(mask, config.min_spur_px, config.border_px)
    widths = width_pairs(gray, mask, segments, config.widths)
    stats.update(segments=len(segments), pairs=sum(len(p) for p in widths.pairs), **widths.stats())
    return probs, geometry, mask, segments, widths.pairs, stats, lines


def _reused_row(name: str, mask_path: Path, features_path: Path) -> dict:
    """Per-image statistics of outputs left by an earlier run, read back so ``stats.json`` covers every image."""
    mask = imread(mask_path, cv2.IMREAD_GRAYSCALE)
    segments = json.loads(features_path.read_text())["segments"]
    return {
        "image": name,
        "reused": True,
        "crack_px": int(np.count_nonzero(mask > 127)) if mask is not None else 0,
        "segments": len(segments),
        "pairs": sum(len(seg["pairs"]) for seg in segments),
    }


@dataclass(frozen=True)
class SegmentBatch:
    """Images one worker segments into ``out_dir`` (see :func:`segment_batch`)."""

    files: list[Path]
    out_dir: Path
    config: SegmentConfig
    explicit: bool = False
    overwrite: bool = False
    progress: bool = True
    partial: PartialStore | None = None
    """Where finished images are saved, ``partial_batch`` at a time, and taken back from (None: nowhere)."""
    partial_batch: int = PARTIAL_BATCH


@dataclass
class BatchResult:
    """What :func:`segment_batch` did: the model it used, a row per segmented or reused image, the
    undecodable images, and how many images came from an interrupted run's partial area."""

    model: dict
    per_image: list[dict] = field(default_factory=list)
    skipped: list[dict] = field(default_factory=list)
    reused: list[str] = field(default_factory=list)
    resumed: int = 0


def segment_batch(batch: SegmentBatch) -> BatchResult:
    """Segment ``batch.files`` into ``batch.out_dir``: the per-image work of :func:`segment`.

    A module-level function of one argument, so that :func:`core.fanout.fan_out` can run
    batches as Ray tasks; each loads the model once.
    """
    config, out_dir = batch.config, batch.out_dir
    model, model_json = _model_info(config)
    device = resolve_device(config.device)
    result = BatchResult(model_json)
    saved = batch.partial.index() if batch.partial is not None else {}
    pending: dict[str, ItemFiles] = {}
    for path in tqdm(batch.files, desc="segment", unit="img", disable=None if batch.progress else True):
        outputs = [out_dir / f"{path.stem}{s}" for s in (".mask.png", ".grid.png", ".features.json")]
        if not batch.overwrite and all(p.exists() for p in outputs):
            result.reused.append(path.name)
            result.per_image.append(_reused_row(path.name, outputs[0], outputs[2]))
            continue
        # The name too: features.json records it, so the same pixels under another name are another item.
        key = digest(path.name, file_digest(path)) if batch.partial is not None else ""
        if key in saved:
            restore(saved[key], {p.name: p for p in outputs})
            result.per_image.append(json.loads((saved[key] / ROW_JSON).read_text(encoding="utf-8")))
            result.resumed += 1
            continue
        t0 = time.monotonic()
        try:
            gray = read_gray(path)
        except UserError as e:
            if batch.explicit:
                raise
            result.skipped.append({"image": path.name, "error": str(e)})
            continue
        probs, geometry, mask, segments, pairs, stats, lines = segment_image(gray, model, config, device)
        write_mask(outputs[0], mask)
        write_grid(outputs[1], probs)
        write_features(outputs[2], features_document(path, gray.shape, geometry, model_json, segments, pairs, lines))
        row = {"image": path.name, **stats, "seconds": round(time.monotonic() - t0, 3)}
        result.per_image.append(row)
        if batch.partial is not None:
            pending[key] = {**{p.name: p for p in outputs}, ROW_JSON: json.dumps(row).encode()}
            if len(pending) == batch.partial_batch:
                batch.partial.save(pending)
                pending = {}
    if batch.partial is not None:
        batch.partial.save(pending)
    return result


def segment(images: list[Path] | Path, out_dir: Path, config: SegmentConfig | None = None,
            images_per_task: int = 16, overwrite: bool = False, progress: bool = True,
            partial_dir: Path | None = None, partial_batch: int = PARTIAL_BATCH) -> Path:
    """Segment images (a folder, one file, or a list of files) into ``out_dir``; returns ``out_dir``.

    ``overwrite``: recompute images whose outputs exist (else they are reused); ``progress``: a bar.
    ``partial_dir``: the partial area (:mod:`core.partial`) finished images are saved to, ``partial_batch`` at a
    time, and that a rerun takes them back from (``stats.json`` ``reused_items``); the caller removes it once
    the outputs are in place.

    In a Ray task (the Ray executor's segmentation stage) the images go out as Ray tasks of
    ``images_per_task`` each, which asks for a GPU where the cluster has one; elsewhere they
    run here. The outputs are the same files either way.
    """
    config = config or SegmentConfig()
    out_dir = Path(out_dir)
    files, explicit = collect_images(images)
    _require_weights(config)
    started = time.monotonic()
    partial = None
    if partial_dir is not None:  # the weights' content decides every image as much as the options do
        weights = file_digest(config.weights) if config.mode == "cnn" else None
        partial = PartialStore.open(partial_dir, config.model_dump(mode="json"), weights)
    per_task = images_per_task if in_ray_task() else max(1, len(files))
    batches = [SegmentBatch(files[i:i + per_task], out_dir, config, explicit, overwrite, progress, partial,
                            partial_batch) for i in range(0, len(files), per_task)]
    results = fan_out(segment_batch, batches, num_gpus=1.0 if config.mode == "cnn" else 0.0, name="segment")
    per_image = [row for result in results for row in result.per_image]
    skipped = [row for result in results for row in result.skipped]
    reused = [name for result in results for name in result.reused]
    stats_doc = {
        "schema": STATS_SCHEMA,
        "images": len(per_image),
        "model": results[0].model,  # every batch loads the same weights (collect_images gives at least one)
        "mode": config.mode,
        "computed": len(per_image) - len(reused),
        "thresholds": {
            "grid": [config.refine.grid_threshold, config.refine.grid_low_threshold],
            "otsu": {r["image"]: r["otsu_thresholds"] for r in per_image if "otsu_thresholds" in r},
        },
        "cracks_px": int(sum(r["crack_px"] for r in per_image)),
        "per_image": per_image,
        "skipped": skipped,
        "reused": reused,
        "reused_items": sum(result.resumed for result in results),
        "config": config.model_dump(mode="json"),
        "timings_s": {"total": round(time.monotonic() - started, 3)},
    }
    write_json_atomic(out_dir / STATS_JSON, stats_doc)
    return out_dir

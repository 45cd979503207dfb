"""Training samples for the grid CNN: images with grid labels, a fixed 6:2:2 split, augmentation.

Two label sources (CONTRACTS.md, "Tiling"):
- YOLO boxes (the quay-wall set): a cell is crack if its centre lies in a box;
- pixel masks (simulator truth, CrackForest for evaluation): a cell is crack if any
  crack pixel falls in it.

A training image is fed whole at its own resolution (its sides cropped to multiples
of 16), so its grid cell is 16 original pixels — the scale of the native-resolution
model on a 341×227 patch (16.2 px cells). The network is fully convolutional and its
attention is global over however many cells there are, so sizes may differ between
images; a batch groups images of one size.
"""

from __future__ import annotations

import random
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from core.images import imread
from segmentation.io import IMAGE_SUFFIXES, read_gray
from segmentation.model import STRIDE
from segmentation.tiling import GridGeometry


@dataclass(frozen=True)
class Sample:
    """One training image and where its labels come from (exactly one of ``mask``/``boxes``)."""

    image: Path
    mask: Path | None = None
    boxes: Path | None = None

    @property
    def source(self) -> str:
        """Dataset name used for split stratification and reports (the folder above ``images/``)."""
        return self.image.parent.parent.name


def read_yolo_boxes(path: Path, width: int, height: int) -> np.ndarray:
    """YOLO ``class cx cy w h`` (fractions) → (n, 4) boxes x0, y0, x1, y1 in continuous pixels."""
    rows = [line.split() for line in Path(path).read_text().splitlines() if line.strip()]
    if not rows:
        return np.zeros((0, 4))
    b = np.array([[float(v) for v in r[1:5]] for r in rows])
    cx, cy, bw, bh = b[:, 0] * width, b[:, 1] * height, b[:, 2] * width, b[:, 3] * height
    return np.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], axis=1)


def yolo_samples(root: Path) -> list[Sample]:
    """``root/images/*.jpg`` with ``root/labels/<stem>.txt`` (an image without a label file is all background)."""
    images = sorted(p for p in (Path(root) / "images").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    return [Sample(image=p, boxes=Path(root) / "labels" / f"{p.stem}.txt") for p in images]


def mask_samples(root: Path) -> list[Sample]:
    """``root/images/<stem>.*`` with ``root/masks/<stem>.png`` (255 = crack)."""
    images = sorted(p for p in (Path(root) / "images").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    return [Sample(image=p, mask=Path(root) / "masks" / f"{p.stem}.png") for p in images]


def split(
    samples: Sequence[Sample], seed: int = 0, ratios: tuple[int, int, int] = (6, 2, 2)
) -> dict[str, list[Sample]]:
    """Train/val/test split 6:2:2 (seed 002), shuffled with a fixed seed, per source so each set sees every site."""
    out: dict[str, list[Sample]] = {"train": [], "val": [], "test": []}
    for source in sorted({s.source for s in samples}):
        group = sorted((s for s in samples if s.source == source), key=lambda s: s.image.name)
        random.Random(f"{seed}:{source}").shuffle(group)
        n_val = round(len(group) * ratios[1] / sum(ratios))
        n_test = round(len(group) * ratios[2] / sum(ratios))
        out["test"] += group[:n_test]
        out["val"] += group[n_test : n_test + n_val]
        out["train"] += group[n_test + n_val :]
    return out


def load_sample(sample: Sample) -> tuple[np.ndarray, np.ndarray]:
    """(gray float32 H×W in [0, 1] cropped to multiples of 16, grid labels float32 H/16 × W/16)."""
    gray = read_gray(sample.image)
    h, w = (gray.shape[0] // STRIDE) * STRIDE, (gray.shape[1] // STRIDE) * STRIDE
    geometry = GridGeometry(rows=h // STRIDE, cols=w // STRIDE, cell_px=(float(STRIDE), float(STRIDE)))
    if sample.mask is not None:
        mask = imread(sample.mask, cv2.IMREAD_GRAYSCALE)
        labels = geometry.labels_from_mask(mask[:h, :w] > 127)
    else:
        full_h, full_w = gray.shape
        boxes = read_yolo_boxes(sample.boxes, full_w, full_h) if sample.boxes and sample.boxes.exists() else []
        labels = geometry.labels_from_boxes(np.asarray(boxes))
    return gray[:h, :w], labels.astype(np.float32)


def augment(gray: np.ndarray, labels: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Geometric moves that keep cells aligned (flips, quarter turns) and photometric jitter.

    Towers show cracks in every direction but the quay-wall cracks are mostly vertical
    (k1), hence the quarter turns; brightness, contrast, gamma and noise stand in for
    the exposure range of a UAV flight.
    """
    if rng.random() < 0.5:
        gray, labels = gray[:, ::-1], labels[:, ::-1]
    if rng.random() < 0.5:
        gray, labels = gray[::-1], labels[::-1]
    if gray.shape[0] == gray.shape[1] and rng.random() < 0.5:
        gray, labels = np.rot90(gray), np.rot90(labels)
    gray = np.clip(gray, 0, 1) ** rng.uniform(0.7, 1.4)
    gray = (gray - gray.mean()) * rng.uniform(0.7, 1.3) + gray.mean() + rng.uniform(-0.15, 0.15)
    gray = gray + rng.normal(0, rng.uniform(0, 0.03), gray.shape)
    return np.ascontiguousarray(np.clip(gray, 0, 1), np.float32), np.ascontiguousarray(labels)


class GridDataset:
    """Loads every sample once (the sets are small) and yields batches of same-sized tensors."""

    def __init__(
        self,
        samples: Sequence[Sample],
        train: bool,
        seed: int = 0,
        crop_px: int | None = None,
        epoch_size: int | None = None,
        box_share: float | None = None,
    ) -> None:
        """``crop_px`` (training): random square crops on the cell raster — on 2 CPU cores a
        fwd+bwd pass costs ≈ 0.6 s per 336×224 patch at width 0.125, and the network is
        memory-bound, so time goes with pixels. ``epoch_size``: draw that many samples per epoch.
        ``box_share``: that fraction of each epoch's draws comes from the box-labelled samples
        and the rest from the mask-labelled ones, with repeats where a group is too small —
        the quay-wall set is a tenth of the images, so plain draws let the simulator's
        tight mask labels set what "crack cell" means on real walls too."""
        self.items = [load_sample(s) for s in samples]
        self.is_box = np.array([s.boxes is not None for s in samples], bool)
        self.train = train
        self.crop_px = crop_px
        self.epoch_size = epoch_size
        self.box_share = box_share
        self.rng = np.random.default_rng(seed)

    @property
    def draws_per_epoch(self) -> int:
        """How many samples one training epoch yields."""
        if self.box_share is None:
            return min(self.epoch_size or len(self.items), len(self.items))
        return self.epoch_size or len(self.items)

    def _draw(self) -> np.ndarray:
        """Indices of one epoch's samples (a repeat is a fresh crop and augmentation of the same image)."""
        if self.box_share is None:
            return self.rng.permutation(len(self.items))[: self.epoch_size]
        n_box = round(self.draws_per_epoch * self.box_share)
        order = []
        for group, count in ((np.flatnonzero(self.is_box), n_box),
                             (np.flatnonzero(~self.is_box), self.draws_per_epoch - n_box)):
            if not count:
                continue
            if not len(group):
                raise ValueError("box_share needs both box-labelled and mask-labelled samples")
            # Whole passes over the group, then a partial one: each image is drawn
            # ⌊count/len⌋ or ⌈count/len⌉ times, none left out by chance.
            passes, rest = divmod(count, len(group))
            order += [self.rng.permutation(group) for _ in range(passes)]
            if rest:
                order.append(self.rng.choice(group, rest, replace=False))
        return self.rng.permutation(np.concatenate(order))

    def _crop(self, gray: np.ndarray, labels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cells = self.crop_px // STRIDE
        rows, cols = labels.shape
        r = int(self.rng.integers(0, max(rows - cells, 0) + 1))
        c = int(self.rng.integers(0, max(cols - cells, 0) + 1))
        return (
            gray[r * STRIDE : (r + cells) * STRIDE, c * STRIDE : (c + cells) * STRIDE],
            labels[r : r + cells, c : c + cells],
        )

    def __len__(self) -> int:
        return len(self.items)

    def batches(self, batch_size: int) -> Iterator[tuple[torch.Tensor, torch.Tensor]]:
        """(images b×1×H×W, labels b×1×H/16×W/16); shuffled and augmented when training."""
        order = self._draw() if self.train else np.arange(len(self.items))
        pairs = [self.items[i] for i in order]
        if self.train and self.crop_px:
            pairs = [self._crop(*p) for p in pairs]
        by_shape: dict[tuple[int, int], list[int]] = {}
        for k, (g, _) in enumerate(pairs):
            by_shape.setdefault(g.shape, []).append(k)
        chunks = [idx[k : k + batch_size] for idx in by_shape.values() for k in range(0, len(idx), batch_size)]
        if self.train:
            self.rng.shuffle(chunks)
        for chunk in chunks:
            batch = [pairs[k] for k in chunk]
            if self.train:
                batch = [augment(g, lab, self.rng) for g, lab in batch]
            yield (
                torch.from_numpy(np.stack([g for g, _ in batch]))[:, None],
                torch.from_numpy(np.stack([lab for _, lab in batch]))[:, None],
            )

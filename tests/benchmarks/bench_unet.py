"""Benchmark: the shipped grid-CNN chain against a pixel U-Net of its size, trained here on the same data.

Issue #6 asks for the two side by side, in one run, with both models' F1. The U-Net
(``bench_seg.UNet``, the base whose parameter count is nearest the grid CNN's) is trained
in this run for ``--minutes`` on the training split (``segmentation.data.split``, seed 0,
as the grid CNN's) of the simulator sources given with ``--masks``: random 160 px crops,
flips and quarter turns, BCE + soft Dice on its per-pixel probabilities, Adam with a
cosine decay over the time budget. The quay-wall images have boxes, not pixel masks, so
the U-Net cannot use them. Then both are scored on CrackForest (never trained on; pixel
F1 with 2-px tolerance and strict, counts summed over the set; the U-Net's mask is its
probability ≥ 0.5) and timed on the 20-MP image of ``bench_seg.py``.

usage: python tests/benchmarks/bench_unet.py OUT.json --masks DIR [DIR ...] --crackforest DIR
       [--minutes 25] [--threads 2]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_seg import UNet, crackforest_f1, synthetic_image, unet_seconds  # noqa: E402

from core.atomic import write_json_atomic  # noqa: E402
from segmentation.data import mask_samples, split  # noqa: E402
from segmentation.io import IMAGE_SUFFIXES, read_gray  # noqa: E402
from segmentation.metrics import Counts, pixel_counts  # noqa: E402
from segmentation.model import count_parameters, load_checkpoint  # noqa: E402
from segmentation.segment import DEFAULT_WEIGHTS  # noqa: E402

CROP_PX, BATCH, PEAK_LR = 160, 16, 1e-3


def load_pairs(roots: list[Path]) -> list[tuple[np.ndarray, np.ndarray]]:
    """(gray, crack mask) of the training split of the mask sources."""
    samples = split([s for root in roots for s in mask_samples(root)])["train"]
    return [(read_gray(s.image), cv2.imread(str(s.mask), cv2.IMREAD_GRAYSCALE) > 127) for s in samples]


def batch(pairs: list[tuple[np.ndarray, np.ndarray]], rng: np.random.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """A batch of random crops (padded by reflection where an image is smaller), flipped and turned at random."""
    grays, masks = [], []
    for k in rng.integers(0, len(pairs), BATCH):
        gray, mask = pairs[int(k)]
        pad = (max(0, CROP_PX - gray.shape[0]), max(0, CROP_PX - gray.shape[1]))
        if any(pad):
            gray = cv2.copyMakeBorder(gray, 0, pad[0], 0, pad[1], cv2.BORDER_REFLECT_101)
            mask = cv2.copyMakeBorder(mask.astype(np.uint8), 0, pad[0], 0, pad[1], cv2.BORDER_REFLECT_101) > 0
        y, x = rng.integers(0, gray.shape[0] - CROP_PX + 1), rng.integers(0, gray.shape[1] - CROP_PX + 1)
        g, m = gray[y:y + CROP_PX, x:x + CROP_PX], mask[y:y + CROP_PX, x:x + CROP_PX]
        turns, flip = int(rng.integers(0, 4)), bool(rng.integers(0, 2))
        g, m = np.rot90(g, turns), np.rot90(m, turns)
        if flip:
            g, m = g[:, ::-1], m[:, ::-1]
        grays.append(g.copy())
        masks.append(m.copy())
    return torch.from_numpy(np.stack(grays))[:, None], torch.from_numpy(np.stack(masks).astype(np.float32))[:, None]


def train_unet(model: nn.Module, pairs: list[tuple[np.ndarray, np.ndarray]], minutes: float) -> dict:
    """Train for ``minutes`` of wall time; returns steps and the last losses."""
    rng = np.random.default_rng(0)
    optimiser = torch.optim.Adam(model.parameters(), lr=PEAK_LR)
    start, steps, losses = time.monotonic(), 0, []
    budget = minutes * 60.0
    model.train()
    while (elapsed := time.monotonic() - start) < budget:
        for group in optimiser.param_groups:
            group["lr"] = PEAK_LR * 0.5 * (1.0 + math.cos(math.pi * elapsed / budget))
        x, y = batch(pairs, rng)
        p = model(x).clamp(1e-6, 1 - 1e-6)
        bce = nn.functional.binary_cross_entropy(p, y)
        soft_dice = 1.0 - (2.0 * (p * y).sum() + 1.0) / (p.sum() + y.sum() + 1.0)
        loss = bce + soft_dice
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()
        steps += 1
        losses.append(float(loss.detach()))
        if steps % 200 == 0:
            print(f"unet step {steps}: loss {np.mean(losses[-200:]):.4f}, {elapsed / 60:.1f} min", flush=True)
    return {"steps": steps, "minutes": minutes, "final_loss": float(np.mean(losses[-200:])) if losses else None}


@torch.inference_mode()
def unet_f1(model: nn.Module, root: Path) -> dict:
    """The U-Net's pixel F1 on ``root/images`` against ``root/masks/<stem>.png``, counts summed over the set."""
    model.eval()
    tolerant, strict = Counts(), Counts()
    for path in sorted(p for p in (root / "images").iterdir() if p.suffix.lower() in IMAGE_SUFFIXES):
        gray = read_gray(path)
        h, w = gray.shape
        padded = cv2.copyMakeBorder(gray, 0, -h % 16, 0, -w % 16, cv2.BORDER_REFLECT_101)
        pred = model(torch.from_numpy(padded)[None, None])[0, 0, :h, :w].numpy() >= 0.5
        truth = cv2.imread(str(root / "masks" / f"{path.stem}.png"), cv2.IMREAD_GRAYSCALE) > 127
        tolerant += pixel_counts(pred, truth, 2.0)
        strict += pixel_counts(pred, truth)
    return {"pixel_f1_tol2": tolerant.scores()["f1"], "pixel_f1_strict": strict.scores()["f1"],
            "tolerant": tolerant.scores()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", type=Path)
    ap.add_argument("--masks", type=Path, nargs="+", required=True, help="simulator training sources (images/, masks/)")
    ap.add_argument("--crackforest", type=Path, required=True)
    ap.add_argument("--minutes", type=float, default=25.0)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.manual_seed(0)
    torch.set_num_threads(args.threads)
    grid, _ = load_checkpoint(DEFAULT_WEIGHTS)
    n_params = count_parameters(grid)
    base = min(range(4, 17), key=lambda b: abs(count_parameters(UNet(b)) - n_params))
    unet = UNet(base)
    pairs = load_pairs(args.masks)
    print(f"U-Net base {base}, {count_parameters(unet)} parameters; {len(pairs)} training images", flush=True)
    training = train_unet(unet, pairs, args.minutes)
    gray = synthetic_image()
    result = {
        "grid_cnn": {"params": n_params, "crackforest": crackforest_f1(args.crackforest)["cnn"]},
        "unet": {"params": count_parameters(unet), "base": base, "training": training,
                 "crackforest": unet_f1(unet, args.crackforest), "s_per_20mp": unet_seconds(unet, gray)},
        "threads": args.threads,
    }
    for name in ("grid_cnn", "unet"):
        cf = result[name]["crackforest"]
        print(f"{name:9s} params {result[name]['params']:8d}  CrackForest pixel F1 tol-2 {cf['pixel_f1_tol2']:.3f}"
              f"  strict {cf['pixel_f1_strict']:.3f}")
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

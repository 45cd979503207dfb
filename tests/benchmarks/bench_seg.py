"""Benchmark: seconds per 20-MP image (5456×3632, seed 002's camera) for the shipped grid CNN, on this machine.

Side by side, in the same run and on the same image: the whole segmentation chain
(CNN + refinement + skeleton + widths), and a pixel-level U-Net of about the same
parameter count, run over the same image in 512×512 tiles (untrained: only its time is
comparable; ``bench_unet.py`` trains one and scores both). With ``--crackforest DIR`` it
also scores the shipped chain and the Otsu baseline on that set (pixel F1, 2-px tolerance,
counts summed over the set).

usage: python tests/benchmarks/bench_seg.py [OUT.json] [--crackforest DIR] [--threads N]
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from torch import nn

from core.atomic import write_json_atomic
from segmentation.metrics import evaluate_seg
from segmentation.model import count_parameters, fuse_for_inference, load_checkpoint
from segmentation.segment import DEFAULT_WEIGHTS, SegmentConfig, segment, segment_image
from segmentation.tiling import predict_grid

WIDTH, HEIGHT = 5456, 3632


class UNet(nn.Module):
    """Plain U-Net (Ronneberger et al. 2015): 4 poolings, two 3×3 conv-BN-ReLU per level, one logit per pixel."""

    def __init__(self, base: int) -> None:
        super().__init__()

        def block(a: int, b: int) -> nn.Sequential:
            return nn.Sequential(
                nn.Conv2d(a, b, 3, padding=1, bias=False),
                nn.BatchNorm2d(b),
                nn.ReLU(inplace=True),
                nn.Conv2d(b, b, 3, padding=1, bias=False),
                nn.BatchNorm2d(b),
                nn.ReLU(inplace=True),
            )

        ch = [base * 2**i for i in range(5)]
        self.down = nn.ModuleList([block(1, ch[0])] + [block(ch[i], ch[i + 1]) for i in range(4)])
        self.up = nn.ModuleList([nn.ConvTranspose2d(ch[i + 1], ch[i], 2, 2) for i in range(4)])
        self.dec = nn.ModuleList([block(2 * ch[i], ch[i]) for i in range(4)])
        self.out = nn.Conv2d(ch[0], 1, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        skips = []
        for i, d in enumerate(self.down):
            x = d(x if i == 0 else nn.functional.max_pool2d(x, 2))
            skips.append(x)
        for i in reversed(range(4)):
            x = self.dec[i](torch.cat([self.up[i](x), skips[i]], 1))
        return torch.sigmoid(self.out(x))


def synthetic_image(seed: int = 0) -> np.ndarray:
    """A 20-MP gray concrete-like surface with a few dark cracks and a horizontal joint."""
    rng = np.random.default_rng(seed)
    gray = cv2.GaussianBlur(rng.normal(0.6, 0.05, (HEIGHT, WIDTH)).astype(np.float32), (0, 0), 1.2)
    for _ in range(6):
        x = np.cumsum(rng.normal(0, 3, 400)) + rng.uniform(500, WIDTH - 500)
        y = np.linspace(rng.uniform(0, HEIGHT / 2), rng.uniform(HEIGHT / 2, HEIGHT), 400)
        cv2.polylines(gray, [np.stack([x, y], 1).astype(np.int32)], False, 0.3, int(rng.integers(2, 6)))
    gray[HEIGHT // 2 : HEIGHT // 2 + 6] = 0.35
    return np.clip(gray, 0, 1)


def time_best(fn, repeats: int = 2) -> float:
    best = math.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


@torch.inference_mode()
def unet_seconds(model: nn.Module, gray: np.ndarray, tile: int = 512, batch: int = 4) -> float:
    model = model.eval().to(memory_format=torch.channels_last)
    h, w = gray.shape
    padded = cv2.copyMakeBorder(gray, 0, -h % tile, 0, -w % tile, cv2.BORDER_REFLECT_101)
    tiles = [padded[y : y + tile, x : x + tile] for y in range(0, h, tile) for x in range(0, w, tile)]

    def run() -> None:
        for i in range(0, len(tiles), batch):
            x = torch.from_numpy(np.stack(tiles[i : i + batch]))[:, None].contiguous(memory_format=torch.channels_last)
            model(x)

    return time_best(run, repeats=1)


def crackforest_f1(root: Path) -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for mode in ("cnn", "otsu"):
            d = segment(root / "images", Path(tmp) / mode, SegmentConfig(mode=mode), progress=False)
            r = evaluate_seg(d, root / "masks")
            out[mode] = {
                "pixel_f1_tol2": r["pixel"]["tolerant"]["f1"],
                "pixel_f1_strict": r["pixel"]["strict"]["f1"],
                "grid_ap": r["grid"]["ap"],
            }
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("out", nargs="?", type=Path, default=Path("bench_seg.json"))
    ap.add_argument("--crackforest", type=Path)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    gray = synthetic_image()
    model, _ = load_checkpoint(DEFAULT_WEIGHTS)
    fused = fuse_for_inference(copy.deepcopy(model))
    grid_cnn_raw = time_best(lambda: predict_grid(model, gray))
    grid_cnn = time_best(lambda: predict_grid(fused, gray))
    config = SegmentConfig()
    grid_cnn_gated = time_best(lambda: predict_grid(fused, gray, flip_average_above=config.flip_average_above))
    grid_cnn_every = time_best(lambda: predict_grid(fused, gray, flip_average_above=0.0), repeats=1)
    chain = time_best(lambda: segment_image(gray, fused, config), repeats=1)
    n_params = count_parameters(model)
    base = min(range(4, 17), key=lambda b: abs(count_parameters(UNet(b)) - n_params))
    unet = UNet(base)
    rows = [
        {
            "model": f"gridnet w{model.config.width:g} {model.config.input_px} (BN kept)",
            "params": n_params,
            "s_per_20mp": grid_cnn_raw,
        },
        {
            "model": f"gridnet w{model.config.width:g} {model.config.input_px} (BN folded)",
            "params": n_params,
            "s_per_20mp": grid_cnn,
        },
        {
            "model": f"gridnet BN folded, flip average above {config.flip_average_above:g} (default)",
            "params": n_params,
            "s_per_20mp": grid_cnn_gated,
        },
        {"model": "gridnet BN folded, flip average on every patch", "params": n_params, "s_per_20mp": grid_cnn_every},
        {"model": "gridnet chain (default): CNN + refine + skeleton + widths", "params": n_params, "s_per_20mp": chain},
        {
            "model": f"pixel U-Net base {base} (512 px tiles)",
            "params": count_parameters(unet),
            "s_per_20mp": unet_seconds(unet, gray),
        },
    ]
    result = {"image_px": [WIDTH, HEIGHT], "threads": args.threads, "rows": rows}
    if args.crackforest:
        result["crackforest"] = crackforest_f1(args.crackforest)
    print(f"{'model':58s} {'params':>10s} {'s / 20 MP':>10s}")
    for r in rows:
        print(f"{r['model']:58s} {r['params']:10d} {r['s_per_20mp']:10.2f}")
    if args.crackforest:
        print(json.dumps(result["crackforest"], indent=1))
    write_json_atomic(args.out, result)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

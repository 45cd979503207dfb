"""Train the grid CNN (seed 002, "Training"): Focal + Dice loss, Adam, warm-up + cosine, EMA, best on validation.

Schedule (seed 002): the learning rate rises linearly from 0 to ``lr`` (1e-4) over the
first 5 epochs, then follows a cosine down to 0.001 % of ``lr`` at the last epoch; it is
set every step, so the warm-up is smooth within an epoch. An exponential moving
average of the weights (BN statistics included) is what gets validated and saved;
the checkpoint with the best validation grid AP is kept. ``last.pt`` holds the whole
training state after every epoch, so a stopped run resumes where it stopped.

Usage: ``python -m segmentation.train --quaywall DIR/h1 DIR/k1 -o runs/cpu``.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch.optim.swa_utils import AveragedModel

from core.atomic import atomic_path, write_json_atomic
from segmentation.data import GridDataset, mask_samples, split, yolo_samples
from segmentation.metrics import average_precision, dice
from segmentation.model import (
    GridNet,
    GridNetConfig,
    load_checkpoint,
    native_input_px,
    resolve_device,
    save_checkpoint,
)
from segmentation.tiling import DEFAULT_PATCH_PX


@dataclass(kw_only=True)
class TrainConfig:
    """Options of one training run (all saved in the checkpoint and the report)."""

    out_dir: Path
    yolo_roots: list[Path] = field(default_factory=list)
    """YOLO roots (``images/``, ``labels/``): box labels, e.g. the quay-wall sites."""
    mask_roots: list[Path] = field(default_factory=list)
    """Mask roots (``images/``, ``masks/``): pixel labels, e.g. simulator training patches."""
    width: float = 0.125
    native: bool = True
    """Native-resolution model input (the patch rounded down to multiples of 16) instead of the seed's 496×304."""
    epochs: int = 100
    batch_size: int = 16
    crop_px: int | None = None
    """Random training crops of this side (multiple of 16); None trains on whole images."""
    epoch_size: int | None = None
    """Training samples drawn per epoch; None = all."""
    box_share: float | None = None
    """Fraction of each epoch's draws taken from the box-labelled (quay-wall) samples; None = plain draws."""
    lr: float = 1e-4
    warmup_epochs: int = 5
    final_lr_fraction: float = 1e-5
    """Cosine floor as a fraction of ``lr``: seed 002's 0.001 %."""
    ema_decay: float = 0.999
    ema_tau: float = 200.0
    """EMA decay ramps up as decay·(1 − exp(−updates/tau)) so early averages are not stuck at the random init."""
    focal_alpha: float = 0.25
    focal_gamma: float = 2.0
    seed: int = 0
    device: str = "auto"
    threads: int | None = None
    init_weights: Path | None = None
    """Start from these weights (a ``save_checkpoint`` file of the same architecture) instead of random ones."""
    max_minutes: float | None = None
    """Stop (resumably) after the epoch that crosses this wall-clock budget."""


def focal_dice_loss(
    logits: torch.Tensor, target: torch.Tensor, alpha: float = 0.25, gamma: float = 2.0
) -> torch.Tensor:
    """Focal loss (Lin et al. 2017) plus soft Dice loss, as seed 002 pairs them.

    Focal: −α_t (1 − p_t)^γ log p_t averaged over cells — it mines hard cells. Dice:
    1 − (2 Σ p·y + 1) / (Σ p + Σ y + 1) over the batch — it weighs the crack area as a
    whole, so rare positives are not drowned by background cells.
    """
    p = torch.sigmoid(logits)
    ce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    p_t = p * target + (1 - p) * (1 - target)
    alpha_t = alpha * target + (1 - alpha) * (1 - target)
    focal = (alpha_t * (1 - p_t) ** gamma * ce).mean()
    soft_dice = 1 - (2 * (p * target).sum() + 1) / (p.sum() + target.sum() + 1)
    return focal + soft_dice


def learning_rate(epoch: float, config: TrainConfig) -> float:
    """Seed 002 schedule at a fractional epoch: linear warm-up, then cosine to ``final_lr_fraction``·lr."""
    if epoch < config.warmup_epochs:
        return config.lr * epoch / config.warmup_epochs
    span = max(config.epochs - config.warmup_epochs, 1)
    t = min((epoch - config.warmup_epochs) / span, 1.0)
    floor = config.lr * config.final_lr_fraction
    return floor + (config.lr - floor) * 0.5 * (1 + math.cos(math.pi * t))


def make_ema(model: GridNet, config: TrainConfig) -> AveragedModel:
    """EMA of parameters and buffers with a ramped decay (YOLOv5's ModelEMA behaviour)."""

    def avg(avg_p: torch.Tensor, p: torch.Tensor, n: torch.Tensor) -> torch.Tensor:
        d = config.ema_decay * (1 - math.exp(-float(n) / config.ema_tau))
        return d * avg_p + (1 - d) * p

    return AveragedModel(model, avg_fn=avg, use_buffers=True)


@torch.inference_mode()
def evaluate(model: torch.nn.Module, sets: dict[str, GridDataset], device: torch.device) -> dict:
    """Grid AP and Dice (threshold 0.5) over every cell of the validation sets pooled, and AP per source.

    The pooled AP picks the checkpoint; the per-source APs show what a mixed run trades
    (the quay-wall images are a tenth of the cells).
    """
    model.eval()
    scores: dict[str, np.ndarray] = {}
    labels: dict[str, np.ndarray] = {}
    for source, data in sets.items():
        parts = [
            (torch.sigmoid(model.logits(x.to(device))).cpu().numpy().ravel(), y.numpy().ravel() > 0.5)
            for x, y in data.batches(16)
        ]
        scores[source] = np.concatenate([p for p, _ in parts])
        labels[source] = np.concatenate([t for _, t in parts])
    s, y = np.concatenate(list(scores.values())), np.concatenate(list(labels.values()))
    return {
        "ap": average_precision(s, y),
        "dice": dice(s >= 0.5, y),
        "ap_by_source": {k: average_precision(scores[k], labels[k]) for k in sorted(sets)},
    }


def _datasets(config: TrainConfig, out: Path) -> tuple[dict[str, list], GridDataset, dict[str, GridDataset]]:
    """The split (recorded in ``split.json``), the training set, and a validation set per source."""
    samples = [s for r in config.yolo_roots for s in yolo_samples(r)] + [
        s for r in config.mask_roots for s in mask_samples(r)
    ]
    if not samples:
        raise ValueError("no training samples: give yolo_roots and/or mask_roots")
    sets = split(samples, seed=config.seed)
    write_json_atomic(out / "split.json", {k: [str(s.image) for s in v] for k, v in sets.items()})
    train_set = GridDataset(sets["train"], True, config.seed, config.crop_px, config.epoch_size, config.box_share)
    val_sets = {
        source: GridDataset([v for v in sets["val"] if v.source == source], train=False)
        for source in sorted({v.source for v in sets["val"]})
    }
    return sets, train_set, val_sets


def _new_model(config: TrainConfig, device: torch.device) -> GridNet:
    """The network to train: the configured width and input, from ``init_weights`` when given."""
    input_px = native_input_px(DEFAULT_PATCH_PX) if config.native else GridNetConfig().input_px
    model = GridNet(GridNetConfig(width=config.width, input_px=input_px))
    if config.init_weights:
        model.load_state_dict(load_checkpoint(config.init_weights)[0].state_dict())
    return model.to(device)


def _train_epoch(model: GridNet, ema: AveragedModel, optimizer: torch.optim.Optimizer, train_set: GridDataset,
                 epoch: int, config: TrainConfig, device: torch.device) -> float:
    """One pass over the epoch's draws (cosine learning rate per step, EMA after each); the mean loss."""
    model.train()
    steps_per_epoch = max(1, math.ceil(train_set.draws_per_epoch / config.batch_size))
    losses = []
    for step, (x, y) in enumerate(train_set.batches(config.batch_size)):
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(epoch + step / steps_per_epoch, config)
        loss = focal_dice_loss(model.logits(x.to(device)), y.to(device), config.focal_alpha, config.focal_gamma)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        ema.update_parameters(model)
        losses.append(loss.item())
    return float(np.mean(losses))


def train(config: TrainConfig, resume: bool = True) -> Path:
    """Run (or resume) training; returns the path of the best EMA checkpoint (``best.pt``)."""
    out = Path(config.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    device = resolve_device(config.device)
    sets, train_set, val_sets = _datasets(config, out)
    model = _new_model(config, device)
    ema = make_ema(model, config)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    start_epoch, best_ap, history = 0, -1.0, []
    last_path = out / "last.pt"
    if resume and last_path.exists():
        state = torch.load(last_path, map_location=device, weights_only=False)
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        optimizer.load_state_dict(state["optimizer"])
        start_epoch, best_ap, history = state["epoch"], state["best_ap"], state["history"]
    started = time.monotonic()
    for epoch in range(start_epoch, config.epochs):
        loss = _train_epoch(model, ema, optimizer, train_set, epoch, config, device)
        val = evaluate(ema.module, val_sets, device)
        history.append({"epoch": epoch + 1, "loss": loss, "val_ap": val["ap"], "val_dice": val["dice"],
                        "val_ap_by_source": val["ap_by_source"], "lr": optimizer.param_groups[0]["lr"],
                        "elapsed_s": time.monotonic() - started})
        print(json.dumps(history[-1]), flush=True)
        if val["ap"] > best_ap:
            best_ap = val["ap"]
            save_checkpoint(out / "best.pt", ema.module, {"epoch": epoch + 1, "val": val, "train": _jsonable(config)})
        with atomic_path(last_path) as tmp:
            torch.save({"model": model.state_dict(), "ema": ema.state_dict(), "optimizer": optimizer.state_dict(),
                        "epoch": epoch + 1, "best_ap": best_ap, "history": history}, tmp)
        if config.max_minutes and time.monotonic() - started > 60 * config.max_minutes:
            break
    report = {"config": _jsonable(config), "samples": {k: len(v) for k, v in sets.items()}, "history": history,
              "best_val_ap": best_ap}
    write_json_atomic(out / "train_report.json", report)
    return out / "best.pt"


def _jsonable(config: TrainConfig) -> dict:
    return json.loads(json.dumps(asdict(config), default=str))


def main(argv: list[str] | None = None) -> None:
    """Command-line entry (the lead wires ``towerscan train`` to :func:`train`)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("-o", "--out", type=Path, required=True)
    ap.add_argument("--quaywall", "--yolo", dest="yolo", type=Path, nargs="*", default=[])
    ap.add_argument("--masks", type=Path, nargs="*", default=[])
    for name in ("width", "lr", "ema_decay", "ema_tau", "max_minutes", "box_share"):
        ap.add_argument(f"--{name.replace('_', '-')}", type=float, default=None)
    for name in ("epochs", "batch_size", "crop_px", "epoch_size", "warmup_epochs", "seed", "threads"):
        ap.add_argument(f"--{name.replace('_', '-')}", type=int, default=None)
    ap.add_argument("--device", default="auto")
    ap.add_argument("--init-weights", type=Path, default=None)
    ap.add_argument("--seed-input", dest="native", action="store_false", help="seed's 496×304 input instead of native")
    ap.add_argument("--fresh", action="store_true", help="ignore last.pt and start again")
    args = ap.parse_args(argv)
    given = {k: v for k, v in vars(args).items() if v is not None and k not in ("out", "yolo", "masks", "fresh")}
    config = TrainConfig(out_dir=args.out, yolo_roots=args.yolo, mask_roots=args.masks, **given)
    print(train(config, resume=not args.fresh))


if __name__ == "__main__":
    main()

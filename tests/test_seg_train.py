"""Training pieces: labels from boxes and masks, the 6:2:2 split, loss, schedule, a resumable tiny run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from segmentation.data import GridDataset, Sample, load_sample, mask_samples, split, yolo_samples
from segmentation.model import load_checkpoint
from segmentation.train import TrainConfig, focal_dice_loss, learning_rate, train
from tests.test_seg_widths import draw_crack


def make_mask_root(root: Path, n: int = 10, size: int = 64) -> Path:
    for d in ("images", "masks"):
        (root / d).mkdir(parents=True)
    for i in range(n):
        gray = draw_crack(3, shape=(size, size), seed=i, curve=4.0)
        if i % 3 == 0:
            gray = np.full_like(gray, 0.7)  # some images without a crack
        cv2.imwrite(str(root / "images" / f"s{i}.png"), np.round(gray * 255).astype(np.uint8))
        cv2.imwrite(str(root / "masks" / f"s{i}.png"), np.where(gray < 0.47, 255, 0).astype(np.uint8))
    return root


def test_box_labels_use_cell_centres(tmp_path):
    (tmp_path / "q" / "images").mkdir(parents=True)
    (tmp_path / "q" / "labels").mkdir()
    cv2.imwrite(str(tmp_path / "q" / "images" / "a.jpg"), np.full((64, 48), 90, np.uint8))
    # Box x 0–20, y 0–64 px: it contains the centres of column 0 (x = 8) only.
    (tmp_path / "q" / "labels" / "a.txt").write_text("0 0.208333 0.5 0.416667 1.0\r\n")
    (sample,) = yolo_samples(tmp_path / "q")
    gray, labels = load_sample(sample)
    assert gray.shape == (64, 48) and labels.shape == (4, 3)
    assert labels[:, 0].all() and not labels[:, 1:].any()


def test_mask_labels_any_pixel(tmp_path):
    root = make_mask_root(tmp_path / "m", n=2)
    gray, labels = load_sample(mask_samples(root)[1])
    mask = cv2.imread(str(root / "masks" / "s1.png"), 0) > 0
    assert labels.sum() == len({(r // 16, c // 16) for r, c in np.argwhere(mask)})


def test_split_is_6_2_2_fixed_and_disjoint():
    samples = [Sample(image=Path(f"/d/site{s}/images/{i}.jpg")) for s in "ab" for i in range(50)]
    a, b = split(samples, seed=0), split(samples, seed=0)
    assert {k: len(v) for k, v in a.items()} == {"train": 60, "val": 20, "test": 20}
    assert a == b and split(samples, seed=1) != a
    names = [s.image for v in a.values() for s in v]
    assert len(set(names)) == 100
    assert sum(s.source == "sitea" for s in a["test"]) == 10  # each site split on its own


def test_focal_dice_loss_prefers_the_right_answer():
    target = torch.tensor([[[[1.0, 0.0], [0.0, 0.0]]]])
    good = focal_dice_loss(torch.tensor([[[[6.0, -6.0], [-6.0, -6.0]]]]), target)
    bad = focal_dice_loss(torch.tensor([[[[-6.0, 6.0], [6.0, 6.0]]]]), target)
    assert float(good) < 0.05 < 1.0 < float(bad)


def test_learning_rate_schedule_of_the_seed():
    c = TrainConfig(out_dir=Path("."), epochs=100, lr=1e-4, warmup_epochs=5)
    assert learning_rate(0, c) == 0.0
    assert learning_rate(2.5, c) == pytest.approx(5e-5)
    assert learning_rate(5, c) == pytest.approx(1e-4)
    assert learning_rate(52.5, c) == pytest.approx(1e-9 + (1e-4 - 1e-9) * 0.5 * (1 + math.cos(math.pi / 2)))
    assert learning_rate(100, c) == pytest.approx(1e-9)  # 0.001 % of 1e-4


def test_augmentation_and_crops_keep_labels_on_the_crack(tmp_path):
    root = make_mask_root(tmp_path / "m", n=2, size=64)
    for crop in (None, 32):
        check_labels_follow_crack(GridDataset(mask_samples(root)[1:], train=True, seed=0, crop_px=crop))


def check_labels_follow_crack(data: GridDataset) -> None:
    seen_crack = 0
    for _ in range(8):
        (x, y) = next(data.batches(1))
        dark = torch.nn.functional.avg_pool2d((x < x.mean() - 0.15).float(), 16) > 0
        assert bool((dark <= (y > 0)).all())  # every cell with crack pixels is still labelled
        seen_crack += int(dark.any())
    assert seen_crack > 0


def test_crops_stay_on_the_cell_raster(tmp_path):
    root = make_mask_root(tmp_path / "m", n=4, size=64)
    data = GridDataset(mask_samples(root), train=True, seed=0, crop_px=32, epoch_size=3)
    batches = list(data.batches(2))
    assert sum(len(x) for x, _ in batches) == 3
    for x, y in batches:
        assert x.shape[2:] == (32, 32) and y.shape[2:] == (2, 2)
    full = {tuple(map(int, lab.shape)) for _, lab in (load_sample(s) for s in mask_samples(root))}
    assert full == {(4, 4)}


def make_box_root(root: Path, n: int = 3, size: int = 64) -> Path:
    for d in ("images", "labels"):
        (root / d).mkdir(parents=True)
    for i in range(n):
        cv2.imwrite(str(root / "images" / f"b{i}.jpg"), np.full((size, size), 90 + i, np.uint8))
        (root / "labels" / f"b{i}.txt").write_text("0 0.5 0.5 0.5 0.5\n")
    return root


def test_box_share_sets_the_mix_of_each_epoch(tmp_path):
    boxes = yolo_samples(make_box_root(tmp_path / "q", n=3))
    masks = mask_samples(make_mask_root(tmp_path / "m", n=12))
    data = GridDataset(boxes + masks, train=True, seed=0, epoch_size=20, box_share=0.5)
    assert data.draws_per_epoch == 20
    for _ in range(3):
        drawn = data._draw()
        assert len(drawn) == 20 and data.is_box[drawn].sum() == 10  # 3 box images repeated to fill half
        assert set(np.bincount(drawn[data.is_box[drawn]])) <= {3, 4}  # whole passes, none left out
        assert len(set(drawn[~data.is_box[drawn]])) == 10  # 12 mask images: no repeats needed
    assert sum(len(x) for x, _ in data.batches(4)) == 20  # repeats are yielded, not folded
    plain = GridDataset(boxes + masks, train=True, seed=0, epoch_size=20)
    assert plain.draws_per_epoch == 15 and sorted(plain._draw()) == list(range(15))
    with pytest.raises(ValueError, match="both"):
        GridDataset(masks, train=True, seed=0, box_share=0.5)._draw()


def test_tiny_training_run_resumes(tmp_path):
    root = make_mask_root(tmp_path / "m")
    config = TrainConfig(
        out_dir=tmp_path / "run",
        mask_roots=[root],
        width=0.125,
        epochs=1,
        batch_size=4,
        warmup_epochs=1,
        lr=1e-3,
        threads=2,
    )
    best = train(config)
    assert json.loads((tmp_path / "run" / "train_report.json").read_text())["samples"] == {
        "train": 6,
        "val": 2,
        "test": 2,
    }
    config.epochs = 2
    train(config)
    history = json.loads((tmp_path / "run" / "train_report.json").read_text())["history"]
    assert [h["epoch"] for h in history] == [1, 2]  # epoch 1 was not run again
    model, meta = load_checkpoint(best)
    assert meta["epoch"] in (1, 2) and model.config.width == 0.125

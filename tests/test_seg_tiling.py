"""Tiling in original pixels (CONTRACTS.md "Tiling"), batched inference, stitching, grid labels."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from segmentation.model import GridNet, GridNetConfig, load_checkpoint
from segmentation.segment import DEFAULT_WEIGHTS
from segmentation.tiling import GridGeometry, image_grid, predict_grid, tile_origins


def test_seed_image_gives_16_by_16_patches():
    origins = tile_origins(5456, 3632, (341, 227))
    assert len(origins) == 256 and origins[-1] == (15 * 341, 15 * 227)
    g = image_grid(5456, 3632, (341, 227), (21, 14))
    assert (g.rows, g.cols) == (224, 336)  # exact: no float round-up at the border
    assert g.cell_px == (341 / 21, 227 / 14)


def test_smaller_image_gives_fewer_padded_patches():
    assert len(tile_origins(480, 320, (341, 227))) == 4
    g = image_grid(480, 320, (341, 227), (21, 14))
    assert (g.rows, g.cols) == (20, 30)  # cells in the padding only are dropped


def test_stitched_grid_equals_patch_by_patch_inference():
    torch.manual_seed(0)
    model = GridNet(GridNetConfig(width=0.125, input_px=(336, 224))).eval()
    rng = np.random.default_rng(0)
    gray = rng.random((454, 682), dtype=np.float32)  # exactly 2×2 patches
    probs, geometry = predict_grid(model, gray, (341, 227), batch_size=3)
    assert probs.shape == (28, 42) == (geometry.rows, geometry.cols)
    patch = cv2.resize(gray[227:454, 341:682], (336, 224), interpolation=cv2.INTER_CUBIC)
    with torch.inference_mode():
        expected = model(torch.from_numpy(patch)[None, None])[0, 0].numpy()
    assert np.allclose(probs[14:, 21:], expected, atol=1e-5)


def test_flip_average_is_the_mean_over_the_flipped_images():
    model = load_checkpoint(DEFAULT_WEIGHTS)[0].float().eval()
    rng = np.random.default_rng(1)
    gray = rng.random((454, 682), dtype=np.float32)  # whole patches: no padding to flip with it
    plain = predict_grid(model, gray)[0]
    flips = [predict_grid(model, np.ascontiguousarray(gray[:, ::-1]))[0][:, ::-1],
             predict_grid(model, np.ascontiguousarray(gray[::-1]))[0][::-1],
             predict_grid(model, np.ascontiguousarray(gray[::-1, ::-1]))[0][::-1, ::-1]]
    averaged = predict_grid(model, gray, flip_average_above=0.0)[0]
    assert np.allclose(averaged, np.mean([plain, *flips], axis=0), atol=1e-5)
    assert not np.allclose(averaged, plain, atol=1e-3)  # the network is not symmetric
    small = rng.random((256, 256), dtype=np.float32)  # padded: the flips keep the cells in place
    assert predict_grid(model, small, flip_average_above=0.0)[0].shape == predict_grid(model, small)[0].shape


def test_flip_average_only_where_a_patch_reaches_the_gate():
    model = load_checkpoint(DEFAULT_WEIGHTS)[0].float().eval()
    gray = np.random.default_rng(2).random((454, 682), dtype=np.float32)
    plain, every = predict_grid(model, gray)[0], predict_grid(model, gray, flip_average_above=0.0)[0]
    patch_max = plain.reshape(2, 14, 2, 21).max(axis=(1, 3))  # 2 × 2 patches of 14 × 21 cells
    gate = float(np.median(patch_max))
    gated = predict_grid(model, gray, flip_average_above=gate)[0]
    for row in range(2):
        for col in range(2):
            cells = np.s_[row * 14 : (row + 1) * 14, col * 21 : (col + 1) * 21]
            expected = every[cells] if patch_max[row, col] >= gate else plain[cells]
            assert np.allclose(gated[cells], expected, atol=1e-6)
    assert 0 < (patch_max >= gate).sum() < 4
    assert np.array_equal(predict_grid(model, gray, flip_average_above=2.0)[0], plain)


def test_one_pixel_wide_image():
    model = GridNet(GridNetConfig(width=0.125, input_px=(336, 224))).eval()
    probs, geometry = predict_grid(model, np.full((300, 1), 0.5, np.float32))
    assert probs.shape == (geometry.rows, geometry.cols) == (19, 1)


def test_grid_labels_from_mask_and_boxes():
    g = GridGeometry(rows=4, cols=4, cell_px=(10.0, 10.0))
    mask = np.zeros((40, 40), bool)
    mask[25, 5] = True  # pixel centre (5.5, 25.5) → cell row 2, col 0
    labels = g.labels_from_mask(mask)
    assert labels.sum() == 1 and labels[2, 0]
    boxes = np.array([[0.0, 0.0, 16.0, 14.0]])  # contains centres (5, 5) and (15, 5) only
    assert np.argwhere(g.labels_from_boxes(boxes)).tolist() == [[0, 0], [0, 1]]
    painted = g.to_pixels(labels, 40, 40)
    assert painted[20:30, 0:10].all() and painted.sum() == 100

"""The segmentation stage: outputs per CONTRACTS.md, awkward inputs, the Otsu baseline, resume."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.errors import UserError
from segmentation.segment import DEFAULT_WEIGHTS, SegmentConfig, segment
from tests.contracts import assert_conforms
from tests.test_seg_widths import draw_crack


@pytest.fixture
def images(tmp_path: Path) -> Path:
    d = tmp_path / "images"
    d.mkdir()
    cv2.imwrite(str(d / "crack.png"), np.round(draw_crack(4, shape=(240, 360)) * 255).astype(np.uint8))
    tiff = np.round(draw_crack(6, shape=(200, 240), seed=3) * 65535).astype(np.uint16)
    cv2.imwrite(str(d / "deep.tif"), tiff)
    cv2.imwrite(str(d / "sliver.png"), np.full((50, 1), 128, np.uint8))
    (d / "broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 this is not a JPEG")
    (d / "empty.jpg").write_bytes(b"")
    return d


def test_otsu_baseline_outputs_and_awkward_inputs(images, tmp_path):
    out = segment(images, tmp_path / "out", SegmentConfig(mode="otsu"), progress=False)
    stats = json.loads((out / "stats.json").read_text())
    assert stats["images"] == 3
    assert sorted(s["image"] for s in stats["skipped"]) == ["broken.jpg", "empty.jpg"]
    mask = cv2.imread(str(out / "crack.mask.png"), cv2.IMREAD_UNCHANGED)
    assert mask.dtype == np.uint8 and mask.shape == (240, 360) and set(np.unique(mask)) == {0, 255}
    truth = draw_crack(4, shape=(240, 360)) < 0.47
    assert (mask[truth] == 255).mean() > 0.9
    doc = json.loads((out / "crack.features.json").read_text())
    grid = cv2.imread(str(out / "crack.grid.png"), cv2.IMREAD_UNCHANGED)
    assert grid.dtype == np.uint16 and grid.shape == (doc["grid"]["rows"], doc["grid"]["cols"])
    assert len(doc["segments"]) == 1
    widths = [p["width_px"] for p in doc["segments"][0]["pairs"]]
    assert np.median(widths) == pytest.approx(4.0, abs=0.3)
    deep = json.loads((out / "deep.features.json").read_text())
    assert np.median([p["width_px"] for s in deep["segments"] for p in s["pairs"]]) == pytest.approx(6.0, abs=0.3)
    sliver = json.loads((out / "sliver.features.json").read_text())
    assert (sliver["width_px"], sliver["height_px"], sliver["segments"]) == (1, 50, [])
    assert_conforms(*out.glob("*.features.json"))


def test_shipped_model_runs_and_resumes(images, tmp_path):
    config = SegmentConfig()
    assert DEFAULT_WEIGHTS.exists() and DEFAULT_WEIGHTS.stat().st_size < 5_000_000
    out = segment([images / "crack.png", images / "sliver.png"], tmp_path / "out", config, progress=False)
    doc = json.loads((out / "crack.features.json").read_text())
    assert doc["model"]["name"].startswith("gridnet-") and doc["grid"]["cell_px"] == [341 / 21, 227 / 14]
    grid = cv2.imread(str(out / "crack.grid.png"), cv2.IMREAD_UNCHANGED)
    assert grid.shape == (15, 23)  # 240×360 image: 15 rows, 23 columns of 16.2 px cells
    assert_conforms(out / "crack.features.json", out / "sliver.features.json")
    first = json.loads((out / "stats.json").read_text())["per_image"][0]
    again = json.loads((segment(images / "crack.png", out, config, progress=False) / "stats.json").read_text())
    assert again["reused"] == ["crack.png"] and again["computed"] == 0 and again["images"] == 1
    assert again["cracks_px"] == first["crack_px"] and again["per_image"][0]["pairs"] == first["pairs"]


def test_single_corrupt_file_is_a_user_error(images, tmp_path):
    with pytest.raises(UserError, match="broken.jpg"):
        segment(images / "broken.jpg", tmp_path / "out", SegmentConfig(mode="otsu"), progress=False)


def test_same_stem_twice_is_an_error(images, tmp_path):
    other = tmp_path / "other"
    other.mkdir()
    cv2.imwrite(str(other / "crack.jpg"), np.full((20, 20), 100, np.uint8))
    with pytest.raises(UserError, match="same stem"):
        segment([images / "crack.png", other / "crack.jpg"], tmp_path / "out", SegmentConfig(mode="otsu"))


def test_missing_input_is_a_user_error(tmp_path):
    with pytest.raises(UserError, match="nowhere"):
        segment(tmp_path / "nowhere", tmp_path / "out")

"""Grid AP (VOC all points), Dice, pixel P/R/F1 strict and 2-px tolerant, evaluate_seg on a stage output;
joint false cracks and width error against simulated truth (issue #6)."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from core.errors import UserError
from flightplan.plan import write_plan
from flightplan.planner import make_plan
from flightplan.spec import load_inspection_spec
from geometry.optics import project
from segmentation.io import FEATURES_SCHEMA, write_features, write_grid, write_mask
from segmentation.metrics import (
    Counts,
    average_precision,
    dice,
    evaluate_seg,
    joint_false_cracks,
    pixel_counts,
    true_widths_at,
    width_pairs_against_truth,
    width_summary,
)
from segmentation.segment import SegmentConfig, segment
from segmentation.tiling import image_grid
from simulator.cracks import build_crack
from simulator.joint_masks import read_truth_cameras, write_seg_truth
from simulator.render import Renderer
from simulator.scene import inspected_areas, load_scene, stain_area
from simulator.simulate import simulate
from tests.fixtures import TOWER
from tests.test_seg_widths import draw_crack


def test_average_precision_by_hand():
    # Ranked: +, −, +, −. PR points (r, p): (0.5, 1), (0.5, 0.5), (1, 2/3), (1, 0.5).
    # All-points VOC: 0.5 × 1 + 0.5 × 2/3.
    assert average_precision([0.9, 0.8, 0.7, 0.6], [1, 0, 1, 0]) == pytest.approx(0.5 + 1 / 3)
    assert average_precision([0.9, 0.8, 0.1], [1, 1, 0]) == pytest.approx(1.0)
    assert average_precision([0.5] * 4, [1, 0, 0, 0]) == pytest.approx(0.25)  # ties: one PR point
    assert np.isnan(average_precision([0.3, 0.2], [0, 0]))


def test_tolerance_counts_near_misses():
    truth = np.zeros((40, 40), bool)
    truth[20, 5:35] = True
    shifted = np.roll(truth, 2, axis=0)
    assert pixel_counts(shifted, truth).scores()["f1"] == 0.0
    assert pixel_counts(shifted, truth, 2.0).scores()["f1"] == pytest.approx(1.0)
    assert pixel_counts(np.roll(truth, 3, axis=0), truth, 2.0).scores()["f1"] == 0.0


def test_f1_comes_from_summed_counts():
    a_truth = np.zeros((10, 10), bool)
    a_truth[:, :5] = True  # 50 truth pixels, all found
    b_truth = np.zeros((10, 10), bool)
    b_truth[0, 0] = True  # 1 truth pixel, missed, 1 false positive
    b_pred = np.zeros((10, 10), bool)
    b_pred[9, 9] = True
    total = Counts()
    total += pixel_counts(a_truth, a_truth)
    total += pixel_counts(b_pred, b_truth)
    assert total.scores()["f1"] == pytest.approx(2 * (50 / 51) * (50 / 51) / (100 / 51))
    assert dice(b_pred, b_truth) == 0.0 and dice(np.zeros(3, bool), np.zeros(3, bool)) == 1.0


def test_evaluate_seg_with_masks_and_boxes(tmp_path):
    images, masks, labels = (tmp_path / n for n in ("images", "masks", "labels"))
    for d in (images, masks, labels):
        d.mkdir()
    for i, w in enumerate((3, 5)):
        gray = draw_crack(w, shape=(240, 320), seed=i)
        cv2.imwrite(str(images / f"im{i}.png"), np.round(gray * 255).astype(np.uint8))
        cv2.imwrite(str(masks / f"im{i}.png"), np.where(gray < 0.47, 255, 0).astype(np.uint8))
        (labels / f"im{i}.txt").write_text("0 0.5 0.5 1.0 1.0\n")  # the whole image is crack
    out = segment(images, tmp_path / "out", SegmentConfig(mode="otsu"), progress=False)
    r = evaluate_seg(out, masks)
    assert r["images"] == 2 and r["missing_truth"] == []
    assert r["pixel"]["tolerant"]["f1"] > 0.9 and r["pixel"]["tolerant"]["f1"] >= r["pixel"]["strict"]["f1"]
    assert r["grid"]["ap"] > 0.8
    boxes = evaluate_seg(out, labels)
    assert "pixel" not in boxes and boxes["grid"]["ap"] == pytest.approx(1.0)


# --- Joint false cracks and width error against simulated truth (issue #6) -------------------------------


def _band(shape: tuple[int, int], rows: slice, cols: slice = slice(None)) -> np.ndarray:
    mask = np.zeros(shape, bool)
    mask[rows, cols] = True
    return mask


def test_joint_false_cracks_by_hand():
    shape = (60, 120)
    joints = _band(shape, slice(28, 34))  # a 6-px horizontal joint band
    none = np.zeros(shape, bool)
    on_joint = _band(shape, slice(29, 32), slice(10, 40))
    assert joint_false_cracks(on_joint, joints, none) == 1
    # A crack crossing the joint is mostly off it (10 of 60 rows within 2 px of the band): not counted,
    # whether it is a true crack or not.
    crossing = _band(shape, slice(0, 60), slice(70, 73))
    assert joint_false_cracks(crossing, joints, none) == 0
    assert joint_false_cracks(crossing, joints, crossing) == 0
    # A true crack running inside the joint, found: not a false crack.
    assert joint_false_cracks(on_joint, joints, on_joint) == 0
    # Two separate detections on the joint, one crossing crack: 2.
    two = on_joint | _band(shape, slice(30, 31), slice(90, 110)) | crossing
    assert joint_false_cracks(two, joints, crossing) == 2
    # Tolerance: a detection 2 px below the band's last row (33) is on it; 3 px and more is not.
    assert joint_false_cracks(_band(shape, slice(35, 36), slice(10, 40)), joints, none, tolerance_px=2.0) == 1
    assert joint_false_cracks(_band(shape, slice(36, 38), slice(10, 40)), joints, none, tolerance_px=2.0) == 0
    # The share is >= fraction: an L of 20 px on the joint and 20 px off it counts at 0.5, not above.
    ell = _band(shape, slice(33, 34), slice(50, 70)) | _band(shape, slice(34, 54), slice(69, 70))
    assert ell.sum() == 40 and joint_false_cracks(ell, joints, none, tolerance_px=0.0) == 1
    assert joint_false_cracks(ell, joints, none, tolerance_px=0.0, fraction=0.51) == 0
    assert joint_false_cracks(on_joint, none, none) == 0


def _width_lines() -> list[dict]:
    # A horizontal truth line at y = 20.5 whose width runs linearly 2 -> 10 px over x = 0.5 .. 80.5,
    # and a thin one (1 px) at y = 60.5.
    return [
        {"crack": "A", "points_px": [[0.5, 20.5], [80.5, 20.5]], "width_px": [2.0, 10.0]},
        {"crack": "B", "points_px": [[0.5, 60.5], [40.5, 60.5], [80.5, 60.5]], "width_px": [1.0, 1.0, 1.0]},
    ]


def test_true_widths_interpolate_along_the_line():
    w = true_widths_at(np.array([[40.5, 20.5], [20.5, 21.5], [60.5, 23.0], [10.5, 60.5], [40.5, 40.5]]),
                       _width_lines(), max_distance_px=2.0)
    # Linear in arc length: 2 + 8 x / 80 (the nearest of the 0.25-px samples is the exact point here).
    assert w[:2] == pytest.approx([6.0, 4.0])
    assert np.isnan(w[2])  # 2.5 px off the line: no truth there
    assert w[3] == pytest.approx(1.0) and np.isnan(w[4])


def _pair(x: float, y: float, width: float) -> dict:
    return {"skeleton_px": [x, y], "edge_px": [[x, y - width / 2], [x, y + width / 2]], "width_px": width,
            "subpixel": True}


def test_width_errors_exact():
    features = {"segments": [
        {"pairs": [_pair(40.5, 20.5, 6.5), _pair(20.5, 21.0, 3.0), _pair(60.5, 20.5, 8.0)]},  # true 6, 4, 8
        {"pairs": [_pair(10.5, 60.5, 1.8), _pair(40.5, 40.5, 5.0)]},  # true 1 (out of range); unmatched
    ]}
    measured, true = width_pairs_against_truth(features, _width_lines())
    assert measured.tolist() == [6.5, 3.0, 8.0, 1.8] and true == pytest.approx([6.0, 4.0, 8.0, 1.0])
    s = width_summary(measured, true)
    # In 2-10 px: errors +0.5, -1.0, 0.0 -> |e| median 0.5, signed median 0.0.
    assert s["width_pairs_matched"] == 3 and s["width_err_px_median"] == pytest.approx(0.5)
    assert s["width_bias_px_median"] == pytest.approx(0.0)
    assert s["width_pairs_matched_all"] == 4 and s["width_err_px_median_all"] == pytest.approx(0.65)
    empty = width_summary(np.array([1.0]), np.array([1.5]))
    assert empty["width_pairs_matched"] == 0 and empty["width_err_px_median"] is None


def _segment_output(out: Path, stem: str, mask: np.ndarray, segments: list[dict]) -> None:
    """A segmentation output folder for one image, written by the stage's own writers."""
    h, w = mask.shape
    geometry = image_grid(w, h, (w, h), (4, 3))
    write_mask(out / f"{stem}.mask.png", mask)
    write_grid(out / f"{stem}.grid.png", geometry.labels_from_mask(mask).astype(float))
    write_features(out / f"{stem}.features.json", {
        "schema": FEATURES_SCHEMA, "image": f"{stem}.jpg", "width_px": w, "height_px": h,
        "grid": geometry.to_json(), "model": {"name": "hand", "version": "1"}, "segments": segments})


def test_evaluate_seg_joint_and_width_figures(tmp_path):
    shape = (100, 120)
    truth = tmp_path / "truth"
    for sub in ("masks", "joints", "widths"):
        (truth / sub).mkdir(parents=True)
    crack = _band(shape, slice(16, 25), slice(0, 81))  # the 2-10 px line A, coarsely
    joints = _band(shape, slice(70, 76))
    out = tmp_path / "out"
    for i in range(2):
        stem = f"im{i}"
        pred = crack | (_band(shape, slice(71, 74), slice(10, 60)) if i == 0 else False)  # one joint false crack
        _segment_output(out, stem, pred, [{"id": 0, "skeleton_px": [], "length_px": 80.0,
                                          "pairs": [_pair(40.5, 20.5, 6.5), _pair(20.5, 21.0, 3.0 + i)]}])
        cv2.imwrite(str(truth / "masks" / f"{stem}.png"), crack.astype(np.uint8) * 255)
        cv2.imwrite(str(truth / "joints" / f"{stem}.png"), joints.astype(np.uint8) * 255)
        doc = {"schema": "towerscan.sim-widths/1", "image": f"{stem}.jpg", "width_px": 120, "height_px": 100,
               "lines": _width_lines()}
        (truth / "widths" / f"{stem}.json").write_text(json.dumps(doc))
    r = evaluate_seg(out, truth / "masks")  # joints/ and widths/ found beside masks/
    assert r["joint_images"] == 2 and r["joint_false_cracks"] == 1 and r["joint_false_cracks_per_10_images"] == 5.0
    assert [row["joint_false_cracks"] for row in r["per_image"]] == [1, 0]
    assert r["joint_flagged_fraction"] == round(3 * 50 / (2 * 6 * 120), 4)  # 3x50 px of 2 images x 6x120
    # Errors 0.5, 1.0 (image 0) and 0.5, 0.0 (image 1): median 0.5 over 4 pairs.
    assert r["width_pairs"] == 4 and r["width_pairs_matched"] == 4 and r["width_err_px_median"] == pytest.approx(0.5)
    # Without that truth the figures are absent, not zero.
    bare = tmp_path / "bare"
    bare.mkdir()
    for i in range(2):
        cv2.imwrite(str(bare / f"im{i}.png"), crack.astype(np.uint8) * 255)
    r = evaluate_seg(out, bare)
    assert not any(k.startswith(("joint_", "width_")) for k in r)
    # Width truth of another image size is an error, not a silent mismatch.
    doc["width_px"] = 64
    (truth / "widths" / "im1.json").write_text(json.dumps(doc))
    with pytest.raises(UserError, match="width truth is 64"):
        evaluate_seg(out, truth / "masks")


def test_width_error_of_segmented_drawn_cracks(tmp_path):
    """The whole chain on drawn cracks of known width: Otsu segmentation, width pairs, error against the line."""
    images, masks, widths = (tmp_path / n for n in ("images", "masks", "widths"))
    for d in (images, masks, widths):
        d.mkdir()
    shape = (200, 240)
    for i, w in enumerate((3, 6)):
        gray = draw_crack(w, shape=shape, seed=i)
        cv2.imwrite(str(images / f"im{i}.png"), np.round(gray * 255).astype(np.uint8))
        cv2.imwrite(str(masks / f"im{i}.png"), np.where(gray < 0.47, 255, 0).astype(np.uint8))
        # draw_crack's centre line, in array coordinates; +0.5 gives COLMAP's pixel-centre convention.
        x = np.linspace(20, shape[1] - 20, 200)
        y = shape[0] / 2 + 15.0 * np.sin(x / 25) + (x - shape[1] / 2) * 0.3
        doc = {"schema": "towerscan.sim-widths/1", "image": f"im{i}.png", "width_px": shape[1], "height_px": shape[0],
               "lines": [{"crack": "D", "points_px": np.stack([x + 0.5, y + 0.5], 1).tolist(),
                          "width_px": [float(w)] * len(x)}]}
        (widths / f"im{i}.json").write_text(json.dumps(doc))
    out = segment(images, tmp_path / "out", SegmentConfig(mode="otsu"), progress=False)
    r = evaluate_seg(out, masks, widths_dir=widths)
    assert "joint_images" not in r  # no joint masks given
    assert r["width_pairs_matched"] >= 0.9 * r["width_pairs"] > 200
    assert r["width_err_px_median"] <= 0.3 and abs(r["width_bias_px_median"]) <= 0.3



def _simulated(tmp: Path, stops: tuple[int, ...], scale: float) -> Path:
    """The tower scene simulated at the plan's ``stops`` (one shot each), with masks and segmentation truth."""
    plan = make_plan(load_inspection_spec(TOWER))
    plan = replace(plan, waypoints=[replace(wp, shots=1) for wp in plan.waypoints if wp.id in stops])
    data = simulate(write_plan(plan, tmp / "plan.json"), TOWER, tmp / "data", scale=scale, masks=True)
    write_seg_truth(data, TOWER)
    return data


def test_seg_truth_of_a_simulated_mission(tmp_path):
    # Stop 28 looks at azimuth 48, height 1.62 m: the joint (1.5 m, 6 mm) and crack C crossing it.
    data = _simulated(tmp_path, (28,), 0.25)
    spec, chart = load_scene(TOWER)
    intr, poses = read_truth_cameras(data / "truth")
    (name, pose), = poses
    stem = Path(name).stem
    joints = cv2.imread(str(data / "truth" / "joints" / f"{stem}.png"), cv2.IMREAD_GRAYSCALE) > 127
    assert joints.shape == (intr.height, intr.width)

    def rows_cols(height_m: float) -> tuple[np.ndarray, np.ndarray]:
        uv, _ = project(intr, pose, chart.point(0, np.linspace(30.0, 66.0, 400), np.full(400, height_m)))
        ok = np.all((uv >= 0) & (uv < [intr.width, intr.height]), axis=1)
        return np.floor(uv[ok, 1]).astype(int), np.floor(uv[ok, 0]).astype(int)

    on = rows_cols(1.5)
    assert len(on[0]) > 100 and joints[on].all()  # the joint's centre line lies in the mask
    for off in (1.5 - 0.012, 1.5 + 0.012):  # 12 mm away: beyond half the joint, its soft edge and a pixel
        assert not joints[rows_cols(off)].any()
    # The true widths are the widths the renderer draws: the crack coverage integrated across the
    # projected crack equals width_px (simulator.coverage keeps the profile's integral at the width).
    cracks = [build_crack(c, chart, spec.surface.seed) for c in spec.cracks]
    renderer = Renderer(spec.structure, spec.surface, cracks, stain_area(inspected_areas(spec, chart), chart))
    coverage = renderer.render(intr, pose).coverage
    lines = json.loads((data / "truth" / "widths" / f"{stem}.json").read_text())["lines"]
    assert {line["crack"] for line in lines} >= {"C"}
    ratios = []
    for line in lines:
        uv, width = np.array(line["points_px"]), np.array(line["width_px"])
        t = np.gradient(uv, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        s = np.arange(-6.0, 6.0 + 1e-9, 0.05)
        keep = slice(10, -10, 5)  # away from the tips and the image border
        x = uv[keep, :1] - 0.5 - s * t[keep, 1:]  # across: the normal (-t_y, t_x), in array coordinates
        y = uv[keep, 1:] - 0.5 + s * t[keep, :1]
        inside = np.all((x > 8) & (x < intr.width - 8) & (y > 8) & (y < intr.height - 8), axis=1)
        profile = cv2.remap(coverage, x[inside].astype(np.float32), y[inside].astype(np.float32), cv2.INTER_LINEAR)
        ratios.append(profile.sum(axis=1) * 0.05 / width[keep][inside])
    ratios = np.concatenate(ratios)
    # Single profiles scatter by the phase of a sub-pixel crack against the pixel grid (here 0.2-0.8 px wide).
    assert len(ratios) > 50 and np.median(ratios) == pytest.approx(1.0, abs=0.02)
    assert np.percentile(np.abs(ratios - 1.0), 90) < 0.15

"""2-D segmentation metrics: grid AP and Dice (seed 002), pixel P/R/F1 strict and tolerant (CrackForest).

- Grid AP: area under the precision–recall curve over all cells of a set, PASCAL VOC
  "all points" (Everingham et al. 2015, the update seed 002 cites): precision is
  replaced by its running maximum from the right, then summed over recall steps.
- Dice: 2·TP / (2·TP + FP + FN), which equals F1 (seed 002, eqs. 11–12).
- Pixel P/R/F1 with tolerance t (the CrackForest protocol, Shi et al. 2016): a
  predicted pixel counts as correct if a truth pixel lies within t px (Euclidean) and
  a truth pixel as found if a predicted pixel lies within t px. F1 over a set is
  computed from counts summed over all its images, never as a mean of per-image F1.
- Joint false cracks (issue #6; seed 002 names joints and stains as the linear
  interferences its filters must reject): a predicted crack (8-connected component of
  the mask) counts when at least half its pixels lie within the tolerance of a joint
  band and not within the tolerance of a true crack. A crack that merely crosses a
  joint, or a true crack running inside one, is not counted. Needs joint masks
  (``simulator.joint_masks``) and truth masks.
- Width error (seed 002 reports 0.06 mm, 18.8 %; seeds 000/001 −3.9…40.65 %): every
  width pair of ``features.json`` whose skeleton point lies within the tolerance of a
  true crack centre line is compared with the true width there (``towerscan.sim-widths/1``
  lines, linear between vertices); the median absolute error is taken over pairs whose
  true width is in ``width_range_px`` (issue #6's 2–10 px; narrower cracks are mostly
  edge blur and pixel footprint), and over all matched pairs for reference.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from scipy.spatial import cKDTree

from core.errors import UserError
from core.images import imread
from geometry.polylines import resample
from segmentation.data import read_yolo_boxes
from segmentation.io import read_grid
from segmentation.tiling import GridGeometry


def average_precision(scores: np.ndarray, labels: np.ndarray) -> float:
    """VOC all-points AP of ``scores`` against boolean ``labels`` (any shapes, flattened).

    Ties in score are taken together (one PR point per distinct score), so the value does
    not depend on the order of equal scores. With no positive label AP is undefined: NaN.
    """
    s = np.asarray(scores, float).ravel()
    y = np.asarray(labels, bool).ravel()
    n_pos = int(y.sum())
    if n_pos == 0:
        return float("nan")
    order = np.argsort(-s, kind="stable")
    s, y = s[order], y[order]
    tp, fp = np.cumsum(y), np.cumsum(~y)
    last = np.r_[np.nonzero(np.diff(s))[0], len(s) - 1]  # end of each run of equal scores
    recall = np.r_[0.0, tp[last] / n_pos]
    precision = np.r_[1.0, tp[last] / (tp[last] + fp[last])]
    precision = np.maximum.accumulate(precision[::-1])[::-1]
    return float(np.sum(np.diff(recall) * precision[1:]))


@dataclass
class Counts:
    """Pixel (or cell) counts summed over a set; F1 comes from these sums."""

    pred: int = 0
    truth: int = 0
    pred_hit: int = 0
    """Predicted positives that match truth (within the tolerance)."""
    truth_hit: int = 0
    """Truth positives that a prediction matches (within the tolerance)."""

    def __iadd__(self, other: Counts) -> Counts:
        self.pred += other.pred
        self.truth += other.truth
        self.pred_hit += other.pred_hit
        self.truth_hit += other.truth_hit
        return self

    def scores(self) -> dict[str, float]:
        """Precision, recall, F1; an empty prediction on empty truth scores 1 (nothing to find, nothing wrong)."""
        p = self.pred_hit / self.pred if self.pred else float(self.truth == 0)
        r = self.truth_hit / self.truth if self.truth else 1.0
        return {"precision": p, "recall": r, "f1": 2 * p * r / (p + r) if p + r else 0.0}


def near(mask: np.ndarray, tolerance_px: float) -> np.ndarray:
    """Pixels within ``tolerance_px`` (exact Euclidean distance) of a pixel of ``mask``; all False for an empty mask."""
    mask = np.asarray(mask, bool)
    if not mask.any():
        return np.zeros(mask.shape, bool)
    return cv2.distanceTransform((~mask).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) <= tolerance_px


def pixel_counts(pred: np.ndarray, truth: np.ndarray, tolerance_px: float = 0.0) -> Counts:
    """Counts for one image; ``tolerance_px`` 0 is strict, 2 is the CrackForest protocol."""
    pred, truth = np.asarray(pred, bool), np.asarray(truth, bool)
    if pred.shape != truth.shape:
        raise ValueError(f"prediction {pred.shape} and truth {truth.shape} differ in size")
    if tolerance_px <= 0:
        tp = int(np.count_nonzero(pred & truth))
        return Counts(int(pred.sum()), int(truth.sum()), tp, tp)
    return Counts(
        int(pred.sum()),
        int(truth.sum()),
        int(np.count_nonzero(pred & near(truth, tolerance_px))),
        int(np.count_nonzero(truth & near(pred, tolerance_px))),
    )


def dice(pred: np.ndarray, truth: np.ndarray) -> float:
    """Dice of two boolean arrays (1 when both are empty)."""
    return pixel_counts(pred, truth).scores()["f1"]


JOINT_FRACTION = 0.5
"""A predicted crack is a joint false crack when at least this share of its pixels is on a joint and off every crack."""
WIDTH_RANGE_PX = (2.0, 10.0)
"""True widths (px) over which the headline width error is taken (issue #6: 2–10 px)."""
WIDTHS_SCHEMA = "towerscan.sim-widths/1"
"""The simulator's true centre lines and widths per image (``simulator.joint_masks``)."""
LINE_STEP_PX = 0.25
"""Truth lines are resampled this finely, so the nearest sample is within 1/8 px of the nearest line point."""


def joint_false_cracks(
    pred: np.ndarray, joints: np.ndarray, truth: np.ndarray, tolerance_px: float = 2.0,
    fraction: float = JOINT_FRACTION,
) -> int:
    """Predicted cracks (8-connected components of ``pred``) that lie on a joint and on no true crack.

    A component counts when at least ``fraction`` of its pixels are within ``tolerance_px``
    of the joint mask and farther than ``tolerance_px`` from every truth crack pixel: the
    same tolerance as the pixel F1, so a detection a pixel beside the joint's dark band,
    or a pixel beside a true crack, is judged as if it were on it.
    """
    pred, joints, truth = (np.asarray(a, bool) for a in (pred, joints, truth))
    if not (pred.shape == joints.shape == truth.shape):
        raise ValueError(f"prediction {pred.shape}, joints {joints.shape} and truth {truth.shape} differ in size")
    if not pred.any() or not joints.any():
        return 0
    n, labels = cv2.connectedComponents(pred.astype(np.uint8), connectivity=8)
    off_crack = near(joints, tolerance_px) & ~near(truth, tolerance_px)
    size = np.bincount(labels.ravel(), minlength=n)
    on_joint = np.bincount(labels[off_crack & pred], minlength=n)
    return int(np.count_nonzero(on_joint[1:] >= fraction * size[1:]))


def read_width_truth(path: Path, width_px: int, height_px: int) -> list[dict]:
    """The ``lines`` of a ``towerscan.sim-widths/1`` file, checked against the image size."""
    doc = json.loads(Path(path).read_text())
    if doc.get("schema") != WIDTHS_SCHEMA:
        raise UserError(f"{path}: not a {WIDTHS_SCHEMA} file")
    if (doc["width_px"], doc["height_px"]) != (width_px, height_px):
        raise UserError(f"{path}: width truth is {doc['width_px']}×{doc['height_px']}, "
                        f"the image {width_px}×{height_px}")
    return doc["lines"]


def true_widths_at(points_px: np.ndarray, lines: list[dict], max_distance_px: float) -> np.ndarray:
    """True width (px) at the nearest point of the truth lines for each point (n, 2); NaN beyond ``max_distance_px``.

    Between two vertices the width is linear along the line, as the simulator renders it
    (``simulator.cracks``: width linear between points).
    """
    points_px = np.asarray(points_px, float).reshape(-1, 2)
    samples, widths = [], []
    for line in lines:
        xy, w = np.asarray(line["points_px"], float), np.asarray(line["width_px"], float)
        if len(xy) == 1:
            samples.append(xy)
            widths.append(w)
            continue
        along, along_widths = resample(xy, w, LINE_STEP_PX)
        samples.append(along)
        widths.append(along_widths)
    out = np.full(len(points_px), np.nan)
    if not samples or not len(points_px):
        return out
    dist, index = cKDTree(np.concatenate(samples)).query(points_px, distance_upper_bound=max_distance_px)
    found = np.isfinite(dist)
    out[found] = np.concatenate(widths)[index[found]]
    return out


def width_pairs_against_truth(features: dict, lines: list[dict], tolerance_px: float = 2.0) -> tuple[np.ndarray, ...]:
    """(measured, true) widths (px) of the width pairs in a ``features.json`` document that match a truth line.

    A pair matches when its skeleton point is within ``tolerance_px`` of a true centre line.
    """
    pairs = [pair for seg in features["segments"] for pair in seg["pairs"]]
    if not pairs:
        return np.zeros(0), np.zeros(0)
    measured = np.array([pair["width_px"] for pair in pairs], float)
    true = true_widths_at(np.array([pair["skeleton_px"] for pair in pairs], float), lines, tolerance_px)
    found = np.isfinite(true)
    return measured[found], true[found]


def width_summary(measured: np.ndarray, true: np.ndarray, width_range_px: tuple[float, float] = WIDTH_RANGE_PX) -> dict:
    """Width error figures (px) of matched pairs: over ``width_range_px`` (the headline) and over all of them.

    Medians are None when no pair is in the range: an absent figure, not a zero.
    """
    err = measured - true
    lo, hi = width_range_px
    in_range = (true >= lo) & (true <= hi)

    def stat(values: np.ndarray, q: float) -> float | None:
        return round(float(np.percentile(values, q)), 4) if len(values) else None

    return {
        "width_pairs_matched": int(in_range.sum()),
        "width_err_px_median": stat(np.abs(err[in_range]), 50),
        "width_err_px_p90": stat(np.abs(err[in_range]), 90),
        "width_bias_px_median": stat(err[in_range], 50),
        "width_range_px": [lo, hi],
        "width_pairs_matched_all": int(len(err)),
        "width_err_px_median_all": stat(np.abs(err), 50),
    }


def _truth_for(
    truth_dir: Path, stem: str, height: int, width: int, geometry: GridGeometry
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(pixel mask or None, grid labels) for one image from ``<stem>.png`` (mask) or ``<stem>.txt`` (YOLO boxes)."""
    for name in (f"{stem}.png", f"{stem}.mask.png"):
        path = truth_dir / name
        if path.exists():
            mask = imread(path, cv2.IMREAD_GRAYSCALE)
            if mask is None or mask.shape != (height, width):
                raise UserError(f"{path}: truth mask unreadable or not {width}×{height}")
            mask = mask > 127
            return mask, geometry.labels_from_mask(mask)
    path = truth_dir / f"{stem}.txt"
    if path.exists():
        return None, geometry.labels_from_boxes(read_yolo_boxes(path, width, height))
    return None, None


def _sibling(truth_dir: Path, given: Path | None, name: str) -> Path | None:
    """An explicit folder, or the simulator's ``truth/<name>/`` beside ``truth/masks/``, or None."""
    if given is not None:
        return Path(given)
    candidate = truth_dir.parent / name
    return candidate if candidate.is_dir() and candidate.resolve() != truth_dir.resolve() else None


def evaluate_seg(
    out_dir: Path, truth_dir: Path, grid_threshold: float = 0.5, tolerance_px: float = 2.0, *,
    joints_dir: Path | None = None, widths_dir: Path | None = None,
    width_range_px: tuple[float, float] = WIDTH_RANGE_PX, joint_fraction: float = JOINT_FRACTION,
) -> dict:
    """Score a ``segment()`` output folder against truth masks (``<stem>.png``) or YOLO labels (``<stem>.txt``).

    Returns ``{images, grid: {ap, dice, dice_mean}, pixel: {strict: {precision, recall,
    f1}, tolerant: {...}, tolerance_px}, per_image: [...]}``; ``pixel`` only when masks
    were found. An image with no truth file is skipped and listed in ``missing_truth``.

    Simulated truth adds two measurements (issue #6), each only where its truth exists:

    - joint masks ``joints_dir/<stem>.png`` (with truth masks): ``joint_images``,
      ``joint_false_cracks``, ``joint_false_cracks_per_10_images`` (:func:`joint_false_cracks`)
      and ``joint_flagged_fraction``, the share of joint pixels (farther than the tolerance
      from a true crack) that the mask marks as crack;
    - width truth ``widths_dir/<stem>.json`` (``towerscan.sim-widths/1``): ``width_pairs``
      and the figures of :func:`width_summary` (``width_err_px_median``, ``width_pairs_matched``, …).

    Both folders default to ``joints/`` and ``widths/`` beside ``truth_dir`` when they
    exist: the layout ``simulator.joint_masks.write_seg_truth`` writes next to the
    simulator's ``truth/masks/``. Without them the keys are absent.
    """
    out_dir, truth_dir = Path(out_dir), Path(truth_dir)
    joints_dir, widths_dir = _sibling(truth_dir, joints_dir, "joints"), _sibling(truth_dir, widths_dir, "widths")
    feature_files = sorted(out_dir.glob("*.features.json"))
    if not feature_files:
        raise UserError(f"{out_dir}: no *.features.json files (run segment first)")
    tally = _SegTally(grid_threshold, tolerance_px, width_range_px, joint_fraction)
    for path in feature_files:
        doc = json.loads(path.read_text())
        stem = path.name[: -len(".features.json")]
        g = doc["grid"]
        geometry = GridGeometry(g["rows"], g["cols"], tuple(g["cell_px"]), tuple(g.get("origin_px", (0.0, 0.0))))
        height, width = doc["height_px"], doc["width_px"]
        mask, grid_truth = _truth_for(truth_dir, stem, height, width, geometry)
        if grid_truth is None:
            tally.missing.append(stem)
            continue
        row = tally.add_grid(stem, read_grid(out_dir / f"{stem}.grid.png"), grid_truth)
        pred = None
        if mask is not None:
            pred = imread(out_dir / f"{stem}.mask.png", cv2.IMREAD_GRAYSCALE) > 127
            tally.add_pixels(row, pred, mask)
        joint_path = joints_dir / f"{stem}.png" if joints_dir else None
        if pred is not None and joint_path is not None and joint_path.exists():
            tally.add_joints(row, pred, mask, _read_joints(joint_path, width, height))
        width_path = widths_dir / f"{stem}.json" if widths_dir else None
        if width_path is not None and width_path.exists():
            tally.add_widths(row, doc, read_width_truth(width_path, width, height))
        tally.per_image.append(row)
    return tally.result()


def _read_joints(path: Path, width: int, height: int) -> np.ndarray:
    joints = imread(path, cv2.IMREAD_GRAYSCALE)
    if joints is None or joints.shape != (height, width):
        raise UserError(f"{path}: joint mask unreadable or not {width}×{height}")
    return joints > 127


@dataclass
class _SegTally:
    """The counts :func:`evaluate_seg` sums over the images, one ``add_*`` per kind of truth."""

    grid_threshold: float
    tolerance_px: float
    width_range_px: tuple[float, float]
    joint_fraction: float
    scores: list[np.ndarray] = field(default_factory=list)
    labels: list[np.ndarray] = field(default_factory=list)
    grid_counts: Counts = field(default_factory=Counts)
    dice_values: list[float] = field(default_factory=list)
    strict: Counts = field(default_factory=Counts)
    tolerant: Counts = field(default_factory=Counts)
    joint_images: int = 0
    joint_count: int = 0
    joint_px: list[int] = field(default_factory=lambda: [0, 0])
    """Joint pixels away from true cracks: flagged as crack, all."""
    width_images: int = 0
    width_pairs: int = 0
    measured_all: list[np.ndarray] = field(default_factory=list)
    true_all: list[np.ndarray] = field(default_factory=list)
    per_image: list[dict] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)

    def add_grid(self, stem: str, probs: np.ndarray, grid_truth: np.ndarray) -> dict:
        """The confidence grid against the cell truth; returns the image's row."""
        self.scores.append(probs.ravel())
        self.labels.append(grid_truth.ravel())
        counts = pixel_counts(probs >= self.grid_threshold, grid_truth)
        self.grid_counts += counts
        self.dice_values.append(counts.scores()["f1"])
        return {"image": stem, "grid_dice": self.dice_values[-1]}

    def add_pixels(self, row: dict, pred: np.ndarray, mask: np.ndarray) -> None:
        """The mask against the truth mask, strict and within the tolerance."""
        strict, tolerant = pixel_counts(pred, mask), pixel_counts(pred, mask, self.tolerance_px)
        self.strict += strict
        self.tolerant += tolerant
        row.update(pixel_f1=strict.scores()["f1"], pixel_f1_tolerant=tolerant.scores()["f1"])

    def add_joints(self, row: dict, pred: np.ndarray, mask: np.ndarray, joints: np.ndarray) -> None:
        """False cracks on joints, as components and as a share of the joints' pixels."""
        n = joint_false_cracks(pred, joints, mask, self.tolerance_px, self.joint_fraction)
        self.joint_images += 1
        self.joint_count += n
        row["joint_false_cracks"] = n
        # Pixel share as well: a detector whose false positives merge into large blobs (Otsu on
        # stained concrete) has few components "mostly on a joint" yet may flag the whole joint.
        free = joints & ~near(mask, self.tolerance_px)
        self.joint_px[0] += int(np.count_nonzero(free & pred))
        self.joint_px[1] += int(np.count_nonzero(free))

    def add_widths(self, row: dict, doc: dict, truth: list[dict]) -> None:
        """The feature pairs' widths against the simulator's width truth."""
        measured, true = width_pairs_against_truth(doc, truth, self.tolerance_px)
        self.width_images += 1
        self.width_pairs += sum(len(seg["pairs"]) for seg in doc["segments"])
        self.measured_all.append(measured)
        self.true_all.append(true)
        in_range = (true >= self.width_range_px[0]) & (true <= self.width_range_px[1])
        row["width_pairs_matched"] = int(in_range.sum())
        if in_range.any():
            row["width_err_px_median"] = round(float(np.median(np.abs(measured - true)[in_range])), 4)

    def result(self) -> dict:
        """The document :func:`evaluate_seg` returns."""
        result: dict = {
            "images": len(self.per_image),
            "grid": {
                "ap": (average_precision(np.concatenate(self.scores), np.concatenate(self.labels)) if self.scores
                       else float("nan")),
                "dice": self.grid_counts.scores()["f1"],
                "dice_mean": float(np.mean(self.dice_values)) if self.dice_values else float("nan"),
                "threshold": self.grid_threshold,
            },
            "per_image": self.per_image,
            "missing_truth": self.missing,
        }
        if self.strict.truth or self.strict.pred:
            result["pixel"] = {"strict": self.strict.scores(), "tolerant": self.tolerant.scores(),
                               "tolerance_px": self.tolerance_px}
        if self.joint_images:
            result.update(joint_images=self.joint_images, joint_false_cracks=self.joint_count,
                          joint_false_cracks_per_10_images=round(10.0 * self.joint_count / self.joint_images, 4),
                          joint_flagged_fraction=(round(self.joint_px[0] / self.joint_px[1], 4) if self.joint_px[1]
                                                  else None))
        if self.width_images:
            result.update(width_images=self.width_images, width_pairs=self.width_pairs,
                          **width_summary(np.concatenate(self.measured_all), np.concatenate(self.true_all),
                                          self.width_range_px))
        return result

"""Descriptor matching and the RANSAC homography of a neighbouring image (issue 7, seed 002).

Seed 002 finds the overlap of adjacent images from SURF matches: ratio-test nearest
neighbours, and a RANSAC homography that removes the mismatches. Here the homography comes
from OpenCV's USAC (MAGSAC++ by default); :mod:`projection.linking` carries the neighbour's
crack pixels into this image with it.

Conventions: pixel coordinates in the COLMAP convention (ARCHITECTURE.md), an image of
W x H pixels covers [0, W] x [0, H]. The homography maps the *neighbour's* pixels into
*this* image.
"""

from __future__ import annotations

import logging
import os
import pickle
import struct
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from projection.surf import Features, SurfParams, detect_and_describe

log = logging.getLogger(__name__)

MIN_INLIERS = 8
"""Fewer RANSAC inliers than this and the homography is not trusted (4 define one exactly)."""


@dataclass(frozen=True)
class HomographyFit:
    """A homography fitted to matched points, with its inlier statistics."""

    matrix: np.ndarray
    """(3, 3), neighbour pixel -> this image's pixel, H[2, 2] = 1."""
    inliers: np.ndarray
    """(m,) bool over the matches it was fitted to."""
    rms_px: float
    """RMS transfer error of the inliers in this image, pixels."""

    @property
    def count(self) -> int:
        """Number of inliers."""
        return int(self.inliers.sum())

    @property
    def inlier_ratio(self) -> float:
        """Inliers over matches."""
        return self.count / max(len(self.inliers), 1)


def ratio_matches(descriptors_a: np.ndarray, descriptors_b: np.ndarray, ratio: float = 0.8,
                  mutual: bool = False) -> np.ndarray:
    """Nearest-neighbour matches (m, 2) [index in a, index in b] passing Lowe's ratio test on L2 distances.

    ``mutual`` also requires a to be b's nearest neighbour (cross-check), which removes
    most many-to-one matches on repetitive concrete texture.
    """
    a = np.ascontiguousarray(descriptors_a, dtype=np.float32)
    b = np.ascontiguousarray(descriptors_b, dtype=np.float32)
    if len(a) == 0 or len(b) < 2:
        return np.zeros((0, 2), np.int64)
    # Squared L2 distances by one matrix product (|a|^2 + |b|^2 - 2 a.b): a few hundred descriptors a side
    # take a fraction of a millisecond, where OpenCV's brute-force k-NN matcher took 4 ms a pair.
    squared = (np.einsum("ij,ij->i", a, a)[:, None] + np.einsum("ij,ij->i", b, b)[None, :]) - 2.0 * (a @ b.T)
    np.maximum(squared, 0.0, out=squared)
    two = np.argpartition(squared, 1, axis=1)[:, :2]
    rows = np.arange(len(a))
    first, second = squared[rows, two[:, 0]], squared[rows, two[:, 1]]
    swap = second < first
    two[swap] = two[swap][:, ::-1]
    first, second = np.minimum(first, second), np.maximum(first, second)
    passing = np.sqrt(first) < ratio * np.sqrt(second)
    matches = np.column_stack([rows[passing], two[passing, 0]]).astype(np.int64)
    if mutual and len(matches):
        back = np.argmin(squared, axis=0)
        matches = matches[back[matches[:, 1]] == matches[:, 0]]
    return matches


def fit_homography(xy_neighbour: np.ndarray, xy_this: np.ndarray, threshold_px: float = 3.0,
                   method: int = cv2.USAC_MAGSAC, confidence: float = 0.999,
                   max_iters: int = 10000) -> HomographyFit | None:
    """RANSAC homography from matched points (neighbour -> this); None below :data:`MIN_INLIERS` inliers.

    ``method`` is an OpenCV robust estimator: ``cv2.USAC_MAGSAC`` (default) or
    ``cv2.USAC_DEFAULT``, ``cv2.RANSAC``; ``threshold_px`` is its reprojection threshold.
    """
    src = np.asarray(xy_neighbour, dtype=np.float64).reshape(-1, 2)
    dst = np.asarray(xy_this, dtype=np.float64).reshape(-1, 2)
    if len(src) < MIN_INLIERS:
        return None
    matrix, mask = cv2.findHomography(src, dst, method, threshold_px, maxIters=max_iters, confidence=confidence)
    if matrix is None:
        return None
    inliers = mask.ravel().astype(bool)
    if inliers.sum() < MIN_INLIERS:
        return None
    error = np.linalg.norm(warp_points(matrix, src[inliers]) - dst[inliers], axis=1)
    return HomographyFit(matrix=matrix / matrix[2, 2], inliers=inliers, rms_px=float(np.sqrt(np.mean(error**2))))


def warp_points(matrix: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Points (n, 2) through a homography (NaN where they map to infinity or behind)."""
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    h = xy @ matrix[:, :2].T + matrix[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        out = h[:, :2] / h[:, 2:]
    out[h[:, 2] <= 0] = np.nan
    return out


REDUCED_READS = {1: cv2.IMREAD_GRAYSCALE, 2: cv2.IMREAD_REDUCED_GRAYSCALE_2, 4: cv2.IMREAD_REDUCED_GRAYSCALE_4,
                 8: cv2.IMREAD_REDUCED_GRAYSCALE_8}
"""JPEG decodes at 1/2, 1/4 and 1/8 size from its DCT coefficients, far faster than a full decode and a resize."""
PREFETCH_IMAGES = 32
"""The matching process works this many images ahead of the projection."""


def working_image(path: Path, size: tuple[int, int], max_side_px: int) -> tuple[np.ndarray, np.ndarray] | None:
    """The grey image reduced until its long side is at most ``max_side_px`` (0: full size), and its (x, y)
    factors (working px per image px, ``size`` the image's (width, height)); None when it cannot be read."""
    width, height = size
    reduction = next((r for r in (1, 2, 4) if max(width, height) / r <= max_side_px), 8) if max_side_px > 0 else 1
    image = cv2.imread(str(path), REDUCED_READS[reduction] | cv2.IMREAD_IGNORE_ORIENTATION)
    if image is None:
        return None
    if max_side_px > 0 and max(image.shape) > max_side_px:
        shrink = max_side_px / max(image.shape)
        image = cv2.resize(image, (max(1, round(image.shape[1] * shrink)), max(1, round(image.shape[0] * shrink))),
                           interpolation=cv2.INTER_AREA)
    return image, np.array([image.shape[1] / width, image.shape[0] / height])


def last_uses(order: list[str], earlier: dict[str, list[str]]) -> tuple[dict[str, int], dict[int, list[str]]]:
    """When each image of ``order`` is last needed: its own position, or the latest position of an image it is
    an ``earlier`` image of (names outside ``order`` ignored); and, by position, the images done with there."""
    position = {name: k for k, name in enumerate(order)}
    last_use = dict(position)
    for name, names in earlier.items():
        for early in names:
            if name in position and early in position:
                last_use[early] = max(last_use[early], position[name])
    done_at: dict[int, list[str]] = {}
    for name, k in last_use.items():
        done_at.setdefault(k, []).append(name)
    return last_use, done_at


Fit = tuple[np.ndarray, float]
"""A homography mapping an earlier image's pixels to this one's, and its inliers' RMS in this image's pixels."""
ImageRef = tuple[str, str, tuple[int, int]]
"""(name, path, (width, height)) of an image, as the matching process is told of it."""

class _Worker:
    """The matching process's state: SURF features of the images a later pair still needs."""

    def __init__(self) -> None:
        self.features: dict[str, tuple[Features, np.ndarray] | None] = {}

    def features_of(self, image: ImageRef, max_side_px: int, params: SurfParams) -> tuple[Features, np.ndarray] | None:
        name, path, size = image
        if name not in self.features:
            working = working_image(Path(path), size, max_side_px)
            self.features[name] = None if working is None else (detect_and_describe(working[0], params), working[1])
        return self.features[name]

    def match(self, this: ImageRef, earlier: list[ImageRef], forget: list[str], max_side_px: int,
              params: SurfParams) -> tuple[dict[str, Fit | None], list[str]]:
        """Image ``this``'s homographies from each ``earlier`` image (None where none was found), then forget the
        features of the images ``forget`` names; also the names whose image was unreadable."""
        b = self.features_of(this, max_side_px, params)
        fits = {image[0]: surf_homography(self.features_of(image, max_side_px, params), b) for image in earlier}
        unreadable = [image[0] for image in (this, *earlier) if self.features.get(image[0], ()) is None]
        for name in forget:
            self.features.pop(name, None)
        return fits, unreadable


def surf_homography(a: tuple[Features, np.ndarray] | None, b: tuple[Features, np.ndarray] | None) -> Fit | None:
    """The homography from image a's pixels to image b's by their SURF features at the working resolution
    (mutual ratio matches, USAC), back in full-size pixels, with its inliers' RMS in b's pixels; None without one."""
    if a is None or b is None:
        return None
    (features_a, factors_a), (features_b, factors_b) = a, b
    matches = ratio_matches(features_b.descriptors, features_a.descriptors, mutual=True)
    fit = fit_homography(features_a.xy[matches[:, 1]], features_b.xy[matches[:, 0]])
    if fit is None:
        return None
    # Working pixels are the image's pixels times its factors (continuous convention, [0, W] x [0, H]).
    matrix = np.diag([1.0 / factors_b[0], 1.0 / factors_b[1], 1.0]) @ fit.matrix @ np.diag([*factors_a, 1.0])
    return matrix / matrix[2, 2], fit.rms_px / float(factors_b.min())


def _send(stream: BinaryIO, message: object) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)) + data)
    stream.flush()


def _receive(stream: BinaryIO) -> object:
    header = stream.read(8)
    if len(header) < 8:
        raise EOFError("the matching process ended")
    (size,) = struct.unpack("<Q", header)
    return pickle.loads(stream.read(size))  # noqa: S301 - our own child process, over its own pipe


def serve(requests: BinaryIO, replies: BinaryIO) -> None:
    """The matching process's loop: a request is :meth:`_Worker.match`'s arguments; None ends it."""
    cv2.setNumThreads(1)  # one core: the projection has the other
    worker = _Worker()
    while (request := _receive(requests)) is not None:
        _send(replies, worker.match(*request))


class SurfMatcher:
    """The homographies of each image's pairs with its covisible earlier images, from SURF matches, computed
    ahead in a process of its own.

    The process goes through the images in flight order: it computes an image's features (at the working
    resolution), matches them with each of its earlier images' (computed before, in the same process) and fits
    the homographies, keeping an image's features until its last pair is done. The projection asks for an
    image's homographies when it reaches it, :data:`PREFETCH_IMAGES` images behind at most. A process, not a
    thread: SURF's many small array operations hold Python's lock, and beside the projection on a thread they
    ran at a third of their speed (57 ms an image at 250 px, against 15 ms alone). A plain child
    (``python -m projection.matching``) rather than multiprocessing's spawn, which imports the parent's main
    module again (PyTorch and all, seconds) before it can start; this one imports OpenCV, numpy and SciPy's
    ndimage. Requests and replies are pickled over its pipes, at most :data:`PREFETCH_IMAGES` in flight, each
    well under a kilobyte, so neither pipe can fill."""

    def __init__(self, image_paths: dict[str, Path], sizes: dict[str, tuple[int, int]], order: list[str],
                 earlier: dict[str, list[str]], max_side_px: int, params: SurfParams) -> None:
        self._order = [name for name in order if name in image_paths]
        position = {name: k for k, name in enumerate(self._order)}
        self._position = position
        self._refs = {name: (name, str(image_paths[name]), sizes[name]) for name in self._order}
        self._earlier = {name: [e for e in earlier.get(name, []) if e in position] for name in self._order}
        self._forget_at = last_uses(self._order, self._earlier)[1]
        self._settings = (max_side_px, params)
        self._submitted = self._received = 0
        self._unreadable: set[str] = set()
        package_root = str(Path(__file__).resolve().parents[1])
        environment = os.environ | {"PYTHONPATH": os.pathsep.join(filter(None, [package_root,
                                                                               os.environ.get("PYTHONPATH")]))}
        self._process: subprocess.Popen | None = subprocess.Popen(
            [sys.executable, "-m", "projection.matching"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            env=environment)
        self._submit_until(PREFETCH_IMAGES)

    def close(self) -> None:
        """End the matching process."""
        if self._process is None:
            return
        try:
            _send(self._process.stdin, None)
            self._process.stdin.close()
        except OSError:
            pass
        try:
            self._process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._process.kill()
            self._process.wait()
        self._process.stdout.close()
        self._process = None

    def _submit_until(self, position: int) -> None:
        while self._process is not None and self._submitted < min(position, len(self._order)):
            k = self._submitted
            name = self._order[k]
            _send(self._process.stdin, (self._refs[name], [self._refs[e] for e in self._earlier[name]],
                                        self._forget_at.get(k, []), *self._settings))
            self._submitted += 1

    def homographies(self, name: str) -> dict[str, Fit | None]:
        """Image ``name``'s homographies by earlier image (None where none was found or an image could not be
        read). Images must be asked for in flight order, each once."""
        position = self._position.get(name)
        if position is None or self._process is None:
            return {}
        self._submit_until(position + 1 + PREFETCH_IMAGES)
        fits: dict[str, Fit | None] = {}
        unreadable: list[str] = []
        try:
            while self._received <= position:
                fits, unreadable = _receive(self._process.stdout)
                self._received += 1
        except (EOFError, OSError, pickle.UnpicklingError) as err:
            log.warning("projection: SURF matching stopped (%s); the rest use the mesh's overlap", err)
            self._process.kill()
            self._process.wait()
            self._process = None
            return {}
        for missing in set(unreadable) - self._unreadable:
            log.warning("%s: no readable image for SURF matching; its pairs use the mesh's overlap", missing)
            self._unreadable.add(missing)
        return fits


if __name__ == "__main__":
    serve(sys.stdin.buffer, sys.stdout.buffer)

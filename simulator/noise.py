"""Seeded value noise on the surface, one octave at a time, filtered by the pixel footprint.

An octave is a lattice of independent Gaussian values with a given cell size,
interpolated bicubically (``cv2.remap``, several times faster than evaluating a hash
per lattice corner in numpy); each octave gets its own random rotation, offset and
lattice, so the sum of octaves does not repeat over a structure. Detail finer than a
pixel would alias, so each octave fades out as the pixel footprint approaches its cell
size (Perlin's frequency clamping, *Texturing and Modeling*, ch. 2).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

LATTICE_CELLS = 1024
"""Lattice side; the finest octave (0.6 mm cells) repeats only every 0.6 m, and never in step
with the other octaves."""


class Octave:
    """One band of value noise: zero mean, unit standard deviation, features about ``cell_m`` in size."""

    def __init__(self, cell_m: float, rng: np.random.Generator) -> None:
        self.cell_m = cell_m
        values = rng.standard_normal((LATTICE_CELLS, LATTICE_CELLS)).astype(np.float32)
        # Bicubic interpolation averages neighbours and shrinks the spread; measure it once
        # on a sub-cell grid and rescale, so every octave has unit variance as documented.
        probe = cv2.resize(values[:128, :128], (512, 512), interpolation=cv2.INTER_CUBIC)
        self.values = values / float(probe[16:-16, 16:-16].std())
        angle = rng.uniform(0.0, 2.0 * math.pi)
        self._rotation = (math.cos(angle) / cell_m, math.sin(angle) / cell_m)
        self._offset = rng.uniform(0.0, LATTICE_CELLS, 2)

    def sample(self, du: np.ndarray, dv: np.ndarray, origin: tuple[float, float]) -> np.ndarray:
        """Noise at texture coordinates ``origin + (du, dv)`` (metres; du, dv float32 2-D arrays).

        Splitting off a float64 origin keeps float32 arithmetic (fast) exact to a micrometre
        near the view; the lattice wraps in ``cv2.remap`` itself, at any coordinate.
        """
        c, s = self._rotation
        x0 = (c * origin[0] - s * origin[1] + self._offset[0]) % LATTICE_CELLS
        y0 = (s * origin[0] + c * origin[1] + self._offset[1]) % LATTICE_CELLS
        x = np.float32(c) * du - np.float32(s) * dv + np.float32(x0)
        y = np.float32(s) * du + np.float32(c) * dv + np.float32(y0)
        return cv2.remap(self.values, x, y, cv2.INTER_CUBIC, borderMode=cv2.BORDER_WRAP)

    def fade(self, footprint_m: np.ndarray) -> np.ndarray:
        """Weight of this octave for pixels of footprint ``footprint_m``: 1 up to half a cell, 0 from a cell.

        Bicubic value noise carries its energy at wavelengths of one to a few cells, which a
        pixel resolves while it is at most half a cell (Nyquist).
        """
        return np.clip(2.0 - 2.0 * footprint_m / self.cell_m, 0.0, 1.0).astype(np.float32)


def seam_blend(period_m: float, width_m: float, tu: np.ndarray) -> np.ndarray:
    """Weight of the wrapped copy (tu - period) near the end of a closed surface's texture period.

    A round tower's texture u runs once round it; blending noise(tu) into noise(tu - period)
    over the last ``width_m`` makes the texture continuous across the seam.
    """
    x = np.clip((tu - (period_m - width_m)) / width_m, 0.0, 1.0)
    return (x * x * (3.0 - 2.0 * x)).astype(np.float32)

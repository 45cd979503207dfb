"""Exact box-filtered coverage of a straight band by one pixel: cracks, joints, formwork lines.

Near a pixel centre the signed distance from a band's centre line is linear in the
pixel offset x in [-1/2, 1/2]^2: d(x) = d0 + g . x, with g = n^T J (n the band's unit
normal on the surface, J the pixel-to-surface Jacobian from ray differentials). The
pixel's box filter therefore spreads d uniformly over |g_x| and over |g_y|; a soft edge
is one more uniform of width c (the profile is the band convolved with it, which keeps
its darkness integral equal to its width). The covered fraction is

    P(|d0 + U_c + U_gx + U_gy| < w / 2) = F(d0 + w/2) - F(d0 - w/2),

F the CDF of a sum of centred uniforms of widths a_1..a_n, which has the closed form
F(t) = 1 / (n! prod a_i) sum over signs e of (prod e_i) (t + sum e_i a_i / 2)_+^n
(the B-spline / Irwin-Hall identity: each uniform is a difference of two shifted
ramps). This resolves widths far below a pixel exactly, with no supersampling.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

MIN_RELATIVE_WIDTH = 1e-2
"""Each uniform is at least this fraction of their sum: a negligible extra blur that keeps
the closed form well conditioned when the band runs along a pixel axis (g_y -> 0)."""


def uniform_sum_cdf(t: np.ndarray, widths: np.ndarray) -> np.ndarray:
    """CDF at ``t`` (n,) of a sum of centred uniforms with ``widths`` (n, k), all > 0."""
    widths = np.maximum(widths, MIN_RELATIVE_WIDTH * widths.sum(axis=1, keepdims=True))
    k = widths.shape[1]
    total = np.zeros_like(t)
    for signs in itertools.product((1.0, -1.0), repeat=k):
        shift = (widths * np.array(signs)).sum(axis=1) / 2.0
        total += math.prod(signs) * np.maximum(t + shift, 0.0) ** k
    cdf = total / (math.factorial(k) * widths.prod(axis=1))
    half_support = widths.sum(axis=1) / 2.0
    # Outside the support the identity is exactly 0 or 1; clamp away rounding there.
    return np.where(t >= half_support, 1.0, np.where(t <= -half_support, 0.0, np.clip(cdf, 0.0, 1.0)))


def band_coverage(d: np.ndarray, width: np.ndarray, softness: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Fraction of each pixel darkened by a band of ``width`` at signed distance ``d`` (same units).

    ``g`` (n, 2) is the derivative of d with respect to the pixel's x and y; ``softness``
    the width of the band's soft edge. With ``width`` -> 0 the result tends to width / |g|,
    the band's share of the pixel footprint.
    """
    spread = np.stack([np.broadcast_to(softness, d.shape), np.abs(g[:, 0]), np.abs(g[:, 1])], axis=1)
    return uniform_sum_cdf(d + width / 2.0, spread) - uniform_sum_cdf(d - width / 2.0, spread)


def inside_fraction(s: np.ndarray, softness: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Fraction of each pixel on the inner side of an edge at signed distance ``s`` (positive inside).

    ``h`` (n, 2) is the derivative of s with respect to the pixel's x and y; used for crack tips.
    """
    spread = np.stack([np.broadcast_to(softness, s.shape), np.abs(h[:, 0]), np.abs(h[:, 1])], axis=1)
    return uniform_sum_cdf(s, spread)

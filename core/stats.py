"""Robust statistics shared by stages that reject outliers by a noise level they estimate themselves."""

from __future__ import annotations

import numpy as np

#: 1 / Φ⁻¹(3/4): scales the median absolute deviation of normal data to its standard deviation.
MAD_TO_SIGMA = 1.4826


def mad_sigma(deviations: np.ndarray) -> float:
    """Standard deviation estimated from deviations about a centre the caller chose (a median, a fit, zero).

    1.4826 · median |deviation| equals σ for normal deviations and ignores up to half the
    values being outliers, where a plain standard deviation follows the outliers.
    """
    return MAD_TO_SIGMA * float(np.median(np.abs(np.asarray(deviations, dtype=float))))

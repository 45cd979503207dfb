"""Robust spread: exact on a small case, σ on normal data, unmoved by outliers."""

import numpy as np
from scipy.stats import norm

from core.stats import MAD_TO_SIGMA, mad_sigma


def test_the_factor_is_the_inverse_normal_quartile() -> None:
    assert abs(MAD_TO_SIGMA - 1 / norm.ppf(0.75)) < 1e-4


def test_exact_on_a_small_set_of_deviations() -> None:
    # |deviations| 1, 1, 2, 3, 5: the median is 2.
    assert mad_sigma(np.array([-1.0, 1.0, 2.0, -3.0, 5.0])) == 2 * MAD_TO_SIGMA


def test_normal_sigma_recovered_where_outliers_ruin_the_standard_deviation() -> None:
    rng = np.random.default_rng(3)
    deviations = rng.normal(0.0, 0.7, 20_000)
    deviations[:4000] = rng.uniform(50, 100, 4000)  # a fifth of the values are gross outliers
    assert abs(mad_sigma(deviations) - 0.7) < 0.7 * 0.35  # 20 % outliers lift the MAD by ~1/4, no more
    assert np.std(deviations) > 20
    assert abs(mad_sigma(rng.normal(0.0, 0.7, 20_000)) - 0.7) < 0.02

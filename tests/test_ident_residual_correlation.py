"""The nonlinear fit's warning that correlated residuals make its standard errors mislead."""

import numpy as np
import pytest

from msplab.identification.fitting import residual_stats
from msplab.identification.nonlinear import CORRELATED, correlation_warnings


def _ar1(rho: float, n: int = 20000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    e = rng.normal(0.0, 1e-4, n)
    r = np.empty(n)
    r[0] = e[0]
    for k in range(1, n):
        r[k] = rho * r[k - 1] + e[k]
    return r


def test_white_residuals_give_no_warning():
    assert correlation_warnings(residual_stats(_ar1(0.0)), {"Cv": (1e-3, 1e-5)}) == []


def test_ar1_residuals_scale_the_standard_errors_by_the_ar1_factor():
    # AR(1) with rho = 0.95: the variance of a mean is (1 + rho) / (1 - rho) = 39 times the
    # white one, so the standard errors are sqrt(39) = 6.24 times too small.
    stats = residual_stats(_ar1(0.95))
    assert stats["lag1"] == pytest.approx(0.95, abs=0.01)
    (warning,) = correlation_warnings(stats, {"P_supply": (9.35e5, 4.6e3)})
    factor = np.sqrt((1 + stats["lag1"]) / (1 - stats["lag1"]))
    assert factor > CORRELATED
    assert "understate the uncertainty about 6 times" in warning
    assert f"P_supply 9.35e+05 +- {factor * 4.6e3:.2g}" in warning


def test_mildly_correlated_residuals_give_no_warning():
    # rho = 0.75 (the foreign rigs' 6 s logs): factor 2.6, under CORRELATED.
    assert correlation_warnings(residual_stats(_ar1(0.75)), {"Cv": (1e-3, 1e-5)}) == []


def test_warning_gives_the_rms_the_encoder_noise_and_every_scaled_error():
    # Two parameters, joined in the order given; the RMS is the residuals' own standard
    # deviation and the encoder's is uniform quantisation noise, q / sqrt(12) (q = 15 pi / 128 mm).
    r = _ar1(0.95)
    stats = residual_stats(r)
    factor = np.sqrt((1 + stats["lag1"]) / (1 - stats["lag1"]))
    (warning,) = correlation_warnings(stats, {"Cv": (1.234e-3, 2.0e-6), "P_supply": (9.35e5, 4.6e3)})
    assert f"RMS {1e3 * np.std(r):.3g} mm against the encoder's 0.106 mm" in warning
    assert f"lag-1 autocorrelation {stats['lag1']:.3f}" in warning
    assert warning.endswith(f"scaled: Cv 0.001234 +- {factor * 2e-6:.2g}, P_supply 9.35e+05 +- {factor * 4.6e3:.2g}")
    # The RMS to its printed three figures: 0.12345 mm prints as 0.123 (0.1 % more would be 0.124).
    (warning,) = correlation_warnings(residual_stats(r * 1.2345e-4 / np.std(r)), {"Cv": (1e-3, 1e-5)})
    assert "RMS 0.123 mm against" in warning


def test_constant_residuals_give_no_warning():
    # A perfect fit (zero residuals): no lag-1 autocorrelation to judge (NaN), no warning.
    stats = residual_stats(np.zeros(50))
    assert np.isnan(stats["lag1"])
    assert correlation_warnings(stats, {"Cv": (1e-3, 1e-5)}) == []

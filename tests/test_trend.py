"""Trends against closed forms: an exact line, the t interval, the paper's figures."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.stats

from analysis.trend import VibrationPoint, stiffness_trend, vibration_change, window_mean
from rigsim.errors import AnalysisError


def test_exact_line_of_the_paper():
    """0.2e5 N/m per C from 6.67e6 N/m at 20 C: +12 % over 20-60 C (the paper's figures)."""
    T = np.arange(20.0, 61.0, 5.0)
    k = 6.67e6 + 2.0e4 * (T - 20.0)
    trend = stiffness_trend(T, k)
    assert trend.slope_N_per_m_per_C == pytest.approx(2.0e4, rel=1e-12)
    assert trend.intercept_N_per_m == pytest.approx(6.67e6 - 20 * 2.0e4, rel=1e-12)
    assert trend.r2 == pytest.approx(1.0)
    assert trend.n_points == 9 and trend.temperature_range_C == (20.0, 60.0)
    assert trend.change_percent == pytest.approx(100 * 40 * 2.0e4 / 6.67e6, rel=1e-12)
    assert trend.slope_ci95[1] - trend.slope_ci95[0] < 1e-6


def test_slope_interval_matches_scipy_linregress_and_covers_the_truth():
    rng = np.random.default_rng(0)
    covered = 0
    for _ in range(200):
        T = np.linspace(20, 60, 9)
        k = 6.27e6 + 2.0e4 * T + 3e4 * rng.standard_normal(T.size)
        trend = stiffness_trend(T, k)
        ref = scipy.stats.linregress(T, k)
        assert trend.slope_N_per_m_per_C == pytest.approx(ref.slope, rel=1e-10)
        assert trend.r2 == pytest.approx(ref.rvalue ** 2, rel=1e-10)
        half = scipy.stats.t.ppf(0.975, 7) * ref.stderr
        assert trend.slope_ci95[1] - trend.slope_N_per_m_per_C == pytest.approx(half, rel=1e-9)
        covered += trend.slope_ci95[0] <= 2.0e4 <= trend.slope_ci95[1]
    assert 0.90 <= covered / 200 <= 0.99


def test_two_points_have_no_interval_one_point_is_an_error():
    trend = stiffness_trend([20.0, 40.0], [6.0e6, 6.4e6])
    assert trend.slope_ci95 is None and trend.slope_N_per_m_per_C == pytest.approx(2e4)
    with pytest.raises(AnalysisError, match="at least two"):
        stiffness_trend([20.0, 20.0], [6.0e6, 6.1e6])


def test_window_mean_is_the_time_average_of_the_interpolant():
    t = np.array([0.0, 10.0, 20.0, 30.0])
    v = np.array([20.0, 30.0, 30.0, 40.0])
    assert window_mean(t, v, 0.0, 30.0) == pytest.approx((25 * 10 + 30 * 10 + 35 * 10) / 30)
    assert window_mean(t, v, 5.0, 15.0) == pytest.approx((27.5 * 5 + 30.0 * 5) / 10)
    assert window_mean(t, v, 5.0, 15.0) == pytest.approx(
        np.mean(np.interp(np.linspace(5, 15, 100001), t, v)), rel=1e-6)
    with pytest.raises(AnalysisError, match="outside"):
        window_mean(t, v, 40.0, 50.0)


def test_vibration_change_default_from_coolest_to_plus_20_K():
    """The paper: RMS -65.1 % at 5000 rpm from 20 to 40 C."""
    points = [VibrationPoint(5000.0, "disp_nose_x", T, rms, pp) for T, rms, pp in
              ((20.1, 1.0e-6, 4.0e-6), (30.0, 0.6e-6, 2.5e-6), (40.2, 0.349e-6, 1.476e-6),
               (50.0, 0.3e-6, 1.2e-6))]
    points.append(VibrationPoint(10000.0, "disp_nose_x", 20.0, 2.0e-6, 8.0e-6))   # one temperature
    (change,) = vibration_change(points)
    assert (change.from_C, change.to_C) == (20.1, 40.2)
    assert change.rms_change_percent == pytest.approx(-65.1)
    assert change.peak_to_peak_change_percent == pytest.approx(-63.1)
    (chosen,) = vibration_change(points, from_C=30.0, to_C=50.0)
    assert (chosen.from_C, chosen.to_C) == (30.0, 50.0)
    assert chosen.rms_change_percent == pytest.approx(-50.0)

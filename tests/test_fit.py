"""The fit: weighted least squares against closed forms, identifiability, the physical prediction
against PHYSICS-NOTES.md, competing explanations, and the temperature for a target."""
from __future__ import annotations

import math

import numpy as np
import pytest
import report_fixtures as rf
from scipy import stats

from analysis import fit
from rigsim.bearing import preset
from rigsim.errors import AnalysisError
from rigsim.rotor import PAPER_SHAFT, Shaft

TEMPERATURES_C = np.arange(20.0, 61.0, 5.0)


def _data(k: np.ndarray, sigma: np.ndarray, seed: int, t=TEMPERATURES_C) -> fit.StiffnessData:
    rng = np.random.default_rng(seed)
    return fit.StiffnessData(tuple(f"run-{i:04d}" for i in range(len(t))), np.asarray(t, float),
                             k + rng.normal(0.0, 1.0, len(t)) * sigma, sigma)


# ---- the weighted least squares against closed forms -------------------------------------------

def test_linear_fit_equals_the_closed_form_with_its_band() -> None:
    truth = 6.67e6 + 2.0e4 * (TEMPERATURES_C - 20.0)
    data = _data(truth, np.full(TEMPERATURES_C.size, 3.0e4), seed=1)
    line = fit.fit_explanation(fit.linear_explanation(data, 20.0), data)
    x, y, n = data.temperature_C - 20.0, data.stiffness_N_per_m, data.n
    slope, intercept = np.polyfit(x, y, 1)
    assert line.parameter("slope_N_per_m_per_C").value == pytest.approx(slope, rel=1e-7)
    assert line.parameter("stiffness_ref_N_per_m").value == pytest.approx(intercept, rel=1e-9)
    # classical OLS: s^2 = SSR/(n-2), se(slope) = s / sqrt(Sxx), band t s sqrt(1/n + (x-xbar)^2/Sxx)
    residual = y - (intercept + slope * x)
    s = math.sqrt(residual @ residual / (n - 2))
    sxx = np.sum((x - x.mean()) ** 2)
    t = stats.t.ppf(0.975, n - 2)
    lo, hi = line.parameter("slope_N_per_m_per_C").ci95
    assert (hi - lo) / 2 == pytest.approx(t * s / math.sqrt(sxx), rel=1e-4)
    grid = np.array([15.0, 40.0, 70.0])
    k, lower, upper = line.band(grid)
    half = t * s * np.sqrt(1 / n + (grid - 20.0 - x.mean()) ** 2 / sxx)
    np.testing.assert_allclose(upper - k, half, rtol=1e-4)
    np.testing.assert_allclose(k - lower, half, rtol=1e-4)
    assert line.dof == n - 2 and line.chi2 == pytest.approx(residual @ residual / 3.0e4 ** 2)


def test_a_common_systematic_error_adds_its_closed_form_covariance() -> None:
    # scaling every point by (1 + d) scales the fitted line by (1 + d): the intercept moves by
    # d a and the slope by d b, so the added covariance is s_d^2 [a b]^T [a b]
    truth = 6.67e6 + 2.0e4 * (TEMPERATURES_C - 20.0)
    plain = _data(truth, np.full(TEMPERATURES_C.size, 3.0e4), seed=1)
    with_sys = fit.StiffnessData(plain.run_ids, plain.temperature_C, plain.stiffness_N_per_m,
                                 plain.sigma_N_per_m, systematic_fraction=0.002)
    a_fit = fit.fit_explanation(fit.linear_explanation(plain, 20.0), plain)
    b_fit = fit.fit_explanation(fit.linear_explanation(with_sys, 20.0), with_sys)
    a = a_fit.parameter("stiffness_ref_N_per_m").value
    b = a_fit.parameter("slope_N_per_m_per_C").value
    expected = a_fit.covariance + 0.002 ** 2 * np.outer([a, b], [a, b])
    np.testing.assert_allclose(b_fit.covariance, expected, rtol=1e-6)
    assert b_fit.parameter("slope_N_per_m_per_C").value == pytest.approx(b, rel=1e-9)


def test_intervals_cover_the_truth_at_their_rate() -> None:
    truth = 6.67e6 + 2.0e4 * (TEMPERATURES_C - 20.0)
    covered = 0
    trials = 200
    for seed in range(trials):
        data = _data(truth, np.full(TEMPERATURES_C.size, 3.0e4), seed=seed)
        lo, hi = fit.fit_explanation(fit.linear_explanation(data, 20.0), data).parameter(
            "slope_N_per_m_per_C").ci95
        covered += lo <= 2.0e4 <= hi
    # 95 % nominal: binomial 2-sigma band for 200 trials is about 92-98 %
    assert 0.91 <= covered / trials <= 0.99


def test_a_parameter_the_data_cannot_determine_is_held_with_a_warning() -> None:
    truth = 6.67e6 + 2.0e4 * (TEMPERATURES_C - 20.0)
    data = _data(truth, np.full(TEMPERATURES_C.size, 3.0e4), seed=2)
    product = fit.Explanation(
        "product", "level = gain * base: only the product is determined",
        lambda v, t: v["gain"] * v["base_N_per_m"] + v["slope"] * (t - 20.0),
        (fit.Parameter("slope", "N/m/degC", 1e4, 1e4),
         fit.Parameter("gain", "-", 1.0, 1.0, 0.0, 10.0),
         fit.Parameter("base_N_per_m", "N/m", 6e6, 6e6, 0.0)))
    result = fit.fit_explanation(product, data)
    assert result.free_names == ["slope", "gain"]
    held = result.parameter("base_N_per_m")
    assert not held.free and held.value == 6e6 and held.ci95 is None
    assert any("base_N_per_m not identifiable" in w and "held at its nominal" in w
               for w in result.warnings)
    assert result.parameter("slope").ci95[0] < 2.0e4 < result.parameter("slope").ci95[1]


def test_points_from_a_result_take_their_intervals_and_skip_nulls() -> None:
    result = rf.campaign_result()
    data = fit.StiffnessData.from_result(result)
    impact = [r for r in result["runs"] if r["kind"] == "impact"]
    good = [r for r in impact if r["static_stiffness_N_per_m"] is not None]
    assert data.n == len(good) == len(impact) - 1
    lo, hi = good[0]["static_stiffness_ci95_N_per_m"]
    assert data.sigma_N_per_m[0] == pytest.approx((hi - lo) / 2 / 1.959964, rel=1e-6)
    assert any("run-0028: no static stiffness" in w for w in data.warnings)
    good[1]["static_stiffness_ci95_N_per_m"] = None
    patched = fit.StiffnessData.from_result(result)
    assert patched.sigma_N_per_m[1] == pytest.approx(np.median(np.delete(patched.sigma_N_per_m, 1)))
    empty = fit.StiffnessData((), np.zeros(0), np.zeros(0), np.zeros(0))
    with pytest.raises(AnalysisError, match="nothing to fit"):
        fit.fit_explanation(fit.linear_explanation(data), empty)


# ---- the physical prediction ------------------------------------------------------------------

@pytest.fixture(scope="module")
def paper_rig() -> fit.RigModel:
    """PHYSICS-NOTES.md's shaft, B7007C bearings at 30 and 190 mm, hammer at the nose."""
    return fit.RigModel(preset("B7007C"), Shaft.from_dict(PAPER_SHAFT), (0.030, 0.190), 0.300,
                        20.0, 100.0, "rigid", 0.1e-6, 1.0e8)


def test_nose_stiffness_matches_the_physics_notes(paper_rig) -> None:
    # 6.34e7 N/m effective support per bearing gives 6.667e6 N/m at the nose (PHYSICS-NOTES.md)
    k_bearing = float(fit.bearing_states(paper_rig, [20.0]).radial_stiffness_N_per_m[0])
    housing = 1.0 / (1.0 / 6.34e7 - 1.0 / k_bearing)
    k = fit.system_stiffness(paper_rig, [20.0], housing_stiffness_N_per_m=housing)
    assert k[0] == pytest.approx(6.667e6, rel=5e-3)


def test_ball_growth_alone_moves_the_nose_by_one_or_two_percent(paper_rig) -> None:
    # PHYSICS-NOTES.md: ball growth at constant preload: at most 1-2 % at the nose over 40 K
    k = fit.system_stiffness(paper_rig, [20.0, 60.0], preload_mode="spring", preload_N=300.0,
                             interference_rate_m_per_K=0.0)
    assert 0.0 < k[1] / k[0] - 1.0 < 0.02
    k = fit.system_stiffness(paper_rig, [20.0, 60.0])   # interference 0.1 um/K, rigid
    assert k[1] / k[0] - 1.0 > 0.05


@pytest.mark.parametrize("truth_mode", ["rigid", "spring"])
def test_the_data_choose_the_mechanism_that_made_them(paper_rig, truth_mode) -> None:
    if truth_mode == "rigid":
        k = fit.system_stiffness(paper_rig, TEMPERATURES_C)
    else:
        k = fit.system_stiffness(paper_rig, TEMPERATURES_C, preload_mode="spring",
                                 interference_rate_m_per_K=0.0)
    data = _data(k, 0.0035 * k, seed=4)
    comparison = fit.fit_stiffness_trend(paper_rig, data)
    expected = fit.INTERFERENCE if truth_mode == "rigid" else fit.PAPER_MECHANISM
    if truth_mode == "rigid":
        assert comparison.preferred == expected
        assert "support interference decisively over ball-growth" in comparison.verdict
        rate = comparison.fit(fit.INTERFERENCE).parameter("interference_rate_m_per_K")
        assert rate.free and rate.ci95[0] < 0.1e-6 < rate.ci95[1]
    else:
        # ball growth is nested in interference (rate 0 in spring mode is its limit): the simpler
        # explanation must not lose, and the fitted rate must be compatible with zero
        ball = comparison.fit(fit.PAPER_MECHANISM)
        assert ball.p_value > 1e-3
        inter = comparison.fit(fit.INTERFERENCE)
        assert ball.aicc <= inter.aicc + 4.0


# ---- the temperature for a target --------------------------------------------------------------

def test_temperature_for_a_stiffness_target_inverts_the_line() -> None:
    truth = 6.67e6 + 2.0e4 * (TEMPERATURES_C - 20.0)
    data = _data(truth, np.full(TEMPERATURES_C.size, 3.0e4), seed=5)
    line = fit.fit_explanation(fit.linear_explanation(data, 20.0), data)
    a = line.parameter("stiffness_ref_N_per_m").value
    b = line.parameter("slope_N_per_m_per_C").value
    answer = fit.temperature_for_stiffness(line, 7.0e6, range_C=(20.0, 80.0), step_C=0.05)
    assert answer.reachable
    assert answer.temperature_C == pytest.approx(20.0 + (7.0e6 - a) / b, abs=0.01)
    lo, hi = answer.ci95_C
    assert lo < answer.temperature_C < hi and hi - lo < 3.0
    far = fit.temperature_for_stiffness(line, 9.0e6, range_C=(20.0, 80.0))
    assert not far.reachable and far.temperature_C is None and "out of reach" in far.message
    beyond = fit.temperature_for_stiffness(line, 7.7e6, range_C=(20.0, 80.0))
    assert beyond.reachable and any("extrapolation" in w for w in beyond.warnings)


def test_temperature_for_a_vibration_target_brackets_it_between_measured_points() -> None:
    result = rf.campaign_result()
    answers = fit.temperature_for_vibration_change(result, -40.0, speed_rpm=5000.0)
    assert len(answers) == 1 and answers[0].reachable
    # RMS falls as 0.35 + 0.65 exp(-(T-20)/7): -33.2 % at 25 C, -49.4 % at 30 C
    c25, c30 = (100 * (0.65 * np.exp(-(t - 20.0) / 7.0) - 0.65) for t in (25.0, 30.0))
    expected = 25.0 + 5.0 * (-40.0 - c25) / (c30 - c25)
    assert answers[0].temperature_C == pytest.approx(expected, abs=0.1)
    assert answers[0].ci95_C == pytest.approx((25.0, 30.0), abs=0.1)
    out = fit.temperature_for_vibration_change(result, -90.0, signal="acc_front")
    assert [a.reachable for a in out] == [False, False] and "out of reach" in out[0].message
    with pytest.raises(AnalysisError, match="no vibration signal 'nope'"):
        fit.temperature_for_vibration_change(result, -40.0, signal="nope")


# ---- the simulator's own campaign ---------------------------------------------------------------

@pytest.fixture(scope="module")
def campaign():
    """The shipped simulated campaign analysed by the real pipeline, with the simulator's truth."""
    from analysis.datasets import path
    from analysis.session import analyze_session
    from daq.store import open_session

    session = path("paper-campaign")
    result = analyze_session(session).to_dict()
    with open_session(session) as s:
        description = s.attrs["rig"]
        truth = {r.run_id: s.truth(r.run_id) for r in s.runs if r.kind == "impact"}
    return result, description, truth


def test_the_prediction_is_the_simulators_truth(campaign) -> None:
    _, description, truth = campaign
    model = fit.rig_model(description)
    temperatures = [t["bearing_temperature_C"] for t in truth.values()]
    predicted = fit.system_stiffness(model, temperatures)
    expected = [t["static_stiffness_N_per_m"] for t in truth.values()]
    np.testing.assert_allclose(predicted, expected, rtol=1e-9)


def test_the_fit_recovers_the_simulators_parameters_within_their_intervals(campaign) -> None:
    result, description, _ = campaign
    model = fit.rig_model(description)
    truth = {"interference_rate_m_per_K": model.interference_rate_m_per_K,
             "housing_stiffness_N_per_m": model.housing_stiffness_N_per_m,
             "preload_N": model.preload_N}
    data = fit.StiffnessData.from_result(result)
    assert data.n == 5 and data.weighted
    # start far from the truth: 0.1 um/K more interference, twice the housing and the preload
    start = {"interference_rate_m_per_K": truth["interference_rate_m_per_K"] + 0.1e-6,
             "housing_stiffness_N_per_m": 2 * truth["housing_stiffness_N_per_m"],
             "preload_N": 2 * truth["preload_N"]}
    fitted = fit.fit_explanation(fit.interference_explanation(model), data, initial=start)
    assert {"interference_rate_m_per_K", "housing_stiffness_N_per_m"} <= set(fitted.free_names)
    for name in fitted.free_names:
        lo, hi = fitted.parameter(name).ci95
        assert lo <= truth[name] <= hi, (name, lo, truth[name], hi)
    assert fitted.p_value > 1e-3
    comparison = fit.fit_stiffness_trend(model, data)
    assert comparison.preferred == fit.INTERFERENCE

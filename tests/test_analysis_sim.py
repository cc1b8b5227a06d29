"""The simulator's truth: a simulated campaign recorded with daq.store and analysed end to end.

Issue 6: the /truth static stiffness of every impact run within 2 %, the stiffness slope within
5 %, RMS and peak-to-peak of the noise-free signals within 2 %; the hits the simulator made
double or over-range are the ones rejected.
"""
from __future__ import annotations

import re

import numpy as np
import pytest

pytest.importorskip("rigsim.rig")

from analysis.session import AnalysisSettings, analyze_session
from analysis.trend import stiffness_trend

TEMPERATURES_C = (20.0, 40.0, 60.0)
SPEED_RPM = 5000.0
VIBRATION_S = 4.0


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    from daq.store import SeriesSpec, SessionWriter, SignalSpec
    from rigsim.rig import Rig

    rig = Rig.from_file(seed=1)
    path = tmp_path_factory.mktemp("sim") / "campaign.h5"
    specs = [SignalSpec(c.name, c.role, c.unit, c.sample_rate_Hz, c.location, c.direction,
                        c.sensor, c.sensitivity, c.sensitivity_unit, c.range_min, c.range_max)
             for c in rig.fast_channels]
    series = [SeriesSpec(c.name, c.role, c.unit, c.location, c.sensor) for c in rig.slow_channels]
    truth = {}   # kept from the simulator (the hit lists do not survive /truth as float attributes)
    with SessionWriter.create(path, rig=rig.description, series=series) as w:
        def slow(advanced):
            for name, (t, v) in advanced.items():
                if len(t):
                    w.append_series(name, t, v)

        def record(sim, kind, **attrs):
            run = w.begin_run(kind, specs, t_start_s=sim.t_start_s, **attrs)
            for block in sim.blocks(16384):
                run.append_many(block.data)
            slow(rig.advance(sim.duration_s))
            run.end(t_end_s=sim.t_start_s + sim.duration_s)
            truth[run.run_id] = sim.truth()
            w.write_truth(run.run_id, truth[run.run_id])

        for T in TEMPERATURES_C:
            rig.set_setpoint(T)
            slow(rig.advance(3 * 3600.0))          # soak: the paper waits for steady state
            record(rig.impact_run(8, 0.4), "impact", setpoint_temperature_C=T)
            rig.set_speed(SPEED_RPM)
            slow(rig.advance(30.0))
            record(rig.vibration_run(VIBRATION_S), "vibration", speed_rpm=SPEED_RPM,
                   setpoint_temperature_C=T)
            rig.set_speed(0.0)
            slow(rig.advance(30.0))
    noise = {c["name"]: float(c.get("noise_rms", 0.0)) for c in rig.description["channels"]}
    return analyze_session(path, AnalysisSettings()), truth, noise


def test_static_stiffness_of_every_impact_run_within_2_percent(campaign):
    result, truth, _ = campaign
    impact = [r for r in result.runs if r.kind == "impact"]
    assert len(impact) == 3
    for run in impact:
        measured = run.impact.stiffness.static.stiffness_N_per_m
        assert measured == pytest.approx(truth[run.run_id]["static_stiffness_N_per_m"], rel=0.02)


def test_stiffness_slope_within_5_percent(campaign):
    result, truth, _ = campaign
    impact = [r for r in result.runs if r.kind == "impact"]
    true_trend = stiffness_trend([truth[r.run_id]["bearing_temperature_C"] for r in impact],
                                 [truth[r.run_id]["static_stiffness_N_per_m"] for r in impact])
    assert result.stiffness_trend.slope_N_per_m_per_C == pytest.approx(
        true_trend.slope_N_per_m_per_C, rel=0.05)
    for r in impact:
        assert r.temperature_C == pytest.approx(truth[r.run_id]["bearing_temperature_C"], abs=0.1)


def test_the_simulators_bad_hits_are_rejected(campaign):
    result, truth, _ = campaign
    for run in (r for r in result.runs if r.kind == "impact"):
        t = truth[run.run_id]
        rejected = {h.hit: h.reason for h in run.impact.blocks.hits if not h.accepted}
        assert len(run.impact.blocks.hits) == t["n_hits"]
        for j in t["double_hits"]:
            assert rejected.get(j) == "double_hit", (run.run_id, j, rejected)
        for j in t["overrange_hits"]:
            assert rejected.get(j) == "overload", (run.run_id, j, rejected)
        assert set(rejected) == set(t["double_hits"]) | set(t["overrange_hits"])


def test_vibration_rms_within_2_percent_of_the_noise_free_signal(campaign):
    """The recorded signal is the noise-free one plus the sensor's independent noise: their RMS
    add in quadrature, so the measured RMS is compared with sqrt(truth^2 + noise^2)."""
    result, truth, noise = campaign
    for run in (r for r in result.runs if r.kind == "vibration"):
        for name, v in run.vibration.items():
            clean = truth[run.run_id][f"rms_{name}"]
            expected = np.hypot(clean, noise[name])
            assert v.metrics.rms == pytest.approx(expected, rel=0.02), (run.run_id, name)
            if noise[name] < 0.1 * clean:   # where the noise is negligible: the truth itself
                assert v.metrics.rms == pytest.approx(clean, rel=0.02), (run.run_id, name)


def test_vibration_peak_to_peak_against_the_noise_free_signal(campaign):
    """2 % of the noise-free peak-to-peak where the sensor noise is negligible; elsewhere the
    noise's extremes (a few sigma each way over 1e5 samples) are added to it -- issue 6's 2 %
    cannot hold there (the probe's 0.05 um rms adds about 10 % to a 3 um peak-to-peak)."""
    result, truth, noise = campaign
    for run in (r for r in result.runs if r.kind == "vibration"):
        for name, v in run.vibration.items():
            clean = truth[run.run_id][f"peak_to_peak_{name}"]
            sigma = noise[name]
            if 10 * sigma < 0.02 * clean:
                assert v.metrics.peak_to_peak == pytest.approx(clean, rel=0.02), (run.run_id, name)
            else:
                assert clean - 2 * sigma < v.metrics.peak_to_peak < clean + 12 * sigma, \
                    (run.run_id, name, v.metrics.peak_to_peak, clean, sigma)


@pytest.fixture(scope="module")
def noise_free_runs(tmp_path_factory):
    """The default rig with every sensor's noise set to zero (the file's text, one key changed
    per channel): what is recorded is then the noise-free signal through the AC coupling, the
    anti-alias filter and the 24-bit ADC, and issue 6's 2 % applies to it directly."""
    from daq.store import SessionWriter, SignalSpec
    from rigsim.description import DEFAULT_RIG
    from rigsim.rig import Rig

    text = DEFAULT_RIG.read_text()
    quiet, n = re.subn(r"(?m)^noise_rms = [0-9.eE+-]+", "noise_rms = 0.0", text)
    assert n >= 4
    folder = tmp_path_factory.mktemp("quiet")
    (folder / "quiet.toml").write_text(quiet)
    rig = Rig.from_file(folder / "quiet.toml", seed=3)
    assert all(c["noise_rms"] == 0.0 for c in rig.description["channels"])
    specs = [SignalSpec(c.name, c.role, c.unit, c.sample_rate_Hz, c.location, c.direction,
                        c.sensor, c.sensitivity, c.sensitivity_unit, c.range_min, c.range_max)
             for c in rig.fast_channels]
    path, truth = folder / "quiet.h5", {}
    with SessionWriter.create(path, rig=rig.description) as w:
        for T, speed in ((20.0, 5000.0), (40.0, 10000.0)):
            rig.set_setpoint(T)
            rig.advance(3 * 3600.0)
            rig.set_speed(speed)
            rig.advance(30.0)
            sim = rig.vibration_run(VIBRATION_S)
            run = w.begin_run("vibration", specs, t_start_s=sim.t_start_s, speed_rpm=speed)
            for block in sim.blocks(16384):
                run.append_many(block.data)
            rig.advance(sim.duration_s)
            run.end(t_end_s=sim.t_start_s + sim.duration_s)
            truth[run.run_id] = sim.truth()
    return analyze_session(path, AnalysisSettings()), truth


def test_vibration_of_noise_free_signals_within_2_percent(noise_free_runs):
    """Issue 6, as written: RMS and peak-to-peak of the noise-free signals within 2 % of the
    simulator's truth, on every channel (nose displacement, both housing accelerations)."""
    result, truth = noise_free_runs
    runs = [r for r in result.runs if r.kind == "vibration"]
    assert len(runs) == 2
    for run in runs:
        assert set(run.vibration) == {"disp_nose_x", "acc_front", "acc_rear"}
        for name, v in run.vibration.items():
            t = truth[run.run_id]
            assert v.metrics.rms == pytest.approx(t[f"rms_{name}"], rel=0.02), (run.run_id, name)
            assert v.metrics.peak_to_peak == pytest.approx(t[f"peak_to_peak_{name}"], rel=0.02), \
                (run.run_id, name)


def test_bearing_defect_lines_are_attached_to_vibration_runs(campaign):
    result, _, _ = campaign
    for run in (r for r in result.runs if r.kind == "vibration"):
        lines = run.defect_frequencies_Hz
        assert lines["bpfo_Hz"] == pytest.approx(616.7, rel=0.01)
        # the 1x line of the probe is where the spectrum says it is
        m = run.vibration["disp_nose_x"].metrics
        f = m.frequencies_Hz
        near = (f > 40) & (f < 200)
        assert abs(f[near][np.argmax(m.psd[near])] - SPEED_RPM / 60) < 2 * (f[1] - f[0])

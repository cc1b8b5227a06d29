"""Stiffness from impact FRFs against the closed-form SDOF and 2-DOF structures of tests/sdof.py.

Targets (issue 6): static stiffness within 1 %, natural frequency within 0.1 %, damping within 5 %
after the exponential-window correction -- with noise, and with double and clipped hits mixed in.
"""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
from sdof import LinearStructure, Pulse, impact_record, rig_like_sdof, two_dof

from analysis.frf import hit_spectra
from analysis.impact import process_hits
from analysis.stiffness import (
    StiffnessSettings,
    bootstrap_static_stiffness,
    fit_modes,
    fit_static_stiffness,
    impact_stiffness,
    min_dynamic_stiffness,
)
from rigsim.errors import AnalysisError

FS = 25_600.0


def campaign(structure: LinearStructure, *, n_hits: int = 10, noise: bool = True, seed: int = 0):
    """Hits 0.25 s apart; from 7 hits on, hit 3 is a double hit and hit 6 is clipped."""
    rng = np.random.default_rng(seed)
    times = [0.02 + 0.25 * i for i in range(n_hits)]
    pulses = [Pulse(t, 0.3e-3, 180.0 + 40.0 * rng.random()) for t in times]
    if n_hits > 6:
        pulses[6] = Pulse(times[6], 0.3e-3, 900.0)
        pulses.append(Pulse(times[3] + 0.0009, 0.3e-3, 90.0))
    force, response = impact_record(structure, pulses, duration_s=0.25 * n_hits + 0.05,
                                    force_noise_N=0.05 if noise else 0.0,
                                    response_noise=1e-7 if noise else 0.0, rng=rng,
                                    force_clip_N=500.0)
    return process_hits(force, response, FS, band_Hz=(5.0, 2000.0), force_range=(-500.0, 500.0))


@pytest.fixture(scope="module")
def sdof_result():
    structure = rig_like_sdof()
    hits = campaign(structure)
    spectra = hit_spectra(hits.force, hits.response, FS)
    return structure, hits, impact_stiffness(spectra, hits.accepted,
                                             decay_rate_per_s=hits.decay_rate_per_s)


def test_bad_hits_are_left_out_for_the_right_reason(sdof_result):
    _, hits, result = sdof_result
    assert {h.hit: h.reason for h in hits.hits if not h.accepted} == {3: "double_hit", 6: "overload"}
    assert result.n_hits == 8


def test_sdof_static_stiffness_frequency_and_damping(sdof_result):
    structure, hits, result = sdof_result
    (f_n, zeta), = structure.modes()
    assert abs(result.static.stiffness_N_per_m / structure.static_stiffness_N_per_m - 1) < 0.01
    assert abs(result.modal.static_stiffness_N_per_m / structure.static_stiffness_N_per_m - 1) < 0.01
    mode = result.first_mode
    assert abs(mode.natural_frequency_Hz / f_n - 1) < 0.001
    assert abs(mode.damping_ratio / zeta - 1) < 0.05
    # without the correction the window's damping would be reported: zeta + a / w_n
    assert mode.damping_ratio_uncorrected / zeta - 1 > 0.05
    expected_uncorrected = zeta + hits.decay_rate_per_s / (2 * np.pi * f_n)
    assert abs(mode.damping_ratio_uncorrected / expected_uncorrected - 1) < 0.05
    assert abs(mode.modal_stiffness_N_per_m / structure.static_stiffness_N_per_m - 1) < 0.01
    k_min = structure.static_stiffness_N_per_m * 2 * zeta * np.sqrt(1 - zeta ** 2)
    assert abs(result.min_dynamic_stiffness_N_per_m / k_min - 1) < 0.05
    assert result.coherence_min > 0.9
    lo, hi = result.static_ci95_N_per_m
    assert lo < result.static.stiffness_N_per_m < hi
    assert hi - lo < 0.03 * structure.static_stiffness_N_per_m


def test_two_dof_static_and_both_modes():
    structure = two_dof()
    hits = campaign(structure, seed=2)
    spectra = hit_spectra(hits.force, hits.response, FS)
    result = impact_stiffness(spectra, hits.accepted, decay_rate_per_s=hits.decay_rate_per_s)
    k = structure.static_stiffness_N_per_m
    assert abs(result.static.stiffness_N_per_m / k - 1) < 0.01
    assert abs(result.modal.static_stiffness_N_per_m / k - 1) < 0.01
    assert len(result.modal.modes) == 2
    for mode, (f_n, zeta) in zip(result.modal.modes, structure.modes(), strict=True):
        assert abs(mode.natural_frequency_Hz / f_n - 1) < 0.001
        assert abs(mode.damping_ratio / zeta - 1) < 0.05
    # modal stiffness at the driving point, w_r^2 / phi_r(1)^2 with mass-normalised real modes
    # (Rayleigh damping): the modes' compliances add up to the static compliance
    w2, phi = scipy.linalg.eigh(structure.stiffness_N_per_m, structure.mass_kg)
    modal_k = w2 / phi[0] ** 2
    assert np.sum(1 / modal_k) == pytest.approx(1 / k, rel=1e-12)
    for mode, k_r in zip(result.modal.modes, modal_k, strict=True):
        assert mode.modal_stiffness_N_per_m == pytest.approx(k_r, rel=0.01)


def test_static_fit_is_exact_on_a_closed_form_frf_with_window_shift():
    structure = rig_like_sdof()
    f = np.arange(0, 3000, 2.0)
    a = 35.0
    H_windowed = structure.receptance(a + 2j * np.pi * f)      # what the windowed FRF is
    fit = fit_static_stiffness(f, H_windowed, f_lo_Hz=5, f_hi_Hz=300, decay_rate_per_s=a)
    m = structure.mass_kg[0, 0]
    assert fit.stiffness_N_per_m == pytest.approx(structure.static_stiffness_N_per_m, rel=1e-9)
    assert fit.mass_kg == pytest.approx(m, rel=1e-6)
    assert fit.band_Hz[0] > 0 and fit.n_bins == 148            # DC never used
    naive = fit_static_stiffness(f, H_windowed, f_lo_Hz=5, f_hi_Hz=300)
    assert naive.stiffness_N_per_m > structure.static_stiffness_N_per_m * (1 + 1e-4)
    modal = fit_modes(f, H_windowed, band_Hz=(5, 2000), decay_rate_per_s=a)
    assert modal.modes[0].natural_frequency_Hz == pytest.approx(834.0, rel=1e-7)
    assert modal.modes[0].damping_ratio == pytest.approx(0.02, rel=1e-6)
    assert modal.relative_residual < 1e-8
    assert min_dynamic_stiffness(f, H_windowed, (5, 2000), modal) == pytest.approx(
        6.67e6 * 2 * 0.02 * np.sqrt(1 - 0.02 ** 2), rel=1e-5)


def test_too_few_bins_is_a_clear_error():
    f = np.arange(0, 3000, 100.0)
    H = rig_like_sdof().receptance(2j * np.pi * f)
    with pytest.raises(AnalysisError, match="coherent bins"):
        fit_static_stiffness(f, H, f_lo_Hz=5, f_hi_Hz=300)


def test_bootstrap_is_seeded_and_reproducible(sdof_result):
    _, hits, _ = sdof_result
    spectra = hit_spectra(hits.force, hits.response, FS)
    idx = np.flatnonzero(hits.accepted)
    kwargs = {"f_lo_Hz": 5.0, "f_hi_Hz": 330.0, "decay_rate_per_s": hits.decay_rate_per_s}
    s = StiffnessSettings(n_bootstrap=50, seed=4)
    one = bootstrap_static_stiffness(spectra, idx, s, **kwargs)
    two = bootstrap_static_stiffness(spectra, idx, s, **kwargs)
    other = bootstrap_static_stiffness(spectra, idx, StiffnessSettings(n_bootstrap=50, seed=5), **kwargs)
    assert one == two and one != other


def test_one_hit_gives_no_interval_and_says_why():
    hits = campaign(rig_like_sdof(), n_hits=2, noise=False)
    spectra = hit_spectra(hits.force, hits.response, FS)
    result = impact_stiffness(spectra, np.array([True, False]), decay_rate_per_s=hits.decay_rate_per_s)
    assert result.static_ci95_N_per_m is None
    assert any("at least 2" in w for w in result.warnings)
    with pytest.raises(AnalysisError, match="no accepted hits"):
        impact_stiffness(spectra, np.array([False, False]), decay_rate_per_s=0.0)


def test_peak_force_over_peak_displacement_is_not_the_stiffness(sdof_result):
    """The secant ratio of a hit depends on the tip (here 0.3 ms on an 834 Hz mode); the FRF fit
    does not."""
    structure, hits, result = sdof_result
    k = structure.static_stiffness_N_per_m
    first = np.flatnonzero(hits.accepted)[0]
    w = np.exp(-hits.decay_rate_per_s * (np.arange(hits.block_samples) - hits.pre_trigger_samples) / FS)
    secant = np.max(hits.force[first] / w) / np.max(np.abs(hits.response[first] / w))
    assert abs(secant / k - 1) > 0.08          # 10 % high here; 0.6x to 2.7x by tip
    assert abs(result.static.stiffness_N_per_m / k - 1) < 0.01

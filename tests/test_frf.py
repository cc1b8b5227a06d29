"""H1, H2, coherence: conventions, receptance conversion, and equality with pyFRF."""
from __future__ import annotations

import numpy as np
import pytest
from sdof import Pulse, impact_record, rig_like_sdof, two_dof

from analysis.frf import average_frf, frf, hit_spectra
from analysis.impact import process_hits
from rigsim.errors import AnalysisError

FS = 25_600.0


@pytest.fixture(scope="module")
def blocks():
    """Windowed blocks of ten hits on the exact 2-DOF chain, with noise on both channels."""
    pulses = [Pulse(0.02 + 0.25 * i, 0.3e-3, 200.0 + 10 * i) for i in range(10)]
    force, response = impact_record(two_dof(), pulses, duration_s=2.6, force_noise_N=0.2,
                                    response_noise=2e-7, rng=np.random.default_rng(3))
    return process_hits(force, response, FS, band_Hz=(5.0, 2000.0))


def test_equal_to_pyfrf_on_the_same_blocks(blocks):
    pyFRF = pytest.importorskip("pyFRF")
    ours = frf(blocks.force, blocks.response, FS)
    theirs = pyFRF.FRF(int(FS), exc=blocks.force, resp=blocks.response, exc_type="f",
                       resp_type="d", window="none")
    # pyFRF removes each block's mean (scipy's detrend="constant"); on a rectangular window that
    # changes the DC bin only, which an impact FRF never uses
    for ours_, theirs_ in ((ours.H1, theirs.get_H1()[0, 0]), (ours.H2, theirs.get_H2()[0, 0]),
                           (ours.coherence, theirs.get_coherence()[0])):
        assert np.max(np.abs(ours_[1:] - theirs_[1:]) / np.abs(theirs_[1:])) < 1e-10
    acc_theirs = pyFRF.FRF(int(FS), exc=blocks.force, resp=blocks.response, exc_type="f",
                           resp_type="a", window="none")
    acc_ours = frf(blocks.force, blocks.response, FS, response_quantity="acceleration")
    assert np.max(np.abs(acc_ours.H1[1:] / acc_theirs.get_H1()[0, 0, 1:] - 1)) < 1e-10


def test_driving_point_receptance_has_negative_imaginary_part_near_resonance():
    structure = rig_like_sdof()
    force, response = impact_record(structure, [Pulse(0.02, 0.3e-3, 200.0)], duration_s=0.25)
    result = frf(force[None, :], response[None, :], FS)
    f = result.frequencies_Hz
    near = (f > 700) & (f < 1000)
    assert np.all(result.H1.imag[near] < 0)
    assert np.all(result.H1.real[(f > 10) & (f < 700)] > 0)     # stiffness-controlled: in phase
    assert np.all(result.H1.real[(f > 1000) & (f < 3000)] < 0)  # mass-controlled: out of phase


def test_acceleration_is_converted_to_receptance():
    structure = rig_like_sdof()
    force, acc = impact_record(structure, [Pulse(0.02, 0.3e-3, 200.0)], duration_s=0.25,
                               quantity="acceleration")
    result = frf(force[None, :], acc[None, :], FS, response_quantity="acceleration")
    f = result.frequencies_Hz
    # below ~150 Hz an acceleration sampled without an analogue anti-alias filter (as here at 8x)
    # carries the aliased mass line of the pulse's kinks, and dividing by w^2 magnifies it
    band = (f >= 150) & (f <= 3000)
    truth = structure.receptance(2j * np.pi * f[band])
    assert np.max(np.abs(result.H1[band] / truth - 1)) < 5e-3
    assert np.isnan(result.H1[0])


def test_h1_unbiased_by_response_noise_h2_by_force_noise():
    structure = rig_like_sdof()
    pulses = [Pulse(0.02 + 0.25 * i, 0.3e-3, 200.0) for i in range(12)]
    clean_f, clean_x = impact_record(structure, pulses, duration_s=3.05)
    rng = np.random.default_rng(7)
    f_noise = clean_f + 2.0 * rng.standard_normal(clean_f.size)
    x_noise = clean_x + 1e-7 * rng.standard_normal(clean_x.size)
    clean = process_hits(clean_f, clean_x, FS, band_Hz=(5.0, 2000.0))
    n = clean.block_samples
    starts = [h.trigger_index - clean.pre_trigger_samples for h in clean.hits]

    def cut(x):
        return np.stack([x[s:s + n] for s in starts])

    freqs = np.fft.rfftfreq(n, 1 / FS)
    anti = (freqs > 1500) & (freqs < 2500)   # above the mode: noise matters, both biases show
    truth = structure.receptance(2j * np.pi * freqs[anti])
    resp_noisy = frf(cut(clean_f), cut(x_noise), FS)
    force_noisy = frf(cut(f_noise), cut(clean_x), FS)
    bias = lambda H: np.median(np.abs(H[anti]) / np.abs(truth))
    assert abs(bias(resp_noisy.H1) - 1) < 0.02 < bias(resp_noisy.H2) - 1
    assert abs(bias(force_noisy.H2) - 1) < 0.02 < 1 - bias(force_noisy.H1)
    assert np.all(resp_noisy.coherence[anti] < 0.999)
    assert np.allclose(resp_noisy.coherence, (resp_noisy.H1 / resp_noisy.H2).real, equal_nan=True)


def test_average_accepts_repeated_indices_and_rejects_empty(blocks):
    sp = hit_spectra(blocks.force, blocks.response, FS)
    twice = average_frf(sp, np.array([0, 0, 1, 1]))
    once = average_frf(sp, np.array([0, 1]))
    assert np.allclose(twice.H1[1:], once.H1[1:])
    with pytest.raises(AnalysisError, match="no accepted hits"):
        average_frf(sp, np.array([], dtype=int))
    with pytest.raises(AnalysisError, match="unknown response quantity"):
        hit_spectra(blocks.force, blocks.response, FS, response_quantity="strain")


def test_pyfrf_window_pair_applies_a_stationary_correction_we_do_not():
    """pyFRF's ("force", "exponential") pair scales H by N / sum(w_exp) (4.4x here, end value
    0.01). Our exponential window on both channels gives H(a + j w) with no factor at all."""
    pyFRF = pytest.importorskip("pyFRF")
    structure = rig_like_sdof()
    force, response = impact_record(structure, [Pulse(0.002, 0.3e-3, 200.0)], duration_s=0.2)
    n = force.size
    theirs = pyFRF.FRF(int(FS), exc=force, resp=response, exc_type="f", resp_type="d",
                       window=("force:0.05", "exponential:0.01")).get_H1()[0, 0]
    a = np.log(100.0) * FS / (n - 1)              # pyFRF's exponential: 0.01 at the last sample
    f = np.fft.rfftfreq(n, 1 / FS)
    band = (f > 20) & (f < 2000)
    truth = structure.receptance(a + 2j * np.pi * f[band])
    factor = np.median(np.abs(theirs[band] / truth))
    w = np.exp(np.log(0.01) * np.arange(n) / (n - 1))
    # ... and, its force unwindowed, by the exponential's value at the pulse (t = 2.15 ms)
    assert factor == pytest.approx(n / w.sum() * w[round(0.00215 * FS)], rel=0.01) and factor > 4
    ours = frf(force[None, :] * w, response[None, :] * w, FS)
    assert np.max(np.abs(ours.H1[band] / truth - 1)) < 5e-3

"""Hit finding, per-hit checks and windows, on exact responses of closed-form structures."""
from __future__ import annotations

import numpy as np
import pytest
from sdof import LinearStructure, Pulse, impact_record, rig_like_sdof

from analysis.frf import hit_spectra
from analysis.impact import (
    CheckSettings,
    TriggerSettings,
    exponential_window,
    find_triggers,
    force_window,
    overload_detail,
    process_hits,
    pulse_extent,
)
from rigsim.errors import AnalysisError

FS = 25_600.0
SPACING = 0.25


def hit_times(n: int) -> list[float]:
    return [0.02 + SPACING * i for i in range(n)]


@pytest.fixture(scope="module")
def mixed_record():
    """Eight hits: 0, 1, 4, 7 clean; 2 double; 3 soft tip; 5 clipped (force rail); 6 weak."""
    times = hit_times(8)
    pulses = [Pulse(t, 0.3e-3, 200.0) for t in times]
    pulses[3] = Pulse(times[3], 4e-3, 150.0)      # rubber tip: no force above ~300 Hz
    pulses[5] = Pulse(times[5], 0.3e-3, 600.0)    # beyond the hammer's range below
    pulses[6] = Pulse(times[6], 0.3e-3, 60.0)
    pulses.append(Pulse(times[2] + 0.0008, 0.3e-3, 70.0))   # hit 2 bounces
    force, response = impact_record(rig_like_sdof(), pulses, duration_s=2.1, force_noise_N=0.03,
                                    response_noise=5e-8, rng=np.random.default_rng(1))
    return force, response


def test_triggers_one_per_hit_in_time_order_with_holdoff(mixed_record):
    force, _ = mixed_record
    triggers, _, offset = find_triggers(force, FS, TriggerSettings())
    assert triggers.size == 8                     # the double hit does not trigger twice
    assert np.all(np.diff(triggers) > 0)
    expected = np.array(hit_times(8)) * FS
    assert np.all(np.abs(triggers - expected) < 0.001 * FS)   # within a ms of the pulse start
    assert abs(offset) < 0.1


def test_trigger_level_slope_and_hysteresis():
    f = np.zeros(2000)
    f[100:110] = 10.0
    f[110:130] = 4.0     # stays above the hysteresis level (2.5): no re-arm
    f[130:140] = 10.0
    f[1000:1010] = 10.0
    s = TriggerSettings(level_N=5.0, hysteresis_fraction=0.5, holdoff_s=0.0001)
    triggers, _, _ = find_triggers(f, 1000.0, s)
    assert triggers.tolist() == [100, 1000]
    # negative polarity finds downward pulses only
    triggers, _, _ = find_triggers(-f, 1000.0, TriggerSettings(level_N=5.0, polarity=-1))
    assert triggers.tolist() == [100, 1000]


def test_each_bad_hit_rejected_for_its_reason(mixed_record):
    force, response = mixed_record
    hb = process_hits(force, response, FS, band_Hz=(5.0, 2000.0), force_range=(-500.0, 500.0))
    reasons = {h.hit: h.reason for h in hb.hits}
    assert reasons == {0: None, 1: None, 2: "double_hit", 3: "force_bandwidth", 4: None,
                       5: "overload", 6: None, 7: None}
    assert [h.hit for h in hb.hits] == list(range(8))
    assert hb.accepted.tolist() == [r is None for r in reasons.values()]
    assert 0.3 < hb.hits[2].double_hit_ratio < 0.4    # 70 N after 200 N, measured in time
    assert all(h.detail for h in hb.hits if not h.accepted)


def test_clean_short_pulses_are_not_double_hits():
    """The spectral "PSD of the PSD" test flags these; the time-domain test must not."""
    pulses = [Pulse(t, tau, 300.0) for t, tau in zip(hit_times(4), (0.1e-3, 0.2e-3, 0.5e-3, 1e-3), strict=True)]
    force, response = impact_record(rig_like_sdof(), pulses, duration_s=1.1, force_noise_N=0.05,
                                    response_noise=5e-8)
    hb = process_hits(force, response, FS, band_Hz=(5.0, 1000.0))
    assert [h.reason for h in hb.hits] == [None] * 4


def test_not_decayed_when_the_block_is_too_short_for_the_damping():
    light = LinearStructure.sdof(6.67e6, 834.0, 0.001)   # decay time 190 ms; blocks 225 ms
    force, response = impact_record(light, [Pulse(t, 0.3e-3, 200.0) for t in hit_times(3)],
                                    duration_s=0.8)
    hb = process_hits(force, response, FS, band_Hz=(5.0, 2000.0))
    assert [h.reason for h in hb.hits] == ["not_decayed"] * 3
    assert all(h.decay_ratio > 0.2 for h in hb.hits)


def test_overload_against_range_and_runs_at_the_extreme():
    x = np.sin(np.linspace(0, 20, 500))
    assert overload_detail(x, -2.0, 2.0) == ""
    assert "outside the range" in overload_detail(x, -2.0, 0.99)
    clipped = np.minimum(x, 0.8)                     # a rail inside the stated range
    assert "consecutive samples" in overload_detail(clipped, -np.inf, np.inf, CheckSettings())


def test_response_overload_rejects_the_hit():
    force, response = impact_record(rig_like_sdof(), [Pulse(t, 0.3e-3, 200.0) for t in hit_times(2)],
                                    duration_s=0.6)
    limit = 0.5 * response.max()
    hb = process_hits(force, response, FS, band_Hz=(5.0, 2000.0), response_range=(-1.0, limit))
    assert [h.reason for h in hb.hits] == ["overload", "overload"]
    assert hb.hits[0].detail.startswith("response")


def test_block_past_the_record_end_is_kept_as_other():
    force, response = impact_record(rig_like_sdof(), [Pulse(0.02, 0.3e-3, 200.0), Pulse(0.27, 0.3e-3, 200.0)],
                                    duration_s=0.4)
    hb = process_hits(force, response, FS, band_Hz=(5.0, 2000.0),
                      trigger=TriggerSettings(block_length_s=0.2))
    assert [h.reason for h in hb.hits] == [None, "other"]


def test_no_hit_is_a_clear_error():
    with pytest.raises(AnalysisError, match="no hit"):
        process_hits(np.zeros(1000), np.zeros(1000), FS, band_Hz=(5.0, 2000.0))


def test_force_window_keeps_the_pulse_and_tapers_outside():
    w = force_window(100, 20, 30, 5)
    assert np.all(w[20:30] == 1.0) and np.all(w[:15] == 0.0) and np.all(w[35:] == 0.0)
    assert np.all(np.diff(w[14:21]) > 0) and np.all(np.diff(w[29:36]) < 0)
    force, _ = impact_record(rig_like_sdof(), [Pulse(0.01, 0.3e-3, 200.0)], duration_s=0.05)
    block = force[:1000]
    trigger = int(find_triggers(block, FS)[0][0])
    start, end, peak, _ = pulse_extent(block, pre=trigger)
    assert abs(peak - 200.0) < 10.0                 # sampled near the top of the half-sine
    windowed = block * force_window(block.size, start, end, 13)
    assert abs(windowed.sum() - block.sum()) < 1e-3 * block.sum()   # the impulse is kept


def test_exponential_window_gives_the_laplace_transform_at_a_plus_jw():
    """Windowed force and response of an exact SDOF: X_w / F_w = H(a + j w) (no amplitude fix)."""
    structure = rig_like_sdof()
    force, response = impact_record(structure, [Pulse(0.005, 0.3e-3, 200.0)], duration_s=0.2)
    pre = int(0.004 * FS)
    decay_rate = 60.0
    w = exponential_window(force.size - int(0.001 * FS), pre, FS, decay_rate)
    f_w = force[int(0.001 * FS):] * w
    x_w = response[int(0.001 * FS):] * w
    sp = hit_spectra(f_w, x_w, FS)
    H_w = sp.response[0] / sp.force[0]
    band = (sp.frequencies_Hz > 5) & (sp.frequencies_Hz < 2000)
    truth = structure.receptance(decay_rate + 2j * np.pi * sp.frequencies_Hz[band])
    assert np.max(np.abs(H_w[band] / truth - 1)) < 2e-3
    untouched = structure.receptance(2j * np.pi * sp.frequencies_Hz[band])
    assert np.max(np.abs(H_w[band] / untouched - 1)) > 0.05  # the window does change the FRF

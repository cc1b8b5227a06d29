"""rigsim.Rig: blocks, determinism, truth, slow channels, and the closed-loop stiffness test."""
from __future__ import annotations

import time

import numpy as np
import pytest

from rigsim.rig import FRAME, Rig

FS = 25600.0


@pytest.fixture(scope="module")
def rig() -> Rig:
    return Rig.from_file(None, seed=7)


def _concat(blocks, name):
    return np.concatenate([b.data[name] for b in blocks])


def test_channels_are_the_default_set(rig):
    fast = {c.name: c for c in rig.fast_channels}
    assert set(fast) == {"force", "disp_nose_x", "acc_front", "acc_rear"}
    assert {c.role for c in fast.values()} == {"hammer_force", "displacement", "acceleration"}
    assert all(c.sample_rate_Hz == FS for c in fast.values())
    assert fast["force"].range_max == pytest.approx(5.0 / 2.25e-3)      # the ADC limits it
    assert fast["disp_nose_x"].unit == "m" and fast["acc_front"].unit == "m/s^2"
    slow = {c.role for c in rig.slow_channels}
    assert slow == {"bearing_temperature", "ambient_temperature", "spindle_speed", "heater_power"}
    assert all(c.sample_rate_Hz == 10.0 for c in rig.slow_channels)
    import json
    json.dumps(rig.description)                                # JSON-able


def test_same_seed_bit_identical_whatever_the_block_size():
    def impact(block, seed=3):
        r = Rig.from_file(None, seed=seed)
        return r.impact_run(2, 0.8).blocks(block)

    whole = list(impact(10**9))
    assert len(whole) == 1
    odd = list(impact(FRAME + 7))
    small = list(impact(1000))
    for name in whole[0].data:
        ref = whole[0].data[name]
        assert np.array_equal(_concat(odd, name), ref)
        assert np.array_equal(_concat(small, name), ref)
    assert [b.first_sample for b in small[:3]] == [0, 1000, 2000]
    assert small[1].t_first_s == pytest.approx(small[0].t_first_s + 1000 / FS)
    other = list(impact(10**9, seed=4))
    assert not np.array_equal(other[0].data["disp_nose_x"], whole[0].data["disp_nose_x"])


def test_vibration_blocks_bit_identical_and_truth_from_the_whole_run():
    def vib(block):
        r = Rig.from_file(None, seed=5)
        r.set_speed(5000.0)
        r.advance(5.0)
        return r.vibration_run(1.5)

    a, b = vib(0), vib(0)
    blocks_a = list(a.blocks(4096))
    blocks_b = list(b.blocks(FRAME * 3))
    for name in blocks_a[0].data:
        assert np.array_equal(_concat(blocks_a, name), _concat(blocks_b, name))
    x = _concat(blocks_a, "disp_nose_x")
    assert len(x) == int(1.5 * FS)
    truth = a.truth()
    assert truth == b.truth()
    # the measured rms differs from the noise-free truth by the sensor noise only (0.05 um)
    rms = np.std(x)
    assert rms == pytest.approx(np.hypot(truth["rms_disp_nose_x"], 0.05e-6), rel=0.03)
    assert np.ptp(x) == pytest.approx(truth["peak_to_peak_disp_nose_x"], rel=0.15)
    fresh = vib(0).truth()                          # computed without consuming the blocks
    assert fresh["rms_disp_nose_x"] == truth["rms_disp_nose_x"]


def test_truth_is_the_physics_of_the_run(rig):
    run = rig.impact_run(1, 0.2)
    t = run.truth()
    for key in ("bearing_temperature_C", "preload_N", "static_stiffness_N_per_m",
                "natural_frequency_Hz", "damping_ratio", "contact_angle_inner_deg",
                "contact_angle_outer_deg", "bearing_radial_stiffness_N_per_m",
                "bearing_axial_stiffness_N_per_m"):
        assert np.isfinite(t[key]), key
    assert t["static_stiffness_N_per_m"] == pytest.approx(run.rotor.static_stiffness(0.3))
    k_b = t["bearing_radial_stiffness_N_per_m"]
    assert k_b == pytest.approx(run.condition.state.radial_stiffness_N_per_m)
    assert 500 < t["natural_frequency_Hz"] < 1200 and 0.005 < t["damping_ratio"] < 0.05


def _h1_static_stiffness(force, disp, fs, record_s, f_lo=20.0, f_hi=300.0):
    """A plain H1 over hits found by a force trigger, and a low-frequency fit of the dynamic
    stiffness Re(1/H) = k - m w^2 (the first mode far above the band)."""
    top = force.max()
    limit = 5.0 / 2.25e-3
    starts = []
    i = 0
    above = np.flatnonzero(force > 0.1 * np.median(np.sort(force)[-200:]))
    while i < len(above):
        s = above[i]
        starts.append(s)
        i = np.searchsorted(above, s + int(0.5 * record_s * fs))
    n = int(record_s * fs)
    sff = 0.0
    sfx = 0.0
    used = 0
    for s in starts:
        a = s - int(0.01 * fs)
        if a < 0 or a + n > len(force):
            continue
        f, x = force[a:a + n], disp[a:a + n]
        if f.max() >= limit * 0.999:                  # an overloaded hit: rejected
            continue
        F, X = np.fft.rfft(f), np.fft.rfft(x)
        sff = sff + np.abs(F) ** 2
        sfx = sfx + np.conj(F) * X
        used += 1
    assert used >= 3, top
    freqs = np.fft.rfftfreq(n, 1 / fs)
    H = sfx / sff
    band = (freqs >= f_lo) & (freqs <= f_hi)
    w2 = (2 * np.pi * freqs[band]) ** 2
    dyn = np.real(1.0 / H[band])
    _, k = np.polyfit(w2, dyn, 1)
    return k


def test_closed_loop_hammer_static_stiffness_within_2_percent(rig):
    run = rig.impact_run(8, 0.5)
    blocks = list(run.blocks(8192))
    # analysed records of 0.4 s: the next hit (0.5 s later, +-2 % jitter) stays out of them
    k = _h1_static_stiffness(_concat(blocks, "force"), _concat(blocks, "disp_nose_x"), FS, 0.4)
    truth = run.truth()["static_stiffness_N_per_m"]
    assert k == pytest.approx(truth, rel=0.02)


def test_hits_clip_at_the_range_and_double_hits_occur():
    r = Rig.from_file(None, seed=11)
    run = r.impact_run(60, 0.05)
    force = _concat(list(run.blocks(1 << 16)), "force")
    limit = next(c for c in r.fast_channels if c.name == "force").range_max
    t = run.truth()
    if t["overrange_hits"]:
        assert np.sum(force == limit) >= 1                # a clipped sample sits at the limit
    assert force.max() <= limit
    assert any(h.is_double for h in run.hits) or any(h.is_overrange for h in run.hits)


def test_slow_channels_soak_in_simulated_time():
    r = Rig.from_file(None, seed=2)
    r.set_setpoint(40.0)
    t0 = time.process_time()
    out = r.advance(8 * 3600.0)
    cpu = time.process_time() - t0
    assert cpu < 10.0                                      # seconds of CPU for an 8 h soak
    t, temp = out["temp_bearing_front"]
    assert len(t) == 8 * 3600 * 10 and t[0] == pytest.approx(0.1)
    assert temp[0] == pytest.approx(20.0, abs=0.1)
    assert temp[-1] == pytest.approx(40.0, abs=0.3)        # the controller holds the setpoint
    assert r.bearing_temperature_C == pytest.approx(40.0, abs=0.5)
    p = out["heater_power"][1]
    assert p.max() <= 150.0 and p[-1] > 0
    # the same soak in other pieces gives the same slow samples
    r2 = Rig.from_file(None, seed=2)
    r2.set_setpoint(40.0)
    parts = [r2.advance(d) for d in (1234.5, 3600.0, 8 * 3600.0 - 4834.5)]
    temp2 = np.concatenate([p["temp_bearing_front"][1] for p in parts])
    np.testing.assert_array_equal(temp2, temp)


def test_speed_ramps_and_runs_check_the_state():
    from rigsim.errors import ConfigError
    r = Rig.from_file(None, seed=0)
    r.set_speed(10000.0)
    speed = r.advance(6.0)["spindle_speed"][1]
    assert speed[0] < 500 and speed[-1] == pytest.approx(10000.0, abs=3)
    with pytest.raises(ConfigError, match="standstill"):
        r.impact_run(1, 0.5)
    r.set_speed(0.0)
    with pytest.raises(ConfigError, match="standstill"):
        r.vibration_run(1.0)


def test_impact_frf_is_the_rotor_receptance():
    """The whole hammer chain (pulses, exact modal response, anti-alias, sensors): the measured
    H1 equals the FE rotor's receptance, and the housing accelerance its bearing-point one."""
    r = Rig.from_file(None, seed=31)
    run = r.impact_run(6, 0.5)
    blocks = list(run.blocks(1 << 15))
    force = _concat(blocks, "force")
    n = int(0.4 * FS)
    limit = 5.0 / 2.25e-3
    sff = 0.0
    sfx = {"disp_nose_x": 0.0, "acc_front": 0.0}
    for hit in run.hits:
        a = int(hit.t_s * FS) - int(0.01 * FS)
        f = force[a:a + n]
        if f.max() >= 0.999 * limit:
            continue
        F = np.fft.rfft(f)
        sff = sff + np.abs(F) ** 2
        for name, acc in list(sfx.items()):
            sfx[name] = acc + np.conj(F) * np.fft.rfft(_concat(blocks, name)[a:a + n])
    freqs = np.fft.rfftfreq(n, 1 / FS)
    # where the response stands well above the probe's 0.05 um noise (modes at 799, 1247 Hz)
    band = (freqs >= 50) & (freqs <= 1100)
    expected = run.rotor.receptance(freqs[band], 0.3, 0.3)
    measured = (sfx["disp_nose_x"] / sff)[band]
    np.testing.assert_allclose(np.abs(measured), np.abs(expected), rtol=0.03)
    k_b = run.condition.radial_stiffness_N_per_m
    ratio = k_b / (k_b + 4.0e8)
    band = (freqs >= 200) & (freqs <= 1100)   # accelerance grows as w^2: above the noise
    w = 2 * np.pi * freqs[band]
    expected_acc = -(w**2) * ratio * run.rotor.receptance(freqs[band], 0.3, 0.19)
    measured_acc = (sfx["acc_front"] / sff)[band]
    np.testing.assert_allclose(np.abs(measured_acc), np.abs(expected_acc), rtol=0.05)

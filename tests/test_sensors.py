"""The sensor and DAQ chain: sensitivity, quantisation, clipping, AC coupling, anti-alias."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from rigsim.errors import ConfigError
from rigsim.sensors import (
    ADC,
    Channel,
    Sensor,
    accelerometer,
    anti_alias,
    decimation_taps,
    highpass_sos,
    limits,
    quantise,
)

FS = 25600.0


def _probe(**kw) -> Sensor:
    base = {"model": "probe", "unit": "m", "sensitivity_V_per_unit": 7870.0,
            "sensitivity_unit": "V/m", "range_min": -1.0e-3, "range_max": 1.0e-3}
    base.update(kw)
    return Sensor(**base)


def test_lsb_of_a_24_bit_5_volt_adc():
    assert ADC().lsb_V == pytest.approx(10.0 / 2**24)
    assert ADC().lsb_V == pytest.approx(0.596e-6, rel=1e-3)


def test_quantisation_step_and_error_bound():
    lsb = ADC().lsb_V
    v = np.random.default_rng(0).uniform(-1, 1, 100000)
    q = quantise(v, lsb)
    assert np.abs(q - v).max() <= lsb / 2 * (1 + 1e-9)
    steps = np.unique(np.round(np.diff(np.unique(q)) / lsb))
    assert steps.min() == 1.0                     # adjacent codes one LSB apart
    assert np.std(q - v) == pytest.approx(lsb / np.sqrt(12), rel=0.02)


def test_round_trip_in_engineering_units_and_sensitivity():
    ch = Channel(_probe(), FS)
    x = np.linspace(-5e-4, 5e-4, 1001)
    y = ch.measure(x)
    # one LSB in metres: 0.596 uV / 7870 V/m
    assert np.abs(y - x).max() <= ADC().lsb_V / 7870.0 / 2 * (1 + 1e-9)


def test_clipped_samples_sit_at_the_range_limit():
    acc = accelerometer(highpass_Hz=0.0)          # +-50 g at 100 mV/g: 4.9 V, inside +-5 V
    ch = Channel(acc, FS)
    lo, hi = ch.range
    assert hi == pytest.approx(50 * 9.80665) and lo == -hi
    x = np.array([0.0, 2 * hi, -3 * hi, 0.5 * hi])
    y = ch.measure(x)
    assert y[1] == hi and y[2] == lo              # exactly the limit, not nearby
    assert abs(y[3] - 0.5 * hi) < 1e-5
    # a hammer at 2.25 mV/N is limited by the ADC (5 V / 2.25 mV/N = 2222 N), not its 2224 N
    hammer = Sensor("086C03", "N", 2.25e-3, "V/N", -2224.0, 2224.0)
    assert limits(hammer, ADC())[1] == pytest.approx(5.0 / 2.25e-3)
    assert Channel(hammer, FS).measure(np.array([3000.0]))[0] == limits(hammer, ADC())[1]


def test_ac_coupling_corner_and_dc_rejection():
    sos = highpass_sos(0.5, FS)
    _, h = signal.sosfreqz(sos, worN=[0.05, 0.5, 5.0, 50.0], fs=FS)
    mag = np.abs(h)
    assert mag[1] == pytest.approx(np.sqrt(0.5), rel=1e-3)       # -3 dB at the corner
    assert mag[0] == pytest.approx(0.1 / np.sqrt(1.01), rel=1e-2)  # first-order slope
    assert mag[3] == pytest.approx(1.0, abs=1e-4)
    ch = Channel(accelerometer(noise_g=0.0), FS)
    t = np.arange(int(20 * FS)) / FS
    y = ch.measure(1.0 + 0.0 * t + np.where(t > 1.0, 2.0, 0.0))   # a step after 1 s
    assert abs(y[int(0.5 * FS)]) < 1e-4            # settled coupling: DC removed from the start
    assert y[int(1.0 * FS) + 2] == pytest.approx(2.0, rel=1e-3)
    assert abs(y[-1]) < 2.0 * np.exp(-2 * np.pi * 0.5 * 18) + 1e-5   # decays with tau = 1/(2 pi fc)


def test_channel_state_makes_pieces_identical_to_the_whole():
    rng = np.random.default_rng(3)
    x, n = rng.standard_normal(10000), rng.standard_normal(10000)
    whole = Channel(accelerometer(), FS).measure(x, n)
    ch = Channel(accelerometer(), FS)
    parts = np.concatenate([ch.measure(x[a:b], n[a:b]) for a, b in [(0, 1), (1, 777), (777, 10000)]])
    assert np.array_equal(whole, parts)


def test_noise_floor_scaled_to_the_sensor_rms():
    ch = Channel(_probe(noise_rms=0.1e-6), FS)
    y = ch.measure(np.zeros(200000), np.random.default_rng(0).standard_normal(200000))
    assert np.std(y) == pytest.approx(0.1e-6, rel=0.02)


def test_anti_alias_passes_to_0p45_fs_and_stops_what_would_alias():
    factor = 4
    taps = decimation_taps(factor)
    w, h = signal.freqz(taps, worN=4096, fs=FS * factor)
    mag = np.abs(h)
    assert np.abs(mag[w <= 0.45 * FS] - 1).max() < 1e-3
    assert mag[w >= 0.55 * FS].max() < 1e-4        # about -100 dB where it would fold in band
    t = np.arange(20000) / (FS * factor)
    tone = np.sin(2 * np.pi * 3000.0 * t)
    out = anti_alias(tone, factor)
    ref = tone[::factor]
    np.testing.assert_allclose(out[200:-200], ref[200:-200], atol=1e-3)   # zero delay


def test_bad_sensor_values_are_config_errors():
    with pytest.raises(ConfigError, match="range"):
        _probe(range_min=0.0)
    with pytest.raises(ConfigError, match="sensitivity"):
        _probe(sensitivity_V_per_unit=-1.0)


def test_ac_coupling_equals_the_reference_section_to_one_code():
    """The chain's first-order section (run as lfilter, in ADC codes) against scipy's sosfilt of
    the same Butterworth high-pass applied in volts: the same codes but for rounding ties."""
    ch = Channel(accelerometer(), FS)
    s, lsb = ch.sensor.sensitivity_V_per_unit, ch.adc.lsb_V
    rng = np.random.default_rng(11)
    t = np.arange(100000) / FS
    x = 3.0 + 20.0 * np.sin(2 * np.pi * 160.0 * t) + rng.standard_normal(t.size)
    noise = rng.standard_normal(t.size)
    ch.reset(3.0)
    y = ch.measure(x, noise)
    volts = (x + ch.sensor.noise_rms * noise) * s
    sos = highpass_sos(0.5, FS)
    ref_V, _ = signal.sosfilt(sos, volts, zi=signal.sosfilt_zi(sos) * 3.0 * s)
    codes, ref_codes = np.round(y * s / lsb), np.round(ref_V / lsb)
    assert np.abs(codes - ref_codes).max() <= 1
    assert np.mean(codes != ref_codes) < 1e-3


@pytest.fixture(scope="module")
def vibration_frames():
    """Four frames of a 10 000 rpm run of the default rig: measured and noise-free samples, and
    the noise-free samples again without the background (the background alone is the
    difference)."""
    from rigsim.rig import FRAME, Rig
    rig = Rig.from_file(None, seed=2)
    rig.set_speed(10000.0)
    rig.advance(10.0)
    run = rig.vibration_run(4 * FRAME / FS)
    frames = list(run._frames())
    quiet = {name: None for name in run._background}
    with_bg, run._background = run._background, quiet
    state: dict = {}
    no_bg = [run._clean_frame(f, f * FRAME, (f + 1) * FRAME, state) for f in range(4)]
    run._background = with_bg
    def cat(parts, n):
        return np.concatenate([p[n] for p in parts])

    names = [c.name for c in rig.fast_channels]
    return {"rig": rig,
            "measured": {n: cat([f[2] for f in frames], n) for n in names},
            "clean": {n: cat([f[1] for f in frames], n) for n in names},
            "no_background": {n: cat(no_bg, n) for n in names}}


def test_sensor_noise_floor_is_white_at_the_configured_rms(vibration_frames):
    """The force channel of a running spindle carries only the sensor's noise: its rms is the
    configured noise_rms and its spectrum is flat (2 sigma^2 / fs per Hz) across the band."""
    rig = vibration_frames["rig"]
    sigma = next(c.noise_rms for c in rig._d.channels if c.name == "force")
    y = vibration_frames["measured"]["force"]
    assert not np.any(vibration_frames["clean"]["force"])
    assert np.std(y) == pytest.approx(sigma, rel=0.01)
    f, p = signal.welch(y, fs=FS, nperseg=4096)
    level = 2 * sigma**2 / FS
    for lo, hi in ((20.0, 1000.0), (1000.0, 5000.0), (5000.0, 11500.0)):
        band = (f >= lo) & (f < hi)
        assert np.mean(p[band]) == pytest.approx(level, rel=0.05)
    # frames draw independent streams: no frame repeats another, no correlation between them
    frame = 65536
    r = np.corrcoef(y[:frame], y[frame:2 * frame])[0, 1]
    assert abs(r) < 5 / np.sqrt(frame)


def test_background_has_its_rms_and_butterworth_corner(vibration_frames):
    """The running background: the configured rms (displacement at the probe, acceleration at
    the housings) and a second-order Butterworth spectrum, -3 dB at the corner."""
    rig = vibration_frames["rig"]
    run_cfg = rig._d.running
    corner = run_cfg.background_corner_Hz
    for name, rms in (("disp_nose_x", run_cfg.background_displacement_rms_m),
                      ("acc_front", run_cfg.background_acceleration_rms_m_per_s2)):
        bg = vibration_frames["clean"][name] - vibration_frames["no_background"][name]
        assert np.std(bg) == pytest.approx(rms, rel=0.03)
        f, p = signal.welch(bg, fs=FS, nperseg=4096)
        low = np.mean(p[(f > 20) & (f < 300)])
        at_corner = np.interp(corner, f, p)
        assert at_corner / low == pytest.approx(0.5, rel=0.1)

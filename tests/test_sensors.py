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

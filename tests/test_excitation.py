"""Hammer pulses and their modal response, checked against closed forms and integration."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from rigsim.errors import ConfigError
from rigsim.excitation import (
    HammerSpec,
    ModalArrays,
    Runout,
    draw_hits,
    half_sine,
    half_sine_free_decay,
    half_sine_modal_response,
    half_sine_spectrum,
    sdof_modal,
    unbalance_force_N,
)


def test_half_sine_spectrum_matches_numerical_transform():
    tau, f0 = 0.4e-3, 200.0
    t = np.linspace(0, tau, 20001)
    f = np.array([0.0, 300.0, 1250.0, 2500.0, 3000.0, 5000.0])
    numeric = [np.trapezoid(half_sine(t, f0, tau) * np.exp(-2j * np.pi * fi * t), t) for fi in f]
    np.testing.assert_allclose(half_sine_spectrum(f, f0, tau), numeric, rtol=1e-6, atol=1e-12)


def test_half_sine_spectrum_flat_then_first_zero_at_1p5_over_tau():
    tau, f0 = 0.3e-3, 100.0
    dc = abs(half_sine_spectrum(np.array([0.0]), f0, tau)[0])
    assert dc == pytest.approx(2 * f0 * tau / np.pi, rel=1e-12)
    flat = np.abs(half_sine_spectrum(np.linspace(0, 0.25 / tau, 50), f0, tau)) / dc
    assert flat.min() > 0.9                                   # flat within 10 % to ~1/(4 tau)
    assert abs(half_sine_spectrum(np.array([0.5 / tau]), f0, tau)[0]) / dc > 0.6  # ~1/(2 tau)
    f = np.linspace(0.5 / tau, 2.0 / tau, 30001)
    mag = np.abs(half_sine_spectrum(f, f0, tau))
    assert f[np.argmin(mag)] == pytest.approx(1.5 / tau, rel=1e-4)
    assert mag.min() / dc < 1e-4


def test_sdof_pole_residue_is_the_receptance():
    m, k, zeta = 0.27, 7.0e6, 0.02
    model = sdof_modal(m, k, zeta)
    c = 2 * zeta * np.sqrt(k * m)
    f = np.array([0.0, 100.0, 800.0, 2000.0])
    w = 2 * np.pi * f
    np.testing.assert_allclose(model.receptance(f), 1 / (k - w**2 * m + 1j * w * c), rtol=1e-10)


@pytest.mark.parametrize("tau", [0.15e-3, 0.5e-3, 3e-3])
def test_sdof_half_sine_response_matches_numerical_integration(tau):
    m, k, zeta, f0 = 0.27, 7.0e6, 0.02, 250.0
    model = sdof_modal(m, k, zeta)
    c = 2 * zeta * np.sqrt(k * m)

    def rhs(t, y):
        return [y[1], (half_sine(np.array([t]), f0, tau)[0] - c * y[1] - k * y[0]) / m]

    t = np.linspace(0, 0.01, 4001)
    sol = solve_ivp(rhs, (0, t[-1]), [0.0, 0.0], t_eval=t, rtol=1e-10, atol=1e-16,
                    max_step=tau / 50)
    x = half_sine_modal_response(t, model, f0, tau)
    v = half_sine_modal_response(t, model, f0, tau, derivative=1)
    a = half_sine_modal_response(t, model, f0, tau, derivative=2)
    scale = np.abs(sol.y[0]).max()
    np.testing.assert_allclose(x, sol.y[0], atol=2e-6 * scale)
    np.testing.assert_allclose(v, sol.y[1], atol=2e-6 * np.abs(sol.y[1]).max())
    acc_numeric = (half_sine(t, f0, tau) - c * sol.y[1] - k * sol.y[0]) / m
    np.testing.assert_allclose(a, acc_numeric, atol=2e-5 * np.abs(acc_numeric).max())


def test_residual_compliance_follows_the_force_and_zero_before_the_pulse():
    model = ModalArrays(np.zeros(0, complex), np.zeros(0, complex), 2.0e-8)
    t = np.linspace(-1e-3, 2e-3, 301)
    y = half_sine_modal_response(t, model, 100.0, 0.5e-3)
    np.testing.assert_allclose(y, 2.0e-8 * half_sine(t, 100.0, 0.5e-3))
    m = sdof_modal(0.3, 5e6, 0.02)
    assert np.all(half_sine_modal_response(np.array([-1e-3, -1e-9]), m, 100.0, 0.5e-3) == 0)


def test_hit_draws_respect_the_tip_and_mishaps():
    rng = np.random.default_rng(1)
    hammer = HammerSpec(tip="hard_plastic", double_hit_probability=0.3, overrange_probability=0.2)
    hits = draw_hits(hammer, np.arange(400) * 2.0, rng, force_range_N=2222.0)
    taus = np.array([h.pulses[0].duration_s for h in hits])
    assert taus.min() >= 0.3e-3 and taus.max() <= 0.6e-3
    doubles = [h for h in hits if h.is_double]
    assert 0.2 < len(doubles) / len(hits) < 0.4
    for h in doubles:
        gap = h.pulses[1].t_s - (h.pulses[0].t_s + h.pulses[0].duration_s)
        assert 0.5e-3 <= gap <= 1.0e-3 and h.pulses[1].peak_N < h.pulses[0].peak_N
    over = [h for h in hits if h.is_overrange]
    assert 0.1 < len(over) / len(hits) < 0.3 and min(h.peak_N for h in over) > 2222.0
    normal = np.array([h.peak_N for h in hits if not h.is_overrange])
    assert np.median(normal) == pytest.approx(220.0, rel=0.05)
    rubber = draw_hits(HammerSpec(tip="rubber", double_hit_probability=1.0), [0.0, 1.0],
                       np.random.default_rng(0), force_range_N=2222.0)
    assert not any(h.is_double for h in rubber)          # a soft tip does not bounce


def test_bad_hammer_tip_is_a_config_error():
    with pytest.raises(ConfigError, match="tip"):
        HammerSpec(tip="wood")


def test_unbalance_by_balance_grade():
    # ISO 1940: G 2.5 at 10 000 rpm on 2 kg: e = 2.5e-3 / 1047.2 = 2.39 um, F = m e w^2
    f = unbalance_force_N(2.0, 2.5, 10000.0)
    w = 2 * np.pi * 10000 / 60
    assert f == pytest.approx(2.0 * (2.5e-3 / w) * w**2, rel=1e-12)


def test_runout_rms():
    r = Runout((0.5e-6, 0.2e-6), (0.3, 1.1))
    phi = np.linspace(0, 2 * np.pi, 10000, endpoint=False)
    assert np.sqrt(np.mean(r(phi) ** 2)) == pytest.approx(r.rms_m, rel=1e-9)


def test_free_decay_coefficients_continue_the_closed_form():
    model = ModalArrays(np.array([complex(-90, 5000), complex(-250, 7800)]),
                        np.array([complex(0, -3.7e-4), complex(1e-5, 2e-4)]), 1e-9)
    tau = 0.4e-3
    t = np.linspace(1.001 * tau, 0.05, 2000)
    for n in (0, 2):
        c = half_sine_free_decay(model, 150.0, tau, derivative=n)
        direct = half_sine_modal_response(t, model, 150.0, tau, derivative=n)
        np.testing.assert_allclose(2 * np.real(np.exp(np.outer(t, model.poles)) @ c), direct,
                                   atol=1e-12 * np.abs(direct).max())

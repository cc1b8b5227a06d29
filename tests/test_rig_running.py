"""The harmonic-balance running response, checked against the linear receptance and against the
quasi-static limit of the nonlinear supports (statically determinate reactions)."""
from __future__ import annotations

import numpy as np
import pytest

from rigsim.rotor import PAPER_SHAFT, Rotor, Shaft, Support
from rigsim.running import SupportLaw, solve_periodic

Z_REAR, Z_FRONT, Z_NOSE, Z_W = 0.03, 0.19, 0.30, 0.15


def _rotor(k):
    shaft = Shaft.from_dict(PAPER_SHAFT)
    return Rotor(shaft, [Support(Z_REAR, k, 800.0), Support(Z_FRONT, k, 800.0)],
                 extra_nodes_m=[Z_W])


def _hertz_law(preload_approach_m=0.3e-6, K=5e9, balls=17):
    """A ball set smeared over the azimuth: Q = K delta^1.5, contact loss at delta < 0."""
    u = np.linspace(0.0, 30e-6, 3001)
    psi = np.linspace(0, 2 * np.pi, 72, endpoint=False)
    delta = preload_approach_m + u[:, None] * np.cos(psi)[None, :]
    F = (K * np.clip(delta, 0, None) ** 1.5 * np.cos(psi)).sum(axis=1) * balls / len(psi)
    return SupportLaw(u, F)


def test_linear_supports_give_the_receptance_response():
    k = 5e7
    law = SupportLaw(np.linspace(0, 1e-4, 11), k * np.linspace(0, 1e-4, 11))
    rotor = _rotor(k)
    speed, Fu, W = 10000.0, 8.0, 20.0
    p = solve_periodic(rotor, [law, law], [Z_FRONT, Z_REAR], [k, k], 1e12, speed_rpm=speed,
                       unbalance_N=Fu, unbalance_z_m=Z_NOSE, weight_N=W, weight_z_m=Z_W,
                       nose_z_m=Z_NOSE, harmonics=8)
    f = speed / 60.0
    expected = rotor.receptance(np.array([f]), Z_NOSE, Z_NOSE)[0] * Fu
    assert p.nose_x[1] * 2 / p.n_time == pytest.approx(expected, rel=1e-9)
    assert p.nose_y[1] * 2 / p.n_time == pytest.approx(-1j * expected, rel=1e-9)
    static = rotor.static_compliance(Z_W, Z_NOSE) * W
    assert p.nose_y[0].real / p.n_time == pytest.approx(-static, rel=1e-9)
    assert np.abs(p.nose_x[2:]).max() < 1e-12 * abs(p.nose_x[1])      # no harmonics


def test_nonlinear_supports_match_the_quasi_static_equilibrium():
    law = _hertz_law()
    k_lin = law.tangent_stiffness(0.0)
    rotor = _rotor(k_lin)
    Fu, W = 30.0, 20.0
    p = solve_periodic(rotor, [law, law], [Z_FRONT, Z_REAR], [k_lin, k_lin], 1e12,
                       speed_rpm=30.0, unbalance_N=Fu, unbalance_z_m=Z_NOSE, weight_N=W,
                       weight_z_m=Z_W, nose_z_m=Z_NOSE, harmonics=24)
    n = 64
    phase = 2 * np.pi * np.arange(n) / n
    L = Z_FRONT - Z_REAR
    load_x, load_y = Fu * np.cos(phase), Fu * np.sin(phase)
    # statically determinate reactions of the two supports (shaft on two bearings)
    front = ((Z_NOSE - Z_REAR) / L * load_x, (Z_NOSE - Z_REAR) / L * load_y - (Z_W - Z_REAR) / L * W)
    rear = (-(Z_NOSE - Z_FRONT) / L * load_x,
            -(Z_NOSE - Z_FRONT) / L * load_y - (Z_FRONT - Z_W) / L * W)
    for b, (rx, ry) in enumerate((front, rear)):
        mag = np.hypot(rx, ry)
        r = np.interp(mag, law.force_N, law.displacement_m)      # invert the support law
        ux = p.waveform(p.bearing_x[b], n)
        uy = p.waveform(p.bearing_y[b], n)
        scale = np.abs(r).max()
        np.testing.assert_allclose(ux, r * rx / mag, atol=2e-3 * scale)
        np.testing.assert_allclose(uy, r * ry / mag, atol=2e-3 * scale)
    # the front bearing runs through contact loss: the response has harmonics
    assert np.abs(p.nose_x[2]) > 0.01 * np.abs(p.nose_x[1])

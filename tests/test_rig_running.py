"""The harmonic-balance running response, checked against the linear receptance and against the
quasi-static limit of the nonlinear supports (statically determinate reactions); the ball-by-ball
varying compliance against closed forms (linear balls, Stribeck/Harris load distribution)."""
from __future__ import annotations

import numpy as np
import pytest

from rigsim.rotor import PAPER_SHAFT, Rotor, Shaft, Support
from rigsim.running import BallLaw, SupportLaw, ball_law, ball_pass_displacement, solve_periodic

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


# --- ball by ball: varying compliance (rigsim.running.ball_pass_displacement / ball_law) ------

Z_BALLS = 17


def _ball_table(f, reach=20e-6, n=4001):
    e = np.linspace(-reach, reach, n)
    return BallLaw(e, f(e), Z_BALLS)


def test_linear_balls_have_no_varying_compliance():
    # every ball loaded with a linear law: sum_j k cos^2(psi_j) = Z k / 2 for any cage angle
    k = 4e6
    law = _ball_table(lambda e: 5.0 + k * e)
    ux, uy = ball_pass_displacement(law, np.array([30.0, 0.0]), np.array([-10.0, 20.0]))
    expected_x = np.broadcast_to(np.array([30.0, 0.0])[:, None] / (Z_BALLS * k / 2), ux.shape)
    expected_y = np.broadcast_to(np.array([-10.0, 20.0])[:, None] / (Z_BALLS * k / 2), uy.shape)
    np.testing.assert_allclose(ux, expected_x, rtol=1e-6, atol=1e-15)
    np.testing.assert_allclose(uy, expected_y, rtol=1e-6, atol=1e-15)


def test_hertz_balls_without_preload_match_stribeck_and_vary_at_ball_pass():
    # zero clearance, Hertz balls: F_r = Z K d_max^1.5 J_r(0.5), J_r(0.5) = 0.2288 (Harris &
    # Kotzalas vol. 1, table of the load-distribution integrals; cage-averaged form)
    K, F = 1.0e10, 50.0
    law = _ball_table(lambda e: K * np.clip(e, 0.0, None) ** 1.5, reach=10e-6, n=20001)
    ux, _ = ball_pass_displacement(law, np.array([F]), np.array([0.0]), n_cage=64)
    d_max = (F / (Z_BALLS * K * 0.2288)) ** (2 / 3)
    assert np.mean(ux) == pytest.approx(d_max, rel=0.01)
    # the ring moves with the ball pass (load zone of ~Z/2 balls, balls entering and leaving);
    # with 17 balls and no clearance the ripple is small: 0.04 % of the mean deflection
    ripple = np.ptp(ux) / np.mean(ux)
    assert 1e-4 < ripple < 1e-2
    # periodic at the ball pass: the half-period shift is a different position, the full one not
    assert abs(ux[0, 0] - ux[0, 32]) > 0.3 * np.ptp(ux)


def test_a_preload_removes_most_of_the_varying_compliance():
    K, F = 1.0e10, 50.0
    loose = _ball_table(lambda e: K * np.clip(e, 0.0, None) ** 1.5, reach=10e-6, n=20001)
    d0 = 1.0e-6                       # preload approach: every ball stays loaded under F
    tight = _ball_table(lambda e: K * np.clip(d0 + e, 0.0, None) ** 1.5 - K * d0 ** 1.5,
                        reach=10e-6, n=20001)
    r_loose = np.ptp(ball_pass_displacement(loose, np.array([F]), np.array([0.0]))[0])
    r_tight = np.ptp(ball_pass_displacement(tight, np.array([F]), np.array([0.0]))[0])
    assert r_tight < 1e-3 * r_loose


def test_ball_law_is_the_bearing_models_ball():
    # at zero approach one ball carries the running state's inner contact load, radially
    # Q_i cos(alpha_i) (outer-raceway control: no gyroscopic term at the inner race)
    from rigsim.bearing import preset, solve
    geom = preset("B7007C")
    for speed in (0.0, 10000.0):
        s = solve(geom, speed_rpm=speed, preload_N=40.0, mode="spring", strict=True)
        law = ball_law(geom, speed_rpm=speed, delta_T_C=0.0,
                       ring_axial_m=float(s.axial_displacement_m) + geom.axial_play_m,
                       max_approach_m=2e-6, n_points=41)
        expected = float(s.contact_load_inner_N) * np.cos(np.radians(float(s.contact_angle_inner_deg)))
        assert law.force(np.array(0.0)) == pytest.approx(expected, rel=1e-6)
        assert law.slope(np.array(0.0)) > 0


def test_ball_pass_table_is_the_double_fourier_series():
    from rigsim.running import BallPassResponse
    orders, harm = np.arange(-2, 3), np.arange(1, 3)
    rng = np.random.default_rng(5)
    A = rng.normal(size=(5, 2)) + 1j * rng.normal(size=(5, 2))
    bp = BallPassResponse(100.0, 740.0, orders, harm, np.zeros((5, 2)), None, None, A, A, None,
                          None, np.ones(2))
    tab = bp.table(A, 16, 8)
    phi = 2 * np.pi * np.arange(16)[:, None, None, None] / 16
    beta = 2 * np.pi * np.arange(8)[None, :, None, None] / 8
    direct = 2 * np.real(A[None, None] * np.exp(1j * (orders[:, None] * phi
                                                     + harm[None, :] * beta))).sum((-1, -2))
    np.testing.assert_allclose(tab, direct, atol=1e-12)


def test_rig_samples_carry_the_ball_pass_series():
    # the ball-by-ball part of a vibration run is the series of its BallPassResponse at the
    # samples' shaft and ball-pass phases (bilinear table: within 1 % of its amplitude)
    import dataclasses

    from rigsim.description import load
    from rigsim.rig import Rig

    def run_of(d):
        rig = Rig(d, seed=3)                        # the same run index: the same background
        rig.set_speed(10000.0)
        rig.advance(10.0)
        return rig.vibration_run(0.05)

    d = load(None)
    # this rig's VC part is below 1e-6 of the channels' power: synthesise it anyway
    d = dataclasses.replace(d, running=dataclasses.replace(d.running,
                                                           ball_pass_min_power_fraction=0.0))
    run = run_of(d)
    bp = run.ball_pass
    clean = next(run._frames(measured=False))[1]["acc_front"]
    off = run_of(dataclasses.replace(d, running=dataclasses.replace(d.running,
                                                                    ball_pass_harmonics=0)))
    assert off.ball_pass is None
    rest = next(off._frames(measured=False))[1]["acc_front"]
    n = np.arange(len(clean))
    phi = 2 * np.pi * bp.shaft_frequency_Hz * n / run.sample_rate_Hz
    beta = 2 * np.pi * bp.ball_pass_frequency_Hz * n / run.sample_rate_Hz
    A = bp.housing_acc_x[0]
    series = 2 * np.real((A[None] * np.exp(1j * (bp.orders[None, :, None] * phi[:, None, None]
                                                 + bp.harmonics[None, None, :]
                                                 * beta[:, None, None]))).sum((-1, -2)))
    amplitude = np.abs(series).max()
    assert amplitude > 0
    np.testing.assert_allclose(clean - rest, series, atol=0.01 * amplitude)


@pytest.mark.parametrize("key, value", [("ball_pass_harmonics", -1), ("ball_pass_harmonics", 99),
                                        ("ball_pass_sidebands", 2.5), ("ball_pass_sidebands", 40),
                                        ("ball_pass_min_power_fraction", -1e-6)])
def test_bad_ball_pass_keys_name_the_key(key, value):
    import tomllib

    from rigsim.description import DEFAULT_RIG, parse
    from rigsim.errors import ConfigError
    data = tomllib.loads(DEFAULT_RIG.read_text())
    data["running"][key] = value
    with pytest.raises(ConfigError, match=f"running.{key}"):
        parse(data, "rig.toml")

"""The default rig reproduces the paper's stiffness trend as the analysis measures it; the
contrast rig (nominal 300 N spring preload) does not. The vibration targets are NOT reached
(docs/software-rig.md): the tests pin what the physics gives. Temperatures are reached the way the paper
did: the heater controller soaks the rig for 8 h at each setpoint (simulated time)."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from rigsim.rig import Rig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_rig import _concat, _h1_static_stiffness

FS = 25600.0
RIGS = Path(__file__).resolve().parents[1] / "rigsim" / "rigs"


def _soaked(rig: Rig, setpoint_C: float) -> float:
    rig.set_setpoint(setpoint_C)
    rig.advance(8 * 3600.0)
    return rig.bearing_temperature_C


def _measured_stiffness(rig: Rig) -> tuple[float, float]:
    run = rig.impact_run(6, 0.5)
    blocks = list(run.blocks(16384))
    k = _h1_static_stiffness(_concat(blocks, "force"), _concat(blocks, "disp_nose_x"), FS, 0.4)
    return k, run.truth()["static_stiffness_N_per_m"]


@pytest.fixture(scope="module")
def stiffness_trend():
    out = {}
    for name in ("default.toml", "nominal-300N.toml"):
        rig = Rig.from_file(RIGS / name, seed=21)
        rows = []
        for setpoint in (20.0, 40.0, 60.0):
            temperature = _soaked(rig, setpoint)
            rows.append((temperature, *_measured_stiffness(rig)))
        out[name] = np.array(rows)
    return out


def test_default_rig_stiffness_trend_as_measured(stiffness_trend):
    rows = stiffness_trend["default.toml"]
    T, k_measured, k_true = rows.T
    np.testing.assert_allclose(T, [20.0, 40.0, 60.0], atol=0.3)       # the soak holds
    np.testing.assert_allclose(k_measured, k_true, rtol=0.02)         # H1 finds the truth
    assert k_measured[0] == pytest.approx(6.67e6, rel=0.10)           # paper: 6.67e6 at 20 C
    slope = np.polyfit(T, k_measured, 1)[0]
    assert slope == pytest.approx(2.0e4, rel=0.25)                    # paper: 0.2e5 N/m per C
    assert 0.09 < k_measured[-1] / k_measured[0] - 1 < 0.18           # paper: +12 % over 40 K


def test_contrast_rig_stiffness_hardly_changes(stiffness_trend):
    rows = stiffness_trend["nominal-300N.toml"]
    _, k_measured, k_true = rows.T
    np.testing.assert_allclose(k_measured, k_true, rtol=0.02)
    assert abs(k_measured[-1] / k_measured[0] - 1) < 0.02             # ball growth alone


def _vibration_change(name: str) -> dict:
    rig = Rig.from_file(RIGS / name, seed=22)
    out = {}
    for setpoint in (20.0, 40.0):
        _soaked(rig, setpoint)
        for speed in (5000.0, 10000.0):
            rig.set_speed(speed)
            rig.advance(10.0)
            run = rig.vibration_run(1.0)
            out[(speed, setpoint)] = {**run.truth(), "ball_pass": run.ball_pass}
            rig.set_speed(0.0)
            rig.advance(10.0)
    return out


def test_default_rig_vibration_falls_with_temperature_and_grows_with_speed():
    v = _vibration_change("default.toml")
    for speed in (5000.0, 10000.0):
        cold, warm = v[(speed, 20.0)], v[(speed, 40.0)]
        change = warm["rms_disp_nose_x"] / cold["rms_disp_nose_x"] - 1
        # what the physics of this rig gives (docs/software-rig.md): a fall of about 20 %,
        # from the bearing's running stiffness; the paper's 61-65 % is not reached
        assert -0.35 < change < -0.10, (speed, change)
        assert warm["preload_N"] > cold["preload_N"]
    assert v[(10000.0, 20.0)]["rms_disp_nose_x"] > v[(5000.0, 20.0)]["rms_disp_nose_x"]
    assert v[(10000.0, 40.0)]["rms_disp_nose_x"] > v[(5000.0, 40.0)]["rms_disp_nose_x"]
    # ball by ball (rigsim.running.ball_pass_response): every ball of both bearings carries load
    # through the whole period in both states (the centrifugal force holds the balls against the
    # inner race; contact loss needs ~15 um of ring travel, the orbit is ~1 um), so the varying
    # compliance is picometres: no partial load zone, no looseness harmonics
    for key, run in v.items():
        bp = run["ball_pass"]
        np.testing.assert_array_equal(bp.loaded_fraction, 1.0)
        vc = np.sqrt(2 * np.sum(np.abs(bp.nose_x) ** 2))
        assert vc < 1e-4 * run["rms_disp_nose_x"], key


def test_contrast_rig_vibration_hardly_changes():
    v = _vibration_change("nominal-300N.toml")
    for speed in (5000.0, 10000.0):
        change = v[(speed, 40.0)]["rms_disp_nose_x"] / v[(speed, 20.0)]["rms_disp_nose_x"] - 1
        assert abs(change) < 0.03, (speed, change)


def _bearing_radial_stiffness(physics, temperature_C: float, speed_rpm: float) -> float:
    return physics.condition(temperature_C, speed_rpm).radial_stiffness_N_per_m


def test_the_bound_on_the_vibration_fall_that_the_stiffness_rise_allows():
    """docs/software-rig.md, "a bound": far below the first mode a nose unbalance sees the static
    nose compliance, so the running fall is s_r (1 - 1/g_r) with s the bearings' share of that
    compliance and g their stiffness ratio 40 C / 20 C; with the hammer's rise held at the
    paper's +6 % per 20 K the fall cannot pass about 20 %, far from the paper's 61-65 %."""
    rig = Rig.from_file(RIGS / "default.toml", seed=0)
    ph = rig._physics
    z = rig._d.hammer_z_m

    def nose_compliance(k_bearing):
        return 1.0 / ph.rotor(k_bearing).static_stiffness(z)

    rigid = nose_compliance(1e15)                     # shaft and housing alone
    k = {(n, T): _bearing_radial_stiffness(ph, T, n) for n in (0.0, 5000.0, 10000.0)
         for T in (20.0, 40.0)}
    share = {n: 1.0 - rigid / nose_compliance(k[(n, 20.0)]) for n in (0.0, 5000.0, 10000.0)}
    g = {n: k[(n, 40.0)] / k[(n, 20.0)] for n in (0.0, 5000.0, 10000.0)}
    # the closed form of two springs in series reproduces the rotor's compliance change
    for n in (0.0, 5000.0, 10000.0):
        fall = 1.0 - nose_compliance(k[(n, 40.0)]) / nose_compliance(k[(n, 20.0)])
        rho = k[(0.0, 20.0)] / k[(n, 20.0)]
        s_r = share[0.0] * rho / (1.0 + share[0.0] * (rho - 1.0))
        assert s_r == pytest.approx(share[n], rel=0.02), n
        assert fall == pytest.approx(share[n] * (1.0 - 1.0 / g[n]), rel=0.02), n
    assert g[0.0] == pytest.approx(1.38, abs=0.01) and share[0.0] == pytest.approx(0.33, abs=0.01)
    # the harmonic balance (weight, nonlinear supports, runout) stays inside the quasi-static fall
    v = _vibration_change("default.toml")
    for n in (5000.0, 10000.0):
        simulated = 1.0 - v[(n, 40.0)]["rms_disp_nose_x"] / v[(n, 20.0)]["rms_disp_nose_x"]
        assert simulated < share[n] * (1.0 - 1.0 / g[n]) + 0.02, n
    # the paper's own stiffness rise, +6 % per 20 K (2.0e4 N/m per C on 6.67e6 N/m), fixes s_0
    s0 = 0.06 / (1.0 - 1.0 / g[0.0])
    for n in (5000.0, 10000.0):
        rho = k[(0.0, 20.0)] / k[(n, 20.0)]
        s_r = s0 * rho / (1.0 + s0 * (rho - 1.0))
        assert s_r * (1.0 - 1.0 / g[n]) < 0.25, n            # paper: 0.61-0.65

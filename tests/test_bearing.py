"""rigsim.bearing against closed forms and published values (never against its own earlier output).

Sources: Harris & Kotzalas, Rolling Bearing Analysis (thrust equation, kinematics, centrifugal
force constant); Johnson, Contact Mechanics (circular Hertz contact); the ISO/TS 16281-type static
cases published with the open-source ISO16281 reproduction (MASTA values); PHYSICS-NOTES.md.
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy.optimize import brentq
from scipy.special import ellipe, ellipk

from rigsim import bearing, hertz
from rigsim.bearing import (
    BearingGeometry,
    ConvergenceWarning,
    ball_kinematics,
    defect_frequencies,
    pair_stiffness,
    preset,
    solve,
)
from rigsim.errors import ConfigError, ConvergenceError

B7007C = preset("B7007C")


def iso_bearing(clearance_m=None) -> BearingGeometry:
    """The ISO/TS 16281-type deep-groove case: Z 7, D_w 11.5 mm, D_pw 43.5 mm, f 0.52 / 0.53."""
    d = 11.5e-3
    return BearingGeometry(ball_diameter_m=d, pitch_diameter_m=43.5e-3, ball_count=7,
                           inner_groove_radius_m=0.52 * d, outer_groove_radius_m=0.53 * d,
                           radial_clearance_m=clearance_m, youngs_modulus_Pa=210e9,
                           poisson_ratio=0.3, name="ISO 16281 case")


# -- Hertz contact -------------------------------------------------------------------------------

def test_circular_contact_is_hertz_sphere_on_sphere():
    # two spheres of radius 5 mm: Johnson's P = 4/3 E* sqrt(R) delta^1.5, R = 2.5 mm
    curv = hertz.ContactCurvature(np.array([400.0]), np.array([400.0]))
    e, nu = 210e9, 0.3
    k = hertz.hertz_constants(curv, hertz.effective_modulus(e, nu)).stiffness_constant_N_per_m1_5
    e_star = e / (2.0 * (1.0 - nu**2))
    assert k[0] == pytest.approx(4.0 / 3.0 * e_star * math.sqrt(2.5e-3), rel=1e-12)


def test_contact_ellipse_semi_axes():
    # circular: Johnson a = (3 P R / (4 E*))^(1/3); elliptic: a / b = k, the major axis across
    e, nu, load = 210e9, 0.3, 100.0
    e_star = e / (2.0 * (1.0 - nu**2))
    circ = hertz.hertz_constants(hertz.ContactCurvature(np.array([400.0]), np.array([400.0])),
                                 hertz.effective_modulus(e, nu))
    a, b = circ.semi_axes_m(load)
    assert a[0] == pytest.approx((3 * load * 2.5e-3 / (4 * e_star)) ** (1 / 3), rel=1e-12)
    assert b[0] == pytest.approx(a[0], rel=1e-12)
    ell = hertz.hertz_constants(hertz.ContactCurvature(np.array([353.4]), np.array([37.79])),
                                hertz.effective_modulus(e, nu))
    a, b = ell.semi_axes_m(load)
    assert a[0] / b[0] == pytest.approx(ell.ellipticity[0], rel=1e-12) and a[0] > b[0]


@pytest.mark.parametrize("ratio", [1.001, 1.5, 3.0, 9.35, 35.0, 300.0, 5000.0])
def test_ellipticity_solves_harris_curvature_difference(ratio):
    m = hertz.solve_ellipticity_parameter(np.array([ratio]))[0]
    k2 = 1.0 / (1.0 - m)
    # Harris: F(rho) = ((k^2 + 1) E - 2 K) / ((k^2 - 1) E), with F(rho) = (R_y/R_x - 1)/(R_y/R_x + 1)
    f_rho = ((k2 + 1.0) * ellipe(m) - 2.0 * ellipk(m)) / ((k2 - 1.0) * ellipe(m))
    assert f_rho == pytest.approx((ratio - 1.0) / (ratio + 1.0), rel=1e-10)


def test_hamrock_brewe_close_to_exact():
    gamma = B7007C.ball_diameter_m * math.cos(math.radians(15)) / B7007C.pitch_diameter_m
    for inner, f in ((True, B7007C.inner_conformity), (False, B7007C.outer_conformity)):
        c = hertz.raceway_curvature(B7007C.ball_diameter_m, f, gamma, inner=inner)
        exact = hertz.hertz_constants(c, 226e9).stiffness_constant_N_per_m1_5
        fit = hertz.hertz_constants(c, 226e9, method="hamrock-brewe").stiffness_constant_N_per_m1_5
        assert fit == pytest.approx(exact, rel=0.02)  # the fits are good to a few per cent


# -- standstill: thrust equation and ISO/TS 16281 cases ------------------------------------------

def _series_constant_at_free_angle(g: BearingGeometry) -> float:
    gamma = g.ball_diameter_m * math.cos(g.free_contact_angle_rad) / g.pitch_diameter_m
    e_eff = hertz.effective_modulus(g.youngs_modulus_Pa, g.poisson_ratio)
    ks = [hertz.hertz_constants(hertz.raceway_curvature(g.ball_diameter_m, f, gamma, inner=inner),
                                e_eff).stiffness_constant_N_per_m1_5
          for inner, f in ((True, g.inner_conformity), (False, g.outer_conformity))]
    return float(hertz.series_constant(*ks))


@pytest.mark.parametrize("load", [100.0, 300.0, 1000.0])
def test_thrust_equation_at_standstill(load):
    """Fa / (Z K (BD)^1.5) = sin b (cos b0 / cos b - 1)^1.5, Q = Fa/(Z sin b), k_a = dFa/d(delta_a)."""
    g = B7007C
    z, a, b0 = g.ball_count, g.curvature_centre_distance_m, g.free_contact_angle_rad
    k = _series_constant_at_free_angle(g)
    thrust = lambda b: z * k * a**1.5 * math.sin(b) * (math.cos(b0) / math.cos(b) - 1.0) ** 1.5
    beta = brentq(lambda b: thrust(b) - load, b0 + 1e-12, 1.2, xtol=1e-15)
    s = solve(g, speed_rpm=0.0, preload_N=load, curvature_angle="free")
    assert s.converged
    assert s.contact_angle_inner_deg == pytest.approx(math.degrees(beta), abs=1e-9)
    assert s.contact_angle_outer_deg == pytest.approx(math.degrees(beta), abs=1e-9)
    assert s.contact_load_inner_N == pytest.approx(load / (z * math.sin(beta)), rel=1e-9)
    # delta_a from first contact: A cos b0 tan b - A sin b0
    assert s.axial_displacement_m == pytest.approx(a * (math.cos(b0) * math.tan(beta) - math.sin(b0)),
                                                   rel=1e-8)
    # closed-form derivative: dF/d(delta_a) = (dF/db) / (d delta_a / db), delta_a' = A cos b0 / cos^2 b
    h = math.cos(b0) / math.cos(beta) - 1.0
    df_db = z * k * a**1.5 * (math.cos(beta) * h**1.5 + 1.5 * h**0.5 * math.cos(b0)
                              * math.sin(beta) ** 2 / math.cos(beta) ** 2)
    assert s.axial_stiffness_N_per_m == pytest.approx(df_db / (a * math.cos(b0) / math.cos(beta) ** 2),
                                                      rel=1e-6)


@pytest.mark.parametrize("load", [100.0, 300.0, 1000.0])
def test_standstill_stiffness_matrix_closed_form(load):
    """Every ball alike at angle b, approach d along the line of centres of length A + d:
    k_aa = Z (k_n sin^2 b + Q/(A + d) cos^2 b), k_rr = Z/2 (k_n cos^2 b + Q/(A + d) sin^2 b),
    k_n = 1.5 K d^0.5 (the normal stiffness and the turning of the line of centres)."""
    g = B7007C
    z, a, b0 = g.ball_count, g.curvature_centre_distance_m, g.free_contact_angle_rad
    k = _series_constant_at_free_angle(g)
    beta = brentq(lambda b: z * k * a**1.5 * math.sin(b) * (math.cos(b0) / math.cos(b) - 1.0) ** 1.5
                  - load, b0 + 1e-12, 1.2, xtol=1e-15)
    d = a * (math.cos(b0) / math.cos(beta) - 1.0)
    q, k_n, k_t = k * d**1.5, 1.5 * k * d**0.5, k * d**1.5 / (a + d)
    s = solve(g, speed_rpm=0.0, preload_N=load, curvature_angle="free")
    assert s.contact_load_inner_N == pytest.approx(q, rel=1e-9)
    assert s.axial_stiffness_N_per_m == pytest.approx(
        z * (k_n * math.sin(beta) ** 2 + k_t * math.cos(beta) ** 2), rel=1e-6)
    assert s.radial_stiffness_N_per_m == pytest.approx(
        0.5 * z * (k_n * math.cos(beta) ** 2 + k_t * math.sin(beta) ** 2), rel=1e-6)


@pytest.mark.parametrize("clearance, load, axis, published_um", [
    (None, "radial", "radial", 15.1101),
    (None, "axial", "axial", 133.5381),
    (0.010e-3, "radial", "radial", 21.223),
    (0.010e-3, "axial", "axial", 149.1717),
])
def test_iso16281_static_cases(clearance, load, axis, published_um):
    """Published (MASTA) displacements of the ISO/TS 16281-type deep-groove case (examples 1-4 of
    the open-source ISO16281 reproduction; its examples 5-7 let the ring tilt: not modelled).

    The published values use the race curvature at the free contact angle; the model's default
    (the curvature at the actual contact angle) agrees to 0.01 % as well (second assertion).
    """
    g = iso_bearing(clearance)
    for curvature, tolerance in (("free", 1e-4), ("contact", 1e-3)):
        if load == "radial":
            s = solve(g, speed_rpm=0.0, preload_N=0.0, radial_load_N=1000.0, curvature_angle=curvature)
            value = s.radial_displacement_m
        else:
            s = solve(g, speed_rpm=0.0, preload_N=1000.0, curvature_angle=curvature)
            value = s.axial_displacement_m + g.axial_play_m   # from the centred position
        assert s.converged
        assert float(value) * 1e6 == pytest.approx(published_um, rel=tolerance)


def test_radial_load_unloads_balls_and_carries_the_load():
    g = iso_bearing()
    s = solve(g, speed_rpm=0.0, preload_N=0.0, radial_load_N=1000.0)
    loads = s.ball_contact_load_inner_N
    azimuth = np.radians(s.ball_azimuth_deg)
    assert 0 < s.loaded_balls < g.ball_count
    assert np.all(loads[np.cos(azimuth) < 0.0] == 0.0)        # the far half carries nothing
    assert np.sum(loads * np.cos(azimuth)) == pytest.approx(1000.0, rel=1e-9)
    # Stribeck: Q_max ~ 4.37 Fr / Z for zero clearance (point contact, exact sum here)
    assert loads[0] == pytest.approx(4.37 * 1000.0 / 7, rel=0.02)


# -- speed: centrifugal force, gyroscopic moment, kinematics --------------------------------------

def test_outer_race_rolling_kinematics():
    ai, ao, g, w = np.radians(17.0), np.radians(15.0), 6.5 / 48.51, 1047.2
    beta, orbital, spin = ball_kinematics(ai, ao, g, w, "outer")
    r = 0.5 * 48.51e-3
    d = g * 2 * r
    # ball angular velocity in the frame of the fixed outer ring: orbital e_x + spin (-cos b, +sin b)
    omega = np.array([orbital - spin * math.cos(beta), spin * math.sin(beta)])
    n_o = np.array([math.sin(ao), math.cos(ao)])
    n_i = np.array([math.sin(ai), math.cos(ai)])
    assert omega @ n_o == pytest.approx(0.0, abs=1e-9 * w)           # no spin at the outer contact
    # no slip at the outer contact: orbital * r_contact = spin * D/2 * cos(a_o - b)
    assert orbital * (r + 0.5 * d * math.cos(ao)) == pytest.approx(spin * 0.5 * d * math.cos(ao - beta))
    # no slip at the inner contact against the ring turning at w
    assert (w - orbital) * (r - 0.5 * d * math.cos(ai)) == pytest.approx(
        spin * 0.5 * d * math.cos(ai - beta))
    assert (omega - np.array([w, 0.0])) @ n_i != pytest.approx(0.0)  # the inner contact spins


def test_centrifugal_force_from_orbital_speed():
    """PHYSICS-NOTES: 1.43 N at 5000 rpm and 5.71 N at 10 000 rpm per ball; Harris's
    F_c = 2.26e-11 D^3 n_m^2 d_m (mm, rpm of the CAGE) gives the same."""
    s = solve(B7007C, speed_rpm=np.array([5000.0, 10000.0]), preload_N=300.0)
    assert s.centrifugal_force_N == pytest.approx([1.43, 5.71], rel=0.005)
    harris = 2.26e-11 * 6.5**3 * s.cage_speed_rpm**2 * 48.51
    assert s.centrifugal_force_N == pytest.approx(harris, rel=0.005)
    # the paper's eq. 4 with the shaft speed overstates it by (n / n_m)^2, about 5.3 here
    assert (s.speed_rpm / s.cage_speed_rpm) ** 2 == pytest.approx(5.28, rel=0.01)


def test_ball_and_ring_equilibrium_at_speed():
    """The reported angles, loads, F_c and M_g satisfy Jones's ball equations and Fa = sum Q sin a."""
    s = solve(B7007C, speed_rpm=12000.0, delta_T_C=25.0, preload_N=300.0)
    ai, ao = np.radians(s.contact_angle_inner_deg), np.radians(s.contact_angle_outer_deg)
    qi, qo, fc = s.contact_load_inner_N, s.contact_load_outer_N, s.centrifugal_force_N
    g = 2.0 * s.gyroscopic_moment_N_m / (B7007C.ball_diameter_m * (1 + 11.7e-6 * 25.0))
    assert qi * np.sin(ai) - qo * np.sin(ao) - g * np.cos(ao) == pytest.approx(0.0, abs=1e-9)
    assert qi * np.cos(ai) - qo * np.cos(ao) + g * np.sin(ao) + fc == pytest.approx(0.0, abs=1e-9)
    assert B7007C.ball_count * qi * np.sin(ai) == pytest.approx(300.0, rel=1e-11)
    # M_g = J omega_R omega_m sin(beta) from the kinematics at the reported angles
    d = B7007C.ball_diameter_m * (1 + 11.7e-6 * 25.0)
    beta, wm, wr = ball_kinematics(ai, ao, d / B7007C.pitch_diameter_m, 12000 * math.pi / 30)
    j = B7007C.ball_inertia_kg_m2 * (1 + 11.7e-6 * 25.0) ** 5
    assert s.gyroscopic_moment_N_m == pytest.approx(j * wr * wm * np.sin(beta), rel=1e-9)


def test_inner_race_control_moves_friction_to_the_inner_contact():
    """With inner-raceway control the moment is reacted at the inner contact (lambda_i = 2), and
    the inner ring then carries that friction too: Fa = Z (Q_i sin a_i + 2 M/D cos a_i)."""
    s = solve(B7007C, speed_rpm=15000.0, preload_N=300.0, control="inner")
    assert s.converged
    ai, ao = np.radians(s.contact_angle_inner_deg), np.radians(s.contact_angle_outer_deg)
    qi, qo, fc = s.contact_load_inner_N, s.contact_load_outer_N, s.centrifugal_force_N
    g = 2.0 * s.gyroscopic_moment_N_m / B7007C.ball_diameter_m
    assert qi * np.sin(ai) + g * np.cos(ai) - qo * np.sin(ao) == pytest.approx(0.0, abs=1e-9)
    assert qi * np.cos(ai) - g * np.sin(ai) - qo * np.cos(ao) + fc == pytest.approx(0.0, abs=1e-9)
    assert 17 * (qi * np.sin(ai) + g * np.cos(ai)) == pytest.approx(300.0, rel=1e-10)
    beta, _, _ = ball_kinematics(ai, ao, 6.5 / 48.51, 15000 * math.pi / 30, "inner")
    assert math.tan(beta) == pytest.approx(math.sin(ai) / (math.cos(ai) - 6.5 / 48.51))


# -- stiffness -----------------------------------------------------------------------------------

def test_stiffness_independent_of_step_and_no_cross_coupling_when_centred():
    results = [solve(B7007C, speed_rpm=10000.0, delta_T_C=20.0, preload_N=300.0, stiffness_step=h)
               for h in (1e-2, 1e-3, 1e-4)]
    for key in ("axial_stiffness_N_per_m", "radial_stiffness_N_per_m"):
        values = [float(getattr(r, key)) for r in results]
        assert values[1] == pytest.approx(values[0], rel=1e-4)
        assert values[2] == pytest.approx(values[1], rel=1e-5)
    for r in results:  # dFa/d(delta_r) = 0 at the centred position (no radial load)
        assert abs(float(r.cross_stiffness_N_per_m)) < 1e-7 * float(r.axial_stiffness_N_per_m)


def test_standstill_radial_stiffness_published_figures():
    """PHYSICS-NOTES: one B7007C about 110 N/um at 100 N and 155 N/um at 300 N preload."""
    s = solve(B7007C, speed_rpm=0.0, preload_N=np.array([100.0, 300.0]))
    assert s.radial_stiffness_N_per_m * 1e-6 == pytest.approx([110.0, 155.0], rel=0.03)


def test_stiffness_when_balls_unload_is_step_independent():
    """A light preload and a radial load that unloads part of the ball set."""
    kw = {"speed_rpm": 8000.0, "preload_N": 20.0, "radial_load_N": 300.0}
    fine, coarse = solve(B7007C, stiffness_step=1e-4, **kw), solve(B7007C, stiffness_step=1e-3, **kw)
    assert fine.converged and 0 < fine.loaded_balls < B7007C.ball_count
    assert np.min(fine.ball_contact_load_inner_N) == 0.0
    assert fine.radial_stiffness_N_per_m == pytest.approx(coarse.radial_stiffness_N_per_m, rel=1e-3)
    assert fine.radial_load_N == pytest.approx(300.0, rel=1e-9)
    assert fine.preload_N == pytest.approx(20.0, rel=1e-9)
    # a secant check of the reported tangent: k_r against a +-1 % change of the radial load
    hi = solve(B7007C, speed_rpm=8000.0, preload_N=20.0, radial_load_N=303.0)
    lo = solve(B7007C, speed_rpm=8000.0, preload_N=20.0, radial_load_N=297.0)
    secant = 6.0 / (hi.radial_displacement_m - lo.radial_displacement_m)
    # at constant axial FORCE: k_rr - k_ra k_ar / k_aa
    condensed = fine.radial_stiffness_N_per_m - fine.cross_stiffness_N_per_m**2 / fine.axial_stiffness_N_per_m
    assert secant == pytest.approx(condensed, rel=2e-2)


def test_pair_stiffness():
    s = solve(B7007C, speed_rpm=5000.0, preload_N=300.0)
    for arrangement in ("back-to-back", "face-to-face"):
        ka, kr = pair_stiffness(s, arrangement)
        assert ka == pytest.approx(2 * s.axial_stiffness_N_per_m)
        assert kr == pytest.approx(2 * s.radial_stiffness_N_per_m)
    with pytest.raises(ConfigError, match="arrangement"):
        pair_stiffness(s, "sideways")


# -- temperature and preload modes -----------------------------------------------------------

def test_paper_trends_at_5000_rpm_spring_preload():
    """Paper: 0 -> 40 K at 5000 rpm, 300 N: angles fall ~0.8 / 0.7 deg, loads rise 5.2 / 5.1 %."""
    s = solve(B7007C, speed_rpm=5000.0, delta_T_C=np.array([0.0, 40.0]), preload_N=300.0)
    d_ai = np.diff(s.contact_angle_inner_deg)[0]
    d_ao = np.diff(s.contact_angle_outer_deg)[0]
    assert -1.0 < d_ai < -0.6 and -1.0 < d_ao < -0.6
    for load in (s.contact_load_inner_N, s.contact_load_outer_N):
        assert 0.04 < load[1] / load[0] - 1.0 < 0.06
    assert np.all(s.preload_N == pytest.approx(300.0))
    # what the model says about "+4.3 % stiffness": axial falls, radial rises (documented)
    assert s.axial_stiffness_N_per_m[1] < s.axial_stiffness_N_per_m[0]
    assert s.radial_stiffness_N_per_m[1] > s.radial_stiffness_N_per_m[0]


def test_speed_raises_inner_and_lowers_outer_angle():
    s = solve(B7007C, speed_rpm=np.array([0.0, 5000.0, 10000.0, 20000.0]), preload_N=300.0)
    assert np.all(np.diff(s.contact_angle_inner_deg) > 0.0)
    assert np.all(np.diff(s.contact_angle_outer_deg) < 0.0)
    assert np.all(s.contact_load_outer_N[1:] > s.contact_load_inner_N[1:])


def test_rigid_reference_and_thermal_preload():
    s = solve(B7007C, speed_rpm=5000.0, delta_T_C=np.array([0.0, 20.0]), preload_N=300.0, mode="rigid")
    assert s.preload_N[0] == pytest.approx(300.0, rel=1e-10)     # the reference state itself
    assert s.preload_N[1] > 400.0                                 # ball growth closes the gap
    assert s.axial_displacement_m[1] == pytest.approx(s.axial_displacement_m[0], rel=1e-12)
    # an external axial approach raises the force in rigid mode, not in spring mode
    pushed = solve(B7007C, speed_rpm=5000.0, preload_N=300.0, mode="rigid", axial_offset_m=1e-6)
    assert pushed.preload_N > 300.0 + 0.5e-6 * s.axial_stiffness_N_per_m[0]
    free = solve(B7007C, speed_rpm=5000.0, preload_N=300.0, axial_offset_m=1e-6)
    assert free.preload_N == pytest.approx(300.0)


def test_elastic_preload_has_spring_and_rigid_as_limits():
    kw = {"speed_rpm": 5000.0, "delta_T_C": 40.0, "preload_N": 300.0}
    spring = solve(B7007C, mode="spring", **kw)
    rigid = solve(B7007C, mode="rigid", **kw)
    soft = solve(B7007C, mode="elastic", spring_rate_N_per_m=1.0, **kw)
    stiff = solve(B7007C, mode="elastic", spring_rate_N_per_m=1e15, **kw)
    middle = solve(B7007C, mode="elastic", spring_rate_N_per_m=3e7, **kw)
    assert soft.preload_N == pytest.approx(spring.preload_N, rel=1e-6)
    assert stiff.preload_N == pytest.approx(rigid.preload_N, rel=1e-6)
    assert spring.preload_N < middle.preload_N < rigid.preload_N
    # in series: the spring's force change equals rate x the ring's retreat
    retreat = (solve(B7007C, mode="rigid", speed_rpm=5000.0, preload_N=300.0).axial_displacement_m
               - middle.axial_displacement_m)
    assert middle.preload_N - 300.0 == pytest.approx(3e7 * retreat, rel=1e-8)


def test_ring_growth_takes_clearance_the_other_way():
    """A hotter inner ring (rigid preload) adds preload; a hotter outer ring relieves it."""
    kw = {"speed_rpm": 5000.0, "preload_N": 300.0, "mode": "rigid"}
    hot_inner = solve(B7007C, inner_ring_delta_T_C=20.0, **kw)
    hot_outer = solve(B7007C, outer_ring_delta_T_C=20.0, **kw)
    assert hot_inner.preload_N > 300.0 > hot_outer.preload_N


def test_zero_preload_with_interference_at_speed():
    """The software rig's case: no preload at the reference, then an axial interference."""
    s = solve(B7007C, speed_rpm=5000.0, preload_N=0.0, mode="rigid",
              axial_offset_m=np.array([0.0, 0.5e-6, 2e-6]))
    assert np.all(s.converged)
    assert s.preload_N[0] == pytest.approx(0.0, abs=1e-6)
    assert 0.0 < s.preload_N[1] < s.preload_N[2]
    assert s.axial_stiffness_N_per_m[0] == pytest.approx(0.0, abs=1.0)


def test_rings_set_at_standstill_wedge_the_balls_at_speed():
    """Zero preload set at standstill, rigid mounting, then speed: the centrifugal force wedges each
    ball between the races (it cannot reach the outer-groove bottom), a preload appears; the spring
    mode at that force puts the ring at the same place (the two modes agree)."""
    rigid = solve(B7007C, speed_rpm=np.array([0.0, 5000.0, 10000.0]), preload_N=0.0, mode="rigid",
                  reference_speed_rpm=0.0)
    assert rigid.preload_N[0] == pytest.approx(0.0, abs=1e-9)
    assert 0.0 < rigid.preload_N[1] < rigid.preload_N[2]
    assert np.all(rigid.axial_displacement_m == pytest.approx(0.0, abs=1e-15))
    spring = solve(B7007C, speed_rpm=np.array([5000.0, 10000.0]), preload_N=rigid.preload_N[1:])
    assert spring.axial_displacement_m == pytest.approx(rigid.axial_displacement_m[1:], abs=1e-12)


def test_unloaded_ring_at_speed_sits_where_the_groove_geometry_puts_it():
    """Zero axial force at speed: the centrifugal force holds each ball at the bottom of the outer
    groove (alpha_o = 0, outer load F_c, Hertz approach delta_o) and the inner race just touches
    it. Closed form from the groove centres (Harris vol. 1, ch. 2): the inner groove centre lies
    BD sin(alpha_0) axially and BD cos(alpha_0) radially from the outer one at standstill first
    contact (BD = r_i + r_o - D); at speed the ball centre is r_o - D/2 + delta_o out from the outer
    groove centre, r_i - D/2 from the inner one. So the ring stands
    sqrt((r_i - D/2)^2 - (BD cos(alpha_0) - (r_o - D/2) - delta_o)^2) - BD sin(alpha_0) from
    its standstill first-contact position: the end play a held ring needs before the balls can
    lose contact at speed (docs/software-rig.md: why no looseness at speed)."""
    g = B7007C
    half_ball = g.ball_diameter_m / 2
    r_i, r_o = g.inner_groove_radius_m, g.outer_groove_radius_m
    bd, alpha0 = g.curvature_centre_distance_m, g.free_contact_angle_rad
    assert g.inner_centre_radius_m - g.outer_centre_radius_m == pytest.approx(bd * np.cos(alpha0))
    for speed in (5000.0, 10000.0):
        s = solve(g, speed_rpm=speed, preload_N=0.0)
        f_c = float(np.asarray(s.contact_load_outer_N).ravel()[0])
        assert float(np.asarray(s.contact_angle_outer_deg).ravel()[0]) == pytest.approx(0.0, abs=1e-3)
        gamma = g.ball_diameter_m / g.pitch_diameter_m           # cos(alpha_o) = 1
        outer = hertz.hertz_constants(
            hertz.raceway_curvature(g.ball_diameter_m, g.outer_conformity, gamma, inner=False),
            hertz.effective_modulus(g.youngs_modulus_Pa, g.poisson_ratio))
        delta_o = (f_c / float(outer.stiffness_constant_N_per_m1_5)) ** (2.0 / 3.0)
        radial = bd * np.cos(alpha0) - (r_o - half_ball) - delta_o
        expected = np.sqrt((r_i - half_ball) ** 2 - radial**2) - bd * np.sin(alpha0)
        # zero force holds anywhere the inner contact is open: the solver stops within a few
        # nm of the touch (25 nm of ring travel at 5000 rpm is an 8 nm gap at 19 deg)
        assert float(s.axial_displacement_m) == pytest.approx(expected, abs=0.1e-6), speed
        assert -38.5e-6 < expected < -36.5e-6                  # about 37.6 um of end play


def test_rigid_reference_without_radial_load():
    """Rings set at assembly (standstill, no radial load) keep their axial place under a radial
    load; the default reference (same radial load) instead centres a zero-preload ring."""
    loads = np.array([0.0, 50.0, 200.0])
    held = solve(B7007C, speed_rpm=0.0, preload_N=100.0, radial_load_N=loads, mode="rigid",
                 reference_speed_rpm=0.0, reference_radial_load_N=0.0)
    assert np.all(held.axial_displacement_m == pytest.approx(held.axial_displacement_m[0], rel=1e-12))
    assert held.preload_N[0] == pytest.approx(100.0) and np.all(np.diff(held.preload_N) > 0.0)
    spring = solve(B7007C, speed_rpm=0.0, preload_N=100.0)
    assert held.radial_stiffness_N_per_m[0] == pytest.approx(float(spring.radial_stiffness_N_per_m))
    same = solve(B7007C, speed_rpm=0.0, preload_N=0.0, radial_load_N=2.0, mode="rigid")
    assert same.radial_displacement_m > 0.4 * B7007C.diametral_clearance_m  # ring centred axially


# -- the solver ------------------------------------------------------------------------------

def test_points_solved_together_equal_points_solved_alone():
    speeds, rises = np.array([0.0, 7000.0, 18000.0]), np.array([0.0, 55.0, 10.0])
    together = solve(B7007C, speed_rpm=speeds, delta_T_C=rises, preload_N=[100.0, 500.0, 1000.0])
    for i in range(3):
        alone = solve(B7007C, speed_rpm=speeds[i], delta_T_C=rises[i], preload_N=[100.0, 500.0, 1000.0][i])
        for key in ("contact_angle_inner_deg", "contact_load_outer_N", "axial_stiffness_N_per_m"):
            assert getattr(together, key)[i] == pytest.approx(float(getattr(alone, key)), rel=1e-9)


def test_progress_callback_reaches_one(monkeypatch):
    monkeypatch.setattr(bearing, "_BLOCK_POINTS", 4)
    calls = []
    solve(B7007C, speed_rpm=np.linspace(0, 20000, 10), callback=lambda f, m: calls.append((f, m)))
    fractions = [f for f, _ in calls]
    assert len(calls) >= 3 and fractions == sorted(fractions) and fractions[-1] == 1.0


def test_broadcast_shape_and_records():
    s = solve(B7007C, speed_rpm=np.array([0.0, 5000.0])[:, None], delta_T_C=np.array([0.0, 20.0, 40.0]))
    assert s.contact_angle_inner_deg.shape == (2, 3)
    assert s.ball_contact_load_inner_N.shape == (2, 3, 17)
    records = s.to_records()
    assert len(records) == 6
    assert set(records[0]) == set(bearing.BearingState.RECORD_KEYS)
    assert records[4]["speed_rpm"] == 5000.0 and records[4]["delta_T_C"] == 20.0


def test_non_convergence_is_reported_never_silent(monkeypatch):
    monkeypatch.setattr(bearing, "_RING_MAX_ITERATIONS", 2)
    with pytest.warns(ConvergenceWarning, match="did not converge"):
        s = solve(B7007C, speed_rpm=np.array([5000.0, 10000.0]), preload_N=300.0)
    assert not np.any(s.converged)
    assert np.all(np.isnan(s.contact_angle_inner_deg))
    assert s.to_records()[0]["contact_angle_inner_deg"] is None
    with pytest.raises(ConvergenceError, match="did not converge"):
        solve(B7007C, speed_rpm=5000.0, preload_N=300.0, strict=True)


@pytest.mark.parametrize("case", ["spring", "rigid", "standstill-set", "elastic", "rings", "slow",
                                  "deep-groove"])
def test_wide_sweeps_converge(case):
    """Every mode over wide ranges, with radial loads that unload balls and slow speeds where a
    ball riding on the outer race alone is barely held: no point may fail."""
    rng = np.random.default_rng(7)
    n = 120
    common = {"speed_rpm": rng.uniform(0, 25000, n), "delta_T_C": rng.uniform(-20, 80, n),
              "preload_N": rng.uniform(0, 1000, n), "radial_load_N": rng.uniform(0, 800, n)}
    extra = {
        "spring": {"radial_load_N": rng.uniform(0, 3000, n)},
        "rigid": {"mode": "rigid", "axial_offset_m": rng.uniform(-20e-6, 10e-6, n)},
        "standstill-set": {"mode": "rigid", "reference_speed_rpm": 0.0,
                           "axial_offset_m": rng.uniform(-5e-6, 5e-6, n)},
        "elastic": {"mode": "elastic", "spring_rate_N_per_m": 2e7,
                    "axial_offset_m": rng.uniform(-5e-6, 5e-6, n)},
        "rings": {"mode": "rigid", "inner_ring_delta_T_C": rng.uniform(0, 60, n),
                  "outer_ring_delta_T_C": rng.uniform(0, 60, n)},
        "slow": {"speed_rpm": rng.uniform(0, 300, n), "preload_N": rng.uniform(0, 100, n)},
        # clearance, no axial force: at speed the balls leave the inner race until the load comes
        "deep-groove": {"preload_N": 0.0, "radial_load_N": rng.uniform(0, 3000, n)},
    }[case]
    geometry = iso_bearing(0.010e-3) if case == "deep-groove" else B7007C
    with warnings.catch_warnings():
        warnings.simplefilter("error", ConvergenceWarning)
        s = solve(geometry, **(common | extra))
    assert np.all(s.converged)
    assert np.all(s.ball_contact_load_inner_N >= 0.0)


@pytest.mark.parametrize("kwargs, match", [
    ({"preload_N": -1.0}, "preload_N"),
    ({"speed_rpm": -5.0}, "speed_rpm"),
    ({"speed_rpm": "fast"}, "speed_rpm"),
    ({"mode": "loose"}, "preload mode"),
    ({"mode": "elastic"}, "spring_rate"),
    ({"delta_T_C": float("nan")}, "delta_T_C"),
    ({"control": "cage"}, "raceway control"),
    ({"hertz_method": "guess"}, "Hertz method"),
])
def test_bad_arguments_raise_config_error(kwargs, match):
    args = {"speed_rpm": 5000.0} | kwargs
    with pytest.raises(ConfigError, match=match):
        solve(B7007C, **args)


def test_defect_frequencies_match_the_notes():
    f = defect_frequencies(B7007C, np.array([5000.0, 10000.0]))
    assert f["shaft_Hz"] == pytest.approx([83.33, 166.67], abs=0.01)
    assert f["cage_Hz"] == pytest.approx([36.27, 72.55], abs=0.01)
    assert f["bpfo_Hz"] == pytest.approx([616.7, 1233.3], abs=0.1)
    assert f["bpfi_Hz"] == pytest.approx([800.0, 1600.0], abs=0.1)
    assert f["bsf_Hz"] == pytest.approx([305.8, 611.5], abs=0.1)

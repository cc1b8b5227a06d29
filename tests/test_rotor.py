"""rigsim.rotor against closed forms and published figures (never against its own output)."""
import itertools
import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq

from rigsim.errors import ConfigError, GeometryError
from rigsim.rotor import (
    PAPER_SHAFT,
    PointMass,
    Rotor,
    Shaft,
    ShaftSection,
    Support,
    shear_coefficient,
)

E, G, RHO = 211e9, 81.2e9, 7810.0
NU = E / (2 * G) - 1
RIGID = 1e16  # N/m: a support this stiff is rigid to 1e-8 here


def uniform(length, d, n, **kw):
    return Shaft([ShaftSection(length, d)], E, G, RHO, elements_per_section=n, **kw)


def section_props(d):
    return math.pi * d**2 / 4, math.pi * d**4 / 64


# --- shear coefficient -----------------------------------------------------------------------

def test_shear_coefficients_published_values():
    # Cowper (1966) solid circle 6(1+nu)/(7+6nu); Hutchinson (2001) 6(1+nu)^2/(7+12nu+4nu^2)
    assert shear_coefficient(0.3) == pytest.approx(7.8 / 8.8, rel=1e-12)
    assert shear_coefficient(0.3, formula="hutchinson") == pytest.approx(
        6 * 1.69 / (7 + 3.6 + 0.36), rel=1e-12)
    # thin-walled tube limit: both tend to 0.5-ish (Cowper 2(1+nu)/(4+3nu))
    assert shear_coefficient(0.3, 0.9999) == pytest.approx(2 * 1.3 / 4.9, rel=1e-3)
    with pytest.raises(ConfigError):
        shear_coefficient(0.3, formula="nonsense")


# --- the element against its published closed-form matrices ---------------------------------

def test_element_matrices_equal_the_published_timoshenko_element():
    """Friswell et al. (2010) ch. 5 (after Przemieniecki, 1968): K, M_translational, M_rotary
    in closed form, Phi = 12 EI / (kappa G A L^2); here Phi ~ 2 (a thick element)."""
    from rigsim.rotor import _element_matrices
    A, I, kappa, L = 2e-3, 3e-7, 0.886, 0.05
    K, Mt, Mr = _element_matrices(E, G, RHO, A, I, kappa, L, True)
    P = 12 * E * I / (kappa * G * A * L * L)
    Kf = E * I / ((1 + P) * L**3) * np.array([
        [12, 6 * L, -12, 6 * L], [6 * L, (4 + P) * L**2, -6 * L, (2 - P) * L**2],
        [-12, -6 * L, 12, -6 * L], [6 * L, (2 - P) * L**2, -6 * L, (4 + P) * L**2]])
    m1, m2 = 13 / 35 + 7 * P / 10 + P**2 / 3, 11 / 210 + 11 * P / 120 + P**2 / 24
    m3, m4 = 9 / 70 + 3 * P / 10 + P**2 / 6, 13 / 420 + 3 * P / 40 + P**2 / 24
    m5, m6 = 1 / 105 + P / 60 + P**2 / 120, 1 / 140 + P / 60 + P**2 / 120
    Mtf = RHO * A * L / (1 + P) ** 2 * np.array([
        [m1, m2 * L, m3, -m4 * L], [m2 * L, m5 * L**2, m4 * L, -m6 * L**2],
        [m3, m4 * L, m1, -m2 * L], [-m4 * L, -m6 * L**2, -m2 * L, m5 * L**2]])
    m7, m8, m9, m10 = 6 / 5, 1 / 10 - P / 2, 2 / 15 + P / 6 + P**2 / 3, 1 / 30 + P / 6 - P**2 / 6
    Mrf = RHO * I / (L * (1 + P) ** 2) * np.array([
        [m7, m8 * L, -m7, m8 * L], [m8 * L, m9 * L**2, -m8 * L, -m10 * L**2],
        [-m7, -m8 * L, m7, -m8 * L], [m8 * L, -m10 * L**2, -m8 * L, m9 * L**2]])
    for ours, published in ((K, Kf), (Mt, Mtf), (Mr, Mrf)):
        np.testing.assert_allclose(ours, published, rtol=1e-12, atol=1e-12 * np.abs(published).max())


# --- statics: the statically determinate overhung beam ---------------------------------------

def overhung_compliance(L, a, d, k_front, k_rear, shear=True):
    """Closed form: bending a^2 (L+a)/(3EI) + shear a (L+a)/(L kappa G A) + supports."""
    A, I = section_props(d)
    kappa = shear_coefficient(NU)
    c = a**2 * (L + a) / (3 * E * I)
    if shear:
        # unit-load method: shear force 1 over the overhang, a/L over the span
        c += (a + a**2 / L) / (kappa * G * A)
    return c + ((L + a) ** 2 / k_front + a**2 / k_rear) / L**2


@pytest.mark.parametrize("k_front,k_rear", [(RIGID, RIGID), (6.34e7, 6.34e7), (2e7, 9e7)])
@pytest.mark.parametrize("timoshenko", [True, False])
def test_overhung_uniform_beam_nose_compliance(k_front, k_rear, timoshenko):
    L, a, d, stub = 0.16, 0.11, 0.03, 0.03
    shaft = Shaft([ShaftSection(stub, d), ShaftSection(L, d), ShaftSection(a, d)], E, G, RHO,
                  elements_per_section=3)
    rotor = Rotor(shaft, [Support(stub, k_rear), Support(stub + L, k_front)],
                  timoshenko=timoshenko)
    expected = overhung_compliance(L, a, d, k_front, k_rear, shear=timoshenko)
    assert 1 / rotor.static_stiffness(stub + L + a) == pytest.approx(expected, rel=1e-9)


def test_overhung_stepped_shaft_by_unit_load_integrals():
    """The PHYSICS-NOTES shaft: span d 35, overhang d 30; Mohr integrals per section."""
    L, a = 0.16, 0.11
    A35, I35 = section_props(0.035)
    A30, I30 = section_props(0.030)
    kappa = shear_coefficient(NU)
    bending = a**3 / (3 * E * I30) + a**2 * L / (3 * E * I35)
    shear = a / (kappa * G * A30) + (a / L) ** 2 * L / (kappa * G * A35)
    rigid = bending + shear
    for k in (RIGID, 6.34e7):
        rotor = Rotor(Shaft.from_dict(PAPER_SHAFT), [Support(0.03, k), Support(0.19, k)])
        expected = rigid + ((L + a) ** 2 / k + a**2 / k) / L**2
        assert 1 / rotor.static_stiffness(0.30) == pytest.approx(expected, rel=1e-9)


def test_static_is_mesh_independent_and_symmetric():
    base = Shaft.from_dict(PAPER_SHAFT)
    fine = Shaft(tuple(ShaftSection(s.length_m, s.outer_diameter_m) for s in base.sections),
                 elements_per_section=20)
    sup = [Support(0.03, 6.34e7), Support(0.19, 6.34e7)]
    r1, r2 = Rotor(base, sup, extra_nodes_m=[0.12]), Rotor(fine, sup)
    assert r1.static_stiffness(0.3) == pytest.approx(r2.static_stiffness(0.3), rel=1e-10)
    # Maxwell-Betti reciprocity of the static compliance
    assert r1.static_compliance(0.3, 0.12) == pytest.approx(r1.static_compliance(0.12, 0.3),
                                                            rel=1e-10)


# --- Euler-Bernoulli and Timoshenko closed-form frequencies ----------------------------------

def free_free_beta_L(n):
    """Roots of cos(x) cosh(x) = 1 (x > 0), bracketed around (n + 1/2) pi."""
    x0 = (n + 0.5) * math.pi
    return brentq(lambda x: math.cos(x) * math.cosh(x) - 1, x0 - 0.3, x0 + 0.3)


def test_free_free_beta_L_values():
    assert [round(free_free_beta_L(n), 4) for n in (1, 2, 3)] == [4.7300, 7.8532, 10.9956]


@pytest.mark.parametrize("timoshenko,slender", [(False, 20.0), (True, 2000.0)])
def test_free_free_euler_bernoulli_limit(timoshenko, slender):
    d = 0.02
    L = slender * d
    rotor = Rotor(uniform(L, d, 40), [], timoshenko=timoshenko)
    A, I = section_props(d)
    f = rotor.modes(6).frequencies_Hz
    assert np.all(f[:2] < 1e-3 * f[2])  # two rigid-body modes
    for n, f_fe in zip((1, 2, 3, 4), f[2:6]):
        f_exact = free_free_beta_L(n) ** 2 / (2 * math.pi * L**2) * math.sqrt(E * I / (RHO * A))
        assert f_fe == pytest.approx(f_exact, rel=1e-3)


@pytest.mark.parametrize("timoshenko,slender", [(False, 20.0), (True, 2000.0)])
def test_pinned_pinned_euler_bernoulli_limit(timoshenko, slender):
    d = 0.02
    L = slender * d
    A, I = section_props(d)
    k_pin = 1e8 * E * I / L**3  # a spring this stiff pins to ~1e-8
    rotor = Rotor(uniform(L, d, 30), [Support(0.0, k_pin), Support(L, k_pin)],
                  timoshenko=timoshenko)
    f = rotor.modes(4).frequencies_Hz
    for n in (1, 2, 3, 4):
        f_exact = (n * math.pi / L) ** 2 * math.sqrt(E * I / (RHO * A)) / (2 * math.pi)
        assert f[n - 1] == pytest.approx(f_exact, rel=1e-3)


def timoshenko_simply_supported_Hz(n, L, d, kappa):
    """Timoshenko (1921) frequency equation of a simply supported beam, mode n, lower branch:
    (kGA k^2 - rho A w^2)(EI k^2 + kGA - rho I w^2) - (kGA k)^2 = 0, k = n pi / L."""
    A, I = section_props(d)
    k = n * math.pi / L
    kga = kappa * G * A
    # a w^4 + b w^2 + c = 0
    a = RHO * A * RHO * I
    b = -(RHO * A * (E * I * k**2 + kga) + RHO * I * kga * k**2)
    c = kga * k**2 * (E * I * k**2 + kga) - (kga * k) ** 2
    w2 = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
    return math.sqrt(w2) / (2 * math.pi)


@pytest.mark.parametrize("formula", ["cowper", "hutchinson"])
def test_thick_simply_supported_beam_timoshenko_closed_form(formula):
    d, L = 0.05, 0.25  # L/d = 5
    A, I = section_props(d)
    kappa = shear_coefficient(NU, formula=formula)
    k_pin = 1e9 * E * I / L**3
    rotor = Rotor(uniform(L, d, 40, shear_formula=formula), [Support(0, k_pin), Support(L, k_pin)])
    f = rotor.modes(3).frequencies_Hz
    for n in (1, 2, 3):
        assert f[n - 1] == pytest.approx(timoshenko_simply_supported_Hz(n, L, d, kappa), rel=1e-3)
    f_eb = (math.pi / L) ** 2 * math.sqrt(E * I / (RHO * A)) / (2 * math.pi)
    assert f[0] < 0.97 * f_eb  # shear and rotary inertia: -4.5 % here


# --- PHYSICS-NOTES figures ------------------------------------------------------------------

@pytest.fixture(scope="module")
def paper_shaft():
    return Shaft.from_dict(PAPER_SHAFT)


def test_paper_shaft_geometry(paper_shaft):
    assert Shaft.from_dict(paper_shaft.to_dict()) == paper_shaft
    assert paper_shaft.length_m == pytest.approx(0.300)
    assert len(paper_shaft.base_mesh_m()) - 1 == 22
    assert paper_shaft.mass_kg == pytest.approx(2.03, abs=0.01)


def test_paper_shaft_figures(paper_shaft):
    flexible = Rotor(paper_shaft, [Support(0.03, 6.34e7), Support(0.19, 6.34e7)])
    rigid = Rotor(paper_shaft, [Support(0.03, RIGID), Support(0.19, RIGID)])
    assert flexible.static_stiffness(0.30) == pytest.approx(6.667e6, rel=1e-3)
    assert rigid.static_stiffness(0.30) == pytest.approx(1.024e7, rel=1e-3)
    f = flexible.modes(3).frequencies_Hz
    np.testing.assert_allclose(f, [834, 1319, 2198], rtol=1e-3)
    # the nose's modal mass ~0.27 kg (PHYSICS-NOTES, Hammer)
    assert flexible.modes(1).modal_masses[0] == pytest.approx(0.27, rel=0.05)
    # Euler-Bernoulli elements: 1.4 % high on f1 and 2.2 % on the static stiffness
    eb = Rotor(paper_shaft, flexible.supports, timoshenko=False)
    assert eb.modes(1).frequencies_Hz[0] / f[0] - 1 == pytest.approx(0.014, abs=0.002)
    assert eb.static_stiffness(0.3) / flexible.static_stiffness(0.3) - 1 == pytest.approx(
        0.022, abs=0.002)


def test_paper_shaft_damping_and_gyroscopic_splitting(paper_shaft):
    damped = Rotor(paper_shaft, [Support(0.03, 6.34e7, 800.0), Support(0.19, 6.34e7, 800.0)])
    assert damped.modes(1).damping_ratios[0] == pytest.approx(0.02, abs=0.002)
    spinning = Rotor(paper_shaft, [Support(0.03, 6.34e7), Support(0.19, 6.34e7)],
                     gyroscopic=True)
    m = spinning.modes(2, speed_rpm=10_000)
    assert m.whirl == ("backward", "forward")
    f1 = 834.08
    assert f1 - m.frequencies_Hz[0] == pytest.approx(1.3, abs=0.1)
    assert m.frequencies_Hz[1] - f1 == pytest.approx(1.3, abs=0.1)


# --- gyroscopic coupling against the disc-on-overhang closed form ----------------------------

def test_gyroscopic_disc_on_massless_overhung_shaft():
    """Disc (m, Id, Ip) at the nose of a (nearly) massless Euler-Bernoulli shaft on rigid supports.
    Tip flexibility of the overhung beam (unit load method): d_FF = a^2 (L+a) / 3EI,
    d_FM = a (2L + 3a) / 6EI, d_MM = (L + 3a) / 3EI. Whirl at +-w (forward > 0) satisfies
    (k11 - m w^2)(k22 - Id w^2 + Ip Omega w) - k12^2 = 0 (the rigid disc on a flexible shaft, e.g. Friswell et al. 2010, ch. 3)."""
    L, a, d = 0.2, 0.1, 0.03
    _, I = section_props(d)
    m, Id, Ip = 5.0, 0.02, 0.04
    shaft = Shaft([ShaftSection(L, d), ShaftSection(a, d)], E, G, 1e-2, elements_per_section=2)
    rotor = Rotor(shaft, [Support(0, RIGID), Support(L, RIGID)], [PointMass(L + a, m, Id, Ip)],
                  timoshenko=False, gyroscopic=True)
    flex = np.array([[a**2 * (L + a) / 3, a * (2 * L + 3 * a) / 6],
                     [a * (2 * L + 3 * a) / 6, (L + 3 * a) / 3]]) / (E * I)
    (k11, k12), (_, k22) = np.linalg.inv(flex)
    omega = 2 * math.pi * 20_000 / 60
    # expand (k11 - m w^2)(k22 + Ip O w - Id w^2) - k12^2 in powers of w
    poly = np.polynomial.polynomial.polymul([k11, 0, -m], [k22, Ip * omega, -Id])
    poly[0] -= k12**2
    roots = np.polynomial.polynomial.polyroots(poly).real
    forward = np.sort(roots[roots > 0])
    backward = np.sort(-roots[roots < 0])
    modes = rotor.modes(4, speed_rpm=20_000)
    fwd = np.sort(modes.frequencies_Hz[np.array(modes.whirl) == "forward"]) * 2 * math.pi
    bwd = np.sort(modes.frequencies_Hz[np.array(modes.whirl) == "backward"]) * 2 * math.pi
    np.testing.assert_allclose(fwd, forward, rtol=1e-4)
    np.testing.assert_allclose(bwd, backward, rtol=1e-4)
    assert fwd[0] > bwd[0]


# --- receptance: reciprocity, sign, direct vs modal, series supports ---------------------------

@pytest.fixture(scope="module")
def damped_rotor(paper_shaft):
    supports = [Support(0.03, 1.2e8, 600.0, housing_stiffness_N_per_m=1.3e8,
                        housing_damping_N_s_per_m=300.0),
                Support(0.19, 1.5e8, 800.0, housing_stiffness_N_per_m=1.2e8)]
    return Rotor(paper_shaft, supports, [(0.25, 0.3, 1e-4, 2e-4)], extra_nodes_m=[0.1])


def test_receptance_reciprocity_and_driving_point_sign(damped_rotor):
    f = np.linspace(10, 5000, 400)
    h12 = damped_rotor.receptance(f, 0.30, 0.10)
    h21 = damped_rotor.receptance(f, 0.10, 0.30)
    np.testing.assert_allclose(h12, h21, rtol=1e-9, atol=1e-18)
    f1 = damped_rotor.modes(1).damped_frequencies_Hz[0]
    near = np.linspace(0.97 * f1, 1.03 * f1, 31)
    assert np.all(damped_rotor.receptance(near, 0.30, 0.30).imag < 0)
    h0 = damped_rotor.receptance([0.0], 0.30, 0.30)[0]
    assert h0.real == pytest.approx(damped_rotor.static_compliance(0.30), rel=1e-10)


def test_receptance_direct_equals_full_modal_and_truncated_with_residual(damped_rotor):
    f = np.linspace(0, 3000, 301)
    direct = damped_rotor.receptance(f, 0.30, 0.25)
    full = damped_rotor.receptance(f, 0.30, 0.25, method="modal")
    np.testing.assert_allclose(full, direct, rtol=1e-6, atol=1e-6 * np.abs(direct).max())
    model = damped_rotor.modal_model(0.30, 0.25, n_modes=10, f_max_Hz=8000)
    truncated = model.receptance(f)
    assert np.max(np.abs(truncated - direct)) < 5e-3 * np.max(np.abs(direct))
    # static compliance is exact by construction of the residual
    assert model.receptance([0.0])[0].real == pytest.approx(
        damped_rotor.static_compliance(0.30, 0.25), rel=1e-10)
    assert abs(model.residual_compliance_m_per_N) < 0.1 * abs(model.static_compliance_m_per_N)


def test_modal_model_impulse_response_is_inverse_fourier_of_receptance(paper_shaft):
    rotor = Rotor(paper_shaft, [Support(0.03, 6.34e7, 800), Support(0.19, 6.34e7, 800)])
    model = rotor.modal_model(0.30, 0.30, n_modes=3)
    # single-mode check: h_r(t) = 2 Re(A e^{lambda t}) has Laplace transform A/(s-l)+conj
    t = np.linspace(0, 0.2, 400_001)
    dt = t[1] - t[0]
    h = model.impulse_response(t)
    w = 2 * math.pi * 500.0
    H_num = np.sum(h * np.exp(-1j * w * t)) * dt - 0.5 * h[0] * dt
    H_model = model.receptance([500.0])[0] - model.residual_compliance_m_per_N
    assert H_num == pytest.approx(H_model, rel=1e-4)


def test_undamped_modes_agree_with_state_space_at_vanishing_damping(paper_shaft):
    sup = [Support(0.03, 6.34e7), Support(0.19, 6.34e7)]
    undamped = Rotor(paper_shaft, sup).modes(5)
    tiny = Rotor(paper_shaft, [Support(0.03, 6.34e7, 1e-6), Support(0.19, 6.34e7, 1e-6)]).modes(5)
    np.testing.assert_allclose(tiny.frequencies_Hz, undamped.frequencies_Hz, rtol=1e-8)
    np.testing.assert_allclose(tiny.modal_masses, undamped.modal_masses, rtol=1e-5)


def test_series_housing_is_the_complex_series_stiffness():
    """A nearly rigid, nearly massless shaft with a point mass between two identical supports:
    the bounce receptance at the centre is 1 / (2 k*(w) - w^2 m) with the series complex
    stiffness written out here."""
    kb, cb, kh, ch, mh, m = 8e7, 900.0, 5e7, 400.0, 0.7, 3.0
    shaft = Shaft([ShaftSection(0.2, 0.2)], 1e15, 4e14, 1e-3, elements_per_section=2)
    for housing_mass in (0.0, mh):
        sup = [Support(z, kb, cb, kh, ch, housing_mass) for z in (0.0, 0.2)]
        rotor = Rotor(shaft, sup, [PointMass(0.1, m)])
        f = np.linspace(0, 3000, 61)
        w = 2 * np.pi * f
        bearing, housing = kb + 1j * w * cb, kh + 1j * w * ch - w**2 * housing_mass
        k_star = bearing * housing / (bearing + housing)
        expected = 1 / (2 * k_star - w**2 * m)
        # the housing moves by the bearing force over its own dynamic stiffness
        expected_housing = expected * bearing / (bearing + housing)
        for method in ("direct", "modal"):
            h = rotor.receptance(f, 0.1, 0.1, method=method)
            # the shaft's residual mass (~2e-6 of m) shows near resonance, amplified by Q
            np.testing.assert_allclose(h, expected, rtol=2e-4)
            h_housing = rotor.receptance(f, 0.1, 0.2, method=method, response_at="housing")
            np.testing.assert_allclose(h_housing, expected_housing, rtol=2e-4)
    # undamped, massless housing: condensed series spring, the housing takes k_b/(k_b+k_h)
    rotor = Rotor(shaft, [Support(z, kb, 0.0, kh) for z in (0.0, 0.2)], [PointMass(0.1, m)])
    f = np.array([0.0, 300.0, 1000.0])
    w = 2 * np.pi * f
    k_eff = kb * kh / (kb + kh)
    expected = 1 / (2 * k_eff - w**2 * m) * kb / (kb + kh)
    np.testing.assert_allclose(rotor.receptance(f, 0.1, 0.0, response_at="housing"), expected,
                               rtol=2e-5)
    assert rotor.static_compliance(0.1, 0.2, response_at="housing") == pytest.approx(
        expected[0], rel=1e-6)
    model = rotor.modal_model(0.1, 0.2, n_modes=2, response_at="housing")
    assert model.static_compliance_m_per_N == pytest.approx(expected[0], rel=1e-6)
    with pytest.raises(GeometryError, match="no support at z"):
        rotor.receptance(f, 0.1, 0.1, response_at="housing")


def test_gyroscopic_receptance_cross_coupling_and_reciprocity(paper_shaft):
    rotor = Rotor(paper_shaft, [Support(0.03, 6.34e7, 800), Support(0.19, 6.34e7, 800)],
                  gyroscopic=True)
    f = np.linspace(700, 950, 51)
    hxy = rotor.receptance(f, 0.3, 0.3, speed_rpm=10_000, force_direction="x",
                           response_direction="y")
    hyx = rotor.receptance(f, 0.3, 0.3, speed_rpm=10_000, force_direction="y",
                           response_direction="x")
    # skew-symmetric gyroscopic coupling: H_xy = -H_yx (no reciprocity across planes)
    np.testing.assert_allclose(hxy, -hyx, rtol=1e-8, atol=1e-18)
    assert np.max(np.abs(hxy)) > 1e-3 * np.max(np.abs(rotor.receptance(f, 0.3, 0.3)))
    modal = rotor.receptance(f, 0.3, 0.3, method="modal", speed_rpm=10_000,
                             force_direction="x", response_direction="y")
    np.testing.assert_allclose(modal, hxy, rtol=1e-5, atol=1e-6 * np.abs(hxy).max())


# --- validation and speed ------------------------------------------------------------------

def test_bad_input_raises_one_clear_error(paper_shaft):
    with pytest.raises(ConfigError, match=r"shaft.sections\[1\].lenght_m: unknown key"):
        Shaft.from_dict({"sections": [{"length_m": 0.1, "outer_diameter_m": 0.03},
                                      {"lenght_m": 0.1, "outer_diameter_m": 0.03}]})
    with pytest.raises(ConfigError, match=r"shaft.sections: missing value"):
        Shaft.from_dict({"youngs_modulus_Pa": 2e11})
    with pytest.raises(GeometryError, match="inner_diameter_m"):
        Shaft.from_dict({"sections": [{"length_m": 0.1, "outer_diameter_m": 0.03,
                                       "inner_diameter_m": 0.04}]})
    with pytest.raises(ConfigError, match="stiffness_N_per_m"):
        Support(0.03, -1e7)
    with pytest.raises(GeometryError, match="outside the shaft"):
        Rotor(paper_shaft, [Support(0.5, 1e8)])
    rotor = Rotor(paper_shaft, [Support(0.03, 1e8), Support(0.19, 1e8)])
    with pytest.raises(GeometryError, match="no node at z"):
        rotor.static_stiffness(0.2951)
    with pytest.raises(GeometryError, match="no supports"):
        Rotor(paper_shaft).static_stiffness(0.3)
    with pytest.raises(GeometryError, match="receptance at 0 Hz is undefined"):
        Rotor(paper_shaft, [Support(0.03, 1e8)]).receptance([0.0, 100.0], 0.3, 0.3)
    with pytest.raises(ConfigError, match="elements_per_section"):
        Shaft.from_dict({**PAPER_SHAFT, "elements_per_section": "many"})
    with pytest.raises(ConfigError, match="modes: n"):
        rotor.modes(0)


def test_hollow_section_and_reassembly(paper_shaft):
    hollow = Shaft([ShaftSection(0.3, 0.04, 0.02)], E, G, RHO, elements_per_section=10)
    assert hollow.mass_kg == pytest.approx(RHO * 0.3 * math.pi / 4 * (0.04**2 - 0.02**2))
    r = Rotor(paper_shaft, [Support(0.03, 6.34e7), Support(0.19, 6.34e7)])
    r2 = r.with_supports([Support(0.03, 9.156e7), Support(0.19, 9.156e7)])
    # PHYSICS-NOTES: 9.15e7 N/m per support gives +12 % at the nose
    assert r2.static_stiffness(0.3) / r.static_stiffness(0.3) == pytest.approx(1.12, abs=0.002)


# --- property: any stepped overhung shaft against the unit-load integrals ---------------------

def unit_load_nose_compliance(sections, z_rear, z_front, k_rear, k_front):
    """Mohr integrals int M m / EI + int V v / (kappa G A) for a unit force at the nose, with M
    linear per piece (Simpson's rule is exact for M^2), plus the support terms."""
    z_nose = sum(length for length, _ in sections)
    span, overhang = z_front - z_rear, z_nose - z_front

    def moment(z):
        if z <= z_rear:
            return 0.0
        if z <= z_front:
            return overhang * (z - z_rear) / span
        return z_nose - z

    def shear(z):
        return 0.0 if z < z_rear else (overhang / span if z < z_front else 1.0)

    breaks, start = [], 0.0
    for length, d in sections:
        breaks.append((start, start + length, d))
        start += length
    total = 0.0
    for a, b, d in breaks:
        A, I = section_props(d)
        kappa = shear_coefficient(NU)
        for lo, hi in _split(a, b, (z_rear, z_front)):
            mid = 0.5 * (lo + hi)
            total += (hi - lo) / 6 * (moment(lo) ** 2 + 4 * moment(mid) ** 2
                                      + moment(hi) ** 2) / (E * I)
            total += (hi - lo) * shear(mid) ** 2 / (kappa * G * A)
    return total + ((span + overhang) ** 2 / k_front + overhang**2 / k_rear) / span**2


def _split(a, b, points):
    cuts = [a] + [p for p in points if a < p < b] + [b]
    return list(itertools.pairwise(cuts))


@settings(max_examples=25, deadline=None)
@given(lengths=st.lists(st.floats(0.02, 0.12), min_size=2, max_size=4),
       diameters=st.lists(st.floats(0.015, 0.05), min_size=4, max_size=4),
       rear=st.floats(0.0, 0.3), front=st.floats(0.45, 0.9),
       k_rear=st.floats(1e7, 1e9), k_front=st.floats(1e7, 1e9))
def test_stepped_shaft_static_compliance_property(lengths, diameters, rear, front, k_rear,
                                                  k_front):
    sections = list(zip(lengths, diameters))
    total = sum(lengths)
    z_rear, z_front = rear * total, front * total
    shaft = Shaft([ShaftSection(length, d) for length, d in sections], E, G, RHO,
                  elements_per_section=2)
    # positions within 1 um of a node snap to it (by design); keep the draws clear of that
    nodes = shaft.base_mesh_m()
    assume(all(np.min(np.abs(nodes - z)) > 1e-5 or np.min(np.abs(nodes - z)) == 0
               for z in (z_rear, z_front, 0.5 * total)))
    rotor = Rotor(shaft, [Support(z_rear, k_rear), Support(z_front, k_front)],
                  extra_nodes_m=[0.5 * total])
    expected = unit_load_nose_compliance(sections, z_rear, z_front, k_rear, k_front)
    assert rotor.static_compliance(total) == pytest.approx(expected, rel=1e-9)
    # Maxwell-Betti
    assert rotor.static_compliance(total, 0.5 * total) == pytest.approx(
        rotor.static_compliance(0.5 * total, total), rel=1e-9)

"""The spindle shaft as Timoshenko beam finite elements on spring-damper bearing supports.

Lateral bending of a straight, axisymmetric shaft along the axis z (from the rear end, z = 0, to
the nose). One plane (x-z) is the fast default; two planes (x-z and y-z) with the gyroscopic
coupling of the spinning shaft are built when ``gyroscopic=True`` and a speed is asked for.

Element: the two-node Timoshenko beam with interdependent interpolation (shape functions that
solve the homogeneous static Timoshenko equations, so the shear strain is constant within an
element): Friedman & Kosmatka, Computers & Structures 47 (1993) 473-481; the same element as
Friswell, Penny, Garvey & Lees, "Dynamics of Rotating Machines" (Cambridge 2010), ch. 5, whose
closed-form matrices (after Przemieniecki 1968) tests/test_rotor.py checks. Consistent mass (translational + rotary inertia), shear deformation through
Phi = 12 E I / (kappa G A L^2). The element is exact for static point loads, so static
compliances are mesh-independent; modes converge with the element count.

Conventions (SI throughout):
- Nodal degrees of freedom per plane: displacement w (m) and section rotation psi (rad), psi
  positive in the sense of a positive slope dw/dz (psi = dw/dz for Euler-Bernoulli). DOF order
  [w_0, psi_0, w_1, psi_1, ...], then one DOF per compliant housing; in two planes the x-plane
  block comes first, then the y-plane block. Spin Omega is positive about +z (from x to y).
- Time dependence exp(+j omega t): receptance H = X / F = 1 / (k - m omega^2 + j omega c), so
  Im H < 0 near a resonance at the driving point; poles lambda = -zeta omega_n + j omega_d.
- Supports: a bearing (stiffness k_b, damping c_b in parallel) in series with its housing (k_h,
  c_h in parallel, optional housing mass m_h). A finite housing with damping or mass gets its own
  DOF; with m_h = 0 that DOF is massless and the series connection is exactly the complex
  stiffness k* = (k_b + j w c_b)(k_h + j w c_h) / (k_b + k_h + j w (c_b + c_h)) at every
  frequency (a first-order state in the state-space model). Without damping and mass the series
  is condensed to k_eff = 1 / (1/k_b + 1/k_h).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
import scipy.linalg

from rigsim.errors import ConfigError, GeometryError
from rigsim.tomlfile import check_keys

__all__ = [
    "PAPER_SHAFT",
    "ModalModel",
    "Modes",
    "PointMass",
    "Rotor",
    "Shaft",
    "ShaftSection",
    "Support",
    "shear_coefficient",
]

# The shaft of PHYSICS-NOTES.md that matches the paper's rig (6.67e6 N/m at the nose).
PAPER_SHAFT = {
    "youngs_modulus_Pa": 211e9,
    "shear_modulus_Pa": 81.2e9,
    "density_kg_per_m3": 7810.0,
    "sections": [
        {"length_m": 0.030, "outer_diameter_m": 0.035, "elements": 3},  # rear stub
        {"length_m": 0.160, "outer_diameter_m": 0.035, "elements": 11},  # span between bearings
        {"length_m": 0.110, "outer_diameter_m": 0.030, "elements": 8},  # overhang to the nose
    ],
}

_Z_TOL_M = 1e-9  # two axial positions closer than this are the same node


# --- section and material ------------------------------------------------------------------

def shear_coefficient(poisson_ratio: float, diameter_ratio: float = 0.0,
                      formula: str = "cowper") -> float:
    """Timoshenko shear coefficient kappa of a solid or hollow circular section.

    diameter_ratio = inner / outer diameter (0 for a solid section).
    - "cowper": Cowper, J. Appl. Mech. 33 (1966) 335, Table 1, hollow circle:
      kappa = 6 (1 + nu) (1 + m^2)^2 / ((7 + 6 nu)(1 + m^2)^2 + (20 + 12 nu) m^2), m = d_i/d_o;
      solid: 6 (1 + nu) / (7 + 6 nu). The form quoted by Friswell et al. (2010), ch. 5.
    - "hutchinson": Hutchinson, J. Appl. Mech. 68 (2001) 87, hollow circle (radii a > b):
      kappa = 6 (a^2 + b^2)^2 (1 + nu)^2 / (7a^4 + 34a^2b^2 + 7b^4 + nu (12a^4 + 48a^2b^2 + 12b^4)
      + nu^2 (4a^4 + 16a^2b^2 + 4b^4)); solid: 6 (1 + nu)^2 / (7 + 12 nu + 4 nu^2).
    For steel (nu = 0.3) and a solid section: Cowper 0.886, Hutchinson 0.925.
    """
    nu, m = float(poisson_ratio), float(diameter_ratio)
    if not 0.0 <= m < 1.0:
        raise GeometryError(f"diameter ratio {m} must be in [0, 1)")
    if formula == "cowper":
        m2 = m * m
        return 6 * (1 + nu) * (1 + m2) ** 2 / ((7 + 6 * nu) * (1 + m2) ** 2 + (20 + 12 * nu) * m2)
    if formula == "hutchinson":
        a2, b2 = 1.0, m * m
        a4, b4, ab = a2 * a2, b2 * b2, a2 * b2
        denominator = (7 * a4 + 34 * ab + 7 * b4 + nu * (12 * a4 + 48 * ab + 12 * b4)
                       + nu * nu * (4 * a4 + 16 * ab + 4 * b4))
        return 6 * (a2 + b2) ** 2 * (1 + nu) ** 2 / denominator
    raise ConfigError(f"shear_coefficient: unknown formula {formula!r} (cowper, hutchinson)")


@dataclass(frozen=True)
class ShaftSection:
    """A uniform length of shaft; ``elements`` overrides the shaft's elements_per_section."""

    length_m: float
    outer_diameter_m: float
    inner_diameter_m: float = 0.0
    elements: int | None = None

    def __post_init__(self):
        if not (math.isfinite(self.length_m) and self.length_m > 0):
            raise GeometryError(f"shaft section length_m = {self.length_m}: must be > 0")
        if not (math.isfinite(self.outer_diameter_m) and self.outer_diameter_m > 0):
            raise GeometryError(
                f"shaft section outer_diameter_m = {self.outer_diameter_m}: must be > 0")
        if not (0 <= self.inner_diameter_m < self.outer_diameter_m):
            raise GeometryError(
                f"shaft section inner_diameter_m = {self.inner_diameter_m}: must be in "
                f"[0, outer_diameter_m = {self.outer_diameter_m})")
        if self.elements is not None and (int(self.elements) != self.elements
                                          or self.elements < 1):
            raise ConfigError(f"shaft section elements = {self.elements}: must be an integer >= 1")

    @property
    def area_m2(self) -> float:
        return math.pi / 4 * (self.outer_diameter_m ** 2 - self.inner_diameter_m ** 2)

    @property
    def second_moment_m4(self) -> float:
        """Diametral second moment of area I; the polar one is 2 I."""
        return math.pi / 64 * (self.outer_diameter_m ** 4 - self.inner_diameter_m ** 4)


@dataclass(frozen=True)
class Shaft:
    """A stepped shaft of one material: sections from the rear end (z = 0) to the nose."""

    sections: tuple[ShaftSection, ...]
    youngs_modulus_Pa: float = 211e9
    shear_modulus_Pa: float = 81.2e9
    density_kg_per_m3: float = 7810.0
    elements_per_section: int | tuple[int, ...] = 4
    shear_formula: str = "cowper"

    def __post_init__(self):
        sections = tuple(self.sections)
        if not sections:
            raise GeometryError("shaft.sections: at least one section is needed")
        if not all(isinstance(s, ShaftSection) for s in sections):
            raise ConfigError("shaft.sections: ShaftSection objects are needed")
        object.__setattr__(self, "sections", sections)
        per = self.elements_per_section
        if isinstance(per, bool) or not isinstance(per, (int, np.integer, list, tuple)) or (
                not isinstance(per, (int, np.integer))
                and not all(isinstance(n, (int, np.integer)) and n >= 1 for n in per)):
            raise ConfigError(f"shaft.elements_per_section = {per!r}: an integer >= 1 "
                              "or a list of them, one per section")
        if isinstance(per, (int, np.integer)) and per < 1:
            raise ConfigError(f"shaft.elements_per_section = {per}: must be >= 1")
        if not isinstance(per, (int, np.integer)):
            per = tuple(int(n) for n in per)
            if len(per) != len(sections):
                raise ConfigError(f"shaft.elements_per_section: {len(per)} entries for "
                                  f"{len(sections)} sections")
            object.__setattr__(self, "elements_per_section", per)
        for name in ("youngs_modulus_Pa", "shear_modulus_Pa", "density_kg_per_m3"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"shaft.{name} = {value}: must be > 0")
        if self.shear_formula not in ("cowper", "hutchinson"):
            raise ConfigError(f"shaft.shear_formula = {self.shear_formula!r}: must be "
                              "'cowper' or 'hutchinson'")
        if not -1.0 < self.poisson_ratio < 0.5:
            raise ConfigError(
                f"shaft.shear_modulus_Pa = {self.shear_modulus_Pa}: with E = "
                f"{self.youngs_modulus_Pa} Pa it gives a Poisson ratio {self.poisson_ratio:.3f} outside (-1, 0.5)")

    @classmethod
    def from_dict(cls, d: dict, where: str = "shaft") -> Shaft:
        """Build from a rig-file table (keys as the constructor; sections a list of tables)."""
        allowed = {"sections", "youngs_modulus_Pa", "shear_modulus_Pa", "density_kg_per_m3",
                   "elements_per_section", "shear_formula"}
        check_keys(d, allowed, {"sections"}, where)
        raw_sections = d["sections"]
        if not isinstance(raw_sections, (list, tuple)) or not raw_sections:
            raise ConfigError(f"{where}.sections: a non-empty list of sections is needed")
        sections = []
        for i, s in enumerate(raw_sections):
            w = f"{where}.sections[{i}]"
            if not isinstance(s, dict):
                raise ConfigError(f"{w}: a table is needed, got {s!r}")
            check_keys(s, {"length_m", "outer_diameter_m", "inner_diameter_m", "elements"},
                        {"length_m", "outer_diameter_m"}, w)
            try:
                sections.append(ShaftSection(**{k: _number(v, f"{w}.{k}") for k, v in s.items()}))
            except ConfigError as exc:
                raise type(exc)(str(exc).replace("shaft section ", f"{w}.", 1)) from None
        kwargs = {k: d[k] for k in allowed - {"sections"} if k in d}
        for k in ("youngs_modulus_Pa", "shear_modulus_Pa", "density_kg_per_m3"):
            if k in kwargs:
                kwargs[k] = _number(kwargs[k], f"{where}.{k}")
        try:
            return cls(sections=tuple(sections), **kwargs)
        except ConfigError as exc:
            raise type(exc)(str(exc).replace("shaft.", f"{where}.", 1)) from None

    def to_dict(self) -> dict:
        """The rig-file table of this shaft (JSON-able; Shaft.from_dict(to_dict()) == self)."""
        sections = []
        for s in self.sections:
            entry = {"length_m": s.length_m, "outer_diameter_m": s.outer_diameter_m}
            if s.inner_diameter_m:
                entry["inner_diameter_m"] = s.inner_diameter_m
            if s.elements is not None:
                entry["elements"] = int(s.elements)
            sections.append(entry)
        per = self.elements_per_section
        return {"sections": sections, "youngs_modulus_Pa": self.youngs_modulus_Pa,
                "shear_modulus_Pa": self.shear_modulus_Pa,
                "density_kg_per_m3": self.density_kg_per_m3,
                "elements_per_section": list(per) if isinstance(per, tuple) else int(per),
                "shear_formula": self.shear_formula}

    @property
    def length_m(self) -> float:
        return float(sum(s.length_m for s in self.sections))

    @property
    def mass_kg(self) -> float:
        return float(sum(s.length_m * s.area_m2 for s in self.sections) * self.density_kg_per_m3)

    @property
    def poisson_ratio(self) -> float:
        return self.youngs_modulus_Pa / (2 * self.shear_modulus_Pa) - 1

    @property
    def boundaries_m(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum([s.length_m for s in self.sections])])

    def base_mesh_m(self) -> np.ndarray:
        """Node positions of the sections' element division (before support nodes are added)."""
        per = self.elements_per_section
        nodes = [0.0]
        for i, s in enumerate(self.sections):
            n = s.elements or (per[i] if isinstance(per, tuple) else per)
            start = nodes[-1]
            nodes.extend(start + s.length_m * np.arange(1, n + 1) / n)
        return np.asarray(nodes)

    def section_at(self, z_m: float) -> ShaftSection:
        i = int(np.searchsorted(self.boundaries_m, z_m, side="right")) - 1
        return self.sections[min(max(i, 0), len(self.sections) - 1)]


# --- element and shaft matrices --------------------------------------------------------------

_GAUSS_XI, _GAUSS_W = np.polynomial.legendre.leggauss(4)  # exact for the degree-6 integrands
_GAUSS_XI = (_GAUSS_XI + 1) / 2
_GAUSS_W = _GAUSS_W / 2


def _element_matrices(E, G, rho, A, I, kappa, L, shear: bool):
    """Stiffness, translational mass and rotary-inertia matrices (4 x 4) of one element.

    Integrated (4-point Gauss, exact) from the interdependent shape functions of Friedman &
    Kosmatka (1993), DOFs (w1, psi1, w2, psi2). With shear=False, Phi = 0: Euler-Bernoulli.
    """
    phi = 12 * E * I / (kappa * G * A * L * L) if shear else 0.0
    x = _GAUSS_XI
    one, c = np.ones_like(x), 1 / (1 + phi)
    # displacement shape functions N_w and section-rotation shape functions N_psi at x = z / L
    n_w = c * np.array([2 * x**3 - 3 * x**2 - phi * x + 1 + phi,
                        L * (x**3 - (2 + phi / 2) * x**2 + (1 + phi / 2) * x),
                        -2 * x**3 + 3 * x**2 + phi * x,
                        L * (x**3 - (1 - phi / 2) * x**2 - phi / 2 * x)])
    n_psi = c * np.array([6 / L * (x**2 - x),
                          3 * x**2 - (4 + phi) * x + (1 + phi) * one,
                          -6 / L * (x**2 - x),
                          3 * x**2 - (2 - phi) * x])
    d_psi = c * np.array([6 / L**2 * (2 * x - 1),                       # d psi / dz
                          (6 * x - (4 + phi)) / L,
                          -6 / L**2 * (2 * x - 1),
                          (6 * x - (2 - phi)) / L])
    gamma = c * np.array([-phi / L * one, -phi / 2 * one, phi / L * one, -phi / 2 * one])  # w' - psi
    wts = _GAUSS_W * L
    stiffness = E * I * (d_psi * wts) @ d_psi.T
    if shear:
        stiffness += kappa * G * A * (gamma * wts) @ gamma.T
    mass_translational = rho * A * (n_w * wts) @ n_w.T
    mass_rotary = rho * I * (n_psi * wts) @ n_psi.T
    return stiffness, mass_translational, mass_rotary


@lru_cache(maxsize=64)
def _shaft_matrices(shaft: Shaft, nodes_m: tuple[float, ...], shear: bool):
    """Assembled one-plane K, M_translational, M_rotary of the bare shaft on the given nodes."""
    z = np.asarray(nodes_m)
    n = 2 * len(z)
    K, Mt, Mr = np.zeros((n, n)), np.zeros((n, n)), np.zeros((n, n))
    E, G, rho = shaft.youngs_modulus_Pa, shaft.shear_modulus_Pa, shaft.density_kg_per_m3
    nu = shaft.poisson_ratio
    for e in range(len(z) - 1):
        L = z[e + 1] - z[e]
        sec = shaft.section_at(0.5 * (z[e] + z[e + 1]))
        kappa = shear_coefficient(nu, sec.inner_diameter_m / sec.outer_diameter_m,
                                  shaft.shear_formula)
        k, mt, mr = _element_matrices(E, G, rho, sec.area_m2, sec.second_moment_m4, kappa, L,
                                      shear)
        s = slice(2 * e, 2 * e + 4)
        K[s, s] += k
        Mt[s, s] += mt
        Mr[s, s] += mr
    for a in (K, Mt, Mr):
        a.setflags(write=False)
    return K, Mt, Mr


# --- supports and point masses ---------------------------------------------------------------

@dataclass(frozen=True)
class Support:
    """A bearing at z_m: spring-damper in series with its housing (spring-damper, optional mass).

    housing_stiffness_N_per_m = inf: the bearing sits on rigid ground.
    """

    z_m: float
    stiffness_N_per_m: float
    damping_N_s_per_m: float = 0.0
    housing_stiffness_N_per_m: float = math.inf
    housing_damping_N_s_per_m: float = 0.0
    housing_mass_kg: float = 0.0

    def __post_init__(self):
        for name in ("z_m", "stiffness_N_per_m", "damping_N_s_per_m",
                     "housing_stiffness_N_per_m", "housing_damping_N_s_per_m", "housing_mass_kg"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)):
                raise ConfigError(f"support at z = {self.z_m!r}: {name} = {value!r} "
                                  "must be a number")
            if math.isnan(value) or value < 0:
                raise ConfigError(f"support at z = {self.z_m} m: {name} = {value} must be >= 0")
        if not self.stiffness_N_per_m > 0 or math.isinf(self.stiffness_N_per_m):
            raise ConfigError(f"support at z = {self.z_m} m: stiffness_N_per_m = "
                              f"{self.stiffness_N_per_m} must be finite and > 0")
        if not self.housing_stiffness_N_per_m > 0:
            raise ConfigError(f"support at z = {self.z_m} m: housing_stiffness_N_per_m must be > 0")
        if math.isinf(self.housing_stiffness_N_per_m) and (self.housing_damping_N_s_per_m
                                                           or self.housing_mass_kg):
            raise ConfigError(f"support at z = {self.z_m} m: housing damping or mass needs a "
                              "finite housing_stiffness_N_per_m")

    @property
    def effective_stiffness_N_per_m(self) -> float:
        """Static stiffness of the bearing in series with its housing."""
        if math.isinf(self.housing_stiffness_N_per_m):
            return float(self.stiffness_N_per_m)
        return 1.0 / (1.0 / self.stiffness_N_per_m + 1.0 / self.housing_stiffness_N_per_m)

    def dynamic_stiffness(self, freqs_Hz) -> np.ndarray:
        """Complex stiffness of the support (massless housing: the exact series combination;
        with a housing mass m_h the housing branch is k_h + j w c_h - w^2 m_h)."""
        w = 2 * np.pi * np.asarray(freqs_Hz, dtype=float)
        bearing = self.stiffness_N_per_m + 1j * w * self.damping_N_s_per_m
        if math.isinf(self.housing_stiffness_N_per_m):
            return bearing
        housing = (self.housing_stiffness_N_per_m + 1j * w * self.housing_damping_N_s_per_m
                   - w * w * self.housing_mass_kg)
        return bearing * housing / (bearing + housing)

    @property
    def _needs_housing_dof(self) -> bool:
        return not math.isinf(self.housing_stiffness_N_per_m) and (
            self.housing_mass_kg > 0 or self.damping_N_s_per_m + self.housing_damping_N_s_per_m > 0)


@dataclass(frozen=True)
class PointMass:
    """A rigid disc or collar at z_m: mass, diametral and polar moments of inertia."""

    z_m: float
    mass_kg: float
    diametral_inertia_kg_m2: float = 0.0
    polar_inertia_kg_m2: float = 0.0

    def __post_init__(self):
        for name in ("mass_kg", "diametral_inertia_kg_m2", "polar_inertia_kg_m2"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"point mass at z = {self.z_m} m: {name} = {value} must be >= 0")


# --- results ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Modes:
    """Modes sorted by natural frequency.

    frequencies_Hz: undamped natural frequency |lambda| / 2 pi; damping_ratios: -Re lambda /
    |lambda|; shapes (n_modes, n_nodes) complex nodal displacements (x direction), scaled to a
    largest magnitude of 1 and real there; modal_masses (kg): driving-point modal mass at the
    reference node, 1 / (2 omega_d |A_r|) from the residue A_r (= 1 / phi_ref^2 for mass-
    normalised real modes); whirl: "planar" (one plane or no speed), "forward" or "backward".
    """

    frequencies_Hz: np.ndarray
    damping_ratios: np.ndarray
    shapes: np.ndarray
    modal_masses: np.ndarray
    eigenvalues: np.ndarray
    z_m: np.ndarray
    reference_z_m: float
    whirl: tuple[str, ...]
    shapes_y: np.ndarray | None = None

    @property
    def damped_frequencies_Hz(self) -> np.ndarray:
        return np.abs(self.eigenvalues.imag) / (2 * np.pi)

    @property
    def modal_stiffnesses_N_per_m(self) -> np.ndarray:
        return self.modal_masses * (2 * np.pi * self.frequencies_Hz) ** 2


@dataclass(frozen=True)
class ModalModel:
    """Receptance between two points as retained damped modes plus a residual compliance.

        H(s) = sum_r [ A_r / (s - lambda_r) + conj(A_r) / (s - conj(lambda_r)) ] + R,
        R = H(0) - sum_r (-2 Re(A_r / lambda_r))      (the residual static compliance)

    so the displacement response to a force f(t) is the sum of the modes' convolutions with
    h_r(t) = 2 Re(A_r exp(lambda_r t)) (t >= 0) plus R f(t); poles in rad/s, residues in m/(N s).
    The retained modes' static contributions plus R give the exact static compliance.
    """

    poles: np.ndarray
    residues: np.ndarray
    residual_compliance_m_per_N: float
    static_compliance_m_per_N: float
    force_z_m: float
    response_z_m: float

    @property
    def frequencies_Hz(self) -> np.ndarray:
        return np.abs(self.poles) / (2 * np.pi)

    @property
    def damping_ratios(self) -> np.ndarray:
        return -self.poles.real / np.abs(self.poles)

    @property
    def static_stiffness_N_per_m(self) -> float:
        return 1.0 / self.static_compliance_m_per_N

    def receptance(self, freqs_Hz) -> np.ndarray:
        s = 2j * np.pi * np.asarray(freqs_Hz, dtype=float)[..., None]
        lam, a = self.poles, self.residues
        return (a / (s - lam) + np.conj(a) / (s - np.conj(lam))).sum(-1) \
            + self.residual_compliance_m_per_N

    def impulse_response(self, t_s) -> np.ndarray:
        """The modes' part of the unit impulse response, m/(N s), zero for t < 0 (the residual
        adds R times the force itself)."""
        t = np.asarray(t_s, dtype=float)
        h = 2 * np.real(np.exp(t[..., None] * self.poles) * self.residues).sum(-1)
        return np.where(t >= 0, h, 0.0)


# --- the rotor --------------------------------------------------------------------------------

@dataclass(frozen=True)
class _StateSpace:
    """z' = S z + P f with z = [x_massive, v_massive, x_massless]; eigen-decomposed."""

    eigenvalues: np.ndarray
    right: np.ndarray       # displacement rows of the right eigenvectors, one per (full) DOF
    left_input: np.ndarray  # rows of V^-1 times the input map, for every massive DOF
    massive: np.ndarray     # indices of the massive DOFs in the full DOF vector

    def residues(self, i_force: int, i_resp: int) -> np.ndarray:
        """A_r for a force on DOF i_force (massive) and the response of DOF i_resp."""
        k = int(np.searchsorted(self.massive, i_force))
        if k >= len(self.massive) or self.massive[k] != i_force:
            raise GeometryError("a force must act on a DOF with mass")
        return self.right[i_resp, :] * self.left_input[:, k]


@dataclass(init=False, eq=False)
class Rotor:
    """Shaft + supports + point masses; static stiffness, modes and receptances.

    Construction is cheap (the bare shaft's matrices are cached per mesh), so the software rig can
    build a new Rotor with new support stiffnesses at every temperature step, or call
    ``with_supports``.
    """

    shaft: Shaft
    supports: tuple[Support, ...]
    point_masses: tuple[PointMass, ...]
    timoshenko: bool
    gyroscopic: bool
    z_m: np.ndarray = field(repr=False)

    def __init__(self, shaft: Shaft, supports=(), point_masses=(), timoshenko: bool = True,
                 gyroscopic: bool = False, extra_nodes_m=()):
        self.shaft = shaft
        self.supports = tuple(supports)
        self.point_masses = tuple(p if isinstance(p, PointMass) else PointMass(*p)
                                  for p in point_masses)
        self.timoshenko = bool(timoshenko)
        self.gyroscopic = bool(gyroscopic)
        self._extra_nodes_m = tuple(float(z) for z in extra_nodes_m)
        required = [s.z_m for s in self.supports] + [p.z_m for p in self.point_masses] \
            + list(self._extra_nodes_m)
        self.z_m = _mesh(shaft, tuple(required))
        self._assemble()

    def with_supports(self, supports) -> Rotor:
        """The same rotor on new supports (the fast path of a temperature sweep)."""
        return Rotor(self.shaft, supports, self.point_masses, self.timoshenko, self.gyroscopic,
                     self._extra_nodes_m)

    # assembly ------------------------------------------------------------------------------
    def _assemble(self):
        K_s, Mt_s, Mr_s = _shaft_matrices(self.shaft, tuple(self.z_m), self.timoshenko)
        n_shaft = K_s.shape[0]
        housed = [s for s in self.supports if s._needs_housing_dof]
        n = n_shaft + len(housed)
        K, M, C, R = (np.zeros((n, n)) for _ in range(4))
        K[:n_shaft, :n_shaft] = K_s
        M[:n_shaft, :n_shaft] = Mt_s + Mr_s if self.timoshenko else Mt_s
        R[:n_shaft, :n_shaft] = 2 * Mr_s  # polar inertia per length = 2 rho I (circular section)
        h = n_shaft
        # the housing's displacement: (DOF, factor); a condensed series spring moves the
        # housing by k_b / (k_b + k_h) of the shaft's displacement, a rigid housing not at all
        self._housing_response: dict[float, tuple[int, float]] = {}
        for s in self.supports:
            i = 2 * self.node_at(s.z_m)
            if s._needs_housing_dof:
                self._housing_response[round(s.z_m, 9)] = (h, 1.0)
                _add_link(K, i, h, s.stiffness_N_per_m)
                _add_link(C, i, h, s.damping_N_s_per_m)
                K[h, h] += s.housing_stiffness_N_per_m
                C[h, h] += s.housing_damping_N_s_per_m
                M[h, h] += s.housing_mass_kg
                h += 1
            else:
                K[i, i] += s.effective_stiffness_N_per_m
                C[i, i] += s.damping_N_s_per_m
                ratio = 0.0 if math.isinf(s.housing_stiffness_N_per_m) else (
                    s.stiffness_N_per_m / (s.stiffness_N_per_m + s.housing_stiffness_N_per_m))
                self._housing_response[round(s.z_m, 9)] = (i, ratio)
        for p in self.point_masses:
            i = 2 * self.node_at(p.z_m)
            M[i, i] += p.mass_kg
            M[i + 1, i + 1] += p.diametral_inertia_kg_m2
            R[i + 1, i + 1] += p.polar_inertia_kg_m2
        self._K, self._M, self._C, self._R = K, M, C, R
        self._n_shaft = n_shaft
        self._state_cache: dict[float, _StateSpace] = {}

    # geometry ------------------------------------------------------------------------------
    def node_at(self, z_m: float) -> int:
        """Index of the node at z_m (a node must exist there: supports, point masses, section
        ends and ``extra_nodes_m`` are nodes)."""
        z = float(z_m)
        if not -_Z_TOL_M <= z <= self.shaft.length_m + _Z_TOL_M:
            raise GeometryError(f"z = {z} m is outside the shaft (0 to {self.shaft.length_m} m)")
        i = int(np.argmin(np.abs(self.z_m - z)))
        if abs(self.z_m[i] - z) > 1e-6:
            raise GeometryError(f"no node at z = {z} m (nearest {self.z_m[i]:.6g} m); pass it in "
                                "Rotor(extra_nodes_m=...)")
        return i

    @property
    def mass_kg(self) -> float:
        return self.shaft.mass_kg + sum(p.mass_kg for p in self.point_masses)

    # statics -------------------------------------------------------------------------------
    def static_compliance(self, force_z_m: float, response_z_m: float | None = None, *,
                          response_at: str = "shaft") -> float:
        """Static displacement at response_z_m (the shaft, or the housing of the support there)
        per unit radial force at force_z_m (m/N)."""
        z_r = force_z_m if response_z_m is None else response_z_m
        i_r, factor = self._response(z_r, "x", 0.0, response_at)
        return float(self._static_solution(force_z_m)[i_r] * factor)

    def _static_solution(self, force_z_m: float) -> np.ndarray:
        """One-plane displacements of all DOFs under a unit static force at force_z_m."""
        self._require_static_support("its static compliance")
        f = np.zeros(self._K.shape[0])
        f[2 * self.node_at(force_z_m)] = 1.0
        return scipy.linalg.solve(self._K, f, assume_a="pos")

    def _require_static_support(self, what: str) -> None:
        """Springs act on displacements only: two at distinct positions hold a beam."""
        positions = {round(s.z_m, 9) for s in self.supports}
        if len(positions) < 2:
            raise GeometryError(f"the rotor has {'no supports' if not positions else 'one support'}"
                                f" (two at distinct positions are needed): {what} is undefined")

    def static_stiffness(self, z_m: float) -> float:
        """Radial static stiffness at z_m (N/m): 1 / static driving-point compliance."""
        return 1.0 / self.static_compliance(z_m)

    # dynamics: matrices ----------------------------------------------------------------------
    def _planes(self, speed_rpm: float) -> int:
        return 2 if (self.gyroscopic and speed_rpm != 0.0) else 1

    def _matrices(self, speed_rpm: float):
        """K, C (damping + gyroscopic), M of the one- or two-plane model at this speed."""
        if self._planes(speed_rpm) == 1:
            return self._K, self._C, self._M
        omega = 2 * np.pi * speed_rpm / 60.0
        Z = np.zeros_like(self._K)
        K = np.block([[self._K, Z], [Z, self._K]])
        M = np.block([[self._M, Z], [Z, self._M]])
        C = np.block([[self._C, omega * self._R], [-omega * self._R, self._C]])
        return K, C, M

    def _dof(self, z_m: float, direction: str, speed_rpm: float) -> int:
        if direction not in ("x", "y"):
            raise ConfigError(f"direction {direction!r} must be 'x' or 'y'")
        i = 2 * self.node_at(z_m)
        if direction == "y":
            if self._planes(speed_rpm) == 1:
                # without gyroscopic coupling the planes are identical and independent
                return i
            i += self._K.shape[0]
        return i

    def _response(self, z_m: float, direction: str, speed_rpm: float, at: str
                  ) -> tuple[int, float]:
        """(DOF, factor) of a response: the shaft at z_m, or the housing of the support there."""
        i = self._dof(z_m, direction, speed_rpm)
        if at == "shaft":
            return i, 1.0
        if at != "housing":
            raise ConfigError(f"response_at {at!r} must be 'shaft' or 'housing'")
        key = round(float(z_m), 9)
        if key not in self._housing_response:
            raise GeometryError(f"no support at z = {z_m} m: no housing to respond there")
        dof, factor = self._housing_response[key]
        if dof < self._n_shaft:
            return i, factor  # condensed series spring or rigid housing: a share of the shaft's
        if direction == "y" and self._planes(speed_rpm) == 2:
            dof += self._K.shape[0]
        return dof, factor

    def _cross_plane(self, force_dir, response_dir, speed_rpm) -> bool:
        return self._planes(speed_rpm) == 1 and force_dir != response_dir

    def _state_space(self, speed_rpm: float) -> _StateSpace:
        key = float(speed_rpm) if self._planes(speed_rpm) == 2 else 0.0
        if key in self._state_cache:
            return self._state_cache[key]
        K, C, M = self._matrices(speed_rpm)
        massless = np.flatnonzero(np.diag(M) == 0.0)
        massive = np.flatnonzero(np.diag(M) != 0.0)
        a, b = massive, massless
        Maa = M[np.ix_(a, a)]
        Kaa, Kab, Kba, Kbb = (K[np.ix_(p, q)] for p, q in ((a, a), (a, b), (b, a), (b, b)))
        Caa, Cab, Cba, Cbb = (C[np.ix_(p, q)] for p, q in ((a, a), (a, b), (b, a), (b, b)))
        na, nb = len(a), len(b)
        cbb_inv = np.diag(1.0 / np.diag(Cbb)) if nb else np.zeros((0, 0))
        minv = scipy.linalg.cho_solve(scipy.linalg.cho_factor(Maa), np.eye(na))
        S = np.zeros((2 * na + nb, 2 * na + nb))
        S[:na, na:2 * na] = np.eye(na)
        S[na:2 * na, :na] = minv @ (-Kaa + Cab @ cbb_inv @ Kba)
        S[na:2 * na, na:2 * na] = minv @ (-Caa + Cab @ cbb_inv @ Cba)
        if nb:
            S[na:2 * na, 2 * na:] = minv @ (-Kab + Cab @ cbb_inv @ Kbb)
            S[2 * na:, :na] = -cbb_inv @ Kba
            S[2 * na:, na:2 * na] = -cbb_inv @ Cba
            S[2 * na:, 2 * na:] = -cbb_inv @ Kbb
        lam, V = scipy.linalg.eig(S)
        W = scipy.linalg.solve(V, np.eye(len(lam)))
        right = np.empty((na + nb, len(lam)), dtype=complex)
        right[a] = V[:na]
        right[b] = V[2 * na:]
        state = _StateSpace(eigenvalues=lam, right=right,
                            left_input=W[:, na:2 * na] @ minv, massive=a)
        self._state_cache[key] = state
        return state

    # dynamics: results -----------------------------------------------------------------------
    def modes(self, n: int = 6, speed_rpm: float = 0.0, reference_z_m: float | None = None) -> Modes:
        """The n lowest modes (damped eigenproblem; undamped: symmetric K-M eigenproblem).

        In the one-plane model (gyroscopic=False, or at standstill) speed_rpm has no effect and
        each mode stands for a pair of identical x and y modes. With gyroscopic=True at speed the
        pairs split into backward and forward whirl and both are counted in n.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ConfigError(f"modes: n = {n!r} must be an integer >= 1")
        ref = self.shaft.length_m if reference_z_m is None else reference_z_m
        i_ref = 2 * self.node_at(ref)
        n_nodes = len(self.z_m)
        planes = self._planes(speed_rpm)
        undamped = planes == 1 and not np.any(self._C) and not np.any(np.diag(self._M) == 0)
        if undamped:
            w2, phi = scipy.linalg.eigh(self._K, self._M)
            w2 = np.clip(w2, 0.0, None)
            lam = 1j * np.sqrt(w2[:n])
            phi = phi[:, :n]
            masses = np.divide(1.0, phi[i_ref] ** 2, out=np.full(phi.shape[1], np.inf),
                               where=phi[i_ref] ** 2 > 1e-300)
            disp = phi[:2 * n_nodes:2].T.astype(complex)
            disp_y = None
        else:
            state = self._state_space(speed_rpm)
            lam_all = state.eigenvalues
            osc = np.flatnonzero(lam_all.imag > 1e-9 * np.abs(lam_all))
            order = osc[np.argsort(np.abs(lam_all[osc]))][:n]
            lam = lam_all[order]
            A = state.residues(i_ref, i_ref)[order]
            masses = 1.0 / (2 * lam.imag * np.abs(A))
            rows = np.arange(0, 2 * n_nodes, 2)
            disp = state.right[rows][:, order].T
            disp_y = None
            if planes == 2:
                disp_y = state.right[rows + self._K.shape[0]][:, order].T
        scale = _shape_scale(disp if disp_y is None else np.concatenate([disp, disp_y], 1))
        disp = disp * scale[:, None]
        if disp_y is not None:
            disp_y = disp_y * scale[:, None]
            whirl = tuple(_whirl(x, y) for x, y in zip(disp, disp_y))
        else:
            whirl = ("planar",) * len(lam)
        omega_n = np.abs(lam)
        zeta = np.divide(-lam.real, omega_n, out=np.zeros(len(lam)), where=omega_n > 0)
        return Modes(frequencies_Hz=omega_n / (2 * np.pi), damping_ratios=zeta, shapes=disp,
                     modal_masses=np.asarray(masses, dtype=float), eigenvalues=lam,
                     z_m=self.z_m.copy(), reference_z_m=float(ref), whirl=whirl,
                     shapes_y=disp_y)

    def receptance(self, freqs_Hz, force_z_m: float, response_z_m: float, *,
                   method: str = "direct", n_modes: int | None = None,
                   f_max_Hz: float | None = None, speed_rpm: float = 0.0,
                   force_direction: str = "x", response_direction: str = "x",
                   response_at: str = "shaft") -> np.ndarray:
        """Receptance X(response) / F(force) in m/N at freqs_Hz (exp(+j w t) convention).

        method="direct": solves (K + j w (C + Omega G) - w^2 M) x = f at every frequency
        (exact, including the massless series housings). method="modal": superposition of the
        state-space modes: all of them (exact) when n_modes and f_max_Hz are None, else the
        retained ones plus the residual static compliance (``modal_model``).
        response_at="housing": the displacement of the housing of the support at response_z_m.
        """
        freqs = np.asarray(freqs_Hz, dtype=float)
        if self._cross_plane(force_direction, response_direction, speed_rpm):
            return np.zeros(freqs.shape, dtype=complex)
        i_f = self._dof(force_z_m, force_direction, speed_rpm)
        i_r, factor = self._response(response_z_m, response_direction, speed_rpm, response_at)
        if method == "direct":
            return factor * self._receptance_direct(freqs, i_f, i_r, speed_rpm)
        if method != "modal":
            raise ConfigError(f"receptance: method {method!r} must be 'direct' or 'modal'")
        if n_modes is None and f_max_Hz is None:
            state = self._state_space(speed_rpm)
            A = factor * state.residues(i_f, i_r)
            s = 2j * np.pi * freqs[..., None]
            return (A / (s - state.eigenvalues)).sum(-1)
        model = self.modal_model(force_z_m, response_z_m, n_modes, f_max_Hz, speed_rpm=speed_rpm,
                                 force_direction=force_direction,
                                 response_direction=response_direction, response_at=response_at)
        return model.receptance(freqs)

    def _receptance_direct(self, freqs, i_f, i_r, speed_rpm, chunk: int = 128):
        if np.any(freqs == 0):
            self._require_static_support("its receptance at 0 Hz")
        K, C, M = self._matrices(speed_rpm)
        flat = freqs.ravel()
        out = np.empty(flat.shape, dtype=complex)
        f = np.zeros(K.shape[0], dtype=complex)
        f[i_f] = 1.0
        for start in range(0, len(flat), chunk):
            w = 2 * np.pi * flat[start:start + chunk, None, None]
            D = K + 1j * w * C - w * w * M
            rhs = np.broadcast_to(f, (len(D), len(f)))[..., None]
            try:
                out[start:start + chunk] = np.linalg.solve(D, rhs)[:, i_r, 0]
            except np.linalg.LinAlgError:
                raise GeometryError("receptance: the dynamic stiffness is singular (an unsupported "
                                    "rotor at 0 Hz, or an undamped resonance hit exactly)") from None
        return out.reshape(freqs.shape)

    def modal_model(self, force_z_m: float, response_z_m: float, n_modes: int | None = None,
                    f_max_Hz: float | None = None, *, speed_rpm: float = 0.0,
                    force_direction: str = "x", response_direction: str = "x",
                    response_at: str = "shaft") -> ModalModel:
        """Retained damped modes (natural frequency <= f_max_Hz, at most n_modes) between two
        points, with the residual static compliance; see ModalModel."""
        if self._cross_plane(force_direction, response_direction, speed_rpm):
            empty = np.zeros(0, dtype=complex)
            return ModalModel(empty, empty, 0.0, 0.0, float(force_z_m), float(response_z_m))
        i_f = self._dof(force_z_m, force_direction, speed_rpm)
        i_r, factor = self._response(response_z_m, response_direction, speed_rpm, response_at)
        if force_direction != response_direction:
            static = 0.0  # the gyroscopic coupling vanishes at zero frequency
        else:
            static = self._static_solution(force_z_m)[i_r % self._K.shape[0]] * factor
        state = self._state_space(speed_rpm)
        lam = state.eigenvalues
        osc = np.flatnonzero(lam.imag > 1e-9 * np.abs(lam))
        order = osc[np.argsort(np.abs(lam[osc]))]
        if f_max_Hz is not None:
            order = order[np.abs(lam[order]) <= 2 * np.pi * f_max_Hz]
        if n_modes is not None:
            order = order[:n_modes]
        A = factor * state.residues(i_f, i_r)[order]
        poles = lam[order]
        retained_static = float(np.sum(-2 * np.real(A / poles)))
        return ModalModel(poles=poles, residues=A,
                          residual_compliance_m_per_N=static - retained_static,
                          static_compliance_m_per_N=static, force_z_m=float(force_z_m),
                          response_z_m=float(response_z_m))


# --- helpers -----------------------------------------------------------------------------------

def _mesh(shaft: Shaft, required_m: tuple[float, ...]) -> np.ndarray:
    base = shaft.base_mesh_m()
    length = shaft.length_m
    nodes = list(base)
    for z in required_m:
        if not -_Z_TOL_M <= z <= length + _Z_TOL_M:
            raise GeometryError(f"position z = {z} m is outside the shaft (0 to {length} m)")
        if np.min(np.abs(np.asarray(nodes) - z)) > 1e-6:
            nodes.append(min(max(z, 0.0), length))
    return np.sort(np.asarray(nodes))


def _add_link(A: np.ndarray, i: int, j: int, value: float) -> None:
    A[i, i] += value
    A[j, j] += value
    A[i, j] -= value
    A[j, i] -= value


def _shape_scale(disp: np.ndarray) -> np.ndarray:
    """Complex factors making each row's largest entry 1 (real)."""
    if disp.size == 0:
        return np.ones(disp.shape[0], dtype=complex)
    k = np.argmax(np.abs(disp), axis=1)
    peak = disp[np.arange(len(disp)), k]
    return np.where(np.abs(peak) > 0, 1.0 / np.where(peak == 0, 1, peak), 1.0)


def _whirl(x: np.ndarray, y: np.ndarray) -> str:
    """Forward if y lags x by a quarter period (y = -j x, whirl in the sense of spin)."""
    cross = float(np.sum(np.imag(np.conj(x) * y)))
    scale = float(np.sum(np.abs(x) ** 2 + np.abs(y) ** 2)) or 1.0
    if abs(cross) < 1e-6 * scale:
        return "planar"
    return "forward" if cross < 0 else "backward"


def _number(value, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} = {value!r}: a number is needed")
    return value


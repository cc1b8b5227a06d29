"""Quasi-static model of an angular contact ball bearing under preload, speed and temperature.

The model is Jones's (1960) ball-by-ball equilibrium in the form of Harris & Kotzalas
(*Rolling Bearing Analysis*, 5th ed., vol. 2 "Advanced Concepts", ch. 3, "High-speed operation:
ball bearings"), with:

- Hertz point contact at both raceways (:mod:`rigsim.hertz`, exact elliptic integrals by default);
- the centrifugal force of each ball from its ORBITAL (cage) speed, ``F_c = 1/2 m d_m omega_m^2``,
  and its gyroscopic moment ``M_g = J omega_R omega_m sin(beta)``, reacted by friction at the
  controlling raceway (outer-raceway control by default, inner-raceway control as an option);
- thermal growth: the ball grows to ``D (1 + alpha_b dT)``; optionally the rings grow (groove
  radii and curvature-centre radii); an external axial offset (shaft against housing) is added;
- an axial and a radial load on the inner ring, every ball solved at its azimuth; a contact whose
  approach is negative carries no load (Q = 0), so lightly preloaded bearings unload correctly;
- three preload modes: ``spring`` (constant axial force), ``rigid`` (axial position fixed at the
  reference state: the given preload at dT = 0 and the same speed) and ``elastic`` (a preload
  spring of given rate between the two).

Coordinates (one ball, in its azimuthal plane): origin at the outer-groove curvature centre, ``x``
axial (positive in the direction the preload pushes the inner ring), ``r`` radial outwards. The
ball centre sits at ``(X1, X2)``; the inner-groove curvature centre at ``(A1, A2)`` with
``A1 = delta_a`` (the axial displacement of the inner ring from the centred position) and
``A2 = A_r + delta_r cos(psi)``, ``A_r`` the radial distance of the two curvature centres in the
centred position. The contact angles follow from the two centre lines:
``tan(alpha_o) = X1 / X2``, ``tan(alpha_i) = (A1 - X1) / (A2 - X2)``.

Ball equilibrium (forces on the ball; ``G = M_g / D``; outer control lambda_o = 2, lambda_i = 0):

    Q_i sin(a_i) + lambda_i G cos(a_i) - Q_o sin(a_o) - lambda_o G cos(a_o) = 0
    Q_i cos(a_i) - lambda_i G sin(a_i) - Q_o cos(a_o) + lambda_o G sin(a_o) + F_c = 0

(Harris & Kotzalas vol. 2, ch. 3; the same as the paper's eq. 6, derived again in
``docs/bearing-model.md``). The inner ring carries
``F_a = sum_j (Q_i sin a_i + lambda_i G cos a_i)`` and
``F_r = sum_j (Q_i cos a_i - lambda_i G sin a_i) cos(psi_j)``.

Solution: Newton's method on arrays over all operating points and balls at once. An iteration
evaluates every contact once; each ball's 2 x 2 block (with the dependence of the centrifugal
force and gyroscopic moment on the contact angles) is eliminated, leaving a 2 x 2 system for the
ring displacement of each point (a Schur complement). The slow dependence of the Hertz constants on
the contact angle is updated at every iteration (the converged state is exact). The stiffnesses
``dF_a/d(delta_a)`` and ``dF_r/d(delta_r)`` are central differences of the fully converged ball
equilibrium (their independence of the step is tested). A point that does not converge is
reported (``converged`` False, its numbers NaN, a :class:`ConvergenceWarning`) or, with
``strict=True``, raises :class:`~rigsim.errors.ConvergenceError`.

What the paper (``paper-thermal-preload-acbb.txt``) prints and this module does NOT copy (see
``docs/bearing-model.md``): eq. 1 (a strain that is a length), eqs. 7/9 (the ball growth counted a
second time), eq. 4 (centrifugal force from the shaft speed: 5.3x too high here, 7.3x on Table 1's
pitch diameter) and Table 1's pitch
diameter (24.255 mm, the pitch radius: 17 balls of 6.5 mm cannot fit on it).
"""
from __future__ import annotations

import math
import tomllib
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path

import numpy as np

from rigsim import hertz
from rigsim.errors import ConfigError, ConvergenceError, GeometryError
from rigsim.tomlfile import read_toml

PRELOAD_MODES = ("spring", "rigid", "elastic")
CONTROL_MODES = ("outer", "inner")
CURVATURE_ANGLES = ("contact", "free")
ARRANGEMENTS = ("back-to-back", "face-to-face", "tandem")


class ConvergenceWarning(RuntimeWarning):
    """Some operating points did not converge; their results are NaN and ``converged`` False."""


# --------------------------------------------------------------------------------------------
# Geometry
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class BearingGeometry:
    """An angular contact (or deep-groove) ball bearing, SI units.

    ``free_contact_angle_deg`` and ``radial_clearance_m`` describe the same thing (Harris:
    ``cos(alpha_0) = 1 - P_d / (2 B D)``, ``P_d`` the diametral clearance): give one of them.
    With neither, the bearing has no clearance (alpha_0 = 0). Both may be given if they agree.
    ``allow_impossible_geometry`` lets through a ball set that does not fit on its pitch circle
    (only that check), for reproducing a published table verbatim.
    """

    ball_diameter_m: float
    pitch_diameter_m: float
    ball_count: int
    inner_groove_radius_m: float
    outer_groove_radius_m: float
    free_contact_angle_deg: float = 0.0
    radial_clearance_m: float | None = None
    youngs_modulus_Pa: float = 206e9
    poisson_ratio: float = 0.3
    density_kg_per_m3: float = 7850.0
    ball_expansion_per_K: float = 11.7e-6
    inner_ring_expansion_per_K: float = 11.7e-6
    outer_ring_expansion_per_K: float = 11.7e-6
    name: str = "custom"
    allow_impossible_geometry: bool = field(default=False, compare=False)

    def __post_init__(self) -> None:
        _validate(self)

    # -- derived quantities -------------------------------------------------------------------
    @property
    def inner_conformity(self) -> float:
        """f_i = r_i / D."""
        return self.inner_groove_radius_m / self.ball_diameter_m

    @property
    def outer_conformity(self) -> float:
        """f_o = r_o / D."""
        return self.outer_groove_radius_m / self.ball_diameter_m

    @property
    def total_conformity(self) -> float:
        """B = f_i + f_o - 1."""
        return self.inner_conformity + self.outer_conformity - 1.0

    @property
    def curvature_centre_distance_m(self) -> float:
        """A = B D = r_i + r_o - D, the distance of the groove curvature centres (unloaded)."""
        return self.inner_groove_radius_m + self.outer_groove_radius_m - self.ball_diameter_m

    @property
    def diametral_clearance_m(self) -> float:
        """P_d; from ``radial_clearance_m`` or from the free contact angle."""
        if self.radial_clearance_m is not None and self.radial_clearance_m > 0.0:
            return float(self.radial_clearance_m)
        alpha0 = math.radians(self.free_contact_angle_deg)
        return 2.0 * self.curvature_centre_distance_m * (1.0 - math.cos(alpha0))

    @property
    def free_contact_angle_rad(self) -> float:
        """alpha_0 = arccos(1 - P_d / (2A))."""
        return math.acos(1.0 - self.diametral_clearance_m / (2.0 * self.curvature_centre_distance_m))

    @property
    def axial_play_m(self) -> float:
        """Axial travel of the inner ring from the centred position to first contact: A sin(alpha_0)."""
        return self.curvature_centre_distance_m * math.sin(self.free_contact_angle_rad)

    @property
    def inner_centre_radius_m(self) -> float:
        """Radius of the inner-groove curvature centre (centred, unloaded): d_m/2 - D/2 - P_d/4 + r_i."""
        return (0.5 * (self.pitch_diameter_m - self.ball_diameter_m)
                - 0.25 * self.diametral_clearance_m + self.inner_groove_radius_m)

    @property
    def outer_centre_radius_m(self) -> float:
        """Radius of the outer-groove curvature centre: d_m/2 + D/2 + P_d/4 - r_o."""
        return (0.5 * (self.pitch_diameter_m + self.ball_diameter_m)
                + 0.25 * self.diametral_clearance_m - self.outer_groove_radius_m)

    @property
    def ball_mass_kg(self) -> float:
        return self.density_kg_per_m3 * math.pi * self.ball_diameter_m**3 / 6.0

    @property
    def ball_inertia_kg_m2(self) -> float:
        """J = m D^2 / 10 (solid sphere)."""
        return self.ball_mass_kg * self.ball_diameter_m**2 / 10.0

    @property
    def balls_fit(self) -> bool:
        """d_m sin(pi / Z) > D: neighbouring balls do not overlap on the pitch circle."""
        return self.pitch_diameter_m * math.sin(math.pi / self.ball_count) > self.ball_diameter_m

    # -- construction from files ------------------------------------------------------------
    @classmethod
    def from_dict(cls, data: dict, *, source: str = "geometry",
                  allow_impossible_geometry: bool = False) -> BearingGeometry:
        """Build from a mapping with the field names above (an optional ``[bearing]`` table).

        ``inner_conformity`` / ``outer_conformity`` may replace the groove radii.
        """
        table = data.get("bearing", data)
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: [bearing] must be a table")
        known = {f.name for f in fields(cls)} - {"allow_impossible_geometry"}
        values = dict(table)
        for conformity, radius in (("inner_conformity", "inner_groove_radius_m"),
                                   ("outer_conformity", "outer_groove_radius_m")):
            if conformity in values:
                if radius in values:
                    raise ConfigError(f"{source}: give {conformity} or {radius}, not both")
                try:
                    values[radius] = float(values.pop(conformity)) * float(values["ball_diameter_m"])
                except (KeyError, TypeError, ValueError):
                    raise ConfigError(f"{source}: {conformity} needs a numeric ball_diameter_m")
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(f"{source}: unknown key {unknown[0]!r} (known: {', '.join(sorted(known))})")
        required = ("ball_diameter_m", "pitch_diameter_m", "ball_count", "inner_groove_radius_m",
                    "outer_groove_radius_m")
        for key in required:
            if key not in values:
                raise ConfigError(f"{source}: missing key {key!r}")
        for key, value in values.items():
            if key == "name":
                if not isinstance(value, str):
                    raise ConfigError(f"{source}: name must be a string, got {value!r}")
            elif key == "ball_count":
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ConfigError(f"{source}: ball_count must be an integer, got {value!r}")
            elif key == "radial_clearance_m" and value is None:
                continue
            elif isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{source}: {key} must be a number, got {value!r}")
        return cls(**values, allow_impossible_geometry=allow_impossible_geometry)

    @classmethod
    def from_toml(cls, path, *, allow_impossible_geometry: bool = False) -> BearingGeometry:
        """Read a geometry from a TOML file (see :meth:`from_dict`); BadFileError if unreadable."""
        path = Path(path)
        data = read_toml(path, "geometry file")
        return cls.from_dict(data, source=str(path), allow_impossible_geometry=allow_impossible_geometry)


def _validate(g: BearingGeometry) -> None:
    """GeometryError naming the first violated limit."""
    where = f"bearing {g.name!r}"
    for name in ("ball_diameter_m", "pitch_diameter_m", "inner_groove_radius_m",
                 "outer_groove_radius_m", "youngs_modulus_Pa", "density_kg_per_m3"):
        value = getattr(g, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
            raise GeometryError(f"{where}: {name} = {value!r} must be a positive number")
    if isinstance(g.ball_count, bool) or not isinstance(g.ball_count, int) or g.ball_count < 3:
        raise GeometryError(f"{where}: ball_count = {g.ball_count!r} must be an integer >= 3")
    if not (0.0 < g.poisson_ratio < 0.5):
        raise GeometryError(f"{where}: poisson_ratio = {g.poisson_ratio!r} must lie in (0, 0.5)")
    for name in ("ball_expansion_per_K", "inner_ring_expansion_per_K", "outer_ring_expansion_per_K",
                 "free_contact_angle_deg"):
        if not math.isfinite(getattr(g, name)):
            raise GeometryError(f"{where}: {name} = {getattr(g, name)!r} must be finite")
    for name, f in (("inner", g.inner_conformity), ("outer", g.outer_conformity)):
        if not f > 0.5:
            raise GeometryError(f"{where}: {name} groove conformity f = r/D = {f:.4f} must exceed 0.5")
    if not (0.0 <= g.free_contact_angle_deg < 60.0):
        raise GeometryError(f"{where}: free_contact_angle_deg = {g.free_contact_angle_deg!r} "
                            "must lie in [0, 60) deg")
    if g.radial_clearance_m is not None:
        pd = g.radial_clearance_m
        if not (math.isfinite(pd) and pd >= 0.0):
            raise GeometryError(f"{where}: radial_clearance_m = {pd!r} must be >= 0")
        a = g.curvature_centre_distance_m
        if pd > 0.0:
            if pd >= 2.0 * a * (1.0 - 0.5):  # alpha_0 = 60 deg
                raise GeometryError(f"{where}: radial_clearance_m = {pd!r} gives a free contact "
                                    f"angle >= 60 deg (limit {a:.6g} m)")
            if g.free_contact_angle_deg > 0.0:
                implied = 2.0 * a * (1.0 - math.cos(math.radians(g.free_contact_angle_deg)))
                if abs(implied - pd) > 1e-9:
                    raise GeometryError(
                        f"{where}: radial_clearance_m = {pd!r} and free_contact_angle_deg = "
                        f"{g.free_contact_angle_deg!r} disagree (that angle means {implied:.6g} m)")
    if g.pitch_diameter_m <= g.ball_diameter_m + g.diametral_clearance_m:
        raise GeometryError(f"{where}: pitch_diameter_m = {g.pitch_diameter_m!r} leaves no inner ring "
                            f"(must exceed D + P_d = {g.ball_diameter_m + g.diametral_clearance_m:.6g} m)")
    if not g.balls_fit and not g.allow_impossible_geometry:
        need = g.ball_diameter_m / math.sin(math.pi / g.ball_count)
        raise GeometryError(
            f"{where}: {g.ball_count} balls of {g.ball_diameter_m * 1e3:.4g} mm do not fit on a pitch "
            f"diameter of {g.pitch_diameter_m * 1e3:.5g} mm (d_m sin(pi/Z) > D needs d_m > "
            f"{need * 1e3:.4g} mm); allow_impossible_geometry (--allow-impossible-geometry) accepts it")


PRESETS = ("B7007C", "B7007C-table1")


def preset(name: str, *, allow_impossible_geometry: bool = False) -> BearingGeometry:
    """A shipped bearing: ``"B7007C"`` (the paper's Table 1 with d_m = 48.51 mm) or
    ``"B7007C-table1"`` (Table 1 verbatim, d_m = 24.255 mm: only with
    ``allow_impossible_geometry=True``). Files: ``rigsim/bearings/<name>.toml``."""
    if name not in PRESETS:
        raise ConfigError(f"unknown bearing {name!r}; known: {', '.join(PRESETS)}")
    text = resources.files("rigsim").joinpath("bearings", f"{name}.toml").read_text(encoding="utf-8")
    return BearingGeometry.from_dict(tomllib.loads(text), source=f"preset {name}",
                                     allow_impossible_geometry=allow_impossible_geometry)


# --------------------------------------------------------------------------------------------
# Kinematics
# --------------------------------------------------------------------------------------------

def ball_kinematics(contact_angle_inner_rad, contact_angle_outer_rad, diameter_ratio,
                    shaft_speed_rad_s, control: str = "outer"):
    """Pitch angle beta, orbital speed omega_m and spin speed omega_R of a ball (outer ring fixed).

    Raceway control (Jones 1960; Harris & Kotzalas vol. 2, ch. 3), ``diameter_ratio``
    gamma' = D / d_m:

    - outer control: ``tan(beta) = sin(a_o) / (cos(a_o) + gamma')`` (no spin at the outer contact);
    - inner control: ``tan(beta) = sin(a_i) / (cos(a_i) - gamma')``;

    and pure rolling at both contacts fixes the two speeds:

        omega_m / omega = (1 - g' cos a_i) cos(a_o - b)
                          / [(1 + g' cos a_o) cos(a_i - b) + (1 - g' cos a_i) cos(a_o - b)]
        omega_R = omega_m (1 + g' cos a_o) / (g' cos(a_o - b))

    ``omega_R`` is the magnitude of the spin (the ball turns against the shaft).
    Returns (beta_rad, orbital_speed_rad_s, spin_speed_rad_s) as arrays.
    """
    ai = np.asarray(contact_angle_inner_rad, dtype=float)
    ao = np.asarray(contact_angle_outer_rad, dtype=float)
    g = np.asarray(diameter_ratio, dtype=float)
    w = np.asarray(shaft_speed_rad_s, dtype=float)
    if control == "outer":
        beta = np.arctan2(np.sin(ao), np.cos(ao) + g)
    elif control == "inner":
        beta = np.arctan2(np.sin(ai), np.cos(ai) - g)
    else:
        raise ConfigError(f"unknown raceway control {control!r}; use one of {', '.join(CONTROL_MODES)}")
    outer_term = (1.0 + g * np.cos(ao)) * np.cos(ai - beta)
    inner_term = (1.0 - g * np.cos(ai)) * np.cos(ao - beta)
    orbital = w * inner_term / (outer_term + inner_term)
    spin = orbital * (1.0 + g * np.cos(ao)) / (g * np.cos(ao - beta))
    return beta, orbital, spin


def defect_frequencies(geom: BearingGeometry, speed_rpm, contact_angle_deg=None) -> dict:
    """Characteristic frequencies (Hz) with the outer ring fixed and the inner ring at ``speed_rpm``.

    Classical rolling kinematics (Harris & Kotzalas vol. 1, ch. 8), ``g = D cos(alpha) / d_m``,
    alpha = ``contact_angle_deg`` (default: the free contact angle):
    cage = f_s (1 - g) / 2, BPFO = Z cage, BPFI = Z f_s (1 + g) / 2,
    BSF = f_s (d_m / 2D) (1 - g^2).
    """
    alpha = geom.free_contact_angle_rad if contact_angle_deg is None else np.radians(contact_angle_deg)
    shaft = np.asarray(speed_rpm, dtype=float) / 60.0
    g = geom.ball_diameter_m * np.cos(alpha) / geom.pitch_diameter_m
    cage = 0.5 * shaft * (1.0 - g)
    return {
        "shaft_Hz": shaft,
        "cage_Hz": cage,
        "bpfo_Hz": geom.ball_count * cage,
        "bpfi_Hz": 0.5 * geom.ball_count * shaft * (1.0 + g),
        "bsf_Hz": shaft * geom.pitch_diameter_m / (2.0 * geom.ball_diameter_m) * (1.0 - g**2),
    }


# --------------------------------------------------------------------------------------------
# The equations of one ball
# --------------------------------------------------------------------------------------------

@dataclass
class OperatingPoints:
    """Per-point constants of the ball equations, arrays of shape (P, 1) (they broadcast over balls).

    Built by :func:`operating_points`; shared by the vectorised solver and the benchmark's
    per-point baseline so that both solve the same equations.
    """

    ball_diameter_m: np.ndarray
    pitch_diameter_m: np.ndarray
    inner_gap_m: np.ndarray          # r_i - D/2: ball centre to inner-groove centre when touching
    outer_gap_m: np.ndarray          # r_o - D/2
    inner_conformity: np.ndarray
    outer_conformity: np.ndarray
    centre_distance_radial_m: np.ndarray   # A_r: radial distance of the curvature centres, centred
    shaft_speed_rad_s: np.ndarray
    ball_mass_kg: np.ndarray
    ball_inertia_kg_m2: np.ndarray
    effective_modulus_Pa: float
    control: str
    hertz_method: str
    curvature_angle: str
    free_constants: tuple | None = None    # (K_i, K_o) when the curvature uses the free angle

    def take(self, index) -> OperatingPoints:
        """The points ``index`` (an integer array), e.g. to tile them for finite differences."""
        out = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                out[f.name] = value[index]
            elif f.name == "free_constants" and value is not None:
                out[f.name] = tuple(v[index] for v in value)
            else:
                out[f.name] = value
        return OperatingPoints(**out)

    @property
    def centre_distance_m(self) -> np.ndarray:
        """A = r_i + r_o - D at the operating temperature."""
        return self.inner_gap_m + self.outer_gap_m


def operating_points(geom: BearingGeometry, speed_rpm, delta_T_C, inner_ring_delta_T_C=0.0,
                     outer_ring_delta_T_C=0.0, *, control: str = "outer", hertz_method: str = "exact",
                     curvature_angle: str = "contact") -> OperatingPoints:
    """The constants of the ball equations for 1-D arrays of operating points.

    Thermal growth: the ball D(1 + alpha_b dT); the inner ring (groove radius and curvature-centre
    radius) by (1 + alpha_i dT_i), the outer ring by (1 + alpha_o dT_o); the pitch diameter by the
    mean of the two ring strains. The radial distance of the curvature centres is a property of the
    rings: a growing ball alone does not move it, it takes up clearance.
    """
    if control not in CONTROL_MODES:
        raise ConfigError(f"unknown raceway control {control!r}; use one of {', '.join(CONTROL_MODES)}")
    if hertz_method not in hertz.HERTZ_METHODS:
        raise ConfigError(f"unknown Hertz method {hertz_method!r}; use one of "
                          f"{', '.join(hertz.HERTZ_METHODS)}")
    if curvature_angle not in CURVATURE_ANGLES:
        raise ConfigError(f"unknown curvature angle {curvature_angle!r}; use one of "
                          f"{', '.join(CURVATURE_ANGLES)}")
    col = lambda x: np.asarray(x, dtype=float).reshape(-1, 1)
    dT, dTi, dTo = col(delta_T_C), col(inner_ring_delta_T_C), col(outer_ring_delta_T_C)
    grow_b = 1.0 + geom.ball_expansion_per_K * dT
    grow_i = 1.0 + geom.inner_ring_expansion_per_K * dTi
    grow_o = 1.0 + geom.outer_ring_expansion_per_K * dTo
    d = geom.ball_diameter_m * grow_b
    r_i = geom.inner_groove_radius_m * grow_i
    r_o = geom.outer_groove_radius_m * grow_o
    ones = np.ones_like(d * col(speed_rpm))
    op = OperatingPoints(
        ball_diameter_m=d * ones,
        pitch_diameter_m=geom.pitch_diameter_m * 0.5 * (grow_i + grow_o) * ones,
        inner_gap_m=(r_i - 0.5 * d) * ones,
        outer_gap_m=(r_o - 0.5 * d) * ones,
        inner_conformity=(r_i / d) * ones,
        outer_conformity=(r_o / d) * ones,
        centre_distance_radial_m=(geom.inner_centre_radius_m * grow_i
                                  - geom.outer_centre_radius_m * grow_o) * ones,
        shaft_speed_rad_s=col(speed_rpm) * (2.0 * np.pi / 60.0) * ones,
        ball_mass_kg=geom.ball_mass_kg * grow_b**3 * ones,
        ball_inertia_kg_m2=geom.ball_inertia_kg_m2 * grow_b**5 * ones,
        effective_modulus_Pa=float(hertz.effective_modulus(geom.youngs_modulus_Pa, geom.poisson_ratio)),
        control=control, hertz_method=hertz_method, curvature_angle=curvature_angle,
    )
    if curvature_angle == "free":
        cos0 = np.clip(op.centre_distance_radial_m / op.centre_distance_m, -1.0, 1.0)
        gamma = op.ball_diameter_m * cos0 / op.pitch_diameter_m
        op.free_constants = _hertz_pair(op, gamma, gamma)[:2]
    return op


def _hertz_pair(op: OperatingPoints, gamma_inner, gamma_outer, m_start=(None, None)):
    """(K_i, K_o, m_i, m_o) of the two contacts for the given gamma = D cos(alpha) / d_m."""
    ci = hertz.raceway_curvature(op.ball_diameter_m, op.inner_conformity, gamma_inner, inner=True)
    co = hertz.raceway_curvature(op.ball_diameter_m, op.outer_conformity, gamma_outer, inner=False)
    hi = hertz.hertz_constants(ci, op.effective_modulus_Pa, method=op.hertz_method, m_start=m_start[0])
    ho = hertz.hertz_constants(co, op.effective_modulus_Pa, method=op.hertz_method, m_start=m_start[1])
    return hi.stiffness_constant_N_per_m1_5, ho.stiffness_constant_N_per_m1_5, hi.parameter_m, ho.parameter_m


@dataclass
class BallContacts:
    """The state of every ball (arrays (P, Z)) for given ball and ring positions.

    Jacobians are (P, Z, 2, 2): ``residual_by_ball`` = dE/dX, ``residual_by_ring`` = dE/dA,
    ``force_by_ball`` = dF_in/dX, ``force_by_ring`` = dF_in/dA, with X = (X1, X2) the ball centre
    and A = (A1, A2) the inner-groove centre. ``outer_by_ball`` is the outer contact's share of
    dE/dX (for a ball that touches the outer race only).
    """

    angle_inner: np.ndarray
    angle_outer: np.ndarray
    deflection_inner: np.ndarray
    deflection_outer: np.ndarray
    load_inner: np.ndarray
    load_outer: np.ndarray
    constant_inner: np.ndarray
    constant_outer: np.ndarray
    centrifugal: np.ndarray
    gyroscopic: np.ndarray
    orbital_speed: np.ndarray
    residual: tuple            # (E1, E2): resultant force on the ball, axial and radial (N)
    ring_force: tuple          # (axial, radial) force of the inner race on the ball (N)
    residual_by_ball: np.ndarray
    residual_by_ring: np.ndarray
    force_by_ball: np.ndarray
    force_by_ring: np.ndarray
    outer_by_ball: np.ndarray
    parameter_m: tuple


_ANGLE_STEP = 1e-7   # rad: forward difference of the kinematics in the Jacobian only


def ball_contacts(op: OperatingPoints, ball_axial_m, ball_radial_m, ring_axial_m, ring_radial_m,
                  m_start=(None, None)) -> BallContacts:
    """Contact angles, deflections, loads and the equilibrium residual of every ball.

    ``ball_axial_m``/``ball_radial_m`` = (X1, X2), ``ring_axial_m``/``ring_radial_m`` = (A1, A2);
    all broadcast to (P, Z). The residual is the resultant force on the ball (zero at
    equilibrium); ``ring_force`` is what the inner race exerts on the ball, i.e. what the ball set
    transmits to the inner ring with the opposite sign. The Jacobians include the dependence of
    the centrifugal force and gyroscopic moment on the contact angles; the slow dependence of the
    Hertz constants on the angle (through gamma = D cos(alpha) / d_m) is left to the iteration: the
    converged state is exact, only the rate of convergence is affected.
    """
    x1, x2 = ball_axial_m, ball_radial_m
    u, v = ring_axial_m - x1, ring_radial_m - x2
    dist_i, dist_o = np.hypot(u, v), np.hypot(x1, x2)
    si, ci = u / dist_i, v / dist_i
    so, co = x1 / dist_o, x2 / dist_o
    angle_i, angle_o = np.arctan2(u, v), np.arctan2(x1, x2)
    defl_i, defl_o = dist_i - op.inner_gap_m, dist_o - op.outer_gap_m
    if op.free_constants is not None:
        k_i, k_o = op.free_constants
        m_i = m_o = None
    else:
        ratio = op.ball_diameter_m / op.pitch_diameter_m
        k_i, k_o, m_i, m_o = _hertz_pair(op, ratio * np.abs(ci), ratio * np.abs(co), m_start)
    pos_i, pos_o = np.maximum(defl_i, 0.0), np.maximum(defl_o, 0.0)
    q_i, q_o = k_i * pos_i**1.5, k_o * pos_o**1.5
    dq_i, dq_o = 1.5 * k_i * np.sqrt(pos_i), 1.5 * k_o * np.sqrt(pos_o)

    lam_i, lam_o = (0.0, 2.0) if op.control == "outer" else (2.0, 0.0)
    diameter_ratio = op.ball_diameter_m / op.pitch_diameter_m

    def speed_terms(a_i, a_o):
        beta, orbital, spin = ball_kinematics(a_i, a_o, diameter_ratio, op.shaft_speed_rad_s,
                                              op.control)
        centrifugal = 0.5 * op.ball_mass_kg * op.pitch_diameter_m * orbital**2
        gyroscopic = op.ball_inertia_kg_m2 * spin * orbital * np.sin(beta)
        return centrifugal, gyroscopic, orbital

    centrifugal, gyroscopic, orbital = speed_terms(angle_i, angle_o)
    fc_i, gy_i, _ = speed_terms(angle_i + _ANGLE_STEP, angle_o)
    fc_o, gy_o, _ = speed_terms(angle_i, angle_o + _ANGLE_STEP)
    g = gyroscopic / op.ball_diameter_m

    fx_in = q_i * si + lam_i * g * ci
    fr_in = q_i * ci - lam_i * g * si
    e1 = fx_in - q_o * so - lam_o * g * co
    e2 = fr_in - q_o * co + lam_o * g * so + centrifugal

    # d(F_in)/dX = -Q_i' n n^T - (Q_i/Delta_i) t t^T + lambda_i G n t^T / Delta_i, n = (s, c), t = (c, -s)
    h_i = _contact_jacobian(si, ci, -dq_i, -q_i / dist_i, lam_i * g / dist_i)
    h_o = _contact_jacobian(so, co, -dq_o, -q_o / dist_o, lam_o * g / dist_o)
    # angle dependence of F_c and G: d(alpha_o)/dX = t_o / Delta_o, d(alpha_i)/dX = -t_i / Delta_i
    ti, to = np.stack((ci, -si), -1), np.stack((co, -so), -1)
    grad_i, grad_o = ti / dist_i[..., None], to / dist_o[..., None]
    dg_i = ((gy_i - gyroscopic) / _ANGLE_STEP / op.ball_diameter_m)[..., None]
    dg_o = ((gy_o - gyroscopic) / _ANGLE_STEP / op.ball_diameter_m)[..., None]
    dfc_i = ((fc_i - centrifugal) / _ANGLE_STEP)[..., None]
    dfc_o = ((fc_o - centrifugal) / _ANGLE_STEP)[..., None]
    g_by_ball, g_by_ring = -dg_i * grad_i + dg_o * grad_o, dg_i * grad_i
    fc_by_ball, fc_by_ring = -dfc_i * grad_i + dfc_o * grad_o, dfc_i * grad_i
    e_of_g = lam_i * ti - lam_o * to            # dE/dG
    radial = np.zeros_like(ti)
    radial[..., 1] = 1.0                        # dE/dF_c
    outer = lambda a, b: a[..., :, None] * b[..., None, :]
    residual_by_ball = h_i + h_o + outer(e_of_g, g_by_ball) + outer(radial, fc_by_ball)
    residual_by_ring = -h_i + outer(e_of_g, g_by_ring) + outer(radial, fc_by_ring)
    force_by_ball = h_i + outer(lam_i * ti, g_by_ball)
    force_by_ring = -h_i + outer(lam_i * ti, g_by_ring)
    outer_by_ball = h_o + outer(-lam_o * to, g_by_ball) + outer(radial, fc_by_ball)
    return BallContacts(angle_i, angle_o, defl_i, defl_o, q_i, q_o, k_i, k_o, centrifugal, gyroscopic,
                        orbital, (e1, e2), (fx_in, fr_in), residual_by_ball, residual_by_ring,
                        force_by_ball, force_by_ring, outer_by_ball, (m_i, m_o))


def _contact_jacobian(s, c, normal, tangential, skew):
    """normal * n n^T + tangential * t t^T + skew * n t^T as (..., 2, 2), n = (s, c), t = (c, -s)."""
    out = np.empty(np.broadcast(s, normal).shape + (2, 2))
    out[..., 0, 0] = normal * s * s + tangential * c * c + skew * s * c
    out[..., 0, 1] = normal * s * c - tangential * c * s - skew * s * s
    out[..., 1, 0] = normal * c * s - tangential * s * c + skew * c * c
    out[..., 1, 1] = normal * c * c + tangential * s * s - skew * c * s
    return out


def _solve_2x2(mat, rhs0, rhs1):
    """Solve mat @ x = rhs per element; zero where the matrix is singular."""
    a, b, c, d = mat[..., 0, 0], mat[..., 0, 1], mat[..., 1, 0], mat[..., 1, 1]
    det = a * d - b * c
    scale = np.abs(a * d) + np.abs(b * c)
    ok = np.abs(det) > 1e-14 * scale
    safe = np.where(ok, det, 1.0)
    x0 = np.where(ok, (d * rhs0 - b * rhs1) / safe, 0.0)
    x1 = np.where(ok, (a * rhs1 - c * rhs0) / safe, 0.0)
    return x0, x1


# --------------------------------------------------------------------------------------------
# Ball equilibrium for a given ring displacement (vectorised Newton)
# --------------------------------------------------------------------------------------------

_BALL_MAX_ITERATIONS = 60
_RING_MAX_ITERATIONS = 60
_FORCE_TOLERANCE = 1e-11      # relative to the point's force scale
_STEP_TOLERANCE = 1e-12       # relative to the curvature-centre distance A (about 1e-15 m)
_FORCE_FLOOR_N = 1e-12        # rounding of the approaches (1e-20 m) times a contact stiffness


def collinear_guess(op: OperatingPoints, ring_axial_m, ring_radial_m):
    """The standstill solution of one ball: both contacts on the line of centres, the approach
    split so that K_i delta_i^1.5 = K_o delta_o^1.5; an unloaded ball sits mid-gap."""
    dist = np.hypot(ring_axial_m, ring_radial_m)
    nx, nr = ring_axial_m / dist, ring_radial_m / dist
    if op.free_constants is not None:
        k_i, k_o = op.free_constants
    else:
        ratio = op.ball_diameter_m / op.pitch_diameter_m * np.abs(nr)
        k_i, k_o, _, _ = _hertz_pair(op, ratio, ratio)
    approach = dist - op.centre_distance_m
    share_o = np.where(approach > 0.0, 1.0 / (1.0 + (k_o / k_i) ** (2.0 / 3.0)), 0.5)
    outer = op.outer_gap_m + share_o * approach
    return nx * outer, nr * outer


def solve_balls(op: OperatingPoints, ring_axial_m, ring_radial_m, ball_axial_m=None,
                ball_radial_m=None, *, force_scale_N=None, outer_only: bool = False):
    """Equilibrium of every ball for the given inner-groove centre positions (A1, A2), shape (P, Z).

    Returns (X1, X2, contacts, converged (P,), iterations). Newton from the given positions or the
    collinear standstill guess. Balls with both contacts open are reset each iteration: at
    standstill to mid-gap (no load, zero residual), at speed onto the outer race (the centrifugal
    force carries them there). ``outer_only``: the inner race is taken away (a ball riding on the
    outer race alone, for the touching position of a vanishing preload).
    """
    a1 = np.broadcast_to(ring_axial_m, np.broadcast_shapes(np.shape(ring_axial_m), np.shape(ring_radial_m)))
    a2 = np.broadcast_to(ring_radial_m, a1.shape)
    if ball_axial_m is None:
        x1, x2 = collinear_guess(op, a1, a2)
    else:
        x1, x2 = np.array(ball_axial_m, dtype=float), np.array(ball_radial_m, dtype=float)
    if force_scale_N is None:
        force_scale_N = np.ones((a1.shape[0], 1))
    f_tol = _FORCE_TOLERANCE * force_scale_N + _FORCE_FLOOR_N
    x_tol = _STEP_TOLERANCE * op.centre_distance_m
    m_start = (None, None)
    converged = np.zeros(a1.shape[0], dtype=bool)
    iterations = 0
    for iterations in range(1, _BALL_MAX_ITERATIONS + 1):
        c = ball_contacts(op, x1, x2, a1, a2, m_start)
        m_start = c.parameter_m
        if not outer_only:
            x1, x2, moved = _reset_open_balls(op, c, x1, x2, a1, a2)
            if moved:
                c = ball_contacts(op, x1, x2, a1, a2, m_start)
                m_start = c.parameter_m
        e1, e2 = c.residual
        jac = c.residual_by_ball
        if outer_only:
            e1 = e1 - c.ring_force[0]
            e2 = e2 - c.ring_force[1]
            jac = c.outer_by_ball
        dx1, dx2 = _solve_2x2(jac, -e1, -e2)
        # no Newton step longer than a tenth of the ball-to-groove gap (keeps the ball in its groove)
        limit = 0.1 * op.outer_gap_m
        size = np.hypot(dx1, dx2)
        shrink = np.where(size > limit, limit / np.maximum(size, 1e-300), 1.0)
        dx1, dx2 = dx1 * shrink, dx2 * shrink
        converged = np.all(_settled(e1, e2, dx1, dx2, f_tol, x_tol), axis=1)
        x1, x2 = x1 + dx1, x2 + dx2
        if np.all(converged):
            break
    c = ball_contacts(op, x1, x2, a1, a2, m_start)
    return x1, x2, c, converged, iterations


# --------------------------------------------------------------------------------------------
# Ring equilibrium (vectorised Newton over operating points)
# --------------------------------------------------------------------------------------------

@dataclass
class _RingSolution:
    axial_m: np.ndarray           # delta_a from the centred position (P,)
    radial_m: np.ndarray          # delta_r (P,)
    ball_axial_m: np.ndarray      # X1 (P, Z)
    ball_radial_m: np.ndarray     # X2 (P, Z)
    contacts: BallContacts
    axial_force_N: np.ndarray
    radial_force_N: np.ndarray
    converged: np.ndarray


def _settled(res0, res1, step0, step1, force_tol, step_tol):
    """Converged: the residual within ``force_tol`` and either the Newton step within
    ``step_tol`` or the residual a hundred times smaller still (a nearly unloaded ball, whose
    position is ill-defined while its forces are exact)."""
    res = np.maximum(np.abs(res0), np.abs(res1))
    return (res <= force_tol) & ((np.hypot(step0, step1) <= step_tol) | (res <= 0.01 * force_tol))


def _azimuth_cosines(z: int) -> np.ndarray:
    return np.cos(2.0 * np.pi * np.arange(z) / z)[None, :]


def thrust_equation_angle(total_conformity_distance_m, free_angle_rad, series_constant, ball_count,
                          axial_load_N, iterations: int = 60):
    """Harris's thrust equation at standstill, solved for the loaded contact angle beta (rad):

        F_a = Z K A^1.5 sin(beta) (cos(beta_0) / cos(beta) - 1)^1.5,   A = B D,

    (Harris & Kotzalas vol. 1, ch. 7, ball bearing under thrust load), by bisection on
    (beta_0, pi/2): 60 halvings reach rounding, 30 (the solver's initial guess) 1e-9 rad.
    """
    a = np.asarray(total_conformity_distance_m, dtype=float)
    b0 = np.asarray(free_angle_rad, dtype=float)
    target = np.asarray(axial_load_N, dtype=float) / (ball_count * np.asarray(series_constant) * a**1.5)
    lo, hi = np.broadcast_arrays(b0 + 0.0 * target, np.full(np.shape(target), 0.5 * np.pi - 1e-9))
    lo, hi = lo.copy(), hi.copy()
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        value = np.sin(mid) * np.maximum(np.cos(b0) / np.cos(mid) - 1.0, 0.0) ** 1.5
        above = value > target
        hi, lo = np.where(above, mid, hi), np.where(above, lo, mid)
    return 0.5 * (lo + hi)


def standstill_axial_displacement(op, ball_count, preload_N):
    """delta_a (from the centred position) at standstill by the thrust equation, K at the free
    contact angle: the initial guess of the solver (also used by the benchmark's baseline)."""
    a = op.centre_distance_m[:, 0]
    ar = op.centre_distance_radial_m[:, 0]
    cos0 = np.clip(ar / a, -1.0, 1.0)
    b0 = np.arccos(cos0)
    gamma = (op.ball_diameter_m * cos0[:, None] / op.pitch_diameter_m)
    if op.free_constants is not None:
        k_i, k_o = op.free_constants
    else:
        k_i, k_o, _, _ = _hertz_pair(op, gamma, gamma)
    k = hertz.series_constant(k_i, k_o)[:, 0]
    beta = thrust_equation_angle(a, b0, k, ball_count, preload_N, iterations=30)
    return ar * np.tan(beta)


def _touching_axial_at_speed(op, cos_psi):
    """delta_a at which the inner contacts just close while the balls ride on the outer race."""
    z = cos_psi.shape[1]
    omega_m = 0.5 * op.shaft_speed_rad_s * (1.0 - op.ball_diameter_m / op.pitch_diameter_m)
    fc = 0.5 * op.ball_mass_kg * op.pitch_diameter_m * omega_m**2
    _, k_o, _, _ = _hertz_pair(op, op.ball_diameter_m / op.pitch_diameter_m,
                               op.ball_diameter_m / op.pitch_diameter_m)
    x2 = (op.outer_gap_m + (np.maximum(fc, 1e-12) / k_o) ** (2.0 / 3.0)) * np.ones((1, z))
    x1 = np.zeros_like(x2)
    far = np.zeros_like(x2)
    x1, x2, _, ok, _ = solve_balls(op, far, op.centre_distance_radial_m + 0.0 * far, x1, x2,
                                   force_scale_N=np.maximum(fc, 1e-3), outer_only=True)
    reach = op.inner_gap_m**2 - (op.centre_distance_radial_m - x2) ** 2
    return (x1 + np.sqrt(np.maximum(reach, 0.0)))[:, 0], ok


def _inverse_2x2(mat):
    """Per-element inverse of (..., 2, 2); zero where singular (an unloaded ball)."""
    inv = np.zeros_like(mat)
    inv[..., 0, 0], inv[..., 1, 0] = _solve_2x2(mat, 1.0, 0.0)
    inv[..., 0, 1], inv[..., 1, 1] = _solve_2x2(mat, 0.0, 1.0)
    return inv


def _condensed(c: BallContacts) -> np.ndarray:
    """dF_in/dA with the ball in equilibrium: F_A - F_X E_X^-1 E_A, per ball (P, Z, 2, 2)."""
    return c.force_by_ring - c.force_by_ball @ _inverse_2x2(c.residual_by_ball) @ c.residual_by_ring


def _reset_open_balls(op, c, x1, x2, a1, a2):
    """Place the balls whose contacts are open where Newton's method cannot take them.

    At standstill a ball with an open contact goes onto the line of centres (the exact standstill
    position: mid-gap and unloaded, or touching both races). At speed a ball far from
    equilibrium with its inner (or outer) contact open goes onto the outer race alone
    (:func:`_outer_race_seat`): a lightly loaded ball is pushed there by its centrifugal force,
    and the tangential stiffness of a one-contact ball is too small for Newton's method to walk it
    down the groove. Returns (X1, X2, moved).
    """
    open_i, open_o = c.deflection_inner <= 0.0, c.deflection_outer <= 0.0
    moving = op.shaft_speed_rad_s > 0.0
    far = np.hypot(*c.residual) > 0.1 * np.maximum(c.centrifugal, 1e-300)
    standstill = ~moving & (open_i ^ open_o)
    seat = moving & (open_o | (open_i & far))
    if not (np.any(standstill) or np.any(seat)):
        return x1, x2, False
    if np.any(standstill):
        gx, gr = collinear_guess(op, a1, a2)
        x1, x2 = np.where(standstill, gx, x1), np.where(standstill, gr, x2)
    if np.any(seat):
        sx, sr = _outer_race_seat(op, c, a1, a2)
        x1, x2 = np.where(seat, sx, x1), np.where(seat, sr, x2)
    return x1, x2, True


def _outer_race_seat(op, c, a1, a2, iterations: int = 4):
    """Where a ball rests on the outer race alone: Q_o n_o + lambda_o G t_o = F_c e_r, i.e.
    ``sin(a_o) = -lambda_o G / F_c`` and ``Q_o = F_c cos(a_o)`` (a few fixed-point passes)."""
    lam_o = 2.0 if op.control == "outer" else 0.0
    ratio = op.ball_diameter_m / op.pitch_diameter_m
    angle_o, angle_i = c.angle_outer, c.angle_inner
    for _ in range(iterations):
        beta, orbital, spin = ball_kinematics(angle_i, angle_o, ratio, op.shaft_speed_rad_s, op.control)
        centrifugal = 0.5 * op.ball_mass_kg * op.pitch_diameter_m * orbital**2
        g = op.ball_inertia_kg_m2 * spin * orbital * np.sin(beta) / op.ball_diameter_m
        angle_o = np.arcsin(np.clip(-lam_o * g / np.maximum(centrifugal, 1e-300), -0.5, 0.5))
        radius = op.outer_gap_m + (centrifugal * np.cos(angle_o) / c.constant_outer) ** (2.0 / 3.0)
        x1, x2 = radius * np.sin(angle_o), radius * np.cos(angle_o)
        angle_i = np.arctan2(a1 - x1, a2 - x2)
    return x1, x2


def _solve_rings(op, ball_count, preload_N, radial_load_N, *, mode, target_axial_m, spring_rate):
    """Balls and ring together: Newton on all unknowns of all points at once.

    The ball unknowns are eliminated per ball (2 x 2 blocks), leaving a 2 x 2 system for the ring
    displacement of each point (a Schur complement): a step costs one evaluation of the contacts.
    Points that have converged drop out of the arrays (when they are half of them), so a few slow
    points do not keep the whole sweep iterating.
    """
    cos_psi = _azimuth_cosines(ball_count)
    axial, radial, x1, x2 = _initial_ring_state(op, ball_count, preload_N, radial_load_N, mode,
                                                target_axial_m, cos_psi)
    m_i = m_o = None
    converged = np.zeros(axial.shape, dtype=bool)
    active = np.arange(axial.size)
    budget = _RING_MAX_ITERATIONS
    while budget > 0 and active.size:
        part = (op.take(active), preload_N[active], radial_load_N[active], target_axial_m[active])
        m_start = (None if m_i is None else m_i[active], None if m_o is None else m_o[active])
        out = _newton_rings(*part, mode, spring_rate, cos_psi, axial[active], radial[active],
                            x1[active], x2[active], m_start, budget)
        ax, rad, b1, b2, (mi, mo), ok, used = out
        axial[active], radial[active], x1[active], x2[active] = ax, rad, b1, b2
        if m_i is None and mi is not None:
            m_i, m_o = np.zeros_like(x1), np.zeros_like(x1)
        if mi is not None:
            m_i[active], m_o[active] = mi, mo
        converged[active] = ok
        active = active[~ok]
        budget -= used
    a1 = axial[:, None] + 0.0 * cos_psi
    a2 = op.centre_distance_radial_m + radial[:, None] * cos_psi
    c = ball_contacts(op, x1, x2, a1, a2, (m_i, m_o))
    fa = np.sum(c.ring_force[0], axis=1)
    fr = np.sum(c.ring_force[1] * cos_psi, axis=1)
    return _RingSolution(axial, radial, x1, x2, c, fa, fr, converged)


def _initial_ring_state(op, ball_count, preload_N, radial_load_N, mode, target_axial_m, cos_psi):
    """Ring displacement and ball positions to start from: the standstill thrust equation (or the
    rigid target), the touching position for no load at speed, Stribeck for a radial load."""
    axial = standstill_axial_displacement(op, ball_count, preload_N)
    idle = (preload_N == 0.0) & (radial_load_N == 0.0) & (op.shaft_speed_rad_s[:, 0] > 0.0)
    if mode == "spring" and np.any(idle):  # the limit of a vanishing preload at speed
        axial[idle] = _touching_axial_at_speed(op.take(np.flatnonzero(idle)), cos_psi)[0]
    if mode != "spring":
        axial = target_axial_m.copy()
    radial = np.zeros_like(axial)
    a1, a2 = axial[:, None] + 0.0 * cos_psi, op.centre_distance_radial_m + 0.0 * cos_psi
    x1, x2 = collinear_guess(op, a1, a2)
    loaded = radial_load_N != 0.0
    if np.any(loaded):  # the lesser of Stribeck's estimate and the preloaded stiffness's
        c = ball_contacts(op, x1, x2, a1, a2)
        krr = np.sum(_condensed(c)[..., 1, 1] * cos_psi**2, axis=1)
        k_eff = hertz.series_constant(c.constant_inner, c.constant_outer)[:, 0]
        cos0 = np.clip(op.centre_distance_radial_m[:, 0] / op.centre_distance_m[:, 0], 1e-3, 1.0)
        clearance = np.maximum(op.centre_distance_m[:, 0] - op.centre_distance_radial_m[:, 0], 0.0)
        stribeck = clearance + (5.0 * radial_load_N / (ball_count * k_eff * cos0)) ** (2.0 / 3.0)
        linear = radial_load_N / np.where(krr > 0.0, krr, np.nan)
        radial = np.where(loaded, np.fmin(stribeck, linear), 0.0)
        x1, x2 = collinear_guess(op, a1, op.centre_distance_radial_m + radial[:, None] * cos_psi)
    return axial, radial, x1, x2


def _newton_rings(op, preload_N, radial_load_N, target_axial_m, mode, spring_rate, cos_psi,
                  axial, radial, x1, x2, m_start, budget):
    """Newton iterations on one set of points until all converge, the budget is spent, or half of
    them have converged (the caller then continues with the rest). Returns the updated state,
    the Hertz warm start, the converged mask and the iterations used."""
    ball_count = cos_psi.shape[1]
    scale = np.maximum(np.maximum(preload_N, np.abs(radial_load_N)), 1.0)
    x_tol = _STEP_TOLERANCE * op.centre_distance_m
    a_tol = _STEP_TOLERANCE * op.centre_distance_m[:, 0]
    step_limit = 0.05 * op.centre_distance_m[:, 0]
    ball_limit = 0.1 * op.outer_gap_m
    ring_pos = lambda ax, rad: (ax[:, None] + 0.0 * cos_psi,
                                op.centre_distance_radial_m + rad[:, None] * cos_psi)
    a1, a2 = ring_pos(axial, radial)
    converged = np.zeros(axial.shape, dtype=bool)
    used = 0
    while used < budget:
        used += 1
        c = ball_contacts(op, x1, x2, a1, a2, m_start)
        x1, x2, moved = _reset_open_balls(op, c, x1, x2, a1, a2)
        if moved:
            c = ball_contacts(op, x1, x2, a1, a2, c.parameter_m)
        m_start = c.parameter_m
        e1, e2 = c.residual
        j_inv = _inverse_2x2(c.residual_by_ball)
        s = c.force_by_ring - c.force_by_ball @ j_inv @ c.residual_by_ring  # as _condensed(c)
        e = np.stack((e1, e2), axis=-1)[..., None]
        w = (c.force_by_ball @ j_inv @ e)[..., 0]
        fa = np.sum(c.ring_force[0], axis=1)
        fr = np.sum(c.ring_force[1] * cos_psi, axis=1)
        kaa, kar = np.sum(s[..., 0, 0], axis=1), np.sum(s[..., 0, 1] * cos_psi, axis=1)
        kra, krr = np.sum(s[..., 1, 0] * cos_psi, axis=1), np.sum(s[..., 1, 1] * cos_psi**2, axis=1)
        wa, wr = np.sum(w[..., 0], axis=1), np.sum(w[..., 1] * cos_psi, axis=1)
        if mode == "spring":
            res_a, row_a, rhs_a = fa - preload_N, (kaa, kar), preload_N - fa + wa
        elif mode == "elastic":
            res_a = fa - preload_N - spring_rate * (target_axial_m - axial)
            row_a, rhs_a = (kaa + spring_rate, kar), -res_a + wa
        else:
            res_a = axial - target_axial_m
            row_a, rhs_a = (np.ones_like(kaa), np.zeros_like(kar)), -res_a
        res_r = fr - radial_load_N
        mat = np.stack([np.stack(row_a, -1), np.stack((kra, krr), -1)], -2)
        da, dr = _solve_2x2(mat, rhs_a, -res_r + wr)
        singular = (da == 0.0) & (dr == 0.0)
        da = np.where(singular & (row_a[0] != 0.0), rhs_a / np.where(row_a[0] != 0.0, row_a[0], 1.0), da)
        # no inner contact at all (the balls ride on the outer race): no stiffness tells how far
        # to go, so close the smallest gap (along its contact line) and let Newton take over
        idle = np.all(c.load_inner == 0.0, axis=1)
        if np.any(idle):
            nearest = np.argmax(c.deflection_inner, axis=1)[:, None]
            gap = -np.take_along_axis(c.deflection_inner, nearest, axis=1)[:, 0]
            sin_i = np.abs(np.sin(np.take_along_axis(c.angle_inner, nearest, axis=1)[:, 0]))
            push_a = idle & (res_a < 0.0) & (mode != "rigid")
            da = np.where(push_a, 1.01 * gap / np.maximum(sin_i, 0.1), da)
            push_r = idle & (res_r < 0.0)
            cos_0 = np.abs(np.cos(c.angle_inner[:, 0]))
            dr = np.where(push_r, -1.01 * c.deflection_inner[:, 0] / np.maximum(cos_0, 0.1), dr)
        da = np.clip(da, -step_limit, step_limit)
        dr = np.clip(dr, -step_limit, step_limit)
        # the balls follow: dX = -J^-1 (E + dE/dA dA), dA = (da, dr cos psi)
        d_a = np.stack((da[:, None] + 0.0 * cos_psi, dr[:, None] * cos_psi), axis=-1)[..., None]
        dx = -(j_inv @ (e + c.residual_by_ring @ d_a))[..., 0]
        size = np.hypot(dx[..., 0], dx[..., 1])
        shrink = np.where(size > ball_limit, ball_limit / np.maximum(size, 1e-300), 1.0)
        dx1, dx2 = dx[..., 0] * shrink, dx[..., 1] * shrink
        # forces are judged against the largest force on any ball of the point (rounding level)
        load = np.max(np.maximum(np.maximum(c.load_inner, c.load_outer), c.centrifugal), axis=1)
        force_scale = np.maximum(scale / ball_count, load)
        f_tol = _FORCE_TOLERANCE * force_scale[:, None] + _FORCE_FLOOR_N
        balls_ok = np.all(_settled(e1, e2, dx1, dx2, f_tol, x_tol), axis=1)
        ring_scale = np.maximum(scale, force_scale * ball_count)
        radial_ok = _settled(res_r, 0.0, dr, 0.0, 1e-10 * ring_scale + ball_count * _FORCE_FLOOR_N, a_tol)
        if mode == "rigid":
            axial_ok = np.abs(res_a) <= a_tol
        else:  # a stiff preload spring turns the rounding of the position into force
            axial_ok = _settled(res_a, 0.0, da, 0.0, 1e-10 * ring_scale + spring_rate * a_tol, a_tol)
        converged = balls_ok & axial_ok & radial_ok
        x1, x2 = x1 + dx1, x2 + dx2
        axial, radial = axial + da, radial + dr
        a1, a2 = ring_pos(axial, radial)
        if np.all(converged) or (converged.size > 64 and 2 * np.sum(converged) >= converged.size):
            break
    return axial, radial, x1, x2, m_start, converged, used


def _finite_difference_stiffness(op, ring: _RingSolution, ball_count, step_fraction):
    """Central differences of F_a in delta_a, F_r in delta_r and F_a in delta_r (N/m).

    Each of the four displaced states is a fully converged ball equilibrium (K, F_c and M_g at
    their own contact angles), started from the linear prediction dX = J^-1 H_i dA.
    """
    cos_psi = _azimuth_cosines(ball_count)
    p = ring.axial_m.size
    c = ring.contacts
    deflection = np.max(np.maximum(c.deflection_inner, 0.0) + np.maximum(c.deflection_outer, 0.0),
                        axis=1)
    h = step_fraction * np.maximum(deflection, 1e-8)
    sign_a = np.repeat([1.0, -1.0, 0.0, 0.0], p)
    sign_r = np.repeat([0.0, 0.0, 1.0, -1.0], p)
    index = np.tile(np.arange(p), 4)
    h4 = h[index]
    d_a = np.stack(((sign_a * h4)[:, None] + 0.0 * cos_psi, (sign_r * h4)[:, None] * cos_psi),
                   axis=-1)[..., None]
    predict = -(_inverse_2x2(c.residual_by_ball) @ c.residual_by_ring)[index] @ d_a
    a1 = ring.axial_m[index, None] + d_a[..., 0, 0]
    a2 = op.centre_distance_radial_m[index] + ring.radial_m[index, None] * cos_psi + d_a[..., 1, 0]
    scale = np.maximum(np.max(c.load_outer, axis=1), 1e-3)[index, None] + 0.0 * cos_psi
    _, _, moved, ok, _ = solve_balls(op.take(index), a1, a2,
                                     ring.ball_axial_m[index] + predict[..., 0, 0],
                                     ring.ball_radial_m[index] + predict[..., 1, 0],
                                     force_scale_N=scale)
    fa = np.sum(moved.ring_force[0], axis=1).reshape(4, p)
    fr = np.sum(moved.ring_force[1] * cos_psi, axis=1).reshape(4, p)
    ok = ok.reshape(4, p)
    return ((fa[0] - fa[1]) / (2.0 * h), (fr[2] - fr[3]) / (2.0 * h), (fa[2] - fa[3]) / (2.0 * h),
            np.all(ok, axis=0))


# --------------------------------------------------------------------------------------------
# Public solver
# --------------------------------------------------------------------------------------------

@dataclass
class BearingState:
    """The solved state of one bearing at every operating point (arrays of the broadcast shape).

    Scalars describe ball 0, at azimuth 0, the ball most loaded by a (positive) radial load; with
    a pure axial load all balls are alike. The ``ball_*`` arrays have one more axis, the ball.
    ``axial_displacement_m`` is the inner ring's axial travel from first contact at the reference
    state (dT = 0, standstill, no load), i.e. the thrust-equation delta_a; add
    ``geometry.axial_play_m`` for the travel from the centred position. Stiffnesses are one
    bearing's: ``axial_stiffness_N_per_m`` = dF_a/d(delta_a) at fixed delta_r,
    ``radial_stiffness_N_per_m`` = dF_r/d(delta_r) at fixed delta_a, ``cross_stiffness_N_per_m`` =
    dF_a/d(delta_r). Non-converged points are NaN with ``converged`` False.
    """

    geometry: BearingGeometry
    preload_mode: str
    speed_rpm: np.ndarray
    delta_T_C: np.ndarray
    preload_N: np.ndarray
    radial_load_N: np.ndarray
    contact_angle_inner_deg: np.ndarray
    contact_angle_outer_deg: np.ndarray
    contact_load_inner_N: np.ndarray
    contact_load_outer_N: np.ndarray
    axial_displacement_m: np.ndarray
    radial_displacement_m: np.ndarray
    axial_stiffness_N_per_m: np.ndarray
    radial_stiffness_N_per_m: np.ndarray
    cross_stiffness_N_per_m: np.ndarray
    centrifugal_force_N: np.ndarray
    gyroscopic_moment_N_m: np.ndarray
    cage_speed_rpm: np.ndarray
    loaded_balls: np.ndarray
    converged: np.ndarray
    ball_azimuth_deg: np.ndarray
    ball_contact_angle_inner_deg: np.ndarray
    ball_contact_angle_outer_deg: np.ndarray
    ball_contact_load_inner_N: np.ndarray
    ball_contact_load_outer_N: np.ndarray

    RECORD_KEYS = ("speed_rpm", "delta_T_C", "preload_mode", "preload_N", "contact_angle_inner_deg",
                   "contact_angle_outer_deg", "contact_load_inner_N", "contact_load_outer_N",
                   "axial_displacement_m", "axial_stiffness_N_per_m", "radial_stiffness_N_per_m",
                   "centrifugal_force_N", "gyroscopic_moment_N_m")

    def to_records(self) -> list[dict]:
        """One dict per operating point with the keys of SCHEMA.md section 3 (NaN -> None)."""
        columns = {k: np.ravel(getattr(self, k)) for k in self.RECORD_KEYS if k != "preload_mode"}
        n = columns["speed_rpm"].size
        records = []
        for i in range(n):
            row = {}
            for key in self.RECORD_KEYS:
                if key == "preload_mode":
                    row[key] = self.preload_mode
                else:
                    value = float(columns[key][i])
                    row[key] = value if math.isfinite(value) else None
            records.append(row)
        return records


_BLOCK_POINTS = 1024   # operating points solved together (large arrays fall out of the cache)


def _solve_block(geom, z, mode, spring_rate, options, stiffness_step, speed, dT, preload, radial,
                 offset, dTi, dTo, ref_speed, ref_radial) -> dict:
    """One block of operating points (1-D arrays): reference, equilibrium, stiffness."""
    target = np.zeros_like(speed)
    ref_ok = np.ones(speed.shape, dtype=bool)
    if mode != "spring":
        op_ref = operating_points(geom, ref_speed, 0.0 * dT, 0.0 * dTi, 0.0 * dTo, **options)
        ref = _solve_rings(op_ref, z, preload, ref_radial, mode="spring", target_axial_m=target,
                           spring_rate=0.0)
        target, ref_ok = ref.axial_m + offset, ref.converged
    op = operating_points(geom, speed, dT, dTi, dTo, **options)
    ring = _solve_rings(op, z, preload, radial, mode=mode, target_axial_m=target,
                        spring_rate=spring_rate)
    k_axial, k_radial, k_cross, fd_ok = _finite_difference_stiffness(op, ring, z, stiffness_step)
    c = ring.contacts
    return {
        "converged": ring.converged & ref_ok & fd_ok,
        "preload_N": ring.axial_force_N, "radial_load_N": ring.radial_force_N,
        "contact_angle_inner_deg": np.degrees(c.angle_inner[:, 0]),
        "contact_angle_outer_deg": np.degrees(c.angle_outer[:, 0]),
        "contact_load_inner_N": c.load_inner[:, 0], "contact_load_outer_N": c.load_outer[:, 0],
        "axial_displacement_m": ring.axial_m - geom.axial_play_m,
        "radial_displacement_m": ring.radial_m,
        "axial_stiffness_N_per_m": k_axial, "radial_stiffness_N_per_m": k_radial,
        "cross_stiffness_N_per_m": k_cross,
        "centrifugal_force_N": c.centrifugal[:, 0], "gyroscopic_moment_N_m": c.gyroscopic[:, 0],
        "cage_speed_rpm": c.orbital_speed[:, 0] * 60.0 / (2.0 * np.pi),
        "loaded_balls": np.sum((c.load_inner > 0.0) & (c.load_outer > 0.0), axis=1),
        "ball_contact_angle_inner_deg": np.degrees(c.angle_inner),
        "ball_contact_angle_outer_deg": np.degrees(c.angle_outer),
        "ball_contact_load_inner_N": c.load_inner, "ball_contact_load_outer_N": c.load_outer,
    }


def solve(geom: BearingGeometry, *, speed_rpm, delta_T_C=0.0, preload_N=300.0, mode: str = "spring",
          radial_load_N=0.0, axial_offset_m=0.0, spring_rate_N_per_m=None,
          inner_ring_delta_T_C=0.0, outer_ring_delta_T_C=0.0, reference_speed_rpm=None,
          reference_radial_load_N=None, control: str = "outer",
          hertz_method: str = "exact", curvature_angle: str = "contact",
          stiffness_step: float = 1e-3, strict: bool = False,
          callback: Callable[[float, str], None] | None = None) -> BearingState:
    """Solve the bearing at every operating point (all numeric arguments broadcast together).

    Parameters (SI; rpm and temperature differences at this edge):
    speed_rpm : shaft (inner-ring) speed, >= 0; the outer ring is fixed.
    delta_T_C : temperature rise of the balls (K).
    preload_N : axial preload (N, >= 0): the constant force in ``spring`` mode, the force at the
        reference state (dT = 0, same speed, same radial load) in ``rigid`` and ``elastic`` mode.
    mode : ``spring`` | ``rigid`` | ``elastic`` (a preload spring of ``spring_rate_N_per_m``
        whose far end stays where it was in the reference state).
    radial_load_N : radial load on the inner ring (N, >= 0), towards the ball at azimuth 0.
    axial_offset_m : axial approach of the rings imposed from outside (thermal interference of
        shaft against housing); moves the rigid position / the spring's end; no effect on a
        constant force (spring mode).
    inner_ring_delta_T_C, outer_ring_delta_T_C : temperature rise of the rings (default 0: the
        paper's assumption, only the balls grow).
    reference_speed_rpm : speed of the reference state in rigid/elastic mode; None (default) = the
        same speed as the operating point; 0 = the rings stay where they were set at standstill
        (assembly). It matters for a light preload: at speed and zero axial force the balls roll
        to the bottom of the outer groove and a sliding inner ring retreats by tens of um.
    reference_radial_load_N : radial load of the reference state; None (default) = the same as
        the operating point's; 0 = the rings set without a radial load (assembly). It matters for
        a light preload: under a radial load and no axial force the ring centres axially.
    control : ``outer`` (outer-raceway control, default) or ``inner``.
    hertz_method : ``exact`` elliptic integrals or ``hamrock-brewe``.
    curvature_angle : ``contact`` (race curvature in the rolling direction at the actual contact
        angle, Harris) or ``free`` (at the free contact angle: K fixed per point, as the closed-form
        thrust equation assumes).
    stiffness_step : finite-difference step as a fraction of the largest contact approach.
    strict : raise ConvergenceError if any point does not converge (otherwise warn).
    callback : optional ``callback(fraction_done, message)``.
    """
    if mode not in PRELOAD_MODES:
        raise ConfigError(f"unknown preload mode {mode!r}; use one of {', '.join(PRELOAD_MODES)}")
    names = ("speed_rpm", "delta_T_C", "preload_N", "radial_load_N", "axial_offset_m",
             "inner_ring_delta_T_C", "outer_ring_delta_T_C", "reference_speed_rpm",
             "reference_radial_load_N")
    raw = (speed_rpm, delta_T_C, preload_N, radial_load_N, axial_offset_m, inner_ring_delta_T_C,
           outer_ring_delta_T_C, speed_rpm if reference_speed_rpm is None else reference_speed_rpm,
           radial_load_N if reference_radial_load_N is None else reference_radial_load_N)
    arrays = []
    for name, value in zip(names, raw):
        try:
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(f"{name} = {value!r} is not a number")
        if not np.all(np.isfinite(arr)):
            raise ConfigError(f"{name} = {value!r} must be finite")
        arrays.append(arr)
    for name, arr in zip(names, arrays):
        if name not in ("delta_T_C", "axial_offset_m", "inner_ring_delta_T_C",
                        "outer_ring_delta_T_C") and np.any(arr < 0.0):
            raise ConfigError(f"{name} = {arr[arr < 0.0].flat[0]:g} must be >= 0")
    spring_rate = 0.0
    if mode == "elastic":
        if spring_rate_N_per_m is None or not (np.isfinite(spring_rate_N_per_m)
                                               and spring_rate_N_per_m > 0.0):
            raise ConfigError(f"elastic preload needs spring_rate_N_per_m > 0, got {spring_rate_N_per_m!r}")
        spring_rate = float(spring_rate_N_per_m)
    if not (0.0 < stiffness_step < 0.5):
        raise ConfigError(f"stiffness_step = {stiffness_step!r} must lie in (0, 0.5)")
    try:
        arrays = np.broadcast_arrays(*arrays)
    except ValueError:
        raise ConfigError("the operating-point arrays do not broadcast: "
                          + ", ".join(f"{n} {a.shape}" for n, a in zip(names, arrays)))
    shape = arrays[0].shape
    speed, dT, preload, radial, offset, dTi, dTo, ref_speed, ref_radial = (a.ravel() for a in arrays)
    report = callback or (lambda fraction, message: None)
    options = {"control": control, "hertz_method": hertz_method, "curvature_angle": curvature_angle}
    z = geom.ball_count

    blocks = []
    n = speed.size
    for first in range(0, n, _BLOCK_POINTS):
        part = slice(first, min(first + _BLOCK_POINTS, n))
        blocks.append(_solve_block(geom, z, mode, spring_rate, options, stiffness_step,
                                   speed[part], dT[part], preload[part], radial[part], offset[part],
                                   dTi[part], dTo[part], ref_speed[part], ref_radial[part]))
        report(part.stop / n, f"{part.stop} of {n} operating points")
    joined = {key: np.concatenate([b[key] for b in blocks]) for key in blocks[0]}
    converged = joined["converged"]
    bad = ~converged
    nan = lambda x: np.where(bad.reshape((-1,) + (1,) * (np.ndim(x) - 1)), np.nan, x)
    per_point = lambda key: nan(joined[key]).reshape(shape)
    per_ball = lambda key: nan(joined[key]).reshape(shape + (z,))
    state = BearingState(
        geometry=geom, preload_mode=mode,
        speed_rpm=speed.reshape(shape), delta_T_C=dT.reshape(shape),
        preload_N=per_point("preload_N"), radial_load_N=per_point("radial_load_N"),
        contact_angle_inner_deg=per_point("contact_angle_inner_deg"),
        contact_angle_outer_deg=per_point("contact_angle_outer_deg"),
        contact_load_inner_N=per_point("contact_load_inner_N"),
        contact_load_outer_N=per_point("contact_load_outer_N"),
        axial_displacement_m=per_point("axial_displacement_m"),
        radial_displacement_m=per_point("radial_displacement_m"),
        axial_stiffness_N_per_m=per_point("axial_stiffness_N_per_m"),
        radial_stiffness_N_per_m=per_point("radial_stiffness_N_per_m"),
        cross_stiffness_N_per_m=per_point("cross_stiffness_N_per_m"),
        centrifugal_force_N=per_point("centrifugal_force_N"),
        gyroscopic_moment_N_m=per_point("gyroscopic_moment_N_m"),
        cage_speed_rpm=per_point("cage_speed_rpm"),
        loaded_balls=joined["loaded_balls"].reshape(shape), converged=converged.reshape(shape),
        ball_azimuth_deg=360.0 * np.arange(z) / z,
        ball_contact_angle_inner_deg=per_ball("ball_contact_angle_inner_deg"),
        ball_contact_angle_outer_deg=per_ball("ball_contact_angle_outer_deg"),
        ball_contact_load_inner_N=per_ball("ball_contact_load_inner_N"),
        ball_contact_load_outer_N=per_ball("ball_contact_load_outer_N"),
    )
    if np.any(bad):
        first = np.flatnonzero(bad)[0]
        message = (f"bearing {geom.name!r}: {int(bad.sum())} of {bad.size} operating points did not "
                   f"converge (first: speed {speed[first]:g} rpm, dT {dT[first]:g} K, preload "
                   f"{preload[first]:g} N, radial {radial[first]:g} N, mode {mode})")
        if strict:
            raise ConvergenceError(message)
        warnings.warn(message, ConvergenceWarning, stacklevel=2)
    return state


def pair_stiffness(state: BearingState, arrangement: str = "back-to-back"):
    """Axial and radial stiffness (N/m) of a duplex pair of two such bearings preloaded against each
    other (``back-to-back`` or ``face-to-face``) or sharing a load (``tandem``).

    The two bearings act as parallel springs on the shaft: under a small extra axial load one
    bearing is compressed further while the other is relieved, so both stiffnesses add (twice one
    bearing's), in all three arrangements. The arrangement changes the spread of the load centres
    and so only the tilting stiffness, which this function does not return.
    """
    if arrangement not in ARRANGEMENTS:
        raise ConfigError(f"unknown arrangement {arrangement!r}; use one of {', '.join(ARRANGEMENTS)}")
    return 2.0 * np.asarray(state.axial_stiffness_N_per_m), 2.0 * np.asarray(state.radial_stiffness_N_per_m)

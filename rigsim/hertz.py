"""Hertz point contact between a ball and a raceway.

A ball of diameter ``D`` pressed against a raceway of groove conformity ``f = r / D`` touches it
over an ellipse. The normal load and the elastic approach of the two bodies obey

    Q = K delta^1.5,

with the load-deflection constant ``K`` fixed by the two principal relative curvatures and the
elastic constants. This module computes ``K`` (and the contact ellipse) from

- the curvature sum and difference of the ball-raceway pair (Harris & Kotzalas, *Rolling Bearing
  Analysis*, 5th ed., vol. 1, ch. 2-3: ``sum_rho`` and ``F(rho)``);
- the ellipticity ``k = a / b`` solved EXACTLY from the complete elliptic integrals
  (``scipy.special.ellipk`` / ``ellipe``, parameter ``m = e^2 = 1 - 1/k^2``):

      R_y / R_x = (k^2 E(m) - K(m)) / (K(m) - E(m))          (equivalent to Harris's F(rho))

  or, as an option, from the Hamrock-Brewe (1983) fits
  ``k = 1.0339 (R_y/R_x)^0.636``, ``E = 1.0003 + 0.5968 R_x/R_y``, ``K = 1.5277 + 0.6023 ln(R_y/R_x)``;
- the approach (Hamrock & Dowson, *Ball Bearing Lubrication*, Wiley 1981, ch. 3)

      delta = K(m) [ 9 / (2 E(m) R) (Q / (pi k E'))^2 ]^(1/3),   1/R = 1/R_x + 1/R_y,
      E' = 2 / ((1 - nu_1^2)/E_1 + (1 - nu_2^2)/E_2),

  inverted for ``K = pi k E' sqrt(2 E(m) R / (9 K(m)^3))``. For a circular contact this reduces to
  Hertz's ``Q = (4/3) E* sqrt(R_rel) delta^1.5`` (a test checks it).

Sign convention of the raceway: the race is convex in the rolling direction at the inner ring and
concave at the outer ring; the groove is concave across. ``gamma = D cos(alpha) / d_m``.
All quantities SI (m, N, Pa). Functions take numpy arrays and broadcast.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ellipe, ellipk

from rigsim.errors import ConfigError

HERTZ_METHODS = ("exact", "hamrock-brewe")

# The ellipticity iteration stops when the parameter m moves less than this (m lies in [0, 1)).
_M_TOLERANCE = 1e-15
_M_MAX_ITERATIONS = 60


@dataclass(frozen=True)
class ContactCurvature:
    """Principal relative curvatures of one ball-raceway contact (1/m).

    ``rolling_curvature`` = 1/R_x (ball + race in the rolling direction),
    ``transverse_curvature`` = 1/R_y (ball + groove across the rolling direction).
    """

    rolling_curvature: np.ndarray
    transverse_curvature: np.ndarray

    @property
    def curvature_sum(self) -> np.ndarray:
        """Harris's sum_rho = 1/R_x + 1/R_y (1/m)."""
        return self.rolling_curvature + self.transverse_curvature

    @property
    def curvature_difference(self) -> np.ndarray:
        """Harris's F(rho) = |1/R_x - 1/R_y| / sum_rho (dimensionless, 0 <= F < 1)."""
        return np.abs(self.rolling_curvature - self.transverse_curvature) / self.curvature_sum

    @property
    def radius_ratio(self) -> np.ndarray:
        """R_y / R_x >= 1 with the larger radius on top (the axes are swapped if needed)."""
        big = np.maximum(self.rolling_curvature, self.transverse_curvature)
        small = np.minimum(self.rolling_curvature, self.transverse_curvature)
        return big / small


def raceway_curvature(ball_diameter_m, conformity, gamma, *, inner: bool) -> ContactCurvature:
    """Relative curvatures of a ball on the inner (``inner=True``) or outer raceway.

    ``conformity`` f = groove radius / ball diameter (> 0.5); ``gamma`` = D cos(alpha) / d_m.
    Harris & Kotzalas vol. 1, eqs. 2.27-2.30:
    inner: 1/R_x = (2/D) / (1 - gamma), outer: 1/R_x = (2/D) / (1 + gamma);
    both: 1/R_y = (2 - 1/f) / D.
    """
    ball_diameter_m = np.asarray(ball_diameter_m, dtype=float)
    gamma = np.asarray(gamma, dtype=float)
    rolling = (2.0 / ball_diameter_m) / ((1.0 - gamma) if inner else (1.0 + gamma))
    transverse = (2.0 - 1.0 / np.asarray(conformity, dtype=float)) / ball_diameter_m
    return ContactCurvature(rolling, transverse)


def effective_modulus(youngs_modulus_1_Pa, poisson_ratio_1, youngs_modulus_2_Pa=None,
                      poisson_ratio_2=None):
    """Hamrock's E' = 2 / ((1 - nu1^2)/E1 + (1 - nu2^2)/E2) (Pa); body 2 defaults to body 1."""
    e2 = youngs_modulus_1_Pa if youngs_modulus_2_Pa is None else youngs_modulus_2_Pa
    nu2 = poisson_ratio_1 if poisson_ratio_2 is None else poisson_ratio_2
    return 2.0 / ((1.0 - poisson_ratio_1**2) / youngs_modulus_1_Pa + (1.0 - nu2**2) / e2)


def _ellipticity_residual(m, radius_ratio):
    """g(m) = (k^2 E - K)/(K - E) - R_y/R_x and dg/dm, k^2 = 1/(1 - m)."""
    big_k = ellipk(m)
    big_e = ellipe(m)
    k2 = 1.0 / (1.0 - m)
    num = k2 * big_e - big_k
    den = big_k - big_e
    # dK/dm = (E - (1-m) K) / (2 m (1-m)), dE/dm = (E - K) / (2 m)
    dk_dm = (big_e - (1.0 - m) * big_k) / (2.0 * m * (1.0 - m))
    de_dm = (big_e - big_k) / (2.0 * m)
    dnum = k2 * k2 * big_e + k2 * de_dm - dk_dm
    dden = dk_dm - de_dm
    return num / den - radius_ratio, (dnum * den - num * dden) / den**2


def solve_ellipticity_parameter(radius_ratio, m_start=None):
    """The parameter m = 1 - 1/k^2 of the contact ellipse for R_y/R_x = ``radius_ratio`` (>= 1).

    Newton's method on ``(k^2 E(m) - K(m)) / (K(m) - E(m)) = R_y/R_x`` from the Hamrock-Brewe
    estimate (or ``m_start``), safeguarded to stay inside (0, 1). Circular contacts (ratio 1)
    return m = 0. Raises nothing: a non-finite result marks a failed point (never happens for
    ratios >= 1 in practice; the tests sweep 1 ... 1e4).
    """
    ratio = np.asarray(radius_ratio, dtype=float)
    circular = ratio <= 1.0 + 1e-12
    if m_start is None:
        k0 = 1.0339 * np.maximum(ratio, 1.0) ** 0.6360
        m = 1.0 - 1.0 / k0**2
    else:
        m = np.array(m_start, dtype=float, copy=True)
    m = np.clip(np.where(circular, 0.5, m), 1e-12, 1.0 - 1e-16)
    for _ in range(_M_MAX_ITERATIONS):
        g, dg = _ellipticity_residual(m, np.where(circular, 2.0, ratio))
        step = g / dg
        new = m - step
        # Newton may leave (0, 1) from a poor start: bisect towards the violated bound instead.
        new = np.where(new <= 0.0, 0.5 * m, new)
        new = np.where(new >= 1.0, 0.5 * (m + 1.0), new)
        done = np.abs(new - m) <= _M_TOLERANCE * np.maximum(1.0, np.abs(m))
        m = new
        if np.all(done | circular):
            break
    return np.where(circular, 0.0, m)


@dataclass(frozen=True)
class HertzConstants:
    """Load-deflection constant and ellipse of one contact type, arrays broadcast.

    ``stiffness_constant_N_per_m1_5`` is K in Q = K delta^1.5 (N/m^1.5); ``ellipticity`` is k = a/b;
    ``first_kind`` and ``second_kind`` are K(m), E(m) (or their Hamrock-Brewe fits);
    ``effective_radius_m`` is R = 1 / (1/R_x + 1/R_y); ``parameter_m`` is m = 1 - 1/k^2.
    """

    stiffness_constant_N_per_m1_5: np.ndarray
    ellipticity: np.ndarray
    first_kind: np.ndarray
    second_kind: np.ndarray
    effective_radius_m: np.ndarray
    parameter_m: np.ndarray
    effective_modulus_Pa: np.ndarray

    def semi_axes_m(self, load_N):
        """Semi-axes (a, b) of the contact ellipse under ``load_N`` (Hamrock & Dowson)."""
        base = 6.0 * self.second_kind * np.asarray(load_N, dtype=float) * self.effective_radius_m
        base = base / (np.pi * self.effective_modulus_Pa)
        return (self.ellipticity**2 * base) ** (1.0 / 3.0), (base / self.ellipticity) ** (1.0 / 3.0)


def hertz_constants(curvature: ContactCurvature, effective_modulus_Pa, *, method: str = "exact",
                    m_start=None) -> HertzConstants:
    """Hertz constants of a contact from its curvatures and E' (see the module docstring)."""
    ratio = curvature.radius_ratio
    radius = 1.0 / curvature.curvature_sum
    if method == "exact":
        m = solve_ellipticity_parameter(ratio, m_start)
        k = 1.0 / np.sqrt(1.0 - m)
        first, second = ellipk(m), ellipe(m)
    elif method == "hamrock-brewe":
        k = 1.0339 * ratio**0.6360
        first = 1.5277 + 0.6023 * np.log(ratio)
        second = 1.0003 + 0.5968 / ratio
        m = 1.0 - 1.0 / k**2
    else:
        raise ConfigError(f"unknown Hertz method {method!r}; use one of {', '.join(HERTZ_METHODS)}")
    e_eff = np.asarray(effective_modulus_Pa, dtype=float)
    constant = np.pi * k * e_eff * np.sqrt(2.0 * second * radius / (9.0 * first**3))
    return HertzConstants(constant, k, first, second, radius, m, np.broadcast_to(e_eff, k.shape))


def series_constant(constant_inner, constant_outer):
    """K of the inner and outer contact in series: (K_i^(-2/3) + K_o^(-2/3))^(-3/2)."""
    return (np.asarray(constant_inner) ** (-2.0 / 3.0)
            + np.asarray(constant_outer) ** (-2.0 / 3.0)) ** -1.5

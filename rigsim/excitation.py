"""Excitation of the spindle: hammer pulses and their exact modal response, running forces.

Hammer
------
An instrumented hammer's force is close to a half-sine ``F0 sin(pi t / tau)`` for
``0 <= t <= tau``; the contact time ``tau`` is set by the tip (steel 0.1-0.2 ms, hard plastic
0.3-0.6 ms, rubber 1-5 ms). Its spectrum (:func:`half_sine_spectrum`) is flat to about
``1/(2 tau)`` and has its first zero at ``1.5 / tau``. A head of mass comparable to the struck
structure's modal mass rebounds and can strike again 0.5-1 ms later (a double hit), with hard
and medium tips; now and then a hit is hard enough to overload the force channel.

The response to a pulse is computed exactly from a modal model of the receptance between the
hammer point and the response point,

    H(w) = sum_k [ r_k / (i w - p_k) + conj(r_k) / (i w - conj(p_k)) ] + R,

(poles ``p_k = -zeta_k w_k + i w_k sqrt(1 - zeta_k^2)``, residues ``r_k``, residual static
compliance ``R`` of the modes left out): the impulse response of mode k is ``2 Re(r_k e^{p_k t})``
and its convolution with the half-sine has the closed form of :func:`half_sine_modal_response`;
the residual term follows the force quasi-statically, ``R F(t)``.

Running excitation
------------------
Mass unbalance by ISO 1940 balance grade ``G = e * Omega`` (mm/s): the rotating force
``m e Omega^2 = m G Omega``; the runout of the probe track (a geometric error the probe reads as
displacement, at 1x and 2x); a broadband background. The bearing-generated part of the running
response (contact loss and ball pass) is in :mod:`rigsim.running`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rigsim.errors import ConfigError

# Contact time ranges by tip (s), the hammer's data sheets and PHYSICS-NOTES.md.
TIP_DURATION_RANGE_S = {
    "steel": (0.1e-3, 0.2e-3),
    "hard_plastic": (0.3e-3, 0.6e-3),
    "rubber": (1.0e-3, 5.0e-3),
}
# Tips hard enough for the head to bounce back onto the structure (double hits).
TIPS_THAT_DOUBLE_HIT = ("steel", "hard_plastic")


# --------------------------------------------------------------------------------------------
# The half-sine pulse and its spectrum
# --------------------------------------------------------------------------------------------

def half_sine(t_s: np.ndarray, peak_N: float, duration_s: float) -> np.ndarray:
    """Force of a half-sine pulse starting at t = 0: ``F0 sin(pi t / tau)`` on [0, tau], else 0."""
    t = np.asarray(t_s, dtype=float)
    inside = (t >= 0.0) & (t <= duration_s)
    return np.where(inside, peak_N * np.sin(np.pi * np.clip(t, 0.0, duration_s) / duration_s), 0.0)


def half_sine_spectrum(f_Hz: np.ndarray, peak_N: float, duration_s: float) -> np.ndarray:
    """Fourier transform ``F(w) = int f(t) e^{-i w t} dt`` of the half-sine pulse (N s).

    ``F(w) = F0 tau pi (1 + e^{-i w tau}) / (pi^2 - w^2 tau^2)``; ``F(0) = 2 F0 tau / pi``;
    ``|F|`` is within 10 % of ``F(0)`` below about ``0.27 / tau`` (-3 dB near ``0.59 / tau``),
    and its first zero is at ``1.5 / tau`` (``w tau = 3 pi``).
    """
    w_tau = 2.0 * np.pi * np.asarray(f_Hz, dtype=float) * duration_s
    num = peak_N * duration_s * np.pi * (1.0 + np.exp(-1j * w_tau))
    den = np.pi**2 - w_tau**2
    # the removable singularity at w tau = pi (l'Hopital): -i F0 tau / 2
    near = np.abs(den) < 1e-9
    out = np.full(w_tau.shape, -0.5j * peak_N * duration_s, dtype=complex)
    out[~near] = num[~near] / den[~near]
    return out


# --------------------------------------------------------------------------------------------
# Exact modal response to a half-sine
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ModalArrays:
    """A receptance in pole-residue form, SI: poles (rad/s, upper half plane), residues
    (m/N/s), residual static compliance (m/N)."""

    poles: np.ndarray
    residues: np.ndarray
    residual_m_per_N: float = 0.0

    def receptance(self, f_Hz: np.ndarray) -> np.ndarray:
        """``H(i w)`` in m/N."""
        iw = 2j * np.pi * np.asarray(f_Hz, dtype=float)[..., None]
        p, r = self.poles, self.residues
        return (r / (iw - p) + np.conj(r) / (iw - np.conj(p))).sum(axis=-1) + self.residual_m_per_N

    @property
    def static_compliance_m_per_N(self) -> float:
        """``H(0)``: the modes' static part plus the residual."""
        return float(np.real(self.receptance(np.array([0.0])))[0])


def sdof_modal(mass_kg: float, stiffness_N_per_m: float, damping_ratio: float) -> ModalArrays:
    """The pole-residue form of ``1 / (k - w^2 m + i w c)``: ``r = 1 / (2 i m w_d)``."""
    wn = math.sqrt(stiffness_N_per_m / mass_kg)
    wd = wn * math.sqrt(1.0 - damping_ratio**2)
    pole = complex(-damping_ratio * wn, wd)
    return ModalArrays(np.array([pole]), np.array([1.0 / (2j * mass_kg * wd)]), 0.0)


def half_sine_modal_response(t_s: np.ndarray, modal: ModalArrays, peak_N: float,
                             duration_s: float, *, derivative: int = 0,
                             include_residual: bool = True) -> np.ndarray:
    """Response (m, or its ``derivative``-th time derivative) to a half-sine starting at t = 0.

    Per mode, with ``a = pi / tau`` and ``D = p^2 + a^2``, the convolution of
    ``2 Re(r e^{p t})`` with ``F0 sin(a t)`` is, exactly,

    - ``0 <= t <= tau``: ``2 Re{ r F0 (a e^{p t} - p sin(a t) - a cos(a t)) / D }``,
    - ``t >= tau``:     ``2 Re{ r F0 a (e^{p t} + e^{p (t - tau)}) / D }`` (free decay),

    and zero before the pulse. ``derivative`` = 1 or 2 gives velocity or acceleration (the
    derivatives of the same closed form). The residual compliance adds ``R F(t)`` to the
    displacement only: a massless spring has no acceleration of its own worth modelling.
    """
    if derivative not in (0, 1, 2):
        raise ValueError("derivative must be 0, 1 or 2")
    t = np.asarray(t_s, dtype=float)
    a = np.pi / duration_s
    p = modal.poles[:, None]
    r = modal.residues[:, None]
    D = p * p + a * a
    tt = t[None, :]
    during = (tt >= 0) & (tt <= duration_s)
    after = tt > duration_s
    tc = np.clip(tt, 0.0, None)
    e_pt = np.exp(p * tc)
    e_ptau = np.exp(p * np.clip(tt - duration_s, 0.0, None))
    sin_at, cos_at = np.sin(a * tc), np.cos(a * tc)
    pk = p**derivative
    if derivative == 0:
        inside = a * e_pt - p * sin_at - a * cos_at
    elif derivative == 1:
        inside = a * p * e_pt - p * a * cos_at + a * a * sin_at
    else:
        inside = a * p * p * e_pt + p * a * a * sin_at + a**3 * cos_at
    free = a * pk * (e_pt + e_ptau)
    value = np.where(during, inside, 0.0) + np.where(after, free, 0.0)
    y = 2.0 * np.real(r * peak_N * value / D).sum(axis=0)
    if include_residual and derivative == 0 and modal.residual_m_per_N:
        y = y + modal.residual_m_per_N * half_sine(t, peak_N, duration_s)
    return y


def half_sine_free_decay(modal: ModalArrays, peak_N: float, duration_s: float, *,
                         derivative: int = 0) -> np.ndarray:
    """Per-mode coefficients ``C_k`` of the free decay after a half-sine that started at t = 0:
    for ``t >= tau`` the response is ``2 Re sum_k C_k e^{p_k t}`` (the second branch of
    :func:`half_sine_modal_response`: ``C = r F0 a p^n (1 + e^{-p tau}) / (p^2 + a^2)``)."""
    a = np.pi / duration_s
    p, r = modal.poles, modal.residues
    return r * peak_N * a * p**derivative * (1.0 + np.exp(-p * duration_s)) / (p * p + a * a)


# --------------------------------------------------------------------------------------------
# Hit sequences
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class HammerSpec:
    """The hammer and the operator's habits: tip, nominal force and its spread, mishaps."""

    tip: str = "hard_plastic"
    nominal_peak_N: float = 220.0
    peak_spread: float = 0.15                  # lognormal sigma of the peak force
    double_hit_probability: float = 0.08
    double_hit_delay_range_s: tuple[float, float] = (0.5e-3, 1.0e-3)
    double_hit_ratio_range: tuple[float, float] = (0.2, 0.5)   # second peak / first peak
    overrange_probability: float = 0.03
    overrange_factor_range: tuple[float, float] = (1.05, 1.4)  # of the channel's range limit
    head_mass_kg: float = 0.16

    def __post_init__(self) -> None:
        if self.tip not in TIP_DURATION_RANGE_S:
            raise ConfigError(f"hammer.tip: unknown tip {self.tip!r}; one of "
                              f"{', '.join(TIP_DURATION_RANGE_S)}")
        if not self.nominal_peak_N > 0:
            raise ConfigError(f"hammer.nominal_peak_N must be > 0, got {self.nominal_peak_N}")
        for name in ("peak_spread", "double_hit_probability", "overrange_probability"):
            v = getattr(self, name)
            if not 0 <= v <= (1 if "probability" in name else 2):
                raise ConfigError(f"hammer.{name} out of range: {v}")


@dataclass(frozen=True)
class Pulse:
    """One half-sine of force: start time (s, run time), peak (N), contact time (s)."""

    t_s: float
    peak_N: float
    duration_s: float


@dataclass(frozen=True)
class Hit:
    """A hammer hit: one or two pulses (a double hit), and what the operator meant."""

    pulses: tuple[Pulse, ...]
    is_double: bool
    is_overrange: bool

    @property
    def t_s(self) -> float:
        return self.pulses[0].t_s

    @property
    def peak_N(self) -> float:
        return max(p.peak_N for p in self.pulses)


def draw_hits(hammer: HammerSpec, hit_times_s: np.ndarray, rng: np.random.Generator, *,
              force_range_N: float) -> list[Hit]:
    """Draw the pulses of a sequence of hits at the given start times.

    Contact time uniform over the tip's range; peak force lognormal about the nominal; with
    probability ``double_hit_probability`` (tips that bounce) a second, smaller pulse 0.5-1 ms
    after the end of the first; with ``overrange_probability`` a hit beyond the channel's range.
    Every draw is made for every hit, in a fixed order, so the sequence depends only on the
    generator and the number of hits.
    """
    lo, hi = TIP_DURATION_RANGE_S[hammer.tip]
    hits = []
    for t0 in np.asarray(hit_times_s, dtype=float):
        u = rng.random(6)
        tau = lo + (hi - lo) * u[0]
        peak = hammer.nominal_peak_N * math.exp(hammer.peak_spread * rng.standard_normal())
        over = u[1] < hammer.overrange_probability
        if over:
            f_lo, f_hi = hammer.overrange_factor_range
            peak = force_range_N * (f_lo + (f_hi - f_lo) * u[2])
        pulses = [Pulse(float(t0), peak, tau)]
        double = hammer.tip in TIPS_THAT_DOUBLE_HIT and u[3] < hammer.double_hit_probability
        if double:
            d_lo, d_hi = hammer.double_hit_delay_range_s
            r_lo, r_hi = hammer.double_hit_ratio_range
            pulses.append(Pulse(float(t0) + tau + d_lo + (d_hi - d_lo) * u[4],
                                peak * (r_lo + (r_hi - r_lo) * u[5]), tau))
        hits.append(Hit(tuple(pulses), double, over))
    return hits


# --------------------------------------------------------------------------------------------
# Running excitation
# --------------------------------------------------------------------------------------------

def unbalance_force_N(rotor_mass_kg: float, balance_grade_mm_per_s: float,
                      speed_rpm: float) -> float:
    """Amplitude of the rotating unbalance force, ISO 1940-1: ``m e Omega^2`` with
    ``e Omega = G`` (the grade in mm/s), i.e. ``m G Omega``."""
    omega = 2.0 * np.pi * speed_rpm / 60.0
    return rotor_mass_kg * balance_grade_mm_per_s * 1e-3 * omega


@dataclass(frozen=True)
class Runout:
    """Geometric runout of the probe track: what the probe reads with the shaft at rest on its
    axis, as harmonics of the shaft rotation: amplitudes (m) and phases (rad) at 1x, 2x, ..."""

    amplitudes_m: tuple[float, ...] = (0.3e-6, 0.1e-6)
    phases_rad: tuple[float, ...] = (0.0, 1.0)

    def __call__(self, shaft_angle_rad: np.ndarray) -> np.ndarray:
        out = np.zeros_like(np.asarray(shaft_angle_rad, dtype=float))
        for n, (amp, ph) in enumerate(zip(self.amplitudes_m, self.phases_rad), start=1):
            out += amp * np.cos(n * shaft_angle_rad + ph)
        return out

    @property
    def rms_m(self) -> float:
        return math.sqrt(sum(a * a / 2 for a in self.amplitudes_m))

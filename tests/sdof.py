"""Closed-form test systems for the impact analysis: exact responses of linear structures.

A structure ``M q'' + C q' + K q = e_in u(t)`` hit by half-sine pulses
``u(t) = F0 sin(pi (t - t0) / tau)`` on ``[t0, t0 + tau]``. The pulse is itself the output of a
harmonic oscillator, so structure and pulse together form one linear system whose state is
``V exp(Lambda t) V^-1 z0`` exactly (eigen-decomposition, no time stepping, no input
interpolation). Responses are sampled exactly at ``oversampling`` times the target rate and then
decimated with a steep anti-alias FIR filter, the same filter on force and response -- as a DAQ's
anti-alias filter would be -- so their ratio stays the structure's own FRF.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.signal


@dataclass
class LinearStructure:
    mass_kg: np.ndarray          # (n, n)
    damping_N_s_per_m: np.ndarray
    stiffness_N_per_m: np.ndarray
    input_dof: int = 0
    output_dof: int = 0

    @classmethod
    def sdof(cls, stiffness_N_per_m: float, natural_frequency_Hz: float, damping_ratio: float):
        w = 2 * np.pi * natural_frequency_Hz
        m = stiffness_N_per_m / w ** 2
        c = 2 * damping_ratio * np.sqrt(stiffness_N_per_m * m)
        return cls(np.array([[m]]), np.array([[c]]), np.array([[stiffness_N_per_m]]))

    @property
    def n(self) -> int:
        return self.mass_kg.shape[0]

    def receptance(self, s: np.ndarray) -> np.ndarray:
        """``H(s) = [ (M s^2 + C s + K)^-1 ]_{out, in}`` in m/N."""
        s = np.atleast_1d(np.asarray(s, dtype=complex))
        Z = (self.mass_kg[None] * s[:, None, None] ** 2 + self.damping_N_s_per_m[None] * s[:, None, None]
             + self.stiffness_N_per_m[None])
        e = np.zeros(self.n)
        e[self.input_dof] = 1.0
        return np.linalg.solve(Z, np.broadcast_to(e, (s.size, self.n))[..., None])[:, self.output_dof, 0]

    @property
    def static_stiffness_N_per_m(self) -> float:
        return float(1.0 / self.receptance(np.array([0.0]))[0].real)

    def modes(self) -> list[tuple[float, float]]:
        """``(natural_frequency_Hz, damping_ratio)`` of each mode, ascending."""
        poles = np.linalg.eigvals(self.state_matrix())
        poles = poles[poles.imag > 0]
        out = sorted((abs(p) / (2 * np.pi), -p.real / abs(p)) for p in poles)
        return out

    def state_matrix(self) -> np.ndarray:
        n = self.n
        Minv = np.linalg.inv(self.mass_kg)
        return np.block([[np.zeros((n, n)), np.eye(n)],
                         [-Minv @ self.stiffness_N_per_m, -Minv @ self.damping_N_s_per_m]])

    def pulse_response(self, t_s: np.ndarray, t0_s: float, tau_s: float, peak_N: float,
                       quantity: str = "displacement") -> tuple[np.ndarray, np.ndarray]:
        """Exact ``(force, response)`` at times ``t_s`` for one half-sine pulse from rest."""
        n = self.n
        A = self.state_matrix()
        B = np.zeros(2 * n)
        B[n:] = np.linalg.inv(self.mass_kg)[:, self.input_dof]
        omega = np.pi / tau_s
        # augmented state [q, q', u, v] with u = F0 sin(omega t'), v = F0 cos(omega t')
        A_aug = np.zeros((2 * n + 2, 2 * n + 2))
        A_aug[:2 * n, :2 * n] = A
        A_aug[:2 * n, 2 * n] = B
        A_aug[2 * n, 2 * n + 1] = omega
        A_aug[2 * n + 1, 2 * n] = -omega
        z0 = np.zeros(2 * n + 2)
        z0[2 * n + 1] = peak_N
        t_rel = np.asarray(t_s, dtype=np.float64) - t0_s
        during = (t_rel >= 0) & (t_rel <= tau_s)
        after = t_rel > tau_s
        z_end = _propagate(A_aug, z0, np.array([tau_s]))[:, 0]
        states = np.zeros((2 * n + 2, t_rel.size))
        states[:, during] = _propagate(A_aug, z0, t_rel[during])
        states[:2 * n, after] = _propagate(A, z_end[:2 * n], t_rel[after] - tau_s)
        force = states[2 * n]
        if quantity == "displacement":
            response = states[self.output_dof]
        elif quantity == "acceleration":
            response = (A @ states[:2 * n])[n + self.output_dof] + B[n + self.output_dof] * force
        else:
            raise ValueError(quantity)
        return force, response


def _propagate(A: np.ndarray, z0: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``expm(A t) z0`` for every ``t``, by eigen-decomposition (A diagonalisable)."""
    lam, V = np.linalg.eig(A)
    c = np.linalg.solve(V, z0.astype(complex))
    return (V @ (np.exp(np.outer(lam, t)) * c[:, None])).real


@dataclass
class Pulse:
    t0_s: float
    tau_s: float
    peak_N: float


def impact_record(structure: LinearStructure, pulses: list[Pulse], *, duration_s: float,
                  sample_rate_Hz: float = 25_600.0, oversampling: int = 8,
                  quantity: str = "displacement", force_noise_N: float = 0.0,
                  response_noise: float = 0.0, rng: np.random.Generator | None = None,
                  force_clip_N: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(force, response)`` records at ``sample_rate_Hz``: exact at ``oversampling`` x the rate,
    decimated (FIR anti-alias, zero phase, delay compensated), then noise, then clipping of the force channel."""
    fine_rate = sample_rate_Hz * oversampling
    n_fine = round(duration_s * fine_rate)
    t = np.arange(n_fine) / fine_rate
    force = np.zeros(n_fine)
    response = np.zeros(n_fine)
    for p in pulses:
        f, x = structure.pulse_response(t, p.t0_s, p.tau_s, p.peak_N, quantity)
        force += f
        response += x
    # a steep anti-alias FIR (Kaiser, stopband below -120 dB): an accelerometer's mass line
    # carries force/m up to any frequency, and a weak filter would alias it onto the low bins
    force = scipy.signal.resample_poly(force, 1, oversampling, window=("kaiser", 14.0))
    response = scipy.signal.resample_poly(response, 1, oversampling, window=("kaiser", 14.0))
    rng = np.random.default_rng(0) if rng is None else rng
    force = force + force_noise_N * rng.standard_normal(force.size)
    response = response + response_noise * rng.standard_normal(response.size)
    if force_clip_N is not None:
        force = np.minimum(force, force_clip_N)
    return force, response


def rig_like_sdof() -> LinearStructure:
    """The rig's nose as one mode: 6.67e6 N/m, 834 Hz, 2 % damping (PHYSICS-NOTES.md)."""
    return LinearStructure.sdof(6.67e6, 834.0, 0.02)


def two_dof() -> LinearStructure:
    """A driving-point 2-DOF chain: ground -k1- m1 (hit, measured) -k2- m2, proportional damping."""
    m1, m2 = 0.27, 0.35
    k1, k2 = 8.0e6, 9.0e6
    M = np.diag([m1, m2])
    K = np.array([[k1 + k2, -k2], [-k2, k2]])
    C = 2.0e-6 * K + 60.0 * M  # Rayleigh damping, about 1.5-2 % on both modes
    return LinearStructure(M, C, K, input_dof=0, output_dof=0)

"""The running response of the spindle: a nonlinear bearing support solved by harmonic balance.

At constant speed and temperature the steady-state response of the rotor to its unbalance and
its weight is periodic with the shaft period, whatever the nonlinearity of the supports. This
module computes that periodic response exactly up to a chosen number of harmonics (harmonic
balance with alternating frequency/time evaluation of the nonlinear forces, Cameron & Griffin,
J. Appl. Mech. 56 (1989) 149), so that the software rig can tile it over any duration.

The rotor is linear (:class:`rigsim.rotor.Rotor`, Timoshenko FE, its bearings as linear springs
``k_lin`` in series with the housings). Each bearing's real support force is the nonlinear
radial characteristic of the bearing at the run's state -- :func:`rigsim.bearing.solve` with a
sweep of radial loads, so that contact loss of the unloaded balls, the centrifugal unloading of
the inner contacts at speed and the thermally grown preload all come from the bearing model --
in series with the housing stiffness, and isotropic in the radial plane (the ball set averaged
over the cage position; ball-pass effects are added separately as lines). The difference
between the real force and the linear spring is applied to the linear rotor as a force at the
bearing node:

    U_b(h Omega) = sum_j H_bj(h Omega) F_j(h),   F_bearing = -G_b(|u_b|) u_b/|u_b| + k_lin,b u_b

for every harmonic h = 0..H of both radial directions, ``H_bj`` the rotor's exact receptances
(:meth:`Rotor.receptance`). The unknowns are the harmonics of the shaft displacement at the two
bearings; the outputs are the nose displacement and the housing displacements (support force /
housing stiffness), both from the same harmonics.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rigsim.errors import ConvergenceError


@dataclass(frozen=True)
class SupportLaw:
    """An isotropic nonlinear radial support: force magnitude (N) against the shaft's radial
    displacement (m) at the bearing, tabulated and increasing; linear beyond the table."""

    displacement_m: np.ndarray
    force_N: np.ndarray

    def __post_init__(self) -> None:
        if np.any(np.diff(self.displacement_m) <= 0) or np.any(np.diff(self.force_N) < 0):
            raise ConvergenceError("support law: displacement must increase and force must not "
                                   "decrease along the table")

    def force(self, r_m: np.ndarray) -> np.ndarray:
        d, f = self.displacement_m, self.force_N
        slope = (f[-1] - f[-2]) / (d[-1] - d[-2])
        return np.where(r_m <= d[-1], np.interp(r_m, d, f), f[-1] + slope * (r_m - d[-1]))

    def tangent_stiffness(self, r_m: float) -> float:
        h = max(1e-3 * r_m, 1e-10)
        return float((self.force(np.array(r_m + h)) - self.force(np.array(max(r_m - h, 0.0))))
                     / (r_m + h - max(r_m - h, 0.0)))


@dataclass(frozen=True)
class PeriodicResponse:
    """One period of the steady state: harmonics (rfft bins 0..H, per unit time-sample count N)
    of the shaft displacement at the bearings, of the nose and housing displacements (x, y)."""

    shaft_frequency_Hz: float
    n_time: int
    bearing_x: np.ndarray     # (n_bearings, H+1) complex, rfft convention over n_time samples
    bearing_y: np.ndarray
    nose_x: np.ndarray        # (H+1,)
    nose_y: np.ndarray
    housing_x: np.ndarray     # (n_bearings, H+1)
    housing_y: np.ndarray
    residual: float           # max |residual| relative to the displacement scale
    contact_fraction: np.ndarray  # per bearing: fraction of the period with |u| inside the law's
    #                              zero-slope region (the ball set nearly unloaded)

    def waveform(self, harmonics: np.ndarray, n_points: int, derivative: int = 0) -> np.ndarray:
        """One period sampled at n_points (band-limited interpolation of the harmonics);
        ``derivative`` 2 gives the second time derivative (acceleration)."""
        H = harmonics.shape[-1] - 1
        omega = 2 * np.pi * self.shaft_frequency_Hz * np.arange(H + 1)
        spec = harmonics * (1j * omega) ** derivative
        full = np.zeros(harmonics.shape[:-1] + (n_points // 2 + 1,), dtype=complex)
        full[..., :H + 1] = spec * (n_points / self.n_time)
        return np.fft.irfft(full, n_points)


def solve_periodic(rotor, laws: list[SupportLaw], bearing_z_m: list[float],
                   linear_stiffness_N_per_m: list[float], housing_stiffness_N_per_m: float, *,
                   speed_rpm: float, unbalance_N: float, unbalance_z_m: float, weight_N: float,
                   weight_z_m: float, nose_z_m: float, harmonics: int = 16,
                   n_time: int | None = None, tol: float = 1e-9) -> PeriodicResponse:
    """Harmonic balance of the rotor on its nonlinear supports (see the module docstring).

    ``rotor``: the linear rotor whose supports at ``bearing_z_m`` have stiffness
    ``linear_stiffness_N_per_m`` (series with the housing); unbalance force (N, rotating with the
    shaft, forward) at ``unbalance_z_m``; weight (N, along -y) at ``weight_z_m``.
    Raises ConvergenceError if the balance does not converge.
    """
    H = int(harmonics)
    N = n_time or max(8 * (H + 1), 64)
    f_shaft = speed_rpm / 60.0
    freqs = f_shaft * np.arange(H + 1)
    nb = len(bearing_z_m)
    # receptances (x plane = y plane, no cross-plane terms without gyroscopic coupling)
    forces_z = list(bearing_z_m) + [unbalance_z_m, weight_z_m]
    resp_z = list(bearing_z_m) + [nose_z_m]
    Hm = np.array([[rotor.receptance(freqs, fz, rz) for fz in forces_z] for rz in resp_z])
    # external forces in time, transformed like the bearing forces
    t = np.arange(N) / N                         # fraction of the period
    phase = 2 * np.pi * t
    ext_x = np.zeros((2, N))
    ext_y = np.zeros((2, N))
    ext_x[0] = unbalance_N * np.cos(phase)
    ext_y[0] = unbalance_N * np.sin(phase)
    ext_y[1] = -weight_N
    EX = np.fft.rfft(ext_x, axis=-1)[:, :H + 1]
    EY = np.fft.rfft(ext_y, axis=-1)[:, :H + 1]
    klin = np.asarray(linear_stiffness_N_per_m, dtype=float)[:, None]

    blend = [1.0]          # continuation: the nonlinear law blended with the linear spring

    def bearing_forces(U_x, U_y):
        """Correction forces (harmonics) and support forces (time) for displacement harmonics
        of shape (..., nb, H+1): every leading axis is a batch (the Jacobian's columns)."""
        ux = _irfft(U_x, N)
        uy = _irfft(U_y, N)
        r = np.hypot(ux, uy)
        lam = blend[0]
        g = np.stack([lam * law.force(r[..., b, :]) + (1 - lam) * klin[b, 0] * r[..., b, :]
                      for b, law in enumerate(laws)], axis=-2)
        with np.errstate(invalid="ignore", divide="ignore"):
            unit_x = np.where(r > 0, ux / r, 0.0)
            unit_y = np.where(r > 0, uy / r, 0.0)
        sx, sy = g * unit_x, g * unit_y                  # support force, x and y
        cx = -sx + klin * ux
        cy = -sy + klin * uy
        return (np.fft.rfft(cx, axis=-1)[..., :H + 1], np.fft.rfft(cy, axis=-1)[..., :H + 1],
                sx, sy, r)

    def respond(CX, CY, rows):
        ext_shape = CX.shape[:-2] + EX.shape
        fx = np.concatenate([CX, np.broadcast_to(EX, ext_shape)], axis=-2)   # (..., nb+2, H+1)
        fy = np.concatenate([CY, np.broadcast_to(EY, ext_shape)], axis=-2)
        Hr = Hm[rows]
        return (np.einsum("rjh,...jh->...rh", Hr, fx), np.einsum("rjh,...jh->...rh", Hr, fy))

    def pack(Ux, Uy):
        lead = Ux.shape[:-2]
        return np.concatenate([Ux.real.reshape(lead + (-1,)),
                               Ux[..., 1:].imag.reshape(lead + (-1,)),
                               Uy.real.reshape(lead + (-1,)),
                               Uy[..., 1:].imag.reshape(lead + (-1,))], axis=-1)

    def unpack(v):
        n_re, n_im = nb * (H + 1), nb * H
        lead = v.shape[:-1]
        parts = np.split(v, np.cumsum([n_re, n_im, n_re]), axis=-1)
        out = []
        for re, im in ((parts[0], parts[1]), (parts[2], parts[3])):
            U = re.reshape(lead + (nb, H + 1)).astype(complex)
            U[..., 1:] += 1j * im.reshape(lead + (nb, H))
            out.append(U)
        return out

    rows_b = list(range(nb))
    # start: the linear rotor on its linear supports
    Ux0, Uy0 = respond(np.zeros((nb, H + 1), complex), np.zeros((nb, H + 1), complex), rows_b)
    scale = float(np.abs(np.concatenate([Ux0.ravel(), Uy0.ravel()])).max()) or 1.0

    def residual(v):
        Ux, Uy = unpack(v * scale)
        CX, CY, *_ = bearing_forces(Ux, Uy)
        Rx, Ry = respond(CX, CY, rows_b)
        return (pack(Ux, Uy) - pack(Rx, Ry)) / scale

    # Newton's method with a finite-difference Jacobian (the scaled problem is close to the
    # identity: cond ~ 1-10), damped by halving; continuation in the blend if a stage fails
    x, lam, step = pack(Ux0, Uy0) / scale, 0.0, 1.0
    ok = False
    while lam < 1.0:
        trial = min(1.0, lam + step)
        blend[0] = trial
        xt, ok = _newton(residual, x, tol)
        if ok:
            x, lam = xt, trial
            step = min(2 * step, 1.0)
        else:
            step /= 4
            if step < 1e-3:
                break
    blend[0] = 1.0
    res = float(np.abs(residual(x)).max())
    if lam < 1.0 or res > 1e-7:
        raise ConvergenceError(f"running response at {speed_rpm:g} rpm: harmonic balance did not "
                               f"converge (residual {res:.2e} at blend {lam:.3f})")
    Ux, Uy = unpack(x * scale)
    CX, CY, sx, sy, r = bearing_forces(Ux, Uy)
    Nx, Ny = respond(CX, CY, [nb])
    SX = np.fft.rfft(sx, axis=-1)[:, :H + 1] / housing_stiffness_N_per_m
    SY = np.fft.rfft(sy, axis=-1)[:, :H + 1] / housing_stiffness_N_per_m
    loose = np.array([np.mean(law.force(r[b]) < 1e-3 * law.force_N[-1])
                      for b, law in enumerate(laws)])
    return PeriodicResponse(shaft_frequency_Hz=f_shaft, n_time=N, bearing_x=Ux, bearing_y=Uy,
                            nose_x=Nx[0], nose_y=Ny[0], housing_x=SX, housing_y=SY,
                            residual=res, contact_fraction=loose)


def _newton(fun, x: np.ndarray, tol: float, max_iter: int = 30) -> tuple[np.ndarray, bool]:
    """Damped Newton; the finite-difference Jacobian in one batched call of ``fun``."""
    r = fun(x)
    h = 1e-7
    for _ in range(max_iter):
        norm = float(np.abs(r).max())
        if norm < tol:
            return x, True
        J = ((fun(x[None, :] + h * np.eye(len(x))) - r[None, :]) / h).T
        try:
            dx = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            return x, False
        alpha = 1.0
        while alpha > 1e-3:
            xn = x + alpha * dx
            rn = fun(xn)
            if float(np.abs(rn).max()) < norm:
                break
            alpha /= 2
        else:
            return x, False
        x, r = xn, rn
    return x, float(np.abs(r).max()) < tol


def _irfft(U: np.ndarray, n: int) -> np.ndarray:
    full = np.zeros(U.shape[:-1] + (n // 2 + 1,), dtype=complex)
    full[..., :U.shape[-1]] = U
    return np.fft.irfft(full, n, axis=-1)

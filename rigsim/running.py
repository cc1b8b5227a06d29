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

The ball-by-ball part (second half of the module): the same supports with the balls at their
azimuths, so the ring's position under the load of each shaft phase changes with the cage angle
(varying compliance, partial load zone). :func:`ball_pass_response` turns it into lines at
``k BPFO + m f_shaft`` on the same linear rotor; the rig adds them to the periodic response.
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
    support_x: np.ndarray     # (n_bearings, H+1): the load each bearing carries (N), x and y
    support_y: np.ndarray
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
    FX = np.fft.rfft(sx, axis=-1)[:, :H + 1]
    FY = np.fft.rfft(sy, axis=-1)[:, :H + 1]
    SX, SY = FX / housing_stiffness_N_per_m, FY / housing_stiffness_N_per_m
    loose = np.array([np.mean(law.force(r[b]) < 1e-3 * law.force_N[-1])
                      for b, law in enumerate(laws)])
    return PeriodicResponse(shaft_frequency_Hz=f_shaft, n_time=N, bearing_x=Ux, bearing_y=Uy,
                            nose_x=Nx[0], nose_y=Ny[0], housing_x=SX, housing_y=SY,
                            support_x=FX, support_y=FY, residual=res, contact_fraction=loose)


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


# --------------------------------------------------------------------------------------------
# Ball by ball: the varying compliance at ball pass and the partial load zone
# --------------------------------------------------------------------------------------------
#
# The harmonic balance above uses the ball set averaged over the cage position. A real ball set
# is not: its Z balls sit at psi_j = theta + 2 pi j / Z, theta the cage angle, so under a given
# load the inner ring's centre takes a position that changes with theta, periodically at the
# ball pass (BPFO, outer ring fixed). That is the varying-compliance (VC) vibration of Sunnersjo
# (J. Sound Vib. 58 (1978) 363; Fukata et al., Bull. JSME 28 (1985) 1961; Harris & Kotzalas,
# vol. 1): large while only part of the ball set carries load (balls entering and leaving a
# partial load zone), small once every ball is loaded. Quasi-statically (the ball pass is far
# below the contact resonances) the ring's position for the load F(phi) of shaft phase phi and
# ball-pass phase beta = Z theta is found ball by ball; its deviation from the cage average,
# w(phi, beta), is a displacement of the bearing element in series with the support spring
# k_s, i.e. the force k_s w on the linear rotor, at the frequencies k BPFO + m f_shaft.

@dataclass(frozen=True)
class BallLaw:
    """One ball's radial load (N) against the inner ring's radial approach towards that ball (m),
    the ring's axial position held (:func:`ball_law`); zero where the ball loses its inner
    contact. Positive load: the ball pushes the ring back towards the bearing's axis."""

    approach_m: np.ndarray
    force_N: np.ndarray
    ball_count: int

    def force(self, e_m: np.ndarray) -> np.ndarray:
        d, f = self.approach_m, self.force_N
        s0 = (f[1] - f[0]) / (d[1] - d[0])
        s1 = (f[-1] - f[-2]) / (d[-1] - d[-2])
        return np.interp(e_m, d, f) + np.where(e_m < d[0], s0 * (e_m - d[0]), 0.0) \
            + np.where(e_m > d[-1], s1 * (e_m - d[-1]), 0.0)

    def slope(self, e_m: np.ndarray) -> np.ndarray:
        """d(load)/d(approach) of the segment containing e (the Newton Jacobian of the table)."""
        d, f = self.approach_m, self.force_N
        seg = np.clip(np.searchsorted(d, e_m) - 1, 0, len(d) - 2)
        return (f[seg + 1] - f[seg]) / (d[seg + 1] - d[seg])


def ball_law(geometry, *, speed_rpm: float, delta_T_C: float, ring_axial_m: float,
             max_approach_m: float, n_points: int = 801) -> BallLaw:
    """Tabulate one ball's radial load against the ring's radial approach at this state.

    Every point is the full equilibrium of one ball of :mod:`rigsim.bearing` (Jones: Hertz at both
    raceways, centrifugal force and gyroscopic moment at this speed, balls grown by delta_T_C)
    with the inner-groove centre at axial ``ring_axial_m`` (from the centred position, as
    ``BearingState.axial_displacement_m + geometry.axial_play_m``) and radial ``A_r + e``. The
    axial position is held over the ball pass (the preload path's stiffness acts on the mean
    state, which the bearing model gives; the ball-pass ripple of the axial force is left out).
    """
    from rigsim.bearing import operating_points, solve_balls
    e = np.linspace(-max_approach_m, max_approach_m, n_points)
    op = operating_points(geometry, np.full(n_points, float(speed_rpm)),
                          np.full(n_points, float(delta_T_C)))
    a1 = np.full((n_points, 1), float(ring_axial_m))
    a2 = op.centre_distance_radial_m + e[:, None]
    _, _, contacts, ok, _ = solve_balls(op, a1, a2)
    if not np.all(ok):
        raise ConvergenceError(f"ball law at {speed_rpm:g} rpm, dT {delta_T_C:g} K: "
                               f"{int((~ok).sum())} of {n_points} ball equilibria did not converge")
    load = np.asarray(contacts.ring_force[1])[:, 0]
    return BallLaw(e, np.where(np.asarray(contacts.load_inner)[:, 0] > 0.0, load, 0.0),
                   int(geometry.ball_count))


def ball_pass_displacement(law: BallLaw, load_x_N: np.ndarray, load_y_N: np.ndarray,
                           n_cage: int = 32, tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """The inner ring's centre displacement (m) carrying the loads (load_x_N[i], load_y_N[i]) at
    ball-pass phases beta_k = 2 pi k / n_cage (balls at psi_j = beta / Z + 2 pi j / Z).

    Returns (ux, uy), each (n_loads, n_cage). Vectorised Newton over all loads and phases with
    the exact Jacobian of the tabulated law, sum_j k_j n_j n_j^T; raises ConvergenceError if an
    equilibrium is not found (e.g. a load no contact can carry)."""
    Z = law.ball_count
    lx = np.asarray(load_x_N, dtype=float)[:, None]
    ly = np.asarray(load_y_N, dtype=float)[:, None]
    beta = 2 * np.pi * np.arange(n_cage) / n_cage
    psi = beta[:, None] / Z + 2 * np.pi * np.arange(Z)[None, :] / Z       # (n_cage, Z)
    cx, cy = np.cos(psi), np.sin(psi)
    # start: along the load, at the magnitude the ball set at cage angle 0 needs (bisection over
    # the table's reach; a law without preload has no stiffness at zero)
    mag = np.hypot(lx, ly)[:, 0]
    lo, hi = np.zeros_like(mag), np.full_like(mag, float(law.approach_m[-1]))
    c0 = np.cos(2 * np.pi * np.arange(Z) / Z)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        carried = (law.force(mid[:, None] * c0) * c0).sum(-1)
        lo, hi = np.where(carried < mag, mid, lo), np.where(carried < mag, hi, mid)
    with np.errstate(invalid="ignore", divide="ignore"):
        r0 = np.where(mag > 0, 0.5 * (lo + hi) / mag, 0.0)[:, None]
    ux = np.broadcast_to(lx * r0, (lx.shape[0], n_cage)).copy()
    uy = np.broadcast_to(ly * r0, (lx.shape[0], n_cage)).copy()
    scale = max(float(mag.max()), 1e-3)

    def resid(ux, uy):
        e = ux[..., None] * cx + uy[..., None] * cy
        f = law.force(e)
        return (f * cx).sum(-1) - lx, (f * cy).sum(-1) - ly, e

    rx, ry, e = resid(ux, uy)
    for _ in range(100):
        norm = np.hypot(rx, ry)
        if float(norm.max()) < tol * scale:
            return ux, uy
        g = law.slope(e)
        jxx, jxy, jyy = (g * cx * cx).sum(-1), (g * cx * cy).sum(-1), (g * cy * cy).sum(-1)
        det = jxx * jyy - jxy * jxy
        dx = -(jyy * rx - jxy * ry) / det
        dy = -(jxx * ry - jxy * rx) / det
        alpha = np.ones_like(ux)
        for _ in range(30):                       # halve the step where it does not help
            nx, ny = ux + alpha * dx, uy + alpha * dy
            rxn, ryn, en = resid(nx, ny)
            worse = np.hypot(rxn, ryn) > norm * (1 - 1e-4 * alpha)
            if not worse.any():
                break
            alpha = np.where(worse, alpha / 2, alpha)
        ux, uy, rx, ry, e = nx, ny, rxn, ryn, en
    raise ConvergenceError(f"ball-pass equilibrium did not converge (residual "
                           f"{float(np.hypot(rx, ry).max()):.2e} N)")


@dataclass(frozen=True)
class BallPassResponse:
    """The ball-pass part of the running response, a double Fourier series in the shaft phase
    phi and the ball-pass phase beta: ``x(phi, beta) = sum 2 Re(A[m, k] exp(i (m phi + k beta)))``
    over sideband orders ``m`` (-M..M) and ball-pass harmonics ``k`` (1..K), i.e. the lines at
    ``k BPFO + m f_shaft`` (``frequencies_Hz``; zero where above the band asked for)."""

    shaft_frequency_Hz: float
    ball_pass_frequency_Hz: float
    orders: np.ndarray            # m, (2M+1,)
    harmonics: np.ndarray         # k, (K,)
    frequencies_Hz: np.ndarray    # (2M+1, K)
    excitation_x: np.ndarray      # (n_bearings, 2M+1, K): VC displacement w of each bearing (m)
    excitation_y: np.ndarray
    nose_x: np.ndarray            # (2M+1, K) nose displacement (m)
    nose_y: np.ndarray
    housing_acc_x: np.ndarray     # (n_bearings, 2M+1, K) housing acceleration (m/s^2)
    housing_acc_y: np.ndarray
    loaded_fraction: np.ndarray   # per bearing: mean fraction of the balls carrying load

    def table(self, A: np.ndarray, n_phi: int, n_beta: int) -> np.ndarray:
        """The series sampled on the grid phi_i = 2 pi i / n_phi, beta_j = 2 pi j / n_beta."""
        S = np.zeros((n_phi, n_beta), dtype=complex)
        for mi, m in enumerate(self.orders):
            S[m % n_phi, self.harmonics] = A[mi]
        return 2.0 * np.real(np.fft.ifft2(S)) * (n_phi * n_beta)


def ball_pass_response(rotor, law: BallLaw, loads_x_N: np.ndarray, loads_y_N: np.ndarray,
                       bearing_z_m: list[float], support_stiffness_N_per_m: list[float],
                       housing_stiffness_N_per_m: float, *, shaft_frequency_Hz: float,
                       ball_pass_frequency_Hz: float, nose_z_m: float, harmonics: int = 4,
                       sidebands: int = 6, f_max_Hz: float = np.inf,
                       n_cage: int = 32) -> BallPassResponse:
    """VC excitation of every bearing and its response on the linear rotor.

    ``loads_*_N`` (n_bearings, n_phase): the load each bearing carries over one shaft period
    (from :func:`solve_periodic`'s support forces), sampled at phi_i = 2 pi i / n_phase. The
    excitation w_b(phi, beta) is the ring displacement (:func:`ball_pass_displacement`) minus its
    cage average; it acts on the rotor as the force k_s,b w_b at the bearing node (k_s the series
    support spring the rotor was built with), through the exact receptances
    (:meth:`Rotor.receptance`). The housing moves by k_s (u_b - w_b) / k_h (the support force over
    the housing stiffness), ``u_b`` the shaft's displacement at the bearing.
    """
    lx = np.atleast_2d(np.asarray(loads_x_N, dtype=float))
    ly = np.atleast_2d(np.asarray(loads_y_N, dtype=float))
    nb, n_phase = lx.shape
    M, K = int(sidebands), int(harmonics)
    orders, harm = np.arange(-M, M + 1), np.arange(1, K + 1)
    if n_phase < 2 * M + 2 or n_cage < 2 * K + 2:
        raise ConvergenceError(f"ball-pass grid {n_phase} x {n_cage} too coarse for {M} sidebands "
                               f"and {K} harmonics")
    freqs = orders[:, None] * shaft_frequency_Hz + harm[None, :] * ball_pass_frequency_Hz
    keep = (freqs > 0) & (freqs < f_max_Hz)
    W = np.zeros((2, nb, 2 * M + 1, K), dtype=complex)
    loaded = np.zeros(nb)
    for b in range(nb):
        ux, uy = ball_pass_displacement(law, lx[b], ly[b], n_cage)
        for d, u in enumerate((ux, uy)):
            w = u - u.mean(axis=1, keepdims=True)
            c = np.fft.fft2(w) / w.size
            W[d, b] = np.where(keep, c[orders % n_phase][:, harm], 0.0)
        beta = 2 * np.pi * np.arange(n_cage) / n_cage
        psi = beta[:, None] / law.ball_count + 2 * np.pi * np.arange(law.ball_count) / law.ball_count
        e = ux[..., None] * np.cos(psi) + uy[..., None] * np.sin(psi)
        loaded[b] = float(np.mean(law.force(e) > 0.0))
    f = np.where(keep, freqs, 1.0).ravel()
    ks = np.asarray(support_stiffness_N_per_m, dtype=float)
    zs = list(bearing_z_m)
    Hn = np.array([rotor.receptance(f, zs[b], nose_z_m) for b in range(nb)]).reshape(nb, *freqs.shape)
    Hb = np.array([[rotor.receptance(f, zs[b], zs[r]) for b in range(nb)]
                   for r in range(nb)]).reshape(nb, nb, *freqs.shape)
    force = ks[None, :, None, None] * W                               # (2, nb, 2M+1, K)
    nose = np.einsum("bmk,dbmk->dmk", Hn, force)
    shaft = np.einsum("rbmk,dbmk->drmk", Hb, force)
    housing = ks[None, :, None, None] / housing_stiffness_N_per_m * (shaft - W)
    acc = -(2 * np.pi * np.where(keep, freqs, 0.0)) ** 2 * housing
    return BallPassResponse(shaft_frequency_Hz, ball_pass_frequency_Hz, orders, harm,
                            np.where(keep, freqs, 0.0), W[0], W[1], nose[0], nose[1],
                            acc[0], acc[1], loaded)

"""Stiffness from an impact FRF: static, modal and minimum dynamic stiffness, with a bootstrap.

All fits work in the true Laplace variable ``s = a + j w`` where ``a`` is the decay rate of the
exponential window applied to force and response: the windowed FRF is exactly ``H(j w + a)``
(see ``analysis.impact``), so a fit in ``s`` returns the structure's own poles and stiffness. To
first order this is the textbook correction ``zeta = zeta_measured - a / w_n``; the poles are
shifted exactly instead (``p = p_measured + a``). The uncorrected damping is kept for reference.

- Static stiffness: least squares of ``1 / H(s) = k + c s + m s^2`` over the coherent
  low-frequency bins (``f_lo <= f <= static_fit_fraction * f_1``, the DC bin excluded: an impact
  FRF's DC bin is unusable). At ``a = 0`` this is the familiar ``1/H = k - m w^2 + j c w``.
- Modal fit: ``H(s) = sum_r [A_r / (s - p_r) + conj(A_r) / (s - conj(p_r))] + R`` over the band,
  the poles by nonlinear least squares with the residues and the upper residual ``R`` solved
  linearly (variable projection). Its modal sum ``1 / H(0)`` is a second static stiffness; the
  first mode gives the natural frequency, damping ratio and modal stiffness
  ``k_r = 1 / (-2 Re(A_r / p_r))`` (the inverse of the mode's static compliance, ``m_r w_r^2`` for
  a real mode).
- Minimum dynamic stiffness ``1 / max |H(j w)|`` in the band, from the fitted model when there is
  one (the measured peak is flattened by the window and by the frequency resolution), else from
  the data.
- 95 % interval of the static stiffness: percentile bootstrap over the accepted hits.

A peak force over a peak displacement is not a stiffness (0.6x to 2.7x of it, depending on the
tip) and nothing here computes one.

References: D. J. Ewins, "Modal Testing", 2nd ed., 2000, ch. 4; G. H. Golub, V. Pereyra,
"Separable nonlinear least squares", Inverse Problems 19 (2003) R1; B. Efron, R. Tibshirani,
"An Introduction to the Bootstrap", 1993, ch. 13.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import find_peaks

from analysis.frf import FRF, HitSpectra, average_frf
from rigsim.errors import AnalysisError


@dataclass(frozen=True)
class StiffnessSettings:
    band_Hz: tuple[float, float] = (5.0, 2000.0)
    estimator: str = "H1"
    coherence_min: float = 0.9
    static_fit_fraction: float = 0.4   # upper end of the static fit, fraction of the first mode
    min_static_bins: int = 4
    max_modes: int = 4
    n_bootstrap: int = 200
    seed: int = 0


@dataclass
class StaticFit:
    stiffness_N_per_m: float
    damping_N_s_per_m: float
    mass_kg: float
    band_Hz: tuple[float, float]
    n_bins: int


@dataclass
class Mode:
    natural_frequency_Hz: float
    damping_ratio: float
    damping_ratio_uncorrected: float   # as the windowed FRF shows it
    modal_stiffness_N_per_m: float
    residue: complex


@dataclass
class ModalFit:
    modes: list[Mode]
    residual_compliance_m_per_N: float
    static_stiffness_N_per_m: float    # modal sum 1 / H(0)
    relative_residual: float
    band_Hz: tuple[float, float]
    n_bins: int
    decay_rate_per_s: float

    def receptance(self, s: np.ndarray) -> np.ndarray:
        """The fitted model ``H(s)`` at Laplace variables ``s`` (true poles)."""
        s = np.asarray(s, dtype=complex)
        H = np.full(s.shape, self.residual_compliance_m_per_N, dtype=complex)
        for mode in self.modes:
            p = _pole(mode.natural_frequency_Hz, mode.damping_ratio)
            H += mode.residue / (s - p) + np.conj(mode.residue) / (s - np.conj(p))
        return H


@dataclass
class ImpactStiffness:
    """Everything the stiffness step found, with what it was computed from."""

    estimator: str
    band_Hz: tuple[float, float]
    n_hits: int
    decay_rate_per_s: float
    coherence_min: float | None
    static: StaticFit | None
    static_ci95_N_per_m: tuple[float, float] | None
    modal: ModalFit | None
    min_dynamic_stiffness_N_per_m: float | None
    frf: FRF = field(repr=False)
    warnings: list[str] = field(default_factory=list)

    @property
    def first_mode(self) -> Mode | None:
        return self.modal.modes[0] if self.modal and self.modal.modes else None


def _pole(natural_frequency_Hz: float, damping_ratio: float) -> complex:
    w_n = 2 * np.pi * natural_frequency_Hz
    return complex(-damping_ratio * w_n, w_n * np.sqrt(max(1.0 - damping_ratio ** 2, 0.0)))


def laplace_variable(frequencies_Hz: np.ndarray, decay_rate_per_s: float) -> np.ndarray:
    """``s = a + j w``: where the windowed FRF samples the structure's transfer function."""
    return decay_rate_per_s + 2j * np.pi * np.asarray(frequencies_Hz)


def fit_static_stiffness(frequencies_Hz: np.ndarray, H: np.ndarray, *, f_lo_Hz: float,
                         f_hi_Hz: float, decay_rate_per_s: float = 0.0,
                         usable: np.ndarray | None = None, min_bins: int = 4) -> StaticFit:
    """Least-squares ``1/H(s) = k + c s + m s^2`` over ``f_lo <= f <= f_hi`` (never the DC bin).

    ``usable`` masks bins (coherence). Raises AnalysisError with fewer than ``min_bins`` bins.
    """
    f = np.asarray(frequencies_Hz)
    pick = (f >= f_lo_Hz) & (f <= f_hi_Hz) & (f > 0) & np.isfinite(H) & (H != 0)
    if usable is not None:
        pick &= usable
    n = int(pick.sum())
    if n < min_bins:
        raise AnalysisError(f"only {n} coherent bins in {f_lo_Hz:g}-{f_hi_Hz:g} Hz for the static "
                            f"stiffness fit (need {min_bins}): longer blocks give finer bins")
    s = laplace_variable(f[pick], decay_rate_per_s)
    dynamic_stiffness = 1.0 / H[pick]
    basis = np.stack((np.ones_like(s), s, s ** 2), axis=1)
    A = np.concatenate((basis.real, basis.imag))
    b = np.concatenate((dynamic_stiffness.real, dynamic_stiffness.imag))
    scale = np.max(np.abs(A), axis=0)
    (k, c, m), *_ = np.linalg.lstsq(A / scale, b, rcond=None)
    k, c, m = k / scale[0], c / scale[1], m / scale[2]
    return StaticFit(stiffness_N_per_m=float(k), damping_N_s_per_m=float(c), mass_kg=float(m),
                     band_Hz=(float(f[pick][0]), float(f[pick][-1])), n_bins=n)


def _modal_basis(s: np.ndarray, poles: np.ndarray) -> np.ndarray:
    columns = []
    for p in poles:
        columns.append(1.0 / (s - p) + 1.0 / (s - np.conj(p)))
        columns.append(1j / (s - p) - 1j / (s - np.conj(p)))
    columns.append(np.ones_like(s))
    return np.stack(columns, axis=1)


def _solve_linear(s: np.ndarray, H: np.ndarray, poles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    basis = _modal_basis(s, poles)
    A = np.concatenate((basis.real, basis.imag))
    b = np.concatenate((H.real, H.imag))
    scale = np.max(np.abs(A), axis=0)
    coef, *_ = np.linalg.lstsq(A / scale, b, rcond=None)
    coef = coef / scale
    return coef, basis @ coef


def _initial_modes(f: np.ndarray, H: np.ndarray, max_modes: int) -> list[tuple[float, float]]:
    magnitude = np.abs(H)
    peaks, props = find_peaks(magnitude, prominence=0.05 * magnitude.max())
    if peaks.size == 0:
        peaks = np.array([int(np.argmax(magnitude))])
        props = {"prominences": np.array([magnitude.max()])}
    order = np.argsort(props["prominences"])[::-1][:max_modes]
    guesses = []
    for i in np.sort(peaks[order]):
        half = magnitude[i] / np.sqrt(2)
        lo = i
        while lo > 0 and magnitude[lo] > half:
            lo -= 1
        hi = i
        while hi < magnitude.size - 1 and magnitude[hi] > half:
            hi += 1
        zeta = np.clip((f[hi] - f[lo]) / (2 * f[i]), 0.002, 0.2)
        guesses.append((float(f[i]), float(zeta)))
    return guesses


def fit_modes(frequencies_Hz: np.ndarray, H: np.ndarray, *, band_Hz: tuple[float, float],
              decay_rate_per_s: float = 0.0, usable: np.ndarray | None = None,
              n_modes: int | None = None, max_modes: int = 4) -> ModalFit:
    """Rational (pole-residue) fit of the receptance over the band; see the module doc.

    ``n_modes=None`` takes one mode per clear peak of ``|H|`` (at most ``max_modes``).
    """
    f = np.asarray(frequencies_Hz)
    pick = (f >= band_Hz[0]) & (f <= band_Hz[1]) & (f > 0) & np.isfinite(H)
    if usable is not None:
        pick &= usable
    if pick.sum() < 8:
        raise AnalysisError(f"only {int(pick.sum())} usable bins in {band_Hz[0]:g}-{band_Hz[1]:g} Hz "
                            "for the modal fit")
    f_fit, H_fit = f[pick], H[pick]
    s = laplace_variable(f_fit, decay_rate_per_s)
    guesses = _initial_modes(f_fit, H_fit, max_modes if n_modes is None else n_modes)
    if n_modes is not None:
        guesses = guesses[:n_modes]
    # a measured peak sits where the windowed (more damped) FRF peaks: start from the measured
    # damping minus the window's share
    x0 = []
    for f_n, zeta in guesses:
        zeta_true = max(zeta - decay_rate_per_s / (2 * np.pi * f_n), 1e-3)
        x0 += [np.log(f_n), np.log(zeta_true)]
    norm = np.linalg.norm(H_fit)

    def poles_of(x: np.ndarray) -> np.ndarray:
        return np.array([_pole(np.exp(x[2 * r]), np.exp(x[2 * r + 1])) for r in range(len(x) // 2)])

    def residual(x: np.ndarray) -> np.ndarray:
        _, model = _solve_linear(s, H_fit, poles_of(x))
        d = (model - H_fit) / norm
        return np.concatenate((d.real, d.imag))

    solution = least_squares(residual, np.array(x0), method="lm", xtol=1e-12, ftol=1e-12)
    poles = poles_of(solution.x)
    coef, model = _solve_linear(s, H_fit, poles)
    modes = []
    for r, p in enumerate(poles):
        A = complex(coef[2 * r], coef[2 * r + 1])
        f_n = abs(p) / (2 * np.pi)
        zeta = -p.real / abs(p)
        p_measured = p - decay_rate_per_s
        compliance = -2.0 * (A / p).real
        modes.append(Mode(natural_frequency_Hz=float(f_n), damping_ratio=float(zeta),
                          damping_ratio_uncorrected=float(-p_measured.real / abs(p_measured)),
                          modal_stiffness_N_per_m=float(1.0 / compliance) if compliance != 0
                          else float("inf"), residue=A))
    modes.sort(key=lambda m: m.natural_frequency_Hz)
    fit = ModalFit(modes=modes, residual_compliance_m_per_N=float(coef[-1]),
                   static_stiffness_N_per_m=float("nan"),
                   relative_residual=float(np.linalg.norm(model - H_fit) / norm),
                   band_Hz=(float(f_fit[0]), float(f_fit[-1])), n_bins=int(pick.sum()),
                   decay_rate_per_s=decay_rate_per_s)
    static_compliance = fit.receptance(np.array([0.0]))[0].real
    fit.static_stiffness_N_per_m = float(1.0 / static_compliance) if static_compliance else float("inf")
    return fit


def min_dynamic_stiffness(frequencies_Hz: np.ndarray, H: np.ndarray, band_Hz: tuple[float, float],
                          model: ModalFit | None = None) -> float:
    """``1 / max |H(j w)|`` in the band: from the model on a fine grid when given, else the data."""
    if model is not None:
        lo, hi = max(band_Hz[0], 1e-3), band_Hz[1]
        grid = [np.linspace(lo, hi, 4001)]
        for mode in model.modes:  # resolve each peak to 1e-4 of its half-power width
            width = 2 * mode.damping_ratio * mode.natural_frequency_Hz
            grid.append(mode.natural_frequency_Hz + np.linspace(-width, width, 2001))
        f = np.concatenate(grid)
        f = f[(f >= lo) & (f <= hi)]
        return float(1.0 / np.max(np.abs(model.receptance(2j * np.pi * f))))
    f = np.asarray(frequencies_Hz)
    inside = (f >= band_Hz[0]) & (f <= band_Hz[1]) & np.isfinite(H)
    if not inside.any():
        raise AnalysisError(f"no FRF bins in {band_Hz[0]:g}-{band_Hz[1]:g} Hz")
    return float(1.0 / np.max(np.abs(H[inside])))


def bootstrap_static_stiffness(spectra: HitSpectra, hits: np.ndarray, settings: StiffnessSettings,
                               *, f_lo_Hz: float, f_hi_Hz: float, decay_rate_per_s: float,
                               usable: np.ndarray | None = None,
                               rng: np.random.Generator | None = None) -> tuple[float, float]:
    """Percentile 95 % interval of the static stiffness, resampling the given hits."""
    rng = np.random.default_rng(settings.seed) if rng is None else rng
    hits = np.asarray(hits)
    values = np.empty(settings.n_bootstrap)
    for b in range(settings.n_bootstrap):
        sample = hits[rng.integers(0, hits.size, hits.size)]
        frf_b = average_frf(spectra, sample)
        values[b] = fit_static_stiffness(
            frf_b.frequencies_Hz, frf_b.estimate(settings.estimator), f_lo_Hz=f_lo_Hz,
            f_hi_Hz=f_hi_Hz, decay_rate_per_s=decay_rate_per_s, usable=usable, min_bins=1,
        ).stiffness_N_per_m
    lo, hi = np.percentile(values, [2.5, 97.5])
    return float(lo), float(hi)


def impact_stiffness(spectra: HitSpectra, accepted: np.ndarray, *, decay_rate_per_s: float,
                     settings: StiffnessSettings = StiffnessSettings()) -> ImpactStiffness:
    """All stiffness figures of one impact run from its hits' spectra.

    ``accepted`` is a boolean mask (or index array) of the hits to average. What cannot be
    computed is ``None`` with a line in ``warnings``.
    """
    idx = np.flatnonzero(accepted) if np.asarray(accepted).dtype == bool else np.asarray(accepted)
    if idx.size == 0:
        raise AnalysisError("no accepted hits: nothing to average")
    band = (float(settings.band_Hz[0]), float(min(settings.band_Hz[1], spectra.frequencies_Hz[-1])))
    averaged = average_frf(spectra, idx)
    H = averaged.estimate(settings.estimator)
    f = averaged.frequencies_Hz
    warnings: list[str] = []
    in_band = (f >= band[0]) & (f <= band[1]) & (f > 0)
    coherent = averaged.coherence >= settings.coherence_min
    coherence_min = float(np.nanmin(averaged.coherence[in_band])) if in_band.any() else None
    if idx.size == 1:
        warnings.append("one hit only: coherence is 1 by construction and says nothing")

    modal = None
    try:
        modal = fit_modes(f, H, band_Hz=band, decay_rate_per_s=decay_rate_per_s,
                          usable=coherent, max_modes=settings.max_modes)
        if not (band[0] <= modal.modes[0].natural_frequency_Hz <= band[1]):
            warnings.append(f"modal fit: first mode at {modal.modes[0].natural_frequency_Hz:.1f} Hz "
                            "lies outside the band; not reported")
            modal = None
    except (AnalysisError, np.linalg.LinAlgError, ValueError) as exc:
        warnings.append(f"modal fit failed: {exc}")

    if modal is not None:
        f_first = modal.modes[0].natural_frequency_Hz
    else:
        f_first = float(f[in_band][np.argmax(np.abs(np.where(np.isfinite(H[in_band]), H[in_band], 0)))])
    f_hi = settings.static_fit_fraction * f_first
    static, ci = None, None
    try:
        static = fit_static_stiffness(f, H, f_lo_Hz=band[0], f_hi_Hz=f_hi,
                                      decay_rate_per_s=decay_rate_per_s, usable=coherent,
                                      min_bins=settings.min_static_bins)
        if idx.size >= 2 and settings.n_bootstrap > 0:
            ci = bootstrap_static_stiffness(spectra, idx, settings, f_lo_Hz=band[0], f_hi_Hz=f_hi,
                                            decay_rate_per_s=decay_rate_per_s, usable=coherent)
        elif idx.size < 2:
            warnings.append("static stiffness interval: needs at least 2 accepted hits")
    except AnalysisError as exc:
        warnings.append(f"static stiffness: {exc}")

    try:
        k_min = min_dynamic_stiffness(f, H, band, modal)
        if modal is None and decay_rate_per_s > 0:
            warnings.append("minimum dynamic stiffness taken from the windowed data (no modal fit): "
                            "biased high by the exponential window")
    except AnalysisError as exc:
        k_min = None
        warnings.append(f"minimum dynamic stiffness: {exc}")
    return ImpactStiffness(estimator=settings.estimator, band_Hz=band, n_hits=int(idx.size),
                           decay_rate_per_s=decay_rate_per_s, coherence_min=coherence_min,
                           static=static, static_ci95_N_per_m=ci, modal=modal,
                           min_dynamic_stiffness_N_per_m=k_min, frf=averaged, warnings=warnings)

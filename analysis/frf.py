"""Frequency response functions from hit blocks: H1, H2 and the ordinary coherence.

Conventions
-----------
- Fourier transform ``X(f) = sum_n x[n] exp(-j 2 pi f n / fs) / fs`` (numpy's sign, scaled by the
  sampling interval so that it approximates the continuous transform of a transient).
- Cross spectrum ``G_fx = mean over hits of conj(F) X`` (``G_xf = conj(G_fx)``), auto spectra
  ``G_ff = mean |F|^2``, ``G_xx = mean |X|^2`` -- energy spectra of transients, in unit^2 s^2.
  No stationary window correction is applied: for transients there is none.
- ``H1 = G_fx / G_ff`` (default, unbiased by response noise), ``H2 = G_xx / G_xf`` (unbiased by
  force noise), coherence ``gamma^2 = |G_fx|^2 / (G_ff G_xx) = H1 / H2``.
- The FRF is always returned as receptance (m/N): an acceleration response is divided by
  ``(j w)^2 = -w^2``, a velocity response by ``j w``; their DC bin is NaN. With this sign
  convention the driving-point receptance of a positive stiffness has ``Im H < 0`` around every
  resonance (``H = 1 / (k - m w^2 + j c w)``).

References: J. S. Bendat, A. G. Piersol, "Random Data", 4th ed., Wiley 2010, ch. 6 and 9;
ISO 7626-1:2011.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.fft

from rigsim.errors import AnalysisError

#: Response quantities and their receptance conversion power of j w.
QUANTITY_POWER = {"displacement": 0, "velocity": 1, "acceleration": 2}
ROLE_QUANTITY = {"displacement": "displacement", "acceleration": "acceleration",
                 "velocity": "velocity"}


@dataclass
class HitSpectra:
    """Per-hit spectra of windowed blocks (rows: hits) and their frequency axis."""

    frequencies_Hz: np.ndarray
    force: np.ndarray = field(repr=False)      # (n_hits, n_freq) complex, N s
    response: np.ndarray = field(repr=False)   # (n_hits, n_freq) complex, unit s
    response_quantity: str = "displacement"


@dataclass
class FRF:
    """Averaged FRF estimates over ``n_averages`` hits, receptance in m/N."""

    frequencies_Hz: np.ndarray
    H1: np.ndarray
    H2: np.ndarray
    coherence: np.ndarray
    G_ff: np.ndarray
    G_xx: np.ndarray
    G_fx: np.ndarray
    n_averages: int
    response_quantity: str

    def estimate(self, estimator: str = "H1") -> np.ndarray:
        """The chosen estimator, ``"H1"`` or ``"H2"``."""
        if estimator == "H1":
            return self.H1
        if estimator == "H2":
            return self.H2
        raise AnalysisError(f"unknown FRF estimator {estimator!r}: use H1 or H2")


def hit_spectra(force_blocks: np.ndarray, response_blocks: np.ndarray, sample_rate_Hz: float,
                response_quantity: str = "displacement", n_fft: int | None = None) -> HitSpectra:
    """Fourier transforms (scaled by 1/fs) of ``(n_hits, n)`` force and response blocks."""
    force_blocks = np.atleast_2d(np.asarray(force_blocks, dtype=np.float64))
    response_blocks = np.atleast_2d(np.asarray(response_blocks, dtype=np.float64))
    if force_blocks.shape != response_blocks.shape:
        raise AnalysisError(f"force blocks {force_blocks.shape} and response blocks "
                            f"{response_blocks.shape} differ in shape")
    if response_quantity not in QUANTITY_POWER:
        raise AnalysisError(f"unknown response quantity {response_quantity!r}: use one of "
                            f"{', '.join(QUANTITY_POWER)}")
    n = force_blocks.shape[1] if n_fft is None else int(n_fft)
    both = scipy.fft.rfft(np.stack((force_blocks, response_blocks)), n=n, axis=-1)
    both /= sample_rate_Hz
    return HitSpectra(frequencies_Hz=np.fft.rfftfreq(n, 1.0 / sample_rate_Hz), force=both[0],
                      response=both[1], response_quantity=response_quantity)


def receptance_factor(frequencies_Hz: np.ndarray, response_quantity: str) -> np.ndarray:
    """Factor turning an FRF of the given response quantity into receptance: ``(j w)^-p``."""
    power = QUANTITY_POWER[response_quantity]
    if power == 0:
        return np.ones(frequencies_Hz.size, dtype=complex)
    jw = 2j * np.pi * frequencies_Hz
    with np.errstate(divide="ignore", invalid="ignore"):
        factor = 1.0 / jw ** power
    factor[frequencies_Hz == 0] = np.nan
    return factor


def average_frf(spectra: HitSpectra, hits: np.ndarray | None = None) -> FRF:
    """H1, H2 and coherence averaged over the hits ``hits`` (indices or mask; all by default).

    An index may repeat (bootstrap resampling).
    """
    F = spectra.force if hits is None else spectra.force[hits]
    X = spectra.response if hits is None else spectra.response[hits]
    if F.shape[0] == 0:
        raise AnalysisError("no accepted hits to average")
    G_ff = np.mean(F.real ** 2 + F.imag ** 2, axis=0)
    G_xx = np.mean(X.real ** 2 + X.imag ** 2, axis=0)
    G_fx = np.mean(np.conj(F) * X, axis=0)
    factor = receptance_factor(spectra.frequencies_Hz, spectra.response_quantity)
    with np.errstate(divide="ignore", invalid="ignore"):
        H1 = G_fx / G_ff * factor
        H2 = G_xx / np.conj(G_fx) * factor
        coherence = (G_fx.real ** 2 + G_fx.imag ** 2) / (G_ff * G_xx)
    return FRF(frequencies_Hz=spectra.frequencies_Hz, H1=H1, H2=H2, coherence=coherence,
               G_ff=G_ff, G_xx=G_xx, G_fx=G_fx, n_averages=int(F.shape[0]),
               response_quantity=spectra.response_quantity)


def frf(force_blocks: np.ndarray, response_blocks: np.ndarray, sample_rate_Hz: float,
        response_quantity: str = "displacement") -> FRF:
    """H1, H2 and coherence (receptance) from ``(n_hits, n)`` windowed force and response blocks.

    A scipy.signal-like one-call form of :func:`hit_spectra` followed by :func:`average_frf`.
    """
    return average_frf(hit_spectra(force_blocks, response_blocks, sample_rate_Hz,
                                   response_quantity))

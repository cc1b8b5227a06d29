"""Vibration metrics of long records, computed in one pass over chunks straight from the file.

For each signal: RMS and true peak-to-peak over the whole run after removing the mean (``max -
min``, not ``2 sqrt(2) RMS``), the one-sided Welch power spectral density, the 1x (shaft speed)
amplitude and phase, and for accelerations the band-limited velocity RMS (default 10-1000 Hz,
ISO 20816-1) integrated in the frequency domain, with an optional zone from user-supplied
boundaries. Memory does not grow with the record: every accumulator holds O(nperseg) numbers.

Conventions
-----------
- Mean and RMS by Chan's pairwise merge of (count, mean, sum of squared deviations) per chunk:
  exact mean removal in one pass, no cancellation (Chan, Golub, LeVeque, Am. Stat. 37 (1983) 242).
- Welch PSD as ``scipy.signal.welch`` (Hann, 50 % overlap -- none for records of 256 segments or
  more --, constant detrend per segment, ``density`` scaling, one-sided), in unit^2/Hz; segments
  run across chunk boundaries.
- Velocity RMS: ``v_rms^2 = sum G_aa(f) / (2 pi f)^2 df`` over the bins inside the band
  (ISO 20816-1:2016, 10-1000 Hz for machines above 600 rpm).
- 1x: amplitude ``sqrt(2 sum G df)`` over +-3 bins around ``speed_rpm / 60`` (robust to a small
  speed error); phase of ``sum x e^{-j 2 pi f_1x t_s}`` over the run, i.e. ``x ~ A cos(2 pi f_1x
  t_s + phase)`` with ``t_s`` session time -- comparable between signals of one run.

References: P. D. Welch, IEEE Trans. Audio Electroacoust. 15 (1967) 70-73; ISO 20816-1:2016.
"""
from __future__ import annotations

import functools
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np
import scipy.fft

from rigsim.errors import AnalysisError


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """Inner product in a plain C loop: a threaded BLAS ``dot`` was up to 50x slower on a loaded
    two-core machine (thread spin-waiting), and a 1-D product gains nothing from threads."""
    return float(np.einsum("i,i->", a, b))


@dataclass
class RunningMoments:
    """Count, mean, sum of squared deviations, minimum and maximum of a stream (float64).

    Each chunk is taken relative to a reference (the stream's first sample), so that its sums
    of ``d = x - reference`` carry no large offset, then merged by Chan's formula.
    """

    n: int = 0
    mean: float = 0.0
    m2: float = 0.0
    minimum: float = np.inf
    maximum: float = -np.inf
    reference: float | None = None

    def update(self, x: np.ndarray) -> np.ndarray:
        """Merge a chunk (any float dtype); returns ``x - reference`` in float64 for reuse."""
        if x.size == 0:
            return np.zeros(0)
        if self.reference is None:
            self.reference = float(x[0])
        d = np.subtract(x, self.reference, dtype=np.float64)
        n_b = d.size
        s1 = float(d.sum())
        m2_b = max(_dot(d, d) - s1 * s1 / n_b, 0.0)
        mean_b = self.reference + s1 / n_b
        n = self.n + n_b
        delta = mean_b - self.mean
        self.mean += delta * n_b / n
        self.m2 += m2_b + delta * delta * self.n * n_b / n
        self.n = n
        self.minimum = min(self.minimum, float(x.min()))
        self.maximum = max(self.maximum, float(x.max()))
        return d

    @property
    def rms(self) -> float:
        """RMS after removing the mean (the population standard deviation)."""
        return float(np.sqrt(self.m2 / self.n)) if self.n else float("nan")

    @property
    def peak_to_peak(self) -> float:
        return self.maximum - self.minimum if self.n else float("nan")


class WelchAccumulator:
    """``scipy.signal.welch`` (periodic Hann, constant detrend, density, one-sided) fed chunk by
    chunk, with 50 % overlap or none.

    Speed without a change of result: a float32 record is transformed in single precision (the
    power is summed in float64), and the per-segment mean is removed in the frequency domain --
    ``FFT(w (x - m)) = FFT(w x) - m FFT(w)``, where the periodic Hann window's transform has two
    nonzero bins of the one-sided spectrum -- from sums over half segments (one pass, not two).
    """

    def __init__(self, sample_rate_Hz: float, nperseg: int, overlap: float = 0.5) -> None:
        self.sample_rate_Hz = float(sample_rate_Hz)
        self.nperseg = int(nperseg)
        if self.nperseg % 2:
            raise AnalysisError(f"Welch segment length {nperseg} must be even")
        if overlap not in (0.0, 0.5):
            raise AnalysisError(f"Welch overlap {overlap}: use 0 or 0.5")
        self.step = self.nperseg // 2 if overlap else self.nperseg
        self.window = _hann(self.nperseg)
        window_spectrum = np.fft.rfft(self.window)
        significant = np.flatnonzero(np.abs(window_spectrum) > 1e-9 * abs(window_spectrum[0]))
        self._mean_spectrum = window_spectrum[:significant.max() + 1]
        self._tail = np.zeros(0)
        self._power = np.zeros(self.nperseg // 2 + 1)
        self.n_segments = 0

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x)
        dtype = np.float32 if x.dtype == np.float32 else np.float64
        data = x.astype(dtype, copy=False) if self._tail.size == 0 else np.concatenate(
            (self._tail.astype(dtype, copy=False), x.astype(dtype, copy=False)))
        N, step = self.nperseg, self.step
        if data.size < N:
            self._tail = data
            return
        n_seg = (data.size - N) // step + 1
        pieces = data[:(n_seg - 1) * step + N].reshape(-1, step).sum(axis=1, dtype=np.float64)
        if step == N:
            seg_mean = pieces / N
            segments = data[:n_seg * N].reshape(n_seg, N)
        else:
            seg_mean = (pieces[:-1] + pieces[1:]) / N
            segments = np.lib.stride_tricks.sliding_window_view(data, N)[::step][:n_seg]
        spectra = scipy.fft.rfft(segments * self.window.astype(dtype), axis=1)
        nb = self._mean_spectrum.size
        spectra[:, :nb] -= (seg_mean[:, None] * self._mean_spectrum).astype(spectra.dtype)
        self._power += (spectra.real ** 2 + spectra.imag ** 2).sum(axis=0, dtype=np.float64)
        self.n_segments += n_seg
        self._tail = data[n_seg * step:].copy()

    def psd(self) -> tuple[np.ndarray, np.ndarray]:
        """``(frequencies_Hz, G)``, one-sided density in unit^2/Hz."""
        if self.n_segments == 0:
            raise AnalysisError(f"record shorter than one spectrum segment ({self.nperseg} samples)")
        scale = 1.0 / (self.sample_rate_Hz * np.sum(self.window ** 2))
        G = self._power / self.n_segments * scale
        G[1:] *= 2.0
        G[-1] /= 2.0   # nperseg is even: the Nyquist bin has no mirror
        return np.fft.rfftfreq(self.nperseg, 1.0 / self.sample_rate_Hz), G


def _hann(n: int) -> np.ndarray:
    """The periodic Hann window scipy.signal.welch uses."""
    return 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)


class Demodulator:
    """``sum x[n] exp(-j 2 pi f (t_first + n / fs))`` over a stream, in float64.

    The phasor of a chunk is the chunk's start phase (from the sample count, reduced modulo one
    cycle) times a table of the within-chunk phases built once for the longest chunk seen.
    """

    def __init__(self, frequency_Hz: float, sample_rate_Hz: float, t_first_s: float) -> None:
        self.frequency_Hz = frequency_Hz
        self.sample_rate_Hz = sample_rate_Hz
        self.t_first_s = t_first_s
        self.total = 0j
        self.n = 0
        self._table = np.zeros((2, 0))

    def update(self, x: np.ndarray) -> None:
        if self._table.shape[1] < x.size:
            self._table = _phase_table(self.frequency_Hz, self.sample_rate_Hz, x.size)
        f, fs = self.frequency_Hz, self.sample_rate_Hz
        cycles = (f * self.t_first_s + f * self.n / fs) % 1.0   # float64: 1e-9 cycle over days
        start = np.exp(-2j * np.pi * cycles)
        x = np.asarray(x, dtype=np.float64)
        re, im = np.einsum("ij,j->i", self._table[:, :x.size], x)
        self.total += complex(start * complex(re, im))
        self.n += x.size


@functools.lru_cache(maxsize=4)
def _phase_table(frequency_Hz: float, sample_rate_Hz: float, n: int) -> np.ndarray:
    """``[cos, -sin](2 pi f k / fs)`` for ``k < n`` (read-only; shared by a run's signals)."""
    k = np.arange(n, dtype=np.float64)
    phase = 2 * np.pi * ((frequency_Hz * k / sample_rate_Hz) % 1.0)
    table = np.stack((np.cos(phase), -np.sin(phase)))
    table.flags.writeable = False
    return table


@dataclass
class SignalVibration:
    """Vibration metrics of one signal over one run."""

    n_samples: int
    mean: float
    rms: float
    peak_to_peak: float
    frequencies_Hz: np.ndarray = field(repr=False)
    psd: np.ndarray = field(repr=False)             # unit^2/Hz
    one_x_frequency_Hz: float | None = None
    one_x_amplitude: float | None = None
    one_x_phase_deg: float | None = None
    velocity_rms_m_per_s: float | None = None      # accelerations only
    velocity_band_Hz: tuple[float, float] | None = None
    velocity_zone: str | None = None
    warnings: list[str] = field(default_factory=list)


#: records of at least this many segments are averaged without overlap (see vibration_metrics)
LONG_RECORD_SEGMENTS = 256


def default_nperseg(sample_rate_Hz: float, n_samples: int, resolution_Hz: float = 2.0) -> int:
    """A power of two giving at most ``resolution_Hz`` bins, but no longer than the record."""
    want = 2 ** int(np.ceil(np.log2(max(sample_rate_Hz / resolution_Hz, 16))))
    have = 2 ** int(np.floor(np.log2(max(n_samples, 16))))
    return int(min(want, have))


def velocity_rms(frequencies_Hz: np.ndarray, acceleration_psd: np.ndarray,
                 band_Hz: tuple[float, float] = (10.0, 1000.0)) -> float:
    """Band-limited velocity RMS (m/s) from an acceleration PSD ((m/s^2)^2/Hz), by
    ``v_rms^2 = sum G_aa / (2 pi f)^2 df`` over the bins inside the band (ISO 20816-1)."""
    f = np.asarray(frequencies_Hz)
    inside = (f >= band_Hz[0]) & (f <= band_Hz[1]) & (f > 0)
    if not inside.any():
        raise AnalysisError(f"no spectrum bins in the velocity band {band_Hz[0]:g}-{band_Hz[1]:g} Hz")
    df = f[1] - f[0]
    return float(np.sqrt(np.sum(acceleration_psd[inside] / (2 * np.pi * f[inside]) ** 2) * df))


def zone(value_m_per_s: float, boundaries_m_per_s: tuple[float, float, float]) -> str:
    """ISO 20816 evaluation zone A-D from the user's A/B, B/C, C/D boundaries (m/s)."""
    ab, bc, cd = boundaries_m_per_s
    if not ab < bc < cd:
        raise AnalysisError(f"zone boundaries must increase: got {boundaries_m_per_s}")
    return "A" if value_m_per_s < ab else "B" if value_m_per_s < bc else "C" if value_m_per_s < cd else "D"


def vibration_metrics(chunks: Iterable[np.ndarray], sample_rate_Hz: float, *, n_samples: int,
                      quantity: str, t_first_s: float = 0.0, speed_rpm: float = 0.0,
                      velocity_band_Hz: tuple[float, float] = (10.0, 1000.0),
                      zone_boundaries_m_per_s: tuple[float, float, float] | None = None,
                      nperseg: int | None = None, overlap: float | None = None,
                      callback=None) -> SignalVibration:
    """All metrics of one signal from its chunks, in one pass (see the module doc).

    ``chunks`` yields 1-D arrays in order (e.g. ``(x for _, x in sig.iter_chunks(n))``);
    ``n_samples`` is the record's length (it fixes the segment length before reading).
    ``quantity`` is the signal's role: ``"acceleration"`` adds the velocity RMS.
    ``overlap`` of the Welch segments: ``None`` takes 50 % for records shorter than 256
    segments and none for longer ones, where overlap would double the transform work for a
    variance gain nobody can see over hundreds of averages (and does not change the expected
    PSD, hence the velocity RMS). ``callback(fraction_done, message)`` is called after every chunk.
    """
    if n_samples < 2:
        raise AnalysisError(f"record of {n_samples} samples: nothing to analyse")
    nperseg = default_nperseg(sample_rate_Hz, n_samples) if nperseg is None else int(nperseg)
    if overlap is None:
        overlap = 0.5 if n_samples < LONG_RECORD_SEGMENTS * nperseg else 0.0
    moments = RunningMoments()
    welch = WelchAccumulator(sample_rate_Hz, nperseg, overlap)
    f_1x = speed_rpm / 60.0 if speed_rpm and speed_rpm > 0 else None
    demod = Demodulator(f_1x, sample_rate_Hz, t_first_s) if f_1x else None
    for x in chunks:
        x = np.asarray(x)
        d = moments.update(x)    # x - reference, float64
        welch.update(x)          # float32 records are transformed in single precision
        if demod is not None:
            demod.update(d)
        if callback is not None:
            callback(min(moments.n / n_samples, 1.0), "")
    freqs, G = welch.psd()
    result = SignalVibration(n_samples=moments.n, mean=moments.mean, rms=moments.rms,
                             peak_to_peak=moments.peak_to_peak, frequencies_Hz=freqs, psd=G)
    if demod is not None:
        result.one_x_frequency_Hz = f_1x
        df = freqs[1] - freqs[0]
        near = np.abs(freqs - f_1x) <= 3 * df
        result.one_x_amplitude = float(np.sqrt(2.0 * np.sum(G[near]) * df))
        # the demodulator saw x - reference; the mean is removed too (it leaks into a low 1x)
        correction = (moments.mean - moments.reference) * _geometric_sum(
            f_1x, sample_rate_Hz, t_first_s, moments.n)
        result.one_x_phase_deg = float(np.degrees(np.angle(demod.total - correction)))
        if f_1x > freqs[-1]:
            result.warnings.append(f"1x at {f_1x:g} Hz lies above the Nyquist frequency")
            result.one_x_amplitude = result.one_x_phase_deg = None
    if quantity == "acceleration":
        band = (velocity_band_Hz[0], min(velocity_band_Hz[1], freqs[-1]))
        result.velocity_band_Hz = (float(velocity_band_Hz[0]), float(velocity_band_Hz[1]))
        if band[1] < velocity_band_Hz[1]:
            result.warnings.append(f"velocity band cut at the Nyquist frequency {freqs[-1]:g} Hz")
        if velocity_band_Hz[0] < 2 * (freqs[1] - freqs[0]):
            result.warnings.append(f"velocity band starts within two bins ({freqs[1]:.3g} Hz) of DC")
        result.velocity_rms_m_per_s = velocity_rms(freqs, G, band)
        if zone_boundaries_m_per_s is not None:
            result.velocity_zone = zone(result.velocity_rms_m_per_s, zone_boundaries_m_per_s)
    return result


def _geometric_sum(frequency_Hz: float, sample_rate_Hz: float, t_first_s: float, n: int) -> complex:
    """``sum_{k<n} exp(-j 2 pi f (t_first + k / fs))`` in closed form."""
    z = np.exp(-2j * np.pi * frequency_Hz / sample_rate_Hz)
    start = np.exp(-2j * np.pi * ((frequency_Hz * t_first_s) % 1.0))
    if abs(1 - z) < 1e-15:
        return complex(start * n)
    return complex(start * (1 - z ** n) / (1 - z))


def vibration_metrics_array(x: np.ndarray, sample_rate_Hz: float, **kwargs) -> SignalVibration:
    """:func:`vibration_metrics` of an in-memory record."""
    x = np.asarray(x)
    return vibration_metrics([x], sample_rate_Hz, n_samples=x.size, **kwargs)


def defect_lines(bearing: str, speed_rpm: float) -> tuple[dict[str, float] | None, str | None]:
    """The bearing's defect frequencies (Hz) at the speed from ``rigsim.bearing``, or
    ``(None, why)`` when the geometry or the bearing model is not available."""
    if not speed_rpm or speed_rpm <= 0:
        return None, "standstill: no bearing defect lines"
    try:
        from rigsim.bearing import defect_frequencies, preset
    except ImportError:
        return None, "bearing defect lines not computed: rigsim.bearing is not available"
    from rigsim.errors import RigError
    try:
        lines = defect_frequencies(preset(bearing), speed_rpm)
    except RigError as exc:
        return None, f"bearing defect lines not computed: {exc}"
    return {k: float(np.asarray(v)) for k, v in lines.items()}, None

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

Precision and speed
-------------------
The stream is cut into blocks of ``BLOCK`` samples (whole Welch steps of the record) and each
block is visited once in the record's own precision: a float32 record stays float32 (its sums
run over rows of ``ROW`` samples in single precision, then in float64), a float64 record stays
float64. Per block: ``d = x - x[0]``; one matrix product of ``d``'s rows with ``[1, cos, -sin]``
gives the row sums (moments, Welch segment means) and the 1x demodulation; ``sum d^2`` per row;
minimum and maximum of ``x`` (exact); the Welch segments windowed into a reused buffer and
transformed there, in place, in one 2-D call; their power summed in groups of 8 segments. A
float32 record agrees with float64 numpy/scipy to about 1e-7 (tested: RMS to 1e-6, PSD to 1e-5
of its peak, 1x phase to 1e-4 degree); the velocity RMS reuses the Welch PSD (no second
transform: it is its definition).

Where the install built it, a compiled kernel (``analysis/_kernels.cpp``) does a whole block
of whole segments in one call without the GIL, four segments at a time from the row sums to
the power, with pocketfft's real FFT (the code behind ``scipy.fft``, vendored) on the four at
once (see :meth:`WelchAccumulator.update_compiled`); it agrees with the numpy pass to float32
rounding (tested both ways). ``BEARING_RIG_NO_KERNEL=1`` in the environment chooses numpy.

References: P. D. Welch, IEEE Trans. Audio Electroacoust. 15 (1967) 70-73; ISO 20816-1:2016.
"""
from __future__ import annotations

import cmath
import functools
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np
import scipy.fftpack

from rigsim.errors import AnalysisError

#: the compiled Welch pass (``analysis/_kernels.cpp``; setup.py builds it where a C++ compiler
#: is at hand); without it, or with BEARING_RIG_NO_KERNEL=1 in the environment, numpy does the same
try:
    from analysis import _kernels
except ImportError:   # pragma: no cover - depends on the install
    _kernels = None
if os.environ.get("BEARING_RIG_NO_KERNEL", "") not in ("", "0"):
    _kernels = None

#: samples of a row: sums of a float32 record are taken over rows in single precision (error
#: at most ~ROW eps32 = 8e-6 of the deviations' scale, typically 1e-7), then in float64
ROW = 128
#: samples of a block of the one pass (2 MB float32; blocks start at whole Welch steps of the
#: record): large enough that the ~30 numpy calls per block -- each a release and re-take of
#: the GIL, contended when two signals run in threads -- cost little per sample (measured, two
#: threads, buffers reused: 8.3 ns/sample CPU at 2^17, 6.6 at 2^19 and 2^20, 7.2 at 2^21)
BLOCK = 1 << 19


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    """Inner product in a plain C loop: a threaded BLAS ``dot`` was up to 50x slower on a loaded
    two-core machine (thread spin-waiting), and a 1-D product gains nothing from threads."""
    return float(np.einsum("i,i->", a, b))


def _working_dtype(x: np.ndarray) -> type:
    """float32 records are processed in single precision (their sums in float64), others in float64."""
    return np.float32 if x.dtype == np.float32 else np.float64


#: rows of one BLAS product in :func:`_row_products`: OpenBLAS runs a product of 2048 x 128 x 3
#: single-threaded and one of 4096 rows on all cores, whose threads then spin against the other
#: signal's thread (measured without OPENBLAS_NUM_THREADS=1: twice the CPU time)
ROWS_PER_PRODUCT = 2048


def _row_products(d: np.ndarray, table: np.ndarray) -> np.ndarray:
    """The whole rows of ``ROW`` samples of ``d`` times ``table`` (``ROW x k``, d's dtype):
    ``(n_rows, k)``. One matrix product (per ``ROWS_PER_PRODUCT`` rows, each single-threaded)
    does the row sums and the 1x demodulation in one pass."""
    n_rows = d.size // ROW
    rows = d[:n_rows * ROW].reshape(n_rows, ROW)
    if n_rows <= ROWS_PER_PRODUCT:
        return rows @ table
    out = np.empty((n_rows, table.shape[1]), np.result_type(d, table))
    for a in range(0, n_rows, ROWS_PER_PRODUCT):
        np.matmul(rows[a:a + ROWS_PER_PRODUCT], table, out=out[a:a + ROWS_PER_PRODUCT])
    return out


@functools.lru_cache(maxsize=8)
def _ones_column(dtype: type) -> np.ndarray:
    return np.ones((ROW, 1), dtype)


def _sums(d: np.ndarray, row_sums: np.ndarray) -> tuple[float, float]:
    """``(sum d, sum d^2)`` in float64 from the row sums of ``d`` (its whole rows) and the rest."""
    whole = row_sums.size * ROW
    rows = d[:whole].reshape(-1, ROW)
    s1 = float(np.add.reduce(row_sums, dtype=np.float64))
    s2 = float(np.add.reduce(np.einsum("ij,ij->i", rows, rows), dtype=np.float64))
    if whole < d.size:
        rest = d[whole:].astype(np.float64)
        s1, s2 = s1 + float(rest.sum()), s2 + _dot(rest, rest)
    return s1, s2


@dataclass
class RunningMoments:
    """Count, mean, sum of squared deviations, minimum and maximum of a stream.

    Each chunk is taken relative to a reference (the stream's first sample), so that its sums
    of ``d = x - reference`` carry no large offset, then merged by Chan's formula. A float32
    record's ``d`` stays float32 -- the difference of two float32 numbers within a factor two
    of each other is exact (Sterbenz), otherwise rounded to eps32 of ``d`` itself -- and its
    sums run over rows of ``ROW`` samples in single precision, then in float64.
    """

    n: int = 0
    mean: float = 0.0
    m2: float = 0.0
    minimum: float = np.inf
    maximum: float = -np.inf
    reference: float | None = None

    def deviations(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``x - reference`` in the record's working precision (the first call sets the
        reference), into ``out`` if given (of that precision and x's size)."""
        if self.reference is None:
            self.reference = float(x[0])
        dtype = _working_dtype(x)
        return np.subtract(x, dtype(self.reference), dtype=dtype, out=out)

    def merge(self, n_b: int, sum_d: float, sum_d2: float, minimum: float, maximum: float) -> None:
        """Merge a chunk of ``n_b`` samples from its sums of ``d`` and ``d^2``, minimum and maximum."""
        if n_b == 0:
            return
        m2_b = max(sum_d2 - sum_d * sum_d / n_b, 0.0)
        mean_b = self.reference + sum_d / n_b
        n = self.n + n_b
        delta = mean_b - self.mean
        self.mean += delta * n_b / n
        self.m2 += m2_b + delta * delta * self.n * n_b / n
        self.n = n
        self.minimum = float(np.minimum(self.minimum, minimum))   # NaN propagates, as in numpy
        self.maximum = float(np.maximum(self.maximum, maximum))

    def update(self, x: np.ndarray) -> np.ndarray:
        """Merge a chunk; returns ``x - reference`` (working precision) for reuse."""
        x = np.asarray(x)
        if x.size == 0:
            return np.zeros(0)
        d = self.deviations(x)
        row_sums = _row_products(d, _ones_column(d.dtype))[:, 0]
        self.merge(d.size, *_sums(d, row_sums), float(np.minimum.reduce(x)),
                   float(np.maximum.reduce(x)))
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
    power of groups of 8 segments is summed in single precision, then in float64), all segments
    of a chunk in one 2-D transform, and the per-segment mean is removed in the frequency domain
    -- ``FFT(w (x - m)) = FFT(w x) - m FFT(w)``, where the periodic Hann window's transform has
    two nonzero bins of the one-sided spectrum -- from sums over steps (half segments or
    segments), which a caller that has them already passes in (``piece_sums``). The transform
    is pocketfft's real FFT (the one behind ``scipy.fft.rfft``; bit-identical values) in place,
    in the half-complex layout ``[Re X0, Re X1, Im X1, ..., Re X(N/2)]`` of ``scipy.fftpack.rfft``:
    no output array per chunk, hence no page faults for it.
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
        self._mean_packed = _half_complex(self._mean_spectrum[None, :], self.nperseg)[0]
        self._windows = {np.float64: self.window, np.float32: self.window.astype(np.float32)}
        self._scratch = np.zeros((0, self.nperseg))
        self._tail = np.zeros(0)
        self._tail_sums: np.ndarray | None = np.zeros(0)   # sums of the tail's steps, if known
        self._power = np.zeros(self.nperseg // 2 + 1)
        self.n_segments = 0

    def update(self, x: np.ndarray, piece_sums: np.ndarray | None = None) -> None:
        """Add the next samples. ``piece_sums``: optional float64 sums of ``x`` over its whole
        steps from ``x[0]`` (``x.size // step`` of them), saving a pass over the data."""
        x = np.asarray(x)
        dtype = _working_dtype(x)
        data = x.astype(dtype, copy=False) if self._tail.size == 0 else np.concatenate(
            (self._tail.astype(dtype, copy=False), x.astype(dtype, copy=False)))
        N, step = self.nperseg, self.step
        if data.size < N:
            self._tail, self._tail_sums = data.copy(), None
            return
        n_seg = (data.size - N) // step + 1
        if (piece_sums is not None and self._tail_sums is not None
                and self._tail.size == self._tail_sums.size * step):
            sums = (np.concatenate((self._tail_sums, piece_sums)) if self._tail_sums.size
                    else piece_sums)
        else:
            sums = data[:data.size // step * step].reshape(-1, step).sum(axis=1, dtype=np.float64)
        if step == N:
            seg_mean = sums[:n_seg] / N
            segments = data[:n_seg * N].reshape(n_seg, N)
        else:
            seg_mean = (sums[:n_seg] + sums[1:n_seg + 1]) / N
            segments = np.lib.stride_tricks.sliding_window_view(data, N)[::step][:n_seg]
        windowed = np.multiply(segments, self._windows[dtype], out=self.buffer(n_seg, dtype))
        self._transform_and_add(windowed, seg_mean)
        self._tail = data[n_seg * step:].copy() if data.size > n_seg * step else self._tail[:0]
        self._tail_sums = sums[n_seg:] if self._tail.size == (sums.size - n_seg) * step else None

    def takes_compiled(self, x: np.ndarray) -> bool:
        """Whether :meth:`update_compiled` takes ``x`` now: the kernel is built, ``x`` is
        float32 whole segments (a multiple of ``ROW`` long), without overlap and with no samples
        of an unfinished segment waiting -- every block of a long record but perhaps its last."""
        return (_kernels is not None and x.dtype == np.float32 and x.flags.c_contiguous
                and x.size > 0 and x.size % self.nperseg == 0 and self.nperseg % ROW == 0
                and self.step == self.nperseg and self._tail.size == 0)

    def update_compiled(self, x: np.ndarray, reference: float, table_T: np.ndarray,
                        row_phasors: np.ndarray | None = None
                        ) -> tuple[float, float, float, float, complex | None]:
        """Add the whole segments ``x`` through the compiled pass, which also takes the row
        products of ``d = x - reference`` with the table (given transposed: ones, or ones, cos
        and -sin of the 1x within a row; ``k x ROW`` float32); returns ``(sum d, sum d^2, min x,
        max x, one_x)``, ``one_x`` the rows' 1x products rotated by ``row_phasors`` (the rows'
        start phasors as ``[Re, Im]``, with the 3-row table) and summed. Only where
        :meth:`takes_compiled`."""
        if not self.takes_compiled(x):
            raise AnalysisError("Welch: the compiled pass takes float32 whole segments without "
                                "overlap and no pending samples")
        result = _kernels.welch_block(x, reference, table_T, self._windows[np.float32],
                                      self._mean_packed, self._power, row_phasors)
        self.n_segments += x.size // self.nperseg
        return result

    def _transform_and_add(self, windowed: np.ndarray, seg_mean: np.ndarray) -> None:
        """Transform windowed segments in place, remove each one's mean in the frequency
        domain and add their power."""
        spectra = scipy.fftpack.rfft(windowed, axis=1, overwrite_x=True)   # in place
        nb = self._mean_packed.size
        spectra[:, :nb] -= (seg_mean[:, None] * self._mean_packed).astype(spectra.dtype)
        _add_power(spectra, self._power)
        self.n_segments += windowed.shape[0]

    def buffer(self, n_seg: int, dtype: type) -> np.ndarray:
        """Scratch for ``n_seg`` windowed segments, reused between chunks (valid until the next
        call)."""
        if self._scratch.dtype != dtype or self._scratch.shape[0] < n_seg:
            self._scratch = np.empty((n_seg, self.nperseg), dtype)
        return self._scratch[:n_seg]

    def psd(self) -> tuple[np.ndarray, np.ndarray]:
        """``(frequencies_Hz, G)``, one-sided density in unit^2/Hz."""
        if self.n_segments == 0:
            raise AnalysisError(f"record shorter than one spectrum segment ({self.nperseg} samples)")
        scale = 1.0 / (self.sample_rate_Hz * np.sum(self.window ** 2))
        G = self._power / self.n_segments * scale
        G[1:] *= 2.0
        G[-1] /= 2.0   # nperseg is even: the Nyquist bin has no mirror
        return np.fft.rfftfreq(self.nperseg, 1.0 / self.sample_rate_Hz), G


def _half_complex(spectra: np.ndarray, n: int) -> np.ndarray:
    """One-sided spectra (rows, of up to ``n // 2 + 1`` bins; ``n`` even) in the half-complex
    layout ``[Re X0, Re X1, Im X1, ..., Re X(n/2)]`` of ``scipy.fftpack.rfft``, as far as given."""
    bins = spectra.shape[1]
    out = np.zeros((spectra.shape[0], min(2 * bins - 1, n)))
    out[:, 0] = spectra[:, 0].real
    inner = min(bins, n // 2)
    out[:, 1:2 * inner - 1:2] = spectra[:, 1:inner].real
    out[:, 2:2 * inner - 1:2] = spectra[:, 1:inner].imag
    if bins > n // 2:
        out[:, n - 1] = spectra[:, n // 2].real
    return out


def _add_power(packed: np.ndarray, total: np.ndarray) -> None:
    """``total += sum |X|^2`` over the rows of half-complex spectra (``[Re X0, Re X1, Im X1, ...,
    Re X(N/2)]``, N even), in float64: the squares summed down groups of 8 rows in the spectra's
    precision (one pass), then real and imaginary parts added in float64."""
    n = packed.shape[1]
    for a in range(0, packed.shape[0], 8):
        group = packed[a:a + 8]
        squares = np.einsum("ij,ij->j", group, group)
        total[0] += squares[0]
        total[1:n // 2] += squares[1:n - 1:2]
        total[1:n // 2] += squares[2:n - 1:2]
        total[n // 2] += squares[n - 1]


def _hann(n: int) -> np.ndarray:
    """The periodic Hann window scipy.signal.welch uses."""
    return 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(n) / n)


class Demodulator:
    """``sum x[n] exp(-j 2 pi f (t_first + n / fs))`` over a stream, summed in float64.

    A chunk is cut into rows of ``ROW`` samples: the row products with the within-row phasors
    ``[cos, -sin](2 pi f k / fs)``, ``k < ROW`` (a table in the record's precision, see
    :func:`_row_products`), times each row's start phasor, times the chunk's start phasor (from
    the sample count, reduced modulo one cycle in float64); the samples past the last whole row
    in float64.
    """

    def __init__(self, frequency_Hz: float, sample_rate_Hz: float, t_first_s: float) -> None:
        self.frequency_Hz = frequency_Hz
        self.sample_rate_Hz = sample_rate_Hz
        self.t_first_s = t_first_s
        self.total = 0j
        self.n = 0

    def table(self, dtype: type) -> np.ndarray:
        """``ROW x 2`` within-row phasors ``[cos, -sin]`` in ``dtype``."""
        return np.ascontiguousarray(_phase_table(self.frequency_Hz, self.sample_rate_Hz, ROW).T,
                                    dtype=dtype)

    def update(self, x: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Add the next samples; ``rows``: ``_row_products(x, self.table(...))`` if the caller
        has them already."""
        x = np.asarray(x)
        if rows is None:
            work = x.astype(_working_dtype(x), copy=False)
            rows = _row_products(work, self.table(work.dtype))
        f, fs = self.frequency_Hz, self.sample_rate_Hz
        n_rows = rows.shape[0]
        # sum_r p_r (c_r + j s_r) with p = the rows' start phasors, as one real 2 x 2 product
        # [Re p, Im p]^T [c, s] in float64: (M00 - M11) + j (M01 + M10); einsum, not BLAS: a
        # threaded BLAS spins its threads against the other signals' (3.7x the read's time
        # instead of 2.4 without OPENBLAS_NUM_THREADS=1, measured)
        m = np.einsum("ir,rk->ik", self.row_phasors(n_rows), rows.astype(np.float64))
        total = complex(m[0, 0] - m[1, 1], m[0, 1] + m[1, 0])
        if x.size > n_rows * ROW:
            rest = np.asarray(x[n_rows * ROW:], dtype=np.float64)
            k = n_rows * ROW + np.arange(rest.size)
            total += complex(np.dot(np.exp(-2j * np.pi * ((f * k / fs) % 1.0)), rest))
        self.add(total, x.size)

    def row_phasors(self, n_rows: int) -> np.ndarray:
        """The start phasors of a block's rows relative to the block's first sample, as a ``2 x
        n_rows`` float64 array ``[Re, Im]`` (read-only)."""
        return _row_phasor_columns(self.frequency_Hz, self.sample_rate_Hz, n_rows)

    def add(self, block_total: complex, n: int) -> None:
        """Add the sum over the next ``n`` samples taken relative to their first sample (as
        :meth:`update` forms it): rotated by that sample's phasor."""
        cycles = (self.frequency_Hz * self.t_first_s
                  + self.frequency_Hz * self.n / self.sample_rate_Hz) % 1.0   # 1e-9 cycle over days
        self.total += cmath.exp(-2j * cmath.pi * cycles) * block_total
        self.n += n


@functools.lru_cache(maxsize=8)
def _row_phasors(frequency_Hz: float, sample_rate_Hz: float, n_rows: int) -> np.ndarray:
    """``exp(-j 2 pi f r ROW / fs)`` for ``r < n_rows``: the start phasors of the rows of a block."""
    cycles = (frequency_Hz * ROW / sample_rate_Hz * np.arange(n_rows)) % 1.0
    phasors = np.exp(-2j * np.pi * cycles)
    phasors.flags.writeable = False
    return phasors


@functools.lru_cache(maxsize=8)
def _row_phasor_columns(frequency_Hz: float, sample_rate_Hz: float, n_rows: int) -> np.ndarray:
    """``[Re, Im]`` of :func:`_row_phasors` as a ``2 x n_rows`` float64 array (read-only)."""
    phasors = _row_phasors(frequency_Hz, sample_rate_Hz, n_rows)
    columns = np.stack((phasors.real, phasors.imag))
    columns.flags.writeable = False
    return columns


@functools.lru_cache(maxsize=4)
def _phase_table(frequency_Hz: float, sample_rate_Hz: float, n: int) -> np.ndarray:
    """``[cos, -sin](2 pi f k / fs)`` for ``k < n`` (read-only; shared by a run's signals)."""
    k = np.arange(n, dtype=np.float64)
    phase = 2 * np.pi * ((frequency_Hz * k / sample_rate_Hz) % 1.0)
    table = np.stack((np.cos(phase), -np.sin(phase)))
    table.flags.writeable = False
    return table


def _blocks(chunks: Iterable[np.ndarray], n: int) -> Iterator[np.ndarray]:
    """The stream cut into blocks of exactly ``n`` samples (the last one shorter). Whole blocks
    inside a chunk pass as views; only blocks across chunk boundaries are copied (into one
    buffer, reused: a block is valid until the next one is asked for)."""
    buffer: np.ndarray | None = None
    filled = 0
    for x in chunks:
        x = np.asarray(x).reshape(-1)
        pos = 0
        if filled:
            pos = min(n - filled, x.size)
            buffer[filled:filled + pos] = x[:pos]
            filled += pos
            if filled < n:
                continue
            yield buffer
            filled = 0
        while x.size - pos >= n:
            yield x[pos:pos + n]
            pos += n
        if pos < x.size:
            if buffer is None:
                buffer = np.empty(n, _working_dtype(x))
            filled = x.size - pos
            buffer[:filled] = x[pos:]
    if filled:
        yield buffer[:filled]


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
    PSD, hence the velocity RMS). The chunks are only read. ``callback(fraction_done,
    message)`` is called after every chunk.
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
    # one pass per block: x - reference; one matrix product gives the row sums (moments, the
    # Welch segment means) and the 1x demodulation; the Welch segments in one 2-D transform
    block = welch.step * -(-BLOCK // welch.step)
    aligned = welch.step % ROW == 0
    tables: dict[type, np.ndarray] = {}
    scratch = np.zeros(0)      # x - reference of a block, reused (no page faults per block)
    kernel_table = None        # the float32 table transposed, as the compiled pass reads it
    for x in _blocks(chunks, block):
        dtype = _working_dtype(x)
        if dtype not in tables:
            columns = [_ones_column(dtype)] + ([demod.table(dtype)] if demod else [])
            tables[dtype] = np.ascontiguousarray(np.hstack(columns))
        if welch.takes_compiled(x):
            if kernel_table is None:
                kernel_table = np.ascontiguousarray(tables[dtype].T)
            _compiled_block(x, moments, welch, kernel_table, demod)
        else:
            if scratch.dtype != dtype or scratch.size < x.size:
                scratch = np.empty(x.size, dtype)
            d = moments.deviations(x, out=scratch[:x.size])
            rows = _row_products(d, tables[dtype])
            moments.merge(d.size, *_sums(d, rows[:, 0]), float(np.minimum.reduce(x)),
                          float(np.maximum.reduce(x)))
            welch.update(x, _piece_sums(rows[:, 0], welch.step, moments.reference)
                         if aligned else None)
            if demod is not None:
                demod.update(d, rows[:, 1:])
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


def _compiled_block(x: np.ndarray, moments: RunningMoments, welch: WelchAccumulator,
                    table_T: np.ndarray, demod: Demodulator | None) -> None:
    """One block through the compiled pass: the same quantities as the numpy branch of
    :func:`vibration_metrics` (``d = x - reference`` in float32, its row products with the
    table, ``sum d^2`` over rows in float32 then float64, min and max of ``x``, the Welch
    power, the 1x sum) in one call without the GIL."""
    if moments.reference is None:
        moments.reference = float(x[0])
    phasors = demod.row_phasors(x.size // ROW) if demod is not None else None
    sum_d, sum_d2, minimum, maximum, one_x = welch.update_compiled(
        x, moments.reference, table_T, phasors)
    moments.merge(x.size, sum_d, sum_d2, minimum, maximum)
    if demod is not None:   # whole rows: nothing past the last one
        demod.add(one_x, x.size)


def _piece_sums(row_sums: np.ndarray, step: int, reference: float) -> np.ndarray:
    """Sums of ``x`` over the whole steps of a block from the row sums of ``d = x - reference``."""
    per_step = step // ROW
    n_steps = row_sums.size // per_step
    sums = row_sums[:n_steps * per_step].reshape(n_steps, per_step).sum(axis=1, dtype=np.float64)
    return sums + step * reference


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

"""Sensors and the data-acquisition chain: from a physical quantity to the value on disk.

A measured sample passes, in this order, through

1. the sensor's own noise floor (white, given as an rms in engineering units),
2. the sensitivity (engineering units -> volts),
3. AC coupling where the input has it (a first-order high-pass: the IEPE input of an NI 9234
   class module has its -3 dB corner near 0.5 Hz; an eddy-current probe's DC gap voltage,
   -2 to -18 V, does not fit a +-5 V input, so it is AC-coupled the same way),
4. the DAQ's anti-alias low-pass (delta-sigma modules are alias-free to 0.45 fs; applied by the
   simulator wherever a signal is generated above the output rate, see :func:`anti_alias`),
5. the range: the smaller of the sensor's range and the ADC's +-5 V; a clipped sample sits exactly
   at the limit,
6. the ADC resolution (24 bit over +-5 V: an LSB of 0.596 uV), quantised in volts,

and finally back to engineering units (values on disk are engineering units; the sensitivity is
kept as metadata, SCHEMA.md 1.3). Every step is a plain function of arrays; :class:`Channel`
chains them and carries the high-pass state from one call to the next, so that splitting a
signal into pieces never changes the samples.

References: PCB Piezotronics 352C33 (100 mV/g, +-50 g) and 086C03 (2.25 mV/N, +-2224 N) data
sheets; Bently Nevada 3300 XL 8 mm probe (7.87 V/mm, 0.25-2.3 mm linear); NI 9234 data sheet
(24 bit, +-5 V, alias-free bandwidth 0.45 fs, AC coupling 0.5 Hz).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal as _signal

from rigsim.errors import ConfigError

STANDARD_GRAVITY_M_PER_S2 = 9.80665


@dataclass(frozen=True)
class ADC:
    """The converter of one DAQ input: resolution, input range, alias-free band."""

    bits: int = 24
    full_scale_V: float = 5.0               # the input spans -full_scale_V .. +full_scale_V
    alias_free_fraction: float = 0.45       # of the sample rate

    @property
    def lsb_V(self) -> float:
        """One least significant bit: 2 * full scale / 2**bits (0.596 uV for 24 bit, +-5 V)."""
        return 2.0 * self.full_scale_V / 2.0**self.bits


@dataclass(frozen=True)
class Sensor:
    """A transducer: sensitivity, measuring range, noise floor and its coupling.

    ``sensitivity_V_per_unit`` converts engineering units (N, m, m/s^2) to volts;
    ``range_min``/``range_max`` are the sensor's own linear range in engineering units;
    ``noise_rms`` is its white noise floor in engineering units over the recorded band;
    ``highpass_Hz`` is the AC-coupling corner (0 = DC coupled).
    """

    model: str
    unit: str
    sensitivity_V_per_unit: float
    sensitivity_unit: str
    range_min: float
    range_max: float
    noise_rms: float = 0.0
    highpass_Hz: float = 0.0

    def __post_init__(self) -> None:
        if not self.sensitivity_V_per_unit > 0:
            raise ConfigError(f"sensor {self.model!r}: sensitivity must be > 0, "
                              f"got {self.sensitivity_V_per_unit}")
        if not self.range_max > 0 or not self.range_min < 0:
            raise ConfigError(f"sensor {self.model!r}: range must straddle zero, "
                              f"got [{self.range_min}, {self.range_max}]")
        if self.noise_rms < 0 or self.highpass_Hz < 0:
            raise ConfigError(f"sensor {self.model!r}: noise_rms and highpass_Hz must be >= 0")


def limits_V(sensor: Sensor, adc: ADC) -> tuple[float, float]:
    """The clipping limits in volts: the sensor's range or the ADC's input range, the smaller."""
    s = sensor.sensitivity_V_per_unit
    return (max(sensor.range_min * s, -adc.full_scale_V), min(sensor.range_max * s, adc.full_scale_V))


def limits(sensor: Sensor, adc: ADC) -> tuple[float, float]:
    """The measuring range in engineering units, exactly the values a clipped sample takes."""
    lo_V, hi_V = limits_V(sensor, adc)
    return lo_V / sensor.sensitivity_V_per_unit, hi_V / sensor.sensitivity_V_per_unit


def quantise(volts: np.ndarray, lsb_V: float) -> np.ndarray:
    """Round to the nearest ADC code (mid-tread quantiser), in volts."""
    return np.round(np.asarray(volts, dtype=float) / lsb_V) * lsb_V


def clip(volts: np.ndarray, low_V: float, high_V: float) -> np.ndarray:
    """Saturate at the range: a clipped sample sits exactly at the limit."""
    return np.clip(volts, low_V, high_V)


def highpass_sos(corner_Hz: float, sample_rate_Hz: float) -> np.ndarray:
    """First-order high-pass (an RC AC coupling), bilinear transform with pre-warping.

    Magnitude sqrt(1/2) at ``corner_Hz``; 1 at Nyquist; 0 at DC.
    """
    return _signal.butter(1, corner_Hz, btype="highpass", fs=sample_rate_Hz, output="sos")


def anti_alias(x: np.ndarray, factor: int, *, alias_free_fraction: float = 0.45,
               numtaps_per_factor: int = 64) -> np.ndarray:
    """Low-pass a signal sampled at ``factor`` times the output rate and decimate it.

    A linear-phase FIR (Kaiser window) with its pass band to ``alias_free_fraction`` of the
    output rate and its stop band from (1 - that fraction) of it -- whatever lies above folds
    onto frequencies above the alias-free band only (NI 9234 style: 0.45 fs / 0.55 fs) -- applied with zero delay (the group
    delay is removed, as the DAQ driver's time stamps do), then every ``factor``-th sample kept:
    sample ``m`` of the result is at the time of input sample ``m * factor``.
    """
    if factor == 1:
        return np.asarray(x, dtype=float)
    taps = decimation_taps(factor, alias_free_fraction, numtaps_per_factor)
    half = (len(taps) - 1) // 2
    y = np.convolve(np.asarray(x, dtype=float), taps, mode="full")[half:half + len(x)]
    return y[::factor]


_TAPS_CACHE: dict[tuple[int, float, int], np.ndarray] = {}


def decimation_taps(factor: int, alias_free_fraction: float = 0.45,
                    numtaps_per_factor: int = 64) -> np.ndarray:
    """FIR taps of :func:`anti_alias`: flat to ``alias_free_fraction``/factor of the input rate."""
    key = (factor, alias_free_fraction, numtaps_per_factor)
    if key not in _TAPS_CACHE:
        numtaps = numtaps_per_factor * factor + 1
        edge = alias_free_fraction / factor          # pass-band edge, in input-rate units
        stop = (1.0 - alias_free_fraction) / factor  # what folds onto the pass-band edge
        width = stop - edge
        beta = _signal.kaiser_beta(_signal.kaiser_atten(numtaps, 2 * width))
        _TAPS_CACHE[key] = _signal.firwin(numtaps, (edge + stop), window=("kaiser", beta), fs=2.0)
    return _TAPS_CACHE[key]


@dataclass
class Channel:
    """One input channel: a sensor on a DAQ input, with the high-pass state carried over calls.

    :meth:`measure` turns an array of the physical quantity into the values on disk. ``noise``
    is the sensor's white noise as unit-variance samples (drawn by the caller, so that the random
    stream is keyed to the caller's frames); it is scaled by the sensor's ``noise_rms``.
    """

    sensor: Sensor
    sample_rate_Hz: float
    adc: ADC = field(default_factory=ADC)
    _zi: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        self._limits = limits(self.sensor, self.adc)          # engineering units
        self._sos = (highpass_sos(self.sensor.highpass_Hz, self.sample_rate_Hz)
                     if self.sensor.highpass_Hz > 0 else None)
        # the same first-order section as (b, a): lfilter runs it at about half sosfilt's cost
        self._ba = None if self._sos is None else (self._sos[0, :2], self._sos[0, 3:5])

    @property
    def range(self) -> tuple[float, float]:
        """(range_min, range_max) in engineering units: what a clipped sample reads."""
        return limits(self.sensor, self.adc)

    def reset(self, settled_dc: float | None = None) -> None:
        """Forget the AC-coupling state: the next call starts with the coupling settled on
        ``settled_dc`` (engineering units; None: on the first value it is given)."""
        self._zi = None
        self._settled_dc = settled_dc

    def measure(self, quantity: np.ndarray, noise: np.ndarray | None = None) -> np.ndarray:
        """Engineering units in, engineering units out, through the whole chain of the module.

        The chain runs in ADC codes (volts / LSB): the sensitivity, the noise scale and the LSB
        are folded into one factor each, and the AC coupling, being linear, sees the same signal
        scaled; the samples then sit on the 24-bit grid in volts, clipped at the range.
        """
        s = self.sensor.sensitivity_V_per_unit
        lsb = self.adc.lsb_V
        to_codes = s / lsb
        codes = np.multiply(quantity, to_codes, dtype=float)      # a new array: input left alone
        if noise is not None and self.sensor.noise_rms > 0:
            codes += np.multiply(noise, self.sensor.noise_rms * to_codes, dtype=float)
        if self._ba is not None and len(codes):
            b, a = self._ba
            if self._zi is None:
                # the coupling capacitor has settled on the signal's DC level: no start-up
                # transient (the DC level the caller knows, else the first value)
                dc = getattr(self, "_settled_dc", None)
                dc_codes = codes[0] if dc is None else dc * to_codes
                self._zi = _signal.lfilter_zi(b, a) * dc_codes
            codes, self._zi = _signal.lfilter(b, a, codes, zi=self._zi)
        # quantise (mid-tread), the code's voltage in engineering units, clipped at the range:
        # a clipped sample reads exactly the range limit (limits())
        np.round(codes, out=codes)
        codes *= lsb / s
        np.clip(codes, *self._limits, out=codes)
        return codes


def accelerometer(*, model: str = "PCB 352C33", sensitivity_V_per_g: float = 0.100,
                  range_g: float = 50.0, noise_g: float = 1.5e-4,
                  highpass_Hz: float = 0.5) -> Sensor:
    """An IEPE accelerometer in SI: the sensitivity per g converted to V/(m/s^2)."""
    g = STANDARD_GRAVITY_M_PER_S2
    return Sensor(model=model, unit="m/s^2", sensitivity_V_per_unit=sensitivity_V_per_g / g,
                  sensitivity_unit="V/(m/s^2)", range_min=-range_g * g, range_max=range_g * g,
                  noise_rms=noise_g * g, highpass_Hz=highpass_Hz)


def check_sample_rate(sample_rate_Hz: float, *, where: str = "sample_rate_Hz") -> None:
    """Reject a rate that is not positive and finite."""
    if not (math.isfinite(sample_rate_Hz) and sample_rate_Hz > 0):
        raise ConfigError(f"{where}: sample rate must be a positive number, got {sample_rate_Hz}")

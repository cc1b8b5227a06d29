"""Impact (hammer) tests: trigger, one block per hit, per-hit checks, force and exponential windows.

Conventions
-----------
- The hammer force is positive in compression (the pulse points up). ``polarity=-1`` handles a
  sensor wired the other way round.
- A hit's block starts ``pre_trigger`` samples before the trigger sample (the first sample at or
  above the trigger level on the rising slope) and holds ``block_samples`` samples.
- Offsets are removed before anything else: the median of the first 80 % of the pre-trigger
  samples, for force and response alike (the pulse starts a little before the trigger sample).
- The exponential window is ``w[n] = exp(-a (n - n_trigger) / fs)`` over the WHOLE block and is
  applied to force AND response. Because it is a pure exponential, the windowed transforms are the
  Laplace transforms at ``s = a + j w`` and the measured FRF is exactly ``H(j w + a)``: the poles move
  left by ``a`` and a fitted damping ratio must be corrected (``zeta = zeta_measured - a / w_n``;
  ``analysis.stiffness`` corrects the poles exactly). No amplitude correction of the stationary
  kind (``N / sum(w)``) is applied: a transient has no such correction.

References: K. Fladung, D. Rost, "Application and correction of the exponential window for
frequency response functions", Mech. Syst. Signal Process. 11 (1997) 23-36; ISO 7626-5:2019
(excitation by impact); D. J. Ewins, "Modal Testing", 2nd ed., ch. 3.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rigsim.errors import AnalysisError


class NoHitsError(AnalysisError):
    """A force record without a single hit: a fact about the run, not a failure to compute."""


#: The rejection reasons of SCHEMA.md section 2 (the checks run in the order of process_hits).
REASONS = ("overload", "double_hit", "force_bandwidth", "not_decayed", "other")


@dataclass(frozen=True)
class TriggerSettings:
    """How hits are found and cut out of the force signal.

    ``level_N`` is the trigger level above the force offset; ``None`` takes ``level_fraction`` of
    the largest excursion of the record (at least 8 noise rms). After a trigger the force must fall below
    ``hysteresis_fraction * level`` to re-arm, and no new trigger is accepted for ``holdoff_s``
    (longer than any double hit, so a double hit stays inside its first hit's block).
    ``block_length_s=None`` chooses 90 % of the shortest spacing between triggers, at most
    ``max_block_length_s``. ``polarity`` is the trigger slope: +1 fires on the rising edge of a
    positive pulse, -1 on the falling edge of a negative one (a sensor wired the other way).
    """

    level_N: float | None = None
    level_fraction: float = 0.05
    polarity: int = 1
    hysteresis_fraction: float = 0.5
    holdoff_s: float = 0.02
    pre_trigger_s: float = 0.005
    block_length_s: float | None = None
    max_block_length_s: float = 1.0


@dataclass(frozen=True)
class CheckSettings:
    """Thresholds of the per-hit checks (fractions of the first pulse's peak, dB)."""

    double_hit_fraction: float = 0.1   # a later pulse above this fraction of the first is a double hit
    pulse_end_fraction: float = 0.02   # the first pulse has ended when the force falls below this
    noise_factor: float = 6.0          # ... or below this many pre-trigger noise rms, whichever is higher
    clip_run_samples: int = 3          # this many equal samples at the block's extreme are clipping
    force_drop_dB: float = 20.0        # force spectrum may fall at most this much inside the band
    decay_fraction: float = 0.05       # response envelope at the block end / its peak


@dataclass
class Hit:
    """One hammer hit: where it is, what was checked, and whether it is used."""

    hit: int                          # 0, 1, ... in order of time
    trigger_index: int                # sample index of the trigger in the signal
    t_s: float                        # session time of the trigger
    peak_force_N: float
    accepted: bool = True
    reason: str | None = None         # one of REASONS when rejected
    detail: str = ""
    pulse_start: int = 0              # in block samples
    pulse_end: int = 0                # first sample after the pulse (block samples)
    force_drop_dB: float = float("nan")
    decay_ratio: float = float("nan")
    double_hit_ratio: float = 0.0

    def reject(self, reason: str, detail: str = "") -> None:
        if self.accepted:  # the first failed check is the reason
            self.accepted, self.reason, self.detail = False, reason, detail


def find_triggers(force: np.ndarray, sample_rate_Hz: float, settings: TriggerSettings = TriggerSettings(),
                  ) -> tuple[np.ndarray, float, float]:
    """Trigger sample indices of the hits in a force record.

    Returns ``(indices, level_N, offset_N)``: the rising crossings of ``offset + level`` (after the
    polarity is applied), with hysteresis re-arming and hold-off. The offset is the median of the
    record (a hammer record is mostly quiet).
    """
    f = settings.polarity * np.asarray(force, dtype=np.float64)
    if f.size == 0:
        raise AnalysisError("force record is empty: no hits to find")
    offset = float(np.median(f))
    f = f - offset
    level = settings.level_N
    if level is None:
        # a fraction of the largest hit, but clear of the noise (robust rms from the MAD)
        noise_rms = 1.4826 * float(np.median(np.abs(f)))
        level = max(settings.level_fraction * float(np.max(f)), 8.0 * noise_rms)
    if not np.isfinite(level) or level <= 0:
        return np.zeros(0, dtype=np.int64), float(level), settings.polarity * offset
    rearm = settings.hysteresis_fraction * level
    holdoff = max(1, round(settings.holdoff_s * sample_rate_Hz))
    above = np.flatnonzero((f[1:] >= level) & (f[:-1] < level)) + 1
    below = f < rearm
    triggers: list[int] = []
    last = -holdoff
    for i in above:
        if i - last < holdoff:
            continue
        # re-armed only if the force fell below the hysteresis level since the last trigger
        if triggers and not below[last:i].any():
            continue
        triggers.append(int(i))
        last = int(i)
    return np.asarray(triggers, dtype=np.int64), float(level), settings.polarity * offset


def block_layout(triggers: np.ndarray, sample_rate_Hz: float,
                 settings: TriggerSettings = TriggerSettings()) -> tuple[int, int]:
    """``(pre_trigger_samples, block_samples)`` for the given triggers and settings."""
    if settings.block_length_s is not None:
        block = round(settings.block_length_s * sample_rate_Hz)
    else:
        longest = round(settings.max_block_length_s * sample_rate_Hz)
        spacing = np.diff(triggers)
        block = min(longest, int(0.9 * spacing.min())) if spacing.size else longest
    pre = round(settings.pre_trigger_s * sample_rate_Hz)
    pre = min(pre, block // 10)
    if block < 16:
        raise AnalysisError(f"hit block of {block} samples is too short (hits too close together?)")
    return pre, block


def cut_blocks(signal: np.ndarray, triggers: np.ndarray, pre: int, block: int) -> np.ndarray:
    """``(n_hits, block)`` float64 array of blocks; rows past the record end are NaN-padded."""
    x = np.asarray(signal, dtype=np.float64)
    out = np.full((len(triggers), block), np.nan)
    for row, trig in enumerate(triggers):
        a = int(trig) - pre
        lo, hi = max(a, 0), min(a + block, x.size)
        if hi > lo:
            out[row, lo - a:hi - a] = x[lo:hi]
    return out


def remove_offset(blocks: np.ndarray, pre: int) -> np.ndarray:
    """Blocks minus the median of the first 80 % of their pre-trigger samples."""
    n = max(1, int(0.8 * pre))
    return blocks - np.median(blocks[:, :n], axis=1, keepdims=True)


def pulse_extent(force_block: np.ndarray, pre: int, settings: CheckSettings = CheckSettings(),
                 ) -> tuple[int, int, float, float]:
    """``(start, end, peak, noise_rms)`` of the main pulse of an offset-free force block.

    ``end`` is the first sample after the peak below the pulse-end level; ``start`` the last sample
    before the peak below it, plus one.
    """
    n_noise = max(2, int(0.8 * pre))
    noise = float(np.std(force_block[:n_noise])) if pre >= 2 else 0.0
    # climb from the trigger sample to the first pulse's top: a later, larger pulse of a double
    # hit must not be taken for the first one
    peak_at = min(pre, force_block.size - 1)
    while peak_at + 1 < force_block.size and force_block[peak_at + 1] >= force_block[peak_at]:
        peak_at += 1
    peak = float(force_block[peak_at])
    low = max(settings.pulse_end_fraction * peak, settings.noise_factor * noise)
    after = np.flatnonzero(force_block[peak_at:] < low)
    end = peak_at + int(after[0]) if after.size else force_block.size
    before = np.flatnonzero(force_block[:peak_at] < low)
    start = int(before[-1]) + 1 if before.size else 0
    return start, end, peak, noise


def double_hit_ratio(force_block: np.ndarray, end: int, peak: float, noise_rms: float,
                     settings: CheckSettings = CheckSettings()) -> float:
    """Largest force after the first pulse has ended, as a fraction of the first pulse's peak.

    Found in the time domain: a spectral test (the "PSD of the PSD") flags clean short pulses.
    Values below the noise threshold count as zero.
    """
    rest = force_block[end:]
    if rest.size == 0 or peak <= 0:
        return 0.0
    top = float(np.max(rest))
    return top / peak if top > settings.noise_factor * noise_rms else 0.0


def overload_detail(block: np.ndarray, range_min: float, range_max: float,
                    settings: CheckSettings = CheckSettings()) -> str:
    """Why a raw (offset included) block is overloaded, or ``""`` when it is not.

    Overloaded: a sample at or beyond the measuring range, or ``clip_run_samples`` equal
    consecutive samples at the block's maximum or minimum (clipping at an unknown rail).
    """
    x = block[np.isfinite(block)]
    if x.size == 0:
        return ""
    if np.any(x >= range_max) or np.any(x <= range_min):
        return f"sample outside the range [{range_min:g}, {range_max:g}]"
    run = settings.clip_run_samples
    for extreme in (x.max(), x.min()):
        at = (x == extreme).astype(np.int8)
        if at.sum() >= run:
            # longest run of consecutive samples at the extreme
            edges = np.diff(np.concatenate(([0], at, [0])))
            lengths = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
            if lengths.max() >= run:
                return f"{int(lengths.max())} consecutive samples at {extreme:g}"
    return ""


def force_drop_dB(force_block: np.ndarray, sample_rate_Hz: float, band_Hz: tuple[float, float]) -> float:
    """How far (dB) the force energy spectrum falls inside the band, relative to its maximum there."""
    spectrum = np.abs(np.fft.rfft(force_block)) ** 2
    f = np.fft.rfftfreq(force_block.size, 1.0 / sample_rate_Hz)
    inside = (f >= band_Hz[0]) & (f <= band_Hz[1])
    if not inside.any():
        return float("nan")
    s = spectrum[inside]
    top = s.max()
    if top <= 0:
        return float("inf")
    return float(10.0 * np.log10(top / max(s.min(), top * 1e-30)))


def decay_ratio(response_block: np.ndarray, tail_fraction: float = 0.05) -> float:
    """Envelope of the offset-free response over the block's last ``tail_fraction`` / its peak.

    The tail envelope is estimated as sqrt(2) times its rms (exact for a sinusoid).
    """
    n_tail = max(4, int(tail_fraction * response_block.size))
    peak = float(np.max(np.abs(response_block)))
    if peak == 0:
        return 0.0
    return float(np.sqrt(2.0 * np.mean(response_block[-n_tail:] ** 2)) / peak)


def force_window(block_samples: int, start: int, end: int, taper_samples: int) -> np.ndarray:
    """1 over the pulse ``[start, end)``, half-cosine tapers of ``taper_samples`` outside, 0 beyond.

    Applied after the offset removal, it keeps the pulse untouched and removes the force channel's
    noise outside it.
    """
    w = np.zeros(block_samples)
    w[max(start, 0):min(end, block_samples)] = 1.0
    if taper_samples > 0:
        ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(1, taper_samples + 1) / (taper_samples + 1)))
        for k, value in enumerate(ramp[::-1]):  # falling after the pulse
            i = end + k
            if 0 <= i < block_samples:
                w[i] = value
        for k, value in enumerate(ramp[::-1]):  # rising before it
            i = start - 1 - k
            if 0 <= i < block_samples:
                w[i] = value
    return w


def exponential_window(block_samples: int, pre: int, sample_rate_Hz: float,
                       decay_rate_per_s: float) -> np.ndarray:
    """``exp(-a (n - pre) / fs)`` over the whole block (a pure exponential: see the module doc)."""
    return np.exp(-decay_rate_per_s * (np.arange(block_samples) - pre) / sample_rate_Hz)


def decay_rate_for(end_value: float, block_samples: int, pre: int, sample_rate_Hz: float) -> float:
    """Decay rate (1/s) of an exponential window that has fallen to ``end_value`` at the block end."""
    if not 0 < end_value <= 1:
        raise AnalysisError(f"exponential window end value {end_value} must be in (0, 1]")
    return float(-np.log(end_value) * sample_rate_Hz / (block_samples - pre))


@dataclass
class HitBlocks:
    """The hits of one impact record, cut, checked and windowed, ready for ``analysis.frf``."""

    sample_rate_Hz: float
    pre_trigger_samples: int
    block_samples: int
    trigger_level_N: float
    decay_rate_per_s: float
    hits: list[Hit]
    force: np.ndarray = field(repr=False)      # (n_hits, block) windowed, offset-free
    response: np.ndarray = field(repr=False)   # (n_hits, block) windowed, offset-free

    @property
    def accepted(self) -> np.ndarray:
        return np.array([h.accepted for h in self.hits], dtype=bool)


def process_hits(force: np.ndarray, response: np.ndarray, sample_rate_Hz: float, *,
                 band_Hz: tuple[float, float],
                 force_range: tuple[float, float] = (-np.inf, np.inf),
                 response_range: tuple[float, float] = (-np.inf, np.inf),
                 t_first_s: float = 0.0,
                 trigger: TriggerSettings = TriggerSettings(),
                 checks: CheckSettings = CheckSettings(),
                 exponential_end_value: float = 0.01,
                 taper_s: float = 0.0005,
                 flagged_clipped: np.ndarray | None = None) -> HitBlocks:
    """Find the hits of a force/response record, check each one and window it.

    ``force`` and ``response`` are equally long records at ``sample_rate_Hz`` (engineering units,
    offsets included). ``flagged_clipped[i]`` (optional) marks hits whose blocks the recorder
    flagged as clipped. Checks, in order, the first failure being the reason: overload (either
    channel), the block running past the record, double hit, force bandwidth, not decayed.
    """
    force = np.asarray(force, dtype=np.float64)
    response = np.asarray(response, dtype=np.float64)
    if force.shape != response.shape:
        raise AnalysisError(f"force ({force.size} samples) and response ({response.size} samples) "
                            "records differ in length")
    triggers, level, _ = find_triggers(force, sample_rate_Hz, trigger)
    if triggers.size == 0:
        raise NoHitsError("no hit found in the force record (trigger level "
                            f"{level:g} N above the offset)")
    pre, block = block_layout(triggers, sample_rate_Hz, trigger)
    raw_f = cut_blocks(force, triggers, pre, block)
    raw_x = cut_blocks(response, triggers, pre, block)
    complete = np.all(np.isfinite(raw_f), axis=1) & np.all(np.isfinite(raw_x), axis=1)
    f_blocks = trigger.polarity * remove_offset(np.nan_to_num(raw_f), pre)
    x_blocks = remove_offset(np.nan_to_num(raw_x), pre)

    decay_rate = decay_rate_for(exponential_end_value, block, pre, sample_rate_Hz)
    w_exp = exponential_window(block, pre, sample_rate_Hz, decay_rate)
    taper = round(taper_s * sample_rate_Hz)

    hits: list[Hit] = []
    for i, trig in enumerate(triggers):
        start, end, peak, noise = pulse_extent(f_blocks[i], pre, checks)
        hit = Hit(hit=i, trigger_index=int(trig), t_s=t_first_s + trig / sample_rate_Hz,
                  peak_force_N=peak, pulse_start=start, pulse_end=end)
        for name, raw, limits in (("force", raw_f[i], force_range),
                                  ("response", raw_x[i], response_range)):
            why = overload_detail(raw, limits[0], limits[1], checks)
            if why:
                hit.reject("overload", f"{name}: {why}")
        if flagged_clipped is not None and flagged_clipped[i]:
            hit.reject("overload", "the recorder flagged clipped samples in this block")
        if not complete[i]:
            hit.reject("other", "the block runs past the end of the record")
        hit.double_hit_ratio = double_hit_ratio(f_blocks[i], end, peak, noise, checks)
        if hit.double_hit_ratio > checks.double_hit_fraction:
            hit.reject("double_hit", f"second pulse {100 * hit.double_hit_ratio:.0f} % of the first")
        f_win = f_blocks[i] * force_window(block, start, end, taper)
        hit.force_drop_dB = force_drop_dB(f_win, sample_rate_Hz, band_Hz)
        if hit.force_drop_dB > checks.force_drop_dB:
            hit.reject("force_bandwidth", f"force spectrum falls {hit.force_drop_dB:.1f} dB in "
                       f"{band_Hz[0]:g}-{band_Hz[1]:g} Hz")
        hit.decay_ratio = decay_ratio(x_blocks[i])
        if hit.decay_ratio > checks.decay_fraction:
            hit.reject("not_decayed", f"response at the block end {100 * hit.decay_ratio:.1f} % "
                       "of its peak")
        f_blocks[i] = f_win * w_exp
        x_blocks[i] = x_blocks[i] * w_exp
        hits.append(hit)
    return HitBlocks(sample_rate_Hz=sample_rate_Hz, pre_trigger_samples=pre, block_samples=block,
                     trigger_level_N=level, decay_rate_per_s=decay_rate, hits=hits,
                     force=f_blocks, response=x_blocks)

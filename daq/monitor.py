"""What the recorder watches while it writes: hammer hits, overloads, the soak's temperature.

Small state machines fed block by block, so they work the same on a stream of any block size.
They decide nothing about the data's quality beyond what the operator needs at once (a hit's
verdict, an overload, when the soak is over): the full hit checks are the analysis's job, and
``daq`` does not import ``analysis``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from daq.plan import Soak


@dataclass
class Hit:
    """One hammer impact: ``t_s`` of its force peak, ``peak_N``, and the verdict."""

    number: int
    t_s: float
    peak_N: float
    verdict: str = "ok"  # "ok", "double hit", "overload"

    @property
    def good(self) -> bool:
        return self.verdict == "ok"


class HitDetector:
    """A level trigger with hysteresis on the hammer force.

    A hit starts when the force reaches ``trigger_level_N`` and ends when it falls below
    ``rearm_fraction * trigger_level_N``; its peak is the largest force in between. A trigger
    within ``double_hit_window_s`` of the previous hit's trigger is the hammer bouncing back (a
    rebound comes within a millisecond or so): it spoils that hit's record (verdict
    ``"double hit"``) and is not a hit of its own. A peak at or beyond ``range_max_N`` is an
    ``"overload"``. A hit is *final* once its record window (``record_length_s``) has passed
    (:meth:`final_hits`).
    """

    def __init__(self, trigger_level_N: float, sample_rate_Hz: float, *,
                 record_length_s: float = 0.5, rearm_fraction: float = 0.5,
                 range_max_N: float = math.inf, double_hit_window_s: float = 0.01):
        self.level = float(trigger_level_N)
        self.rearm = self.level * rearm_fraction
        self.fs = float(sample_rate_Hz)
        self.record_length_s = float(record_length_s)
        self.double_hit_window_s = min(float(double_hit_window_s), self.record_length_s)
        self.range_max_N = float(range_max_N)
        self.hits: list[Hit] = []
        self._armed = True  # waiting for the force to rise above the trigger level
        self._peak = -math.inf
        self._peak_t = math.nan
        self._trigger_t = -math.inf
        self._bounce = False
        self._t_now = -math.inf
        self._n_final = 0

    def feed(self, samples: np.ndarray, t_first_s: float) -> list[Hit]:
        """Process the next block; return the hits that started in it."""
        x = np.asarray(samples, dtype=np.float64)
        new: list[Hit] = []
        i, n = 0, x.size
        while i < n:
            if self._armed:
                above = np.flatnonzero(x[i:] >= self.level)
                if above.size == 0:
                    break
                i += int(above[0])
                t = t_first_s + i / self.fs
                self._armed = False
                self._peak, self._peak_t = -math.inf, math.nan
                self._bounce = bool(self.hits) and t - self._trigger_t < self.double_hit_window_s
                if self._bounce:  # known now, before the spoilt hit can be declared final
                    self.hits[-1].verdict = "double hit"
                else:
                    self._trigger_t = t
            below = np.flatnonzero(x[i:] < self.rearm)
            end = i + int(below[0]) if below.size else n
            if end > i:
                k = i + int(np.argmax(x[i:end]))
                if x[k] > self._peak:
                    self._peak, self._peak_t = float(x[k]), t_first_s + k / self.fs
            if below.size == 0:
                i = n
                break
            self._finish_pulse(new)
            i = end
        self._t_now = t_first_s + n / self.fs
        return new

    def _finish_pulse(self, new: list[Hit]) -> None:
        self._armed = True
        if self._bounce:
            return
        hit = Hit(number=len(self.hits), t_s=self._peak_t, peak_N=self._peak)
        if self._peak >= self.range_max_N:
            hit.verdict = "overload"
        self.hits.append(hit)
        new.append(hit)

    def flush(self) -> None:
        """End of the data: a pulse still above the re-arm level ends here."""
        if not self._armed and math.isfinite(self._peak):
            self._finish_pulse([])
        self._t_now = math.inf

    def final_hits(self) -> list[Hit]:
        """The hits whose record window has passed since the last call, in order."""
        done = [h for h in self.hits[self._n_final:]
                if h.t_s + self.record_length_s <= self._t_now]
        self._n_final += len(done)
        return done

    @property
    def n_good(self) -> int:
        return sum(h.good for h in self.hits)

    def all_windows_closed(self) -> bool:
        return self._armed and (not self.hits or
                                self.hits[-1].t_s + self.record_length_s <= self._t_now)


def clipped_mask(x: np.ndarray, range_min: float, range_max: float) -> np.ndarray | None:
    """Samples at or beyond the measuring range (SCHEMA 1.3), or None for an unbounded range."""
    if math.isinf(range_min) and math.isinf(range_max):
        return None
    return (x >= range_max) | (x <= range_min)


class BearingTemperature:
    """The mean of the latest readings of every bearing thermocouple, as a time series.

    Thermocouples are read one at a time and at different moments; at each new reading the mean
    is formed with the latest reading of the others (those not read yet are left out).
    """

    def __init__(self, channels: list[str]):
        self.channels = list(channels)
        self.latest: dict[str, float] = {}

    def update(self, channel: str, t_s: np.ndarray, value: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Feed readings of one channel; return (t_s, mean) at each of them."""
        v = np.asarray(value, dtype=np.float64)
        if channel not in self.channels or v.size == 0:
            return np.empty(0), np.empty(0)
        others = [self.latest[c] for c in self.channels if c != channel and c in self.latest]
        mean = (v + sum(others)) / (1 + len(others))
        self.latest[channel] = float(v[-1])
        return np.asarray(t_s, dtype=np.float64), mean

    @property
    def value_C(self) -> float:
        return float(np.mean(list(self.latest.values()))) if self.latest else math.nan


class SoakTracker:
    """Decides when a step's soak is over (see :class:`daq.plan.Soak`).

    Feed it the bearing temperature as it arrives (:meth:`update`) or just the advance of time
    (:meth:`tick`); it is ``done`` once at least ``duration_s`` has passed since ``t_start_s`` and,
    when a band is set, the temperature has stayed within ``settle_band_C`` of the setpoint for
    ``settle_time_s`` without a break; ``timed_out`` once ``timeout_s`` passed without that.
    """

    def __init__(self, soak: Soak, setpoint_C: float, t_start_s: float):
        self.soak = soak
        self.setpoint_C = float(setpoint_C)
        self.t_start_s = float(t_start_s)
        self.t_now_s = float(t_start_s)
        self.in_band_since_s: float | None = None
        self.temperature_C = math.nan

    def update(self, t_s: np.ndarray, temperature_C: np.ndarray) -> None:
        t = np.asarray(t_s, dtype=np.float64)
        T = np.asarray(temperature_C, dtype=np.float64)
        if t.size == 0:
            return
        if self.soak.settle_band_C is not None:
            inside = np.abs(T - self.setpoint_C) <= self.soak.settle_band_C
            outside = np.flatnonzero(~inside)
            if outside.size:
                k = int(outside[-1])
                self.in_band_since_s = float(t[k + 1]) if k + 1 < t.size else None
            elif self.in_band_since_s is None:
                self.in_band_since_s = float(t[0])
        self.temperature_C = float(T[-1])
        self.tick(float(t[-1]))

    def tick(self, t_now_s: float) -> None:
        self.t_now_s = max(self.t_now_s, float(t_now_s))

    @property
    def elapsed_s(self) -> float:
        return self.t_now_s - self.t_start_s

    @property
    def settled_for_s(self) -> float:
        return 0.0 if self.in_band_since_s is None else self.t_now_s - self.in_band_since_s

    @property
    def done(self) -> bool:
        if self.elapsed_s < self.soak.duration_s:
            return False
        return self.soak.settle_band_C is None or self.settled_for_s >= self.soak.settle_time_s

    @property
    def timed_out(self) -> bool:
        return (self.soak.timeout_s is not None and not self.done
                and self.elapsed_s >= self.soak.timeout_s)

    def fraction(self) -> float:
        """A progress estimate: time waited over the least time it can take."""
        if self.done:
            return 1.0
        time_part = min(self.elapsed_s / max(self.soak.duration_s, 1e-9), 1.0)
        if self.soak.settle_band_C is None:
            return min(time_part, 0.99)
        settle_part = min(self.settled_for_s / max(self.soak.settle_time_s, 1e-9), 1.0)
        return min(0.5 * time_part + 0.5 * settle_part, 0.99)

    def status(self) -> str:
        T = "?" if math.isnan(self.temperature_C) else f"{self.temperature_C:.2f}"
        text = f"soak {self.elapsed_s:.0f} s, T = {T} C (setpoint {self.setpoint_C:g} C"
        if self.soak.settle_band_C is not None:
            text += f", in +-{self.soak.settle_band_C:g} K for {self.settled_for_s:.0f} s"
        return text + ")"

    def timeout_note(self) -> str:
        band = self.soak.settle_band_C
        return (f"soak timed out: not within +-{band:g} K of {self.setpoint_C:g} C for "
                f"{self.soak.settle_time_s:g} s after {self.elapsed_s:.0f} s "
                f"(last {self.temperature_C:.2f} C)")

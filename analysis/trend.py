"""Trends over a campaign: run temperatures, stiffness against temperature, vibration change.

- A run's temperature is the time average of its bearing temperatures over the run window
  (several sensors: the mean of their averages). A series (slow, irregular samples) is averaged
  as the linear interpolant over the window (trapezoidal rule, the window ends interpolated).
- Stiffness against temperature: ordinary least squares ``k = intercept + slope T``; the 95 %
  interval of the slope from Student's t with ``n - 2`` degrees of freedom;
  ``change_percent = 100 (fit(T_max) - fit(T_min)) / fit(T_min)`` (SCHEMA.md section 2).
- Vibration change: per speed and signal, ``100 (v_to - v_from) / v_from`` between the run at
  ``from_C`` (default: the coolest) and the run nearest ``to_C`` (default: ``from + 20 K``; the
  paper compares 20 and 40 degC).

Reference: N. R. Draper, H. Smith, "Applied Regression Analysis", 3rd ed., Wiley 1998, ch. 1-3.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.stats

from rigsim.errors import AnalysisError


def window_mean(t_s: np.ndarray, values: np.ndarray, t_start_s: float, t_end_s: float) -> float:
    """Time average over ``[t_start, t_end]`` of the linear interpolant of ``(t_s, values)``.

    Raises AnalysisError when the window lies outside the samples' span (nothing to average
    without inventing values) or the series is empty.
    """
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    good = np.isfinite(t) & np.isfinite(v)
    t, v = t[good], v[good]
    if t.size == 0:
        raise AnalysisError("no samples to average")
    if t_end_s < t[0] or t_start_s > t[-1]:
        raise AnalysisError(f"window {t_start_s:.1f}-{t_end_s:.1f} s lies outside the samples "
                            f"({t[0]:.1f}-{t[-1]:.1f} s)")
    if t.size == 1 or t_end_s <= t_start_s:
        return float(np.interp(0.5 * (t_start_s + t_end_s), t, v))
    a, b = max(t_start_s, t[0]), min(t_end_s, t[-1])
    if b <= a:
        return float(np.interp(a, t, v))
    inside = (t > a) & (t < b)
    tt = np.concatenate(([a], t[inside], [b]))
    vv = np.concatenate(([np.interp(a, t, v)], v[inside], [np.interp(b, t, v)]))
    return float(np.trapezoid(vv, tt) / (b - a))


@dataclass
class StiffnessTrend:
    slope_N_per_m_per_C: float
    slope_ci95: tuple[float, float] | None
    intercept_N_per_m: float
    r2: float | None
    n_points: int
    temperature_range_C: tuple[float, float]
    change_percent: float

    def fit(self, temperature_C: float | np.ndarray) -> float | np.ndarray:
        return self.intercept_N_per_m + self.slope_N_per_m_per_C * np.asarray(temperature_C)


def stiffness_trend(temperature_C: Sequence[float], stiffness_N_per_m: Sequence[float]) -> StiffnessTrend:
    """Least-squares line of stiffness against temperature (see the module doc).

    Needs two points with different temperatures; the interval needs three.
    """
    T = np.asarray(temperature_C, dtype=np.float64)
    k = np.asarray(stiffness_N_per_m, dtype=np.float64)
    good = np.isfinite(T) & np.isfinite(k)
    T, k = T[good], k[good]
    if T.size < 2 or np.ptp(T) == 0:
        raise AnalysisError(f"stiffness trend needs at least two runs at different temperatures "
                            f"(have {T.size})")
    n = T.size
    T_mean = T.mean()
    Sxx = np.sum((T - T_mean) ** 2)
    slope = float(np.sum((T - T_mean) * (k - k.mean())) / Sxx)
    intercept = float(k.mean() - slope * T_mean)
    residual = k - (intercept + slope * T)
    ss_tot = float(np.sum((k - k.mean()) ** 2))
    r2 = 1.0 - float(np.sum(residual ** 2)) / ss_tot if ss_tot > 0 else None
    ci = None
    if n >= 3:
        se = np.sqrt(np.sum(residual ** 2) / (n - 2) / Sxx)
        half = float(scipy.stats.t.ppf(0.975, n - 2) * se)
        ci = (slope - half, slope + half)
    t_min, t_max = float(T.min()), float(T.max())
    trend = StiffnessTrend(slope_N_per_m_per_C=slope, slope_ci95=ci, intercept_N_per_m=intercept,
                           r2=r2, n_points=int(n), temperature_range_C=(t_min, t_max),
                           change_percent=float("nan"))
    trend.change_percent = float(100.0 * (trend.fit(t_max) - trend.fit(t_min)) / trend.fit(t_min))
    return trend


@dataclass
class VibrationPoint:
    """One signal of one vibration run, as the vibration change needs it."""

    speed_rpm: float
    signal: str
    temperature_C: float
    rms: float
    peak_to_peak: float


@dataclass
class VibrationChange:
    speed_rpm: float
    signal: str
    from_C: float
    to_C: float
    rms_change_percent: float
    peak_to_peak_change_percent: float


def vibration_change(points: Sequence[VibrationPoint], *, from_C: float | None = None,
                     to_C: float | None = None, step_K: float = 20.0) -> list[VibrationChange]:
    """Percent change of RMS and peak-to-peak between two temperatures, per speed and signal.

    The "from" run is the one nearest ``from_C`` (default: the coolest run of the group), the
    "to" run the one nearest ``to_C`` (default: ``from + step_K``), among the other runs. Groups
    with a single temperature give no entry.
    """
    groups: dict[tuple[float, str], list[VibrationPoint]] = {}
    for p in points:
        if np.isfinite(p.temperature_C):
            groups.setdefault((float(p.speed_rpm), p.signal), []).append(p)
    changes = []
    for (speed, signal), group in sorted(groups.items()):
        temps = np.array([p.temperature_C for p in group])
        if np.ptp(temps) == 0:
            continue
        i_from = int(np.argmin(temps)) if from_C is None else int(np.argmin(np.abs(temps - from_C)))
        target = temps[i_from] + step_K if to_C is None else to_C
        distance = np.abs(temps - target)
        distance[temps == temps[i_from]] = np.inf
        i_to = int(np.argmin(distance))
        a, b = group[i_from], group[i_to]
        changes.append(VibrationChange(
            speed_rpm=speed, signal=signal, from_C=float(a.temperature_C), to_C=float(b.temperature_C),
            rms_change_percent=float(100.0 * (b.rms - a.rms) / a.rms),
            peak_to_peak_change_percent=float(100.0 * (b.peak_to_peak - a.peak_to_peak) / a.peak_to_peak)))
    return changes
